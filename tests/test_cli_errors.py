"""The ``act3d`` command's error contract: user errors print one line naming the problem and exit 2;
a missing optional dependency names the extra to install; anything else (a bug) keeps its traceback."""

import argparse
import os
import subprocess
import sys

import pytest

import act3d.cli as cli
from act3d.errors import ConfigError


def _with_command(monkeypatch, func):
    """``act3d boom`` runs ``func(args)``."""
    real = cli.build_parser

    def build_parser():
        parser = real()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.add_parser("boom").set_defaults(func=func)
        return parser

    monkeypatch.setattr(cli, "build_parser", build_parser)


def _raise(err):
    def func(args):
        raise err
    return func


def test_user_errors_print_one_line(monkeypatch, capsys):
    _with_command(monkeypatch, _raise(ConfigError("optim.lr=-1: must be > 0")))
    assert cli.main(["boom"]) == 2
    assert capsys.readouterr().err == "act3d boom: error: optim.lr=-1: must be > 0\n"


@pytest.mark.parametrize(("module", "extra"), [("torch", "model"), ("mujoco", "sim"), ("PIL.Image", "model")])
def test_a_missing_optional_dependency_names_its_extra(monkeypatch, capsys, module, extra):
    _with_command(monkeypatch, _raise(ModuleNotFoundError(f"No module named '{module}'", name=module)))
    assert cli.main(["boom"]) == 2
    assert capsys.readouterr().err == (f"act3d boom: error: needs {module}, which is not installed: "
                                       f"pip install 'act3d[{extra}]'\n")


@pytest.mark.parametrize("err", [ValueError("a bug"), ModuleNotFoundError("No module named 'nope'", name="nope")])
def test_other_errors_keep_their_traceback(monkeypatch, err):
    _with_command(monkeypatch, _raise(err))
    with pytest.raises(type(err)):
        cli.main(["boom"])


def test_output_into_a_closed_pipe_ends_quietly():
    """``act3d sim list | head -0``: no traceback when the reader has left (its end closed before we write)."""
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        proc = subprocess.run([sys.executable, "-m", "act3d.cli", "sim", "list"], stdout=write_end,
                              stderr=subprocess.PIPE, timeout=120)
    finally:
        os.close(write_end)
    assert proc.returncode == 1 and proc.stderr == b"", proc.stderr.decode()
