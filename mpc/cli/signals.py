"""SIGINT and SIGTERM for the ``speedmpc`` command: stop promptly, leave complete files, one line.

:func:`handled` installs handlers that raise :class:`KeyboardInterrupt` (SIGINT) or
:class:`Terminated` (SIGTERM) in the main thread and remember the signal. Native code
(CasADi) may turn such an exception into its own error or swallow it; :func:`check`, called
at every sample by the progress callbacks, raises it again, so a run stops at the next
sample either way. :func:`exit_status` gives the conventional status (128 + signal number).
"""

from __future__ import annotations

import signal
import sys
import threading
from contextlib import contextmanager

NAMES = {signal.SIGINT: "interrupted (SIGINT)", signal.SIGTERM: "terminated (SIGTERM)"}
"""What the command says on stderr for each handled signal."""
_received: list[int] = []


class Terminated(BaseException):
    """Raised in the main thread when the process receives SIGTERM."""


def _raise(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise Terminated


def _handler(signum, frame) -> None:
    _received.append(signum)
    _raise(signum)


def received() -> int | None:
    """The first signal received while :func:`handled` was active, or ``None``."""
    return _received[0] if _received else None


def check() -> None:
    """Raise again the exception of a signal received earlier (e.g. one native code swallowed)."""
    if _received:
        _raise(_received[0])


def quiet() -> None:
    """Only remember further signals from now on (while the command reports and exits)."""
    for signum in NAMES:
        if signal.getsignal(signum) is _handler:
            signal.signal(signum, lambda signum, frame: _received.append(signum))


def exit_status(signum: int | None) -> int:
    """Exit status after a signal: 128 plus its number (130 for SIGINT, also when ``None``)."""
    return 128 + int(signum or signal.SIGINT)


@contextmanager
def handled():
    """Handle SIGINT and SIGTERM as above inside the block (main thread only; restored and forgotten afterwards)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.getsignal(signum) for signum in NAMES}
    _received.clear()
    for signum in NAMES:
        signal.signal(signum, _handler)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        _received.clear()


def _exit_while_starting(signum, frame) -> None:
    print(f"speedmpc: {NAMES[signum]} while starting; nothing was written", file=sys.stderr, flush=True)
    raise SystemExit(exit_status(signum))


@contextmanager
def starting():
    """While the command's modules load: SIGINT and SIGTERM end it with one line and 130 / 143, no traceback."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.getsignal(signum) for signum in NAMES}
    for signum in NAMES:
        signal.signal(signum, _exit_while_starting)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
