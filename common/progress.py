"""A flight's progress for the process that launched it: the flight seconds flown, in a
small file replaced about once a second of wall time.

A fleet's UAV processes run ``--quiet`` (fifty progress lines every five seconds would
bury the launcher's own); this is how ``cloudwing fleet`` still says how far the flight
has got.  Writing costs a clock read per tick and a file a second; a missing or
half-written file reads as "not known yet", never as an error.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

EVERY_S = 1.0


class ProgressFile:
    """``update(flown_s)`` each tick; the file changes at most every ``every_s`` of wall
    time, and ``close(flown_s)`` writes the last figure.  ``path=None``: does nothing."""

    def __init__(self, path: str | Path | None, every_s: float = EVERY_S) -> None:
        self.path = None if path is None else Path(path)
        self.every_ns = int(every_s * 1e9)
        self._next = 0

    def update(self, flown_s: float) -> None:
        if self.path is None:
            return
        now = time.monotonic_ns()
        if now >= self._next:
            self._next = now + self.every_ns
            self._write(flown_s)

    def close(self, flown_s: float) -> None:
        if self.path is not None:
            self._write(flown_s)

    def _write(self, flown_s: float) -> None:
        assert self.path is not None
        tmp = self.path.with_name(self.path.name + ".tmp")
        try:                        # a full disk or a removed directory: no progress, no fault
            tmp.write_text(f"{flown_s:.3f}\n")
            os.replace(tmp, self.path)
        except OSError:
            self.path = None


def read_progress(path: str | Path) -> float | None:
    """The flight seconds a :class:`ProgressFile` last wrote, None if there is none yet."""
    try:
        return float(Path(path).read_text())
    except (OSError, ValueError):
        return None
