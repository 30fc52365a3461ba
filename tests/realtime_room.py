"""The lock that keeps a ``realtime`` test alone on the machine when the suite runs on several
pytest-xdist workers (the root ``conftest.py``): a realtime test holds it exclusive, every other
test shared. Two files in the run's base temp folder, which the workers share; ``flock``, so a
worker that dies releases what it held."""

from __future__ import annotations

import fcntl
from pathlib import Path


class RealtimeRoom:
    """``enter(exclusive)`` waits for the room; ``leave()`` releases it. A turnstile in front
    of the room lets a waiting exclusive holder in before the next shared one: the workers
    already in finish their test, the others wait at the turnstile (no realtime test starves
    behind a stream of short tests)."""

    def __init__(self, folder: Path) -> None:
        self._turnstile = open(folder / "apac-realtime.turnstile", "a+")
        self._room = open(folder / "apac-realtime.room", "a+")
        self.held: int | None = None  # fcntl.LOCK_EX or LOCK_SH while in the room

    def enter(self, exclusive: bool) -> None:
        mode = fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH
        if self.held == mode:
            return
        self.leave()
        fcntl.flock(self._turnstile, fcntl.LOCK_EX)
        try:
            fcntl.flock(self._room, mode)
        finally:
            fcntl.flock(self._turnstile, fcntl.LOCK_UN)
        self.held = mode

    def leave(self) -> None:
        if self.held is not None:
            fcntl.flock(self._room, fcntl.LOCK_UN)
            self.held = None

    def close(self) -> None:
        self.leave()
        self._turnstile.close()
        self._room.close()
