"""Progress of long runs on stderr."""

from __future__ import annotations

import sys


def report(message: str) -> None:
    """Print one progress line on stderr."""
    print(message, file=sys.stderr, flush=True)


class ProgressBar:
    """A one-line progress bar on stderr (redrawn in place on a terminal, every 10 % otherwise)."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.last = -1
        self.tty = sys.stderr.isatty()

    def __call__(self, label: str, done: int, total: int) -> None:
        percent = int(100 * done / max(total, 1))
        if percent == self.last or (not self.tty and percent % 10 and done != total):
            return
        self.last = percent
        bar = "#" * (percent // 5) + "." * (20 - percent // 5)
        end = "\n" if done == total or not self.tty else ""
        print(f"\r{self.prefix} {label:4s} [{bar}] {percent:3d}%", end=end, file=sys.stderr, flush=True)
        if done == total:
            self.last = -1
