"""Progress bars for long work (recording, evaluation, feature caches, imports).

On a terminal the bar redraws as usual; written to a log file (the bar's stream is not a terminal)
it redraws at most every :data:`LOG_INTERVAL_S` seconds, so a 20-minute job leaves a few dozen
updates in its log instead of thousands.
"""

from __future__ import annotations

import sys

from tqdm import tqdm

LOG_INTERVAL_S = 30.0


def progress_bar(iterable=None, **kwargs) -> tqdm:
    """``tqdm(iterable, **kwargs)``, throttled to one update per ``LOG_INTERVAL_S`` off a terminal."""
    stream = kwargs.get("file") or sys.stderr
    if not (hasattr(stream, "isatty") and stream.isatty()):
        kwargs.setdefault("mininterval", LOG_INTERVAL_S)
    return tqdm(iterable, **kwargs)
