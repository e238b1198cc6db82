"""Progress of long jobs (datasets, training, evaluation): one line per finished item with rate and ETA."""

from __future__ import annotations

import sys
import time


class Progress:
    """One line per finished item on stderr: count, rate and ETA."""

    def __init__(self, total: int, label: str, stream=sys.stderr):
        self.total, self.label, self.stream = total, label, stream
        self.done, self.start = 0, time.perf_counter()

    def advance(self, note: str = "") -> None:
        self.done += 1
        elapsed = time.perf_counter() - self.start
        rate = self.done / elapsed * 3600 if elapsed > 0 else 0.0
        eta = (self.total - self.done) / (self.done / elapsed) if self.done else float("inf")
        print(f"[{self.label}] {self.done}/{self.total} ({100 * self.done / self.total:.0f}%) {rate:.0f}/h "
              f"ETA {eta / 60:.1f} min {note}".rstrip(), file=self.stream, flush=True)  # fmt: skip
