"""Errors a user can act on.

Every expected failure is a :class:`StainbakeError` whose message is one line naming the problem
and the fix.  The CLI prints it without a traceback and exits with its ``exit_code``:
2 for bad input or configuration (:class:`InputError`, :class:`ConfigError`), 1 for a bake that
failed while running (:class:`BakeError`).  Anything else is a bug and shows a traceback with
``--debug``.
"""

from __future__ import annotations


class StainbakeError(Exception):
    """Base class: a one-line, user-facing message and a process exit code."""

    exit_code = 1


class InputError(StainbakeError):
    """The model file or a texture cannot be used (missing, corrupt, empty, NaN, ...)."""

    exit_code = 2


class ConfigError(StainbakeError):
    """A scene, preset or command-line setting is unknown, mistyped or out of range."""

    exit_code = 2


class BakeError(StainbakeError):
    """A stage failed while running on valid input (out of memory, device error, ...)."""

    exit_code = 1


class Interrupted(StainbakeError):
    """The user pressed Ctrl-C; finished stages stay in the cache."""

    exit_code = 130
