"""Progress bars and messages on stderr (tqdm); silent with ``--quiet``."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager

from tqdm import tqdm


class Reporter:
    """Per-stage progress bars.  ``stage(label)`` yields a ``progress(fraction)`` callable."""

    def __init__(self, quiet: bool = False, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.interactive = bool(isatty and isatty())

    def message(self, text: str) -> None:
        if not self.quiet:
            print(text, file=self.stream, flush=True)

    @contextmanager
    def stage(self, label: str):
        if self.quiet:
            yield lambda fraction, note=None: None
            return
        if not self.interactive:   # logs and CI: one line per stage instead of redrawn bars
            t0 = time.perf_counter()
            yield lambda fraction, note=None: None
            print(f"{label:<11} done in {time.perf_counter() - t0:.2f} s", file=self.stream, flush=True)
            return
        bar = tqdm(total=1000, desc=f"{label:<11}", file=self.stream, leave=True,
                   bar_format="{desc} {percentage:3.0f}%|{bar:30}| {elapsed}<{remaining} {postfix}")
        state = {"last": 0}

        def progress(fraction: float, note: str | None = None) -> None:
            n = int(max(0.0, min(1.0, fraction)) * 1000)
            if n > state["last"]:
                bar.update(n - state["last"])
                state["last"] = n
            if note:
                bar.set_postfix_str(note, refresh=False)

        try:
            yield progress
            progress(1.0)
        finally:
            bar.close()
