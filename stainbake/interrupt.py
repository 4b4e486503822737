"""Ctrl-C and SIGTERM that always stop a bake at the next stage boundary.

Some libraries swallow KeyboardInterrupt (trimesh wraps optional imports in ``except
BaseException``), so the handler also sets a flag that the pipeline checks before and after every
stage.  SIGTERM (what ``timeout``, CI and container stops send) is handled the same way; the exit
status is 128 + the signal (130, 143).  Worker processes ignore SIGINT (their parent decides and
ends them) and die with their parent, however it ends.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

INTERRUPTED = threading.Event()
#: The signal that stopped the bake (SIGINT for a KeyboardInterrupt raised by Python itself).
RECEIVED = {"signal": signal.SIGINT}

PR_SET_PDEATHSIG = 1      # linux/prctl.h


def _on_signal(signum, frame):
    RECEIVED["signal"] = signum
    INTERRUPTED.set()
    raise KeyboardInterrupt


def install() -> None:
    """Route SIGINT and SIGTERM through the flag (main thread only; a no-op elsewhere)."""
    INTERRUPTED.clear()
    RECEIVED["signal"] = signal.SIGINT
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_signal)
        signal.signal(signal.SIGTERM, _on_signal)


def handlers() -> dict:
    """The SIGINT and SIGTERM handlers now installed, for :func:`restore`."""
    return {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}


def restore(previous: dict) -> None:
    """Put back handlers saved by :func:`handlers` (main thread only; a no-op elsewhere)."""
    if threading.current_thread() is threading.main_thread():
        for sig, handler in previous.items():
            if handler is not None:
                signal.signal(sig, handler)


def exit_now(code: int) -> None:
    """End the process with ``code`` after an interrupt: flush the streams, ignore further
    signals and skip interpreter teardown (workers die with us, see :func:`die_with_parent`)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)


def exit_status() -> int:
    """128 + the signal that stopped the bake: 130 for Ctrl-C, 143 for SIGTERM."""
    return 128 + int(RECEIVED["signal"])


def signal_name() -> str:
    return signal.Signals(RECEIVED["signal"]).name


def check() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed, even if someone swallowed it."""
    if INTERRUPTED.is_set():
        raise KeyboardInterrupt


def ignore_in_worker() -> None:
    """ProcessPoolExecutor initializer: workers leave Ctrl-C to their parent and die with it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()


def die_with_parent() -> None:
    """End this (worker) process when its parent ends, even by SIGKILL: the kernel sends SIGKILL
    (prctl PR_SET_PDEATHSIG, Linux), and a watchdog thread checks the parent's pid elsewhere or
    should the parent thread that started us end first."""
    import multiprocessing as mp

    known = mp.parent_process()            # the pid our parent had when it started us
    parent = known.pid if known is not None and known.pid else os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:      # the parent died while we started
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="parent-watch").start()


def _watch_parent(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


class signals_blocked:
    """Hold SIGINT and SIGTERM back for a short critical section; one that arrives meanwhile is
    delivered when the section ends.

    Python runs signal handlers in the main thread whichever thread the signal hit, so a
    thread-level mask is not enough: the handlers themselves are swapped for ones that only
    record the signal (main thread only; elsewhere this is a no-op).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self):
        self.pending: list[int] = []
        self.old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self.old[sig] = signal.signal(sig, lambda signum, frame: self.pending.append(signum))
        return self

    def __exit__(self, *exc):
        for sig, handler in self.old.items():
            signal.signal(sig, handler)
        if self.pending:
            signum = self.pending[0]
            handler = self.old.get(signum)
            if callable(handler):
                handler(signum, None)
            elif signum == signal.SIGINT:
                raise KeyboardInterrupt
            else:
                os.kill(os.getpid(), signum)      # default action, now that the set is whole
        return False
