"""Progress bars (tqdm) that suit where the output goes.

To a terminal a bar redraws up to ten times a second; to a file or a pipe (a log) it
writes a line at most every 30 seconds, so that minutes of training leave a few dozen
lines rather than hundreds of kilobytes of carriage returns.
"""
from __future__ import annotations

import sys

from tqdm import tqdm

LOG_INTERVAL_S = 30.0


def bar(iterable=None, **options):
    if not sys.stderr.isatty():
        options.setdefault("mininterval", LOG_INTERVAL_S)
    return tqdm(iterable, **options)


_NOTED = set()


def note(message: str) -> None:
    """Say ``message`` on stderr as one line ``mi-nerf: ...``, once per process (data read
    several times says what it found once)."""
    if message not in _NOTED:
        _NOTED.add(message)
        print(f"mi-nerf: {message}", file=sys.stderr, flush=True)
