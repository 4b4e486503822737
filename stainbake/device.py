"""Choosing the Warp device, and keeping Warp's own log lines off the user's terminal."""

from __future__ import annotations

import os
import sys

from stainbake.errors import ConfigError


def quiet_warp(errors_only: bool = True) -> None:
    """No Warp greeting, module-load lines or (with ``errors_only``) warnings.  Warp >= 1.10
    reads ``config.log_level``; older versions ``config.quiet``.  With ``errors_only`` Warp is
    initialised here with its native "no CUDA driver" notice (printed straight to file
    descriptor 2 on every CPU-only machine) held back."""
    import warp as wp

    wp.config.quiet = True
    if hasattr(wp.config, "log_level"):
        wp.config.log_level = wp.LOG_ERROR if errors_only else wp.LOG_WARNING
    if errors_only:
        _init_silently(wp)


def _init_silently(wp) -> None:
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            sys.stderr.flush()
            os.dup2(null.fileno(), 2)
            wp.init()
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def resolve_device(requested: str | None) -> str:
    """``requested`` if usable, else 'cuda' when a GPU is present, else 'cpu'.

    Accepts 'cpu', 'cuda' and 'cuda:N'; ConfigError if CUDA is asked for but absent.
    """
    import warp as wp

    wp.init()
    if requested and requested.startswith("cuda") and not wp.is_cuda_available():
        raise ConfigError(f"--device {requested}: no CUDA device found; use --device cpu")
    if requested:
        return requested
    return "cuda" if wp.is_cuda_available() else "cpu"
