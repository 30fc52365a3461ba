"""The lock that keeps a ``realtime`` test alone on the machine when the suite runs on several
pytest-xdist workers (the root ``conftest.py``): a realtime test holds it exclusive, every other
test shared. Two files in the run's base temp folder, which the workers share; ``flock``, so a
worker that dies releases what it held."""

from __future__ import annotations

import fcntl
import time
from pathlib import Path


class RealtimeRoom:
    """``enter(exclusive)`` waits for the room; ``leave()`` releases it. A turnstile in front
    of the room lets a waiting exclusive holder in before the next shared one: the workers
    already in finish their test, the others wait at the turnstile (no realtime test starves
    behind a stream of short tests).

    The realtime tests run first (the root ``conftest.py``): :meth:`wait_for_the_first_exclusive`
    keeps a worker's first shared test out until they have the room. Without it, a worker
    that took the room shared an instant before them ran a long test (a 40 s fuzz test) while
    the realtime worker waited, and then waited itself through the realtime tests: both
    cores idle in turn."""

    def __init__(self, folder: Path) -> None:
        self._turnstile = open(folder / "apac-realtime.turnstile", "a+")
        self._room = open(folder / "apac-realtime.room", "a+")
        self._begun = folder / "apac-realtime.begun"  # made by the first exclusive holder
        self.held: int | None = None  # fcntl.LOCK_EX or LOCK_SH while in the room

    def wait_for_the_first_exclusive(self, timeout_s: float, poll_s: float = 0.05) -> bool:
        """Wait until an exclusive holder has been in the room (at most ``timeout_s``: a
        realtime worker that never comes holds no one up for longer); True if one was."""
        deadline = time.monotonic() + timeout_s
        while not self._begun.exists():
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)
        return True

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
        if exclusive:
            self._begun.touch()

    def leave(self) -> None:
        if self.held is not None:
            fcntl.flock(self._room, fcntl.LOCK_UN)
            self.held = None

    def close(self) -> None:
        self.leave()
        self._turnstile.close()
        self._room.close()
