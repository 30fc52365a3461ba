"""The one error type of a received CAN frame that must be dropped (every protocol's)."""

from __future__ import annotations

from contract.errors import InputError

__all__ = ["CanFrameError"]


class CanFrameError(InputError):
    """A received frame that must be dropped (an :class:`InputError`, so a ``ValueError``).

    Parameters
    ----------
    reason : str
        The drop counter's key (``unknown_id``, ``wrong_length``, ``wrong_node`` ...).
    message : str
        One line saying what is wrong, with the id and the offending value.
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason
