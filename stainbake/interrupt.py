"""Ctrl-C that always stops a bake at the next stage boundary.

Some libraries swallow KeyboardInterrupt (trimesh wraps optional imports in ``except
BaseException``), so the SIGINT handler also sets a flag that the pipeline checks before and after
every stage.  Worker processes ignore SIGINT: their parent decides and ends them.
"""

from __future__ import annotations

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
    """Hold SIGINT and SIGTERM back for a short critical section (they arrive after it)."""

    SIGNALS = {signal.SIGINT, signal.SIGTERM}

    def __enter__(self):
        self.old = signal.pthread_sigmask(signal.SIG_BLOCK, self.SIGNALS)
        return self

    def __exit__(self, *exc):
        signal.pthread_sigmask(signal.SIG_SETMASK, self.old)
        return False
