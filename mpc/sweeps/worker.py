"""The life of a local sweep worker process: it ends with the process that started it, leaving no file behind.

This module imports only the standard library, so a freshly spawned worker runs :func:`start`
(its initializer) a few milliseconds after it is created, before it loads CasADi and the
simulation. From then on:

* SIGINT is ignored (the terminal sends it to the whole group: the calling process decides);
* the worker gets SIGTERM when the calling process ends, however it ends (SIGKILL included):
  ``prctl(PR_SET_PDEATHSIG)`` on Linux, and on every system a thread that watches the
  parent's process id; a calling process that ended while the worker was starting is noticed
  at once;
* SIGTERM ends the worker: at once when it is idle; during a run (:func:`call`) by unwinding
  the run, so that its ``with`` and ``finally`` blocks remove what they created (temporary
  files and folders, compiler processes), then at once; if the unwinding does not end within
  :data:`UNWIND_TIMEOUT_S`, the worker ends anyway.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PR_SET_PDEATHSIG = 1
"""``prctl`` option of Linux: the signal a process gets when its parent ends."""
WATCH_INTERVAL_S = 0.1
"""How often the watching thread checks that the parent is alive."""
UNWIND_TIMEOUT_S = 1.0
"""How long a stopped run may take to unwind before the worker ends regardless."""
STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}
"""Signals the calling process blocks while it starts workers (they start with them blocked)."""
_running: list[bool] = [False]


class Stopped(BaseException):
    """Raised in a worker's run by SIGTERM: not caught by the run's ``except Exception``."""


def _end(status: int) -> None:
    sys.stderr.flush()
    os._exit(status)


def _terminated(signum, frame) -> None:
    if not _running[0]:
        _end(128 + signum)
    _running[0] = False
    timer = threading.Timer(UNWIND_TIMEOUT_S, _end, (128 + signum,))
    timer.daemon = True
    timer.start()
    raise Stopped


def _die_with_parent() -> None:
    """Ask Linux to send SIGTERM when the parent ends (nothing elsewhere: the watching thread covers it)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _watch(parent: int) -> None:
    if hasattr(signal, "pthread_sigmask"):  # the main thread handles SIGTERM, not this one
        signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    while os.getppid() == parent:
        time.sleep(WATCH_INTERVAL_S)
    os.kill(os.getpid(), signal.SIGTERM)


def start(parent: int) -> None:
    """Initializer of a worker process started by the process ``parent`` (see the module docstring).

    Parameters
    ----------
    parent : int
        Process id of the calling process; if the worker's parent is already another process,
        the worker ends at once.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _terminated)
    _die_with_parent()
    if os.getppid() != parent:  # ended before the request above could take effect
        _end(128 + signal.SIGTERM)
    threading.Thread(target=_watch, args=(parent,), daemon=True, name="watch-parent").start()
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


def call(function, *args):
    """``function(*args)`` in a worker; a SIGTERM meanwhile unwinds it and then ends the worker.

    Parameters
    ----------
    function : callable
        Picklable (a module-level function).
    *args
        Its arguments.

    Returns
    -------
    object
        What ``function`` returns.
    """
    try:
        _running[0] = True
        return function(*args)
    except Stopped:
        _end(128 + signal.SIGTERM)
    finally:
        _running[0] = False
