"""One error base for the whole project.

Every error APAC-bus raises on purpose is an :class:`ApacError`: a one-line message and the
exit code the command ends with (2 for bad input, 1 for a run that failed). ``apac`` catches
this base once and prints ``apac: error: <message>``; anything else is a bug and keeps its
traceback.
"""

from __future__ import annotations

__all__ = ["EXIT_FAILED", "EXIT_BAD_INPUT", "EXIT_INTERRUPTED", "ApacError", "InputError",
           "RunError", "DivergedError"]

EXIT_FAILED = 1
"""Exit code of a run that failed (diverged, lost tracking, faulted, aborted)."""
EXIT_BAD_INPUT = 2
"""Exit code of bad input (a config value, a flag, a mode the drive cannot serve)."""
EXIT_INTERRUPTED = 130
"""Exit code after SIGINT / SIGTERM."""


class ApacError(Exception):
    """Base of the project's errors: a one-line message and an exit code.

    Parameters
    ----------
    message : str
        One line, naming what went wrong (a field and its allowed range, a joint, a process).
    exit_code : int, optional
        Overrides the class's :attr:`exit_code`.
    """

    exit_code: int = EXIT_FAILED

    def __init__(self, message: str = "", exit_code: int | None = None) -> None:
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


class InputError(ApacError, ValueError):
    """Bad input: a config key, a flag, a parameter, a message field (exit code 2)."""

    exit_code = EXIT_BAD_INPUT


class RunError(ApacError, RuntimeError):
    """A run that cannot go on or did not do what it should (exit code 1)."""

    exit_code = EXIT_FAILED


class DivergedError(RunError):
    """The plant's state no longer fits what carries it (a bus's float32 frames): the run
    diverged. The plant loop reports it as the outcome ``diverged``, with its counters."""
