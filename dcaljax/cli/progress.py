"""Progress lines of a long run, on stderr."""

from __future__ import annotations

import math
import sys
import time


class Progress:
    """Progress lines `[label] done/total unit, rate unit/s, ETA s` on stderr."""

    def __init__(self, label: str, total: int, unit: str = "runs", done: int = 0, stream=None):
        self.label, self.total, self.unit, self.start_done = label, total, unit, done
        self.t0, self.stream = time.perf_counter(), stream

    def restart(self, done: int | None = None):
        """Measure the rate from now on (e.g. after a compilation)."""
        self.t0 = time.perf_counter()
        if done is not None:
            self.start_done = done

    def line(self, done: int, elapsed: float | None = None) -> str:
        """The line for `done` pieces; the rate counts the pieces done since the start (or
        `restart`) over `elapsed` seconds (default: the time since then)."""
        el = time.perf_counter() - self.t0 if elapsed is None else elapsed
        n = done - self.start_done
        rate = n / el if el > 0 and n > 0 else float("nan")
        eta = f"{(self.total - done) / rate:.0f} s" if math.isfinite(rate) else "?"
        return f"[{self.label}] {done}/{self.total} {self.unit}, {rate:.1f} {self.unit}/s, ETA {eta}"

    def update(self, done: int, elapsed: float | None = None):
        print(self.line(done, elapsed), file=self.stream or sys.stderr, flush=True)
