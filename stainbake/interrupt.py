"""Ctrl-C that always stops a bake at the next stage boundary.

Some libraries swallow KeyboardInterrupt (trimesh wraps optional imports in ``except
BaseException``), so the SIGINT handler also sets a flag that the pipeline checks before and after
every stage.  Worker processes ignore SIGINT: their parent decides and ends them.
"""

from __future__ import annotations

import os
import signal
import threading

INTERRUPTED = threading.Event()


def _on_sigint(signum, frame):
    INTERRUPTED.set()
    raise KeyboardInterrupt


def install() -> None:
    """Route SIGINT through the flag (main thread only; a no-op elsewhere)."""
    INTERRUPTED.clear()
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_sigint)


def check() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed, even if someone swallowed it."""
    if INTERRUPTED.is_set():
        raise KeyboardInterrupt


def ignore_in_worker() -> None:
    """ProcessPoolExecutor initializer: workers leave Ctrl-C to their parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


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
