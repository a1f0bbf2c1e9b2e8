"""Progress display for long runs: rate and time left on a terminal, silent otherwise."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """Report `done/total` with rate and estimated time left on `stream` (stderr by default).

    Silent when `quiet` is true or the stream is not a tty. Redraws at most 10 times a second."""

    def __init__(self, total: int, label: str, *, quiet: bool = False,
                 stream: TextIO | None = None, unit: str = "frames") -> None:
        self.total = max(int(total), 0)
        self.label = label
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = not quiet and bool(getattr(self.stream, "isatty", lambda: False)())
        self.start = time.perf_counter()
        self._last = 0.0
        self.done = 0

    def update(self, done: int | None = None) -> None:
        """Advance to `done` items (or by one) and redraw when due."""
        self.done = self.done + 1 if done is None else done
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and self.done < self.total:
            return
        self._last = now
        elapsed = now - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        self.stream.write(f"\r{self.label}: {self.done}/{self.total} {self.unit} "
                          f"{rate:7.1f}/s  {left:5.1f} s left ")
        self.stream.flush()

    def close(self) -> None:
        """End the progress line."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
