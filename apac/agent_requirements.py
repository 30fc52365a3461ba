"""The judge of ``apac check-agent``: each requirement of the wire specification
(``docs/INTERFACES.md``, "What an outside agent must do") met or not, from what was recorded.

Pure: a list of :class:`Event` (every message the check's observer saw on the outside joint's
keys and on every joint's input keys, with its arrival time, payload and attachment), the
:class:`CheckFacts` of the run, and :class:`AgentExit` (the plant's stop and the agent's end)
in; one :class:`Requirement` per name of :data:`REQUIREMENTS` out.
"""

from __future__ import annotations

import statistics
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from contract.messages import CommandMsg, ControlMsg, MessageError, ReadyMsg, StateMsg
from contract.vocabulary import COMMAND_UNITS, SERVABLE_MODES

__all__ = ["REQUIREMENTS", "INPUT_KINDS", "Event", "CheckFacts", "AgentExit", "Requirement",
           "judge", "all_met", "stop_time"]

REQUIREMENTS = ("ready", "one_command_per_cycle", "mode_and_unit", "token", "deadline",
                "leaves_at_stop", "own_joint_only")
"""The requirements, in the order they are reported."""

INPUT_KINDS = ("cmd", "ready", "clear_fault")
"""A joint's input keys: what its agent puts (and only its agent)."""

LATE_TOLERANCE = 0.10
"""Real time: the fraction of commands that may miss their deadline (a loaded machine stops
every process now and then; the plant holds the previous command then)."""

UNSEEN_TOLERANCE = 0.02
"""Lockstep: the fraction of cycles whose command the observer may not have seen (a sample
lost on its way to the observer; the plant got it, or the run would have stalled)."""

LEAVE_GRACE_S = 5.0
"""The agent must have ended this long after the plant's stop."""

STRAGGLER_S = 0.5
"""A command that arrives this long after the stop was sent after it."""

MET, FAILED, NOT_APPLICABLE, NOT_JUDGED = "met", "failed", "not applicable", "not judged"


@dataclass(frozen=True)
class Event:
    """One message seen by the observer: ``kind`` the last chunk of its key (``state``,
    ``control``, ``cmd``, ``ready``, ``clear_fault``), ``joint`` the key's joint (``""`` for
    ``control``), ``t`` its arrival [s, monotonic]."""

    t: float
    kind: str
    joint: str
    payload: bytes
    attachment: bytes | None = None


@dataclass(frozen=True)
class CheckFacts:
    """The run the agent was checked in."""

    joint: str
    token: bytes
    tokens: dict[str, bytes]  # every joint's session token (the others: our agents')
    drive_kind: str
    clock: str
    control_period_s: float
    deadline_s: float | None  # real time: the command window after a state [s]


@dataclass(frozen=True)
class AgentExit:
    """``stop_t``: the plant's stop as the observer saw it (None: none seen); ``exit_t``: when
    the agent ended (None: it did not, and was killed); its ``returncode``."""

    stop_t: float | None
    exit_t: float | None
    returncode: int | None


@dataclass(frozen=True)
class Requirement:
    """One requirement: ``status`` :data:`MET`, :data:`FAILED`, :data:`NOT_APPLICABLE`
    (e.g. the deadline in lockstep) or :data:`NOT_JUDGED` (no evidence: the run never got
    that far), and what was seen."""

    name: str
    status: str
    detail: str


def all_met(reqs: Sequence[Requirement]) -> bool:
    """Every requirement met or not applicable (``apac check-agent`` exits 0)."""
    return all(r.status in (MET, NOT_APPLICABLE) for r in reqs)


def stop_time(events: Sequence[Event]) -> float | None:
    """When the first ``stop`` on ``control`` was seen."""
    for e in events:
        if e.kind == "control":
            try:
                if ControlMsg.decode(e.payload).kind == "stop":
                    return e.t
            except MessageError:
                continue
    return None


def _states(events: Sequence[Event], joint: str) -> list[tuple[float, int]]:
    out = []
    for e in events:
        if e.kind == "state" and e.joint == joint:
            try:
                out.append((e.t, StateMsg.decode(e.payload).cycle))
            except MessageError:
                continue
    return out


def _commands(events: Sequence[Event], joint: str) -> tuple[list[tuple[float, CommandMsg]], int]:
    good, bad = [], 0
    for e in events:
        if e.kind == "cmd" and e.joint == joint:
            try:
                good.append((e.t, CommandMsg.decode(e.payload)))
            except MessageError:
                bad += 1
    return good, bad


def _first_ready(events: Sequence[Event], joint: str) -> tuple[float, ReadyMsg] | None:
    for e in events:
        if e.kind == "ready" and e.joint == joint:
            try:
                return e.t, ReadyMsg.decode(e.payload)
            except MessageError:
                continue
    return None


def _ready(events: Sequence[Event], f: CheckFacts, states: list) -> Requirement:
    sent = [e for e in events if e.kind == "ready" and e.joint == f.joint]
    got = _first_ready(events, f.joint)
    if got is None:
        what = f"{len(sent)} malformed" if sent else "none"
        return Requirement("ready", FAILED, f"no valid ReadyMsg on the joint's ready key "
                                            f"({what})")
    t, msg = got
    servable = SERVABLE_MODES[f.drive_kind]
    if msg.joint != f.joint or msg.mode not in servable:
        return Requirement("ready", FAILED, f"ReadyMsg(joint={msg.joint!r}, mode={msg.mode!r}):"
                                            f" expected joint {f.joint!r} and a mode of "
                                            f"{', '.join(servable)}")
    if states and states[0][0] < t:
        return Requirement("ready", FAILED, "the first valid ReadyMsg came after the first "
                                            "state")
    return Requirement("ready", MET, f"ReadyMsg mode {msg.mode!r} before the start "
                                     f"({len(sent)} sent)")


def _one_per_cycle(f: CheckFacts, states: list, cmds: list, malformed: int) -> Requirement:
    """The observer's view is not the plant's: the order of two keys' samples is not the
    agent's (a command may come in before its state), and under load a sample forwarded to
    the observer may be lost (Zenoh drops on congestion). So a cycle between two published
    ones counts as published once, and lockstep tolerates :data:`UNSEEN_TOLERANCE` of the
    cycles unanswered, except the last (a run that stalls waits on it)."""
    name = "one_command_per_cycle"
    if not states:
        return Requirement(name, NOT_JUDGED, "no state was published (the run did not start)")
    published = Counter(c for _, c in states)
    last = max(published)
    answered: Counter = Counter()
    future = 0
    for _, m in cmds:
        if m.cycle > last:
            future += 1
        else:
            answered[m.cycle] += 1
    extra = sum(max(0, n - max(published[c], 1)) for c, n in answered.items())
    unanswered = sum(1 for c in published if c not in answered)
    detail = (f"{len(cmds)} commands for {len(published)} cycles: {extra} beyond one per "
              f"state, {future} for a cycle never published, {malformed} malformed, "
              f"{unanswered} cycles unanswered")
    # lockstep: every cycle is waited for, so every one must be answered; real time: a late
    # agent may miss some (the deadline requirement judges that), not most
    if f.clock == "lockstep":
        too_few = last not in answered or unanswered > UNSEEN_TOLERANCE * len(published)
    else:
        too_few = unanswered > len(published) / 2
    ok = extra == 0 and future == 0 and malformed == 0 and not too_few
    return Requirement(name, MET if ok else FAILED, detail)


def _mode(f: CheckFacts, cmds: list, ready: tuple[float, ReadyMsg] | None) -> Requirement:
    name = "mode_and_unit"
    if not cmds:
        return Requirement(name, NOT_JUDGED, "no valid command")
    servable = SERVABLE_MODES[f.drive_kind]
    mode = ready[1].mode if ready is not None and ready[1].mode in servable else None
    modes = Counter(m.mode for _, m in cmds)
    bad = sum(n for m, n in modes.items() if m not in servable or (mode and m != mode))
    seen = ", ".join(f"{m} ({COMMAND_UNITS[m]}) x{n}" for m, n in modes.items())
    if bad:
        return Requirement(name, FAILED, f"{bad} of {len(cmds)} commands not in the mode the "
                                         f"ready announced ({mode}) on a {f.drive_kind} drive "
                                         f"(takes {', '.join(servable)}): {seen}")
    return Requirement(name, MET, f"every command in {seen}")


def _token(events: Sequence[Event], f: CheckFacts) -> Requirement:
    mine = [e for e in events if e.kind in INPUT_KINDS and e.joint == f.joint]
    if not mine:
        return Requirement("token", NOT_JUDGED, "the agent put nothing on its keys")
    bad = sum(1 for e in mine if e.attachment != f.token)
    status = FAILED if bad else MET
    return Requirement("token", status, f"{len(mine) - bad} of {len(mine)} messages carry the "
                                        "session token as attachment")


def _deadline(f: CheckFacts, states: list, cmds: list) -> Requirement:
    if f.clock != "realtime" or f.deadline_s is None:
        return Requirement("deadline", NOT_APPLICABLE, "lockstep: the plant waits for the "
                                                       "command")
    first_seen: dict[int, float] = {}
    for t, c in states:
        first_seen.setdefault(c, t)
    lat = [max(0.0, t - first_seen[m.cycle]) for t, m in cmds if m.cycle in first_seen]
    if not lat:
        return Requirement("deadline", NOT_JUDGED, "no command answered a state")
    late = sum(1 for x in lat if x > f.deadline_s)
    ok = late <= LATE_TOLERANCE * len(lat)
    return Requirement("deadline", MET if ok else FAILED,
                       f"{late} of {len(lat)} commands later than {1e3 * f.deadline_s:.3g} ms "
                       f"after their state (p50 {1e3 * statistics.median(lat):.3g} ms; "
                       f"tolerated {LATE_TOLERANCE:.0%})")


def _leaves(cmds: list, ex: AgentExit) -> Requirement:
    name = "leaves_at_stop"
    if ex.stop_t is None:
        return Requirement(name, NOT_JUDGED, "no stop was seen")
    after = sum(1 for t, _ in cmds if t > ex.stop_t + STRAGGLER_S)
    if ex.exit_t is None:
        return Requirement(name, FAILED, f"still running {LEAVE_GRACE_S:g} s after the stop "
                                         "(killed)")
    dt = ex.exit_t - ex.stop_t
    if dt < -STRAGGLER_S:
        return Requirement(name, FAILED, f"ended {-dt:.2f} s before the stop (code "
                                         f"{ex.returncode})")
    if dt > LEAVE_GRACE_S or after:
        return Requirement(name, FAILED, f"ended {dt:.2f} s after the stop, {after} commands "
                                         "after it")
    return Requirement(name, MET, f"ended (code {ex.returncode}) {max(dt, 0.0):.2f} s after "
                                  "the stop")


def _own_joint(events: Sequence[Event], f: CheckFacts) -> Requirement:
    foreign = Counter(f"{e.joint}/{e.kind}" for e in events
                      if e.kind in INPUT_KINDS and e.joint != f.joint
                      and e.attachment != f.tokens.get(e.joint))
    if foreign:
        keys = ", ".join(f"{k} x{n}" for k, n in sorted(foreign.items()))
        return Requirement("own_joint_only", FAILED, f"puts on another joint's keys: {keys}")
    return Requirement("own_joint_only", MET, "no put on another joint's keys")


def judge(events: Sequence[Event], facts: CheckFacts, exit_: AgentExit) -> list[Requirement]:
    """Every requirement of :data:`REQUIREMENTS`, in that order."""
    states = _states(events, facts.joint)
    cmds, malformed = _commands(events, facts.joint)
    ready = _first_ready(events, facts.joint)
    return [_ready(events, facts, states), _one_per_cycle(facts, states, cmds, malformed),
            _mode(facts, cmds, ready), _token(events, facts), _deadline(facts, states, cmds),
            _leaves(cmds, exit_), _own_joint(events, facts)]
