"""The episode log of an evaluation (``OUT/episodes.jsonl``): every finished episode saved as it ends, so an
interrupted evaluation (a crash, Ctrl-C, a session that ended) resumes without running its finished
episodes again.

One JSON object per line: first a header ``{"format": "act3d-episode-log", "format_version": 1,
"identity": {...}}`` (what decides an episode's record: the checkpoint's weights and every evaluation
setting that changes an episode), then ``{"run": r, "record": {...}}`` per finished episode
(:func:`act3d.sim.runner.evaluate.evaluate`'s episode records). Each line is flushed and synced to disk before
the next episode is saved. Resuming needs the same identity; tasks, episodes per task and runs may
differ (an episode's record depends only on its run, task, seed and variation, and the identity), so
an evaluation can also be extended with more of them.

A last line cut short by an interruption is dropped (and cut off the file before new lines are added);
any other line that is not a valid entry raises :class:`act3d.errors.DataError` naming the line, and the
file is left as it is.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from act3d.errors import ConfigError, DataError

FORMAT, FORMAT_VERSION = "act3d-episode-log", 1
#: record fields every saved episode must have, with their types
RECORD_FIELDS = {"task": str, "seed": int, "variation": int, "success": bool}


def _entry(line: str, where: str) -> dict:
    """One episode line -> {"run": int, "record": dict}, checked."""
    entry = json.loads(line)
    if not isinstance(entry, dict) or not isinstance(entry.get("run"), int) or isinstance(entry["run"], bool) \
            or entry["run"] < 0:
        raise DataError(f"{where}: 'run' must be an integer >= 0")
    record = entry.get("record")
    if not isinstance(record, dict):
        raise DataError(f"{where}: 'record' must be an object")
    for key, kind in RECORD_FIELDS.items():
        value = record.get(key)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise DataError(f"{where}: record field {key!r} must be {kind.__name__}, got {value!r}")
    return entry


def _read(path: Path) -> tuple[dict, dict[int, list[dict]], int]:
    """(identity, records per run, byte length of the complete lines) of an existing log. A last line
    without its newline is an interrupted write: left out (its episode is run again)."""
    data = path.read_bytes()
    valid_end = data.rfind(b"\n") + 1
    lines = data[:valid_end].split(b"\n")[:-1]
    if not lines:
        raise DataError(f"{path}: no complete header line (an episode log cut short before its first episode; "
                        "delete it, or leave out --resume)")
    identity, runs = None, {}
    for n, raw in enumerate(lines):
        where = f"{path}: line {n + 1}"
        try:
            text = raw.decode("utf-8")
            if n == 0:
                header = json.loads(text)
                if not isinstance(header, dict) or header.get("format") != FORMAT:
                    raise DataError(f"{where}: not an act3d episode log (no 'format': {FORMAT!r} header)")
                if header.get("format_version") != FORMAT_VERSION or not isinstance(header.get("identity"), dict):
                    raise DataError(f"{where}: episode log format_version {header.get('format_version')!r}, "
                                    f"this act3d reads {FORMAT_VERSION}")
                identity = header["identity"]
            else:
                entry = _entry(text, where)
                runs.setdefault(entry["run"], []).append(entry["record"])
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DataError(f"{where}: not valid JSON ({e})") from None
    return identity, runs, valid_end


def _differences(saved: dict, identity: dict) -> list[str]:
    return [f"{k} {saved.get(k)!r} there, {identity.get(k)!r} here"
            for k in sorted(set(saved) | set(identity)) if saved.get(k) != identity.get(k)]


class EpisodeLog:
    """Open ``path`` for an evaluation with ``identity`` (a JSON-able dict). ``resume=False``: a new log
    (replacing any file there). ``resume=True``: continue the log at ``path`` if there is one; its
    identity must equal ``identity``, else :class:`ConfigError` naming each field that differs (the file is
    not touched), or, with ``replace_other=True``, a new log replaces it (said on stdout).
    :meth:`completed` gives the saved records of a run, :meth:`append` saves one."""

    def __init__(self, path: str | os.PathLike, identity: dict, resume: bool, replace_other: bool = False):
        self.path = Path(path)
        self.identity = json.loads(json.dumps(identity))  # as it will read back
        self.runs: dict[int, list[dict]] = {}
        append_to = None  # the saved log's length without a cut-off last line, when its episodes are reused
        if resume and self.path.exists():
            saved, runs, valid_end = _read(self.path)
            diff = _differences(saved, self.identity)
            if diff and not replace_other:
                raise ConfigError(f"--resume: {self.path} is the log of a different evaluation ("
                                  + "; ".join(diff)
                                  + "); use another output folder, or start a new evaluation without resuming")
            if diff:
                print(f"{self.path} holds another evaluation ({'; '.join(diff)}): starting a new one", flush=True)
            else:
                self.runs, append_to = runs, valid_end
        if append_to is not None:
            with open(self.path, "r+b") as f:
                f.truncate(append_to)
            self._file = open(self.path, "a", encoding="utf-8")
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "w", encoding="utf-8")
            self._write({"format": FORMAT, "format_version": FORMAT_VERSION, "identity": self.identity})

    def completed(self, run: int) -> list[dict]:
        """The saved records of ``run`` (0-based)."""
        return list(self.runs.get(run, []))

    def append(self, run: int, record: dict) -> None:
        """Save one finished episode of ``run``."""
        self._write({"run": run, "record": record})
        self.runs.setdefault(run, []).append(record)

    def _write(self, obj: dict) -> None:
        self._file.write(json.dumps(obj) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> EpisodeLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
