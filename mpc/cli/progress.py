"""Progress of long runs on stderr; each update also stops the run if SIGINT or SIGTERM arrived."""

from __future__ import annotations

import sys

from speedmpc.mpc.cli import signals

_open_line: list[bool] = [False]


def finish_line() -> None:
    """End a progress bar left mid-line on a terminal, so the next message starts on its own line."""
    if _open_line[0]:
        print(file=sys.stderr, flush=True)
        _open_line[0] = False


def report(message: str) -> None:
    """Print one progress line on stderr."""
    signals.check()
    finish_line()
    print(message, file=sys.stderr, flush=True)


class ProgressBar:
    """A one-line progress bar on stderr (redrawn in place on a terminal, every 10 % otherwise)."""

    def __init__(self, prefix: str):
        self.prefix = prefix
        self.last = -1
        self.tty = sys.stderr.isatty()

    def __call__(self, label: str, done: int, total: int) -> None:
        signals.check()
        percent = int(100 * done / max(total, 1))
        if percent == self.last or (not self.tty and percent % 10 and done != total):
            return
        self.last = percent
        bar = "#" * (percent // 5) + "." * (20 - percent // 5)
        end = "\n" if done == total or not self.tty else ""
        print(f"\r{self.prefix} {label:4s} [{bar}] {percent:3d}%", end=end, file=sys.stderr, flush=True)
        _open_line[0] = end == ""
        if done == total:
            self.last = -1
