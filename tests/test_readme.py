"""The README and the documentation site hold against the tree.

- README "Layout": every module and sub-package under ``src/act3d`` is named, and every name there exists
  (``sim/tasks/<task>.py``, one file per task of a suite, is summarised as ``tasks/``); the top-level
  folders it lists exist.
- README "Commands": every ``act3d ...`` line names a real command of ``act3d.cli.build_parser()`` (and a real
  sub-command where the command has them, e.g. ``act3d sim demos``), and every top-level command is listed.
- README: every relative link and image points to a file that exists.
- ``mkdocs.yml``: its nav lists every ``.md`` file under ``docs/`` and nothing that does not exist.

The parser comes from ``act3d.cli.build_parser()``, which imports the command modules' argparse-level code
only (no torch, no MuJoCo); the task names from ``act3d/sim/suites.py``, read as a file.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "act3d"
README = ROOT / "README.md"


def _section(title: str) -> str:
    """The README's ``## <title>`` section, up to the next ``## `` heading."""
    text = README.read_text()
    match = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## |\Z)", text, re.S | re.M)
    assert match, f"README.md has no '## {title}' section"
    return match.group(1)


def _code_block(section: str, title: str) -> list[str]:
    match = re.search(r"^```[a-z]*\n(.*?)^```", section, re.S | re.M)
    assert match, f"README.md's '## {title}' section has no code block"
    return match.group(1).splitlines()


# --- Layout ----------------------------------------------------------------------------------------------

ITEM = re.compile(r"^(?:[a-z_][a-z0-9_]*/)*(?:__main__|[a-z_][a-z0-9_]*)(?:\.py|/)?$")


def _layout() -> tuple[set[str], list[str]]:
    """Names in the Layout block, as paths relative to ``src/act3d``: ``model/config``, ``model/``, ``types``;
    and the top-level folders listed after the ``src/act3d/`` part (``docs/``, ...).

    Block format: ``src/act3d/`` then entries indented by 2, ``<package>/  item, item, ...  # comment`` or
    the top-level modules as ``name.py`` items; a line indented deeper continues the previous entry;
    everything after ``#`` is a comment. An item is a module, ``sub/`` (a sub-package) or
    ``sub/module``. Unindented lines after the src part name top-level folders, with a description."""
    lines = _code_block(_section("Layout"), "Layout")
    assert lines and lines[0].strip() == "src/act3d/", "the Layout block starts with 'src/act3d/'"
    names: set[str] = set()
    folders: list[str] = []
    package = ""
    for line in lines[1:]:
        if not line.startswith(" "):
            folders.append(line.split()[0])
            continue
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        if len(line) - len(line.lstrip()) <= 2:  # a new entry: "<package>/ items" or top-level "name.py" items
            head = body.split()[0]
            package = head if head.endswith("/") else ""
            if package:
                body = body[len(head):]
                names.add(package)
        for item in (i.strip() for i in body.split(",")):
            if not item:
                continue
            assert ITEM.match(item), f"README Layout: {item!r} (in {line.strip()!r}) is not a module name"
            names.add(package + (item[:-3] if item.endswith(".py") else item))
    return names, folders


def _task_names() -> set[str]:
    """Every task of a suite, read from ``act3d/sim/suites.py`` without importing ``act3d.sim`` (MuJoCo)."""
    spec = importlib.util.spec_from_file_location("_act3d_suites", SRC / "sim" / "suites.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return {task for tasks in module.SUITES.values() for task in tasks}


def _tree() -> set[str]:
    tasks = _task_names()
    found = set()
    for path in SRC.rglob("*"):
        rel = path.relative_to(SRC)
        if "__pycache__" in rel.parts:
            continue
        if path.is_dir():
            found.add(f"{rel.as_posix()}/")
        elif path.suffix == ".py" and path.name != "__init__.py":
            if rel.parent.as_posix() == "sim/tasks" and path.stem in tasks:
                continue  # one file per task: the Layout says tasks/
            found.add(rel.with_suffix("").as_posix())
    return found


def test_readme_layout_names_every_module_and_only_existing_ones():
    named, _ = _layout()
    tree = _tree()
    missing, extra = sorted(tree - named), sorted(named - tree)
    assert not missing and not extra, (
        "README.md's Layout section is out of date (paths relative to src/act3d; a trailing / is a package).\n"
        f"  in the tree but not in the Layout: {missing or 'none'}\n"
        f"  in the Layout but not in the tree: {extra or 'none'}"
    )


def test_readme_layout_folders_exist():
    _, folders = _layout()
    assert folders, "the Layout block lists no top-level folders after src/act3d/"
    assert not [f for f in folders if not (ROOT / f).exists()], [f for f in folders if not (ROOT / f).exists()]


# --- Commands --------------------------------------------------------------------------------------------


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(actions[0].choices) if actions else {}


def test_readme_command_list_names_real_commands_and_every_command():
    from act3d.cli import build_parser

    commands = _subcommands(build_parser())
    lines = [line.split("#", 1)[0].split() for line in _code_block(_section("Commands"), "Commands")]
    lines = [words for words in lines if words]
    wrong, listed = [], set()
    for words in lines:
        if words[0] != "act3d" or len(words) < 2:
            wrong.append(f"{' '.join(words)!r}: not an 'act3d COMMAND' line")
            continue
        command = words[1]
        if command not in commands:
            wrong.append(f"{' '.join(words)!r}: no command {command!r} (commands: {', '.join(commands)})")
            continue
        listed.add(command)
        sub = _subcommands(commands[command])
        if sub and (len(words) < 3 or words[2] not in sub):
            given = words[2] if len(words) > 2 else "nothing"
            wrong.append(f"{' '.join(words)!r}: 'act3d {command}' takes one of {', '.join(sub)}, not {given}")
    assert not wrong, "README.md's Commands list:\n  " + "\n  ".join(wrong)
    assert not set(commands) - listed, f"README.md's Commands list lacks: {sorted(set(commands) - listed)}"


# --- Links -----------------------------------------------------------------------------------------------

LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def test_readme_relative_links_point_to_existing_files():
    targets = LINK.findall(README.read_text())
    assert targets, "no links found in README.md"
    broken = [t for t in targets
              if not re.match(r"^[a-z]+:", t) and not t.startswith("#") and not (ROOT / t.split("#")[0]).exists()]
    assert not broken, f"README.md links to files that do not exist: {broken}"


# --- mkdocs nav ------------------------------------------------------------------------------------------


def _nav_pages() -> list[str]:
    """Every ``.md`` path under ``nav:`` in mkdocs.yml (the nav is the file's last top-level key)."""
    text = (ROOT / "mkdocs.yml").read_text()
    match = re.search(r"^nav:\n(.*?)(?=^\S|\Z)", text, re.S | re.M)
    assert match, "mkdocs.yml has no nav"
    return re.findall(r"([\w./-]+\.md)\s*$", match.group(1), re.M)


def test_mkdocs_nav_lists_every_docs_page_and_only_existing_ones():
    nav = _nav_pages()
    pages = {p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")}
    orphans, missing = sorted(pages - set(nav)), sorted(set(nav) - pages)
    twice = sorted({p for p in nav if nav.count(p) > 1})
    assert not orphans and not missing and not twice, (
        f"mkdocs.yml nav: pages under docs/ not in the nav: {orphans or 'none'}; nav entries with no file: "
        f"{missing or 'none'}; listed twice: {twice or 'none'}"
    )
