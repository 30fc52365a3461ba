"""The realtime room of the parallel suite (tests/realtime_room.py): a realtime test never
runs beside another test, and one waiting for the room goes in before the next shared test.
Each ``RealtimeRoom`` here stands for a worker (its own open files: ``flock`` sets them against
each other as it does across processes)."""

from __future__ import annotations

import fcntl
import threading
import time

from .realtime_room import RealtimeRoom

BLOCKED_S = 0.3  # long enough for a thread that could enter to have entered


def _enter_in_thread(room: RealtimeRoom, exclusive: bool, log: list[str], name: str):
    entered = threading.Event()

    def go() -> None:
        room.enter(exclusive)
        log.append(name)
        entered.set()

    threading.Thread(target=go, daemon=True).start()
    return entered


def test_an_exclusive_holder_waits_for_the_shared_ones_and_keeps_them_out(tmp_path):
    a, b, c = (RealtimeRoom(tmp_path) for _ in range(3))
    log: list[str] = []
    a.enter(exclusive=False)
    b.enter(exclusive=False)  # two shared holders at once
    rt = _enter_in_thread(c, True, log, "realtime")
    assert not rt.wait(BLOCKED_S)
    a.leave()
    assert not rt.wait(BLOCKED_S)  # b is still in
    b.leave()
    assert rt.wait(10) and c.held is not None
    shared = _enter_in_thread(a, False, log, "shared")
    assert not shared.wait(BLOCKED_S)  # nothing beside the realtime test
    c.enter(exclusive=True)  # the next realtime test of the same worker keeps the room
    assert not shared.wait(BLOCKED_S)
    c.leave()
    assert shared.wait(10) and log == ["realtime", "shared"]
    for r in (a, b, c):
        r.close()


def _wait_for_the_turnstile_taken(folder) -> None:
    """Until someone holds the turnstile (a probe that gets it lets it go at once)."""
    with open(folder / "apac-realtime.turnstile", "a+") as probe:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                fcntl.flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return
            fcntl.flock(probe, fcntl.LOCK_UN)
            time.sleep(0.01)
    raise AssertionError("nobody took the turnstile")


def test_a_waiting_exclusive_holder_goes_in_before_a_later_shared_one(tmp_path):
    a, b, c = (RealtimeRoom(tmp_path) for _ in range(3))
    log: list[str] = []
    a.enter(exclusive=False)
    rt = _enter_in_thread(b, True, log, "realtime")
    _wait_for_the_turnstile_taken(tmp_path)  # the realtime test waits in it for the room
    assert not rt.wait(BLOCKED_S)
    late = _enter_in_thread(c, False, log, "late shared")  # compatible with a, yet it waits
    assert not late.wait(BLOCKED_S)
    a.leave()
    assert rt.wait(10)
    assert not late.wait(BLOCKED_S)
    b.leave()
    assert late.wait(10) and log == ["realtime", "late shared"]
    for r in (a, b, c):
        r.close()


def test_a_first_shared_test_waits_until_the_realtime_tests_have_had_the_room(tmp_path):
    """The realtime worker's first test comes an instant after the other worker's: the other
    waits for it to have been in the room (not just to be waiting) before it takes it shared."""
    rt, other = RealtimeRoom(tmp_path), RealtimeRoom(tmp_path)
    assert not other.wait_for_the_first_exclusive(timeout_s=BLOCKED_S)  # none came yet
    waited = threading.Event()
    threading.Thread(target=lambda: other.wait_for_the_first_exclusive(10) and waited.set(),
                     daemon=True).start()
    assert not waited.wait(BLOCKED_S)
    rt.enter(exclusive=True)
    assert waited.wait(10)
    late = _enter_in_thread(other, False, [], "shared")
    assert not late.wait(BLOCKED_S)  # the realtime test is in: the shared one waits for it
    rt.leave()
    assert late.wait(10)
    third = RealtimeRoom(tmp_path)  # a worker that comes later does not wait
    assert third.wait_for_the_first_exclusive(timeout_s=0.0)
    for r in (rt, other, third):
        r.close()
