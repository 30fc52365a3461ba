"""The plant's control loop over a bus (transport-agnostic shell around PlantSimulator).

Clocks (``docs/DESIGN.md`` section 4):

- ``lockstep``: cycle c is integrated only when every joint's command for cycle c is in;
  the run equals the in-process run to the last bit.
- ``realtime``: cycles start on the wall clock every ``Tc``; commands for cycle c that arrive
  before the cycle's deadline are applied; a joint whose command is late keeps its previous
  command (zero-order hold) and the cycle counts as a deadline miss; commands that arrive after
  their cycle are counted as late and dropped.

The port (``bus.zenoh.ports.ZenohPlantPort`` or the CAN port) calls a command handler
``(joint_index, payload)`` on its bus thread, delivers ``("ready", joint_index, payload)``
events through ``recv(timeout)``, and sends states and start/stop.
"""

from __future__ import annotations

import functools
import math
import operator
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from contract.errors import DivergedError, RunError
from contract.messages import (
    ClearFaultMsg,
    MessageError,
    ReadyMsg,
    command_head,
    command_heads,
    decode_command_fields,
    expected_command_value,
)
from contract.settings import setting
from contract.vocabulary import CLOCKS
from contract.wire import state_payloads

from .cycle_times import CycleTimes, EventLog

if TYPE_CHECKING:
    from contract.ports import PlantPort

    from .simulator import PlantSimulator


# the drives' fields the loop reads every cycle, one list each (map: no frame per list)
_fault_of = operator.attrgetter("fault")
_command_cycle_of = operator.attrgetter("command_cycle")
_command_value_of = operator.attrgetter("command_value")
_unpack_f64 = struct.Struct(">d").unpack_from  # a command's value (big-endian float64)
_perf_counter = time.perf_counter
_isfinite = math.isfinite
# by the length n of a command's head: its payload split into the head and the value
_HEAD_AND_VALUE = tuple(struct.Struct(f">{n}sd").unpack for n in range(64))
_HEAD_BLOCK = 64  # one mode: the cycles whose command heads are made at once


class Recorder(Protocol):
    """What the loop needs of its telemetry recorder (``apac.telemetry.RunRecorder``)."""

    count: int
    flush_cycles: int

    def record(self, q: Any, qdot: Any, current: Any, command: Any, fault: Any,
               autoflush: bool = True, *args: Any) -> None:
        """One cycle; a loop given ``desired`` (``serve_plant``) passes each cycle's q_d
        after ``autoflush``."""

    def pending(self) -> int: ...

    def flush(self, max_cycles: int | None = None) -> None: ...


class Progress(Protocol):
    """A progress bar (``tqdm``): ``update(n)`` advances it by n."""

    def update(self, n: int) -> object: ...


OnFault = Callable[[int, "PlantSimulator"], Any]
"""``on_fault(joint_index, plant)``: a drive latched a watchdog fault."""


class PlantRunError(RunError):
    """The distributed run cannot go on (one-line message naming the joint).

    ``stats`` holds what the loop measured up to the error (it still goes to
    ``metrics.json``).
    """

    stats: BusStats | None = None
    outcome: str = "aborted"  # or "diverged", "faulted": what the run's verdict makes of it


@dataclass
class BusStats:
    """What the plant measured on the bus."""

    # per cycle, in fixed memory (plant_sim.cycle_times: exact for the first 65536 cycles,
    # then p50 / p99 within 1 %)
    latencies_s: CycleTimes = field(default_factory=CycleTimes)
    deadline_misses: int = 0
    late_commands: int = 0
    dropped: Counter = field(default_factory=Counter)
    # the events: the first EVENTS_KEPT of each kind kept, all counted (EventLog.total)
    absences: EventLog = field(default_factory=EventLog)
    readmissions: EventLog = field(default_factory=EventLog)
    fault_clears: EventLog = field(default_factory=EventLog)
    stopped_by_policy: dict | None = None
    overruns: EventLog = field(default_factory=lambda: EventLog(key="late_s"))
    # realtime: cycles the plant was held up in
    pauses: EventLog = field(default_factory=lambda: EventLog(key="held_up_s"))
    miss_cycles: EventLog = field(default_factory=EventLog)  # realtime: deadline misses
    resent_states: int = 0  # lockstep: states sent again to a lost agent (rejoin)
    # lockstep: the plant's own step per cycle [s], from the cycle's last command in to the
    # next cycle's first state out (bookkeeping, telemetry row, integration, sample, encode)
    step_s: CycleTimes = field(default_factory=CycleTimes)

    @property
    def dropped_messages(self) -> int:
        return int(sum(self.dropped.values()))

    def fold(self) -> None:
        """Fold the per-cycle figures' blocks when they are due (the loop's own thread,
        between cycles; :class:`plant_sim.cycle_times.CycleTimes`)."""
        for times in (self.latencies_s, self.step_s):
            if times.due():
                times.fold()


@dataclass(frozen=True)
class LoopOptions:
    """Timing of the plant loop."""

    clock: str = setting("lockstep", choices=CLOCKS, doc="lockstep | realtime")
    start_timeout_s: float = setting(60.0, exclusive_minimum=0.0,
                                     doc="start barrier: wait this long for every agent [s]")
    cycle_timeout_s: float = setting(10.0, exclusive_minimum=0.0,
                                     doc="lockstep: wait this long for a cycle's commands [s]")
    realtime_deadline_fraction: float = setting(
        0.8, exclusive_minimum=0.0, maximum=1.0,
        doc="realtime: a command is late after this fraction of the period")
    # realtime: the plant's own wait for a deadline returning this many seconds late means the
    # plant was not running (a machine pause; an ordinary wake-up is well under this); the
    # agents then get the lost window again
    realtime_pause_s: float = setting(0.25e-3, exclusive_minimum=0.0,
                                      doc="realtime: a wait this late [s] is a machine pause")
    on_missing: str = setting("abort", choices=("abort", "hold"),
                              doc="a lost agent aborts the run (after rejoin_grace_s), or "
                                  "lockstep holds its last command")
    agent_timeout_s: float = setting(0.5, exclusive_minimum=0.0,
                                     doc="no command for this long (wall) [s]: agent absent")
    rejoin_grace_s: float = setting(
        10.0, minimum=0.0,
        doc="on_missing abort: a lost agent may come back this long [s] before the run is "
            "aborted (lockstep: after cycle_timeout_s; realtime: after agent_timeout_s)")
    fault_policy: str = setting("continue", choices=("continue", "stop"),
                                doc="a latched drive: the other joints continue, or stop")


def wait_ready(port: PlantPort, joints: Sequence[str], timeout_s: float,
               should_stop: Callable[[], bool] = lambda: False) -> list[str] | None:
    """Start barrier: every agent's ReadyMsg (its selected mode) before t = 0; None when
    ``should_stop()`` (polled every 0.1 s: a signal) ends the wait first."""
    modes: list[str | None] = [None] * len(joints)
    deadline = time.monotonic() + timeout_s
    while any(m is None for m in modes):
        if should_stop():
            return None
        ev = port.recv(min(0.1, deadline - time.monotonic()))
        if ev is None and time.monotonic() < deadline:
            continue
        if ev is None:
            missing = [j for j, m in zip(joints, modes) if m is None]
            raise PlantRunError(f"start barrier: no ready message from agent(s) "
                                f"{', '.join(missing)} within {timeout_s:g} s")
        kind, k, payload = ev
        if kind != "ready":
            continue
        try:
            msg = ReadyMsg.decode(payload)
        except MessageError:
            continue
        if msg.joint == joints[k]:
            modes[k] = msg.mode
    return modes  # type: ignore[return-value]


class CommandCollector:
    """Collects one cycle's commands on the bus thread; calls ``on_complete`` once, when all
    are in.

    Each valid command for the open cycle is applied to its drive at once (under the lock);
    the plant closes the cycle before it integrates, so a command that arrives later is counted
    as late and never applied.

    ``one_thread=True`` declares that every call (the commands, open, close) comes from one
    thread (a port that drives the loop): no lock is taken. The port is given
    :attr:`handler` (the instance itself is the locked handler).
    """

    def __init__(self, plant: PlantSimulator, stats: BusStats, n: int,
                 modes: Sequence[str] | None = None, one_thread: bool = False) -> None:
        self._plant = plant
        self._drives = plant.drives
        self._stats = stats
        self._n = n
        # the mode each agent negotiated at the start barrier: a command in another mode is
        # counted and dropped, and does not take the joint's slot of the cycle
        self._modes = list(modes) if modes is not None else None
        self._one_mode = self._modes[0] if self._modes and len(set(self._modes)) == 1 \
            else None
        self._lock = threading.Lock()
        self._open_lock: Any = None if one_thread else self._lock  # open() and close()
        # the command handler to give the port
        self.handler: Callable[[int, bytes], None] = self._unlocked if one_thread else self
        self.cycle = -1
        self.got = [False] * n
        self.pending = 0
        self.present = [True] * n
        self.back = [False] * n  # an absent joint's command came (late): it is back
        self._heads: list[bytes] | None = None  # the open cycle's command heads (open())
        # one mode: the command heads of cycles _heads_first, _heads_first + 1, ... (open()),
        # each cycle's one head for every joint
        self._head_block: list[list[bytes]] = []
        self._heads_first = -_HEAD_BLOCK  # (no cycle's heads made yet)
        # on_complete(cycle): bus thread, lock released, all in
        self.on_complete: Callable[[int], None] | None = None

    def open(self, cycle: int, present: Sequence[bool]) -> None:
        """Open ``cycle``: wait for the joints marked present (absent agents are not waited
        for, their late commands are still applied)."""
        # the bytes of each joint's command for this cycle before its value, in the mode its
        # agent negotiated: the usual command is checked by one comparison (__call__)
        heads: list[bytes] | None
        if self._one_mode is not None:  # every joint in one mode: one head
            r = cycle - self._heads_first  # the heads of _HEAD_BLOCK cycles made at once
            if not 0 <= r < _HEAD_BLOCK:
                n = self._n
                self._head_block = [[h] * n for h in command_heads(cycle, _HEAD_BLOCK,
                                                                   self._one_mode)]
                self._heads_first, r = cycle, 0
            heads = self._head_block[r]  # (read only: every joint's head)
        elif self._modes is None:
            heads = None
        else:
            heads = [command_head(cycle, m) for m in self._modes]
        lock = self._open_lock
        if lock is None:  # one thread
            self.cycle = cycle
            self.got = [False] * self._n
            self.present = present = list(present)
            self.pending = present.count(True)
            self._heads = heads
            return
        with lock:
            self.cycle = cycle
            self.got = [False] * self._n
            self.present = list(present)
            self.pending = self.present.count(True)
            self._heads = heads

    def close(self) -> list[bool]:
        lock = self._open_lock
        if lock is None:  # one thread
            self.cycle = -1
            self._heads = None
            return self.got
        with lock:
            self.cycle = -1
            self._heads = None
        # (not copied: no command is taken after the close, and open() makes a new list)
        return self.got

    def __call__(self, k: int, payload: bytes) -> None:
        """Handle joint k's command payload (the msgpack bytes every port delivers)."""
        lock = self._lock
        lock.acquire()  # (not `with`: the per-command path, half the cost here)
        try:
            heads = self._heads
            value = None if heads is None else expected_command_value(payload, heads[k])
            if value is not None:
                # the open cycle's command in the joint's own mode with a finite value:
                # what the full decoder and the checks of _decoded make of these bytes, found
                # by one comparison (contract.messages.command_head)
                c = self.cycle
                complete = self._take(k, self._modes[k], value)  # type: ignore[index]
        finally:
            lock.release()
        if value is None:
            self._decoded(k, payload)
        elif complete and self.on_complete is not None:
            self.on_complete(c)

    def _unlocked(self, k: int, payload: bytes) -> None:
        """:meth:`__call__` without the lock (``one_thread``)."""
        heads = self._heads
        if heads is not None:
            # expected_command_value, inline: the open cycle's head and a finite float64
            head = heads[k]
            try:  # the head's bytes and the value, if the payload is as long as the usual one
                start, value = _HEAD_AND_VALUE[len(head)](payload)
            except struct.error:
                start = None
            if start == head and value - value == 0.0:
                # _take, inline (the per-command path of a loop run on one thread)
                got = self.got
                if got[k]:
                    self._stats.dropped["duplicate"] += 1
                    return
                plant = self._plant
                drive = self._drives[k]
                if not drive.accept(self._modes[k], value, plant.t, plant.cycle):  # type: ignore[index]
                    # (a latched drive refuses every command: counted by the drive)
                    self._stats.dropped["drive_faulted" if drive.fault
                                        else "refused_by_drive"] += 1
                got[k] = True
                if self.present[k]:
                    self.pending = pending = self.pending - 1
                    if not pending and self.on_complete is not None:
                        self.on_complete(self.cycle)
                return
        self._decoded(k, payload)

    def _decoded(self, k: int, payload: bytes) -> None:
        """Joint k's command that is not the usual one: decoded, checked, counted."""
        stats = self._stats
        try:
            cycle, mode, value = decode_command_fields(payload)
        except MessageError:
            with self._lock:
                stats.dropped["malformed"] += 1
            return
        with self._lock:
            c = self.cycle
            if cycle != c:
                if c < 0 or cycle < c:
                    stats.late_commands += 1
                    stats.dropped["stale"] += 1
                    if not self.present[k]:  # too late, but an absent agent is back
                        self.back[k] = True
                else:
                    stats.dropped["future"] += 1
                return
            if self._modes is not None and mode != self._modes[k]:
                stats.dropped["wrong_mode"] += 1
                return
            complete = self._take(k, mode, value)
        if complete and self.on_complete is not None:
            self.on_complete(c)

    def _take(self, k: int, mode: str, value: float) -> bool:
        """Joint k's command for the open cycle, in its mode (with the lock held): apply it
        to the drive (``PlantSimulator.apply_command``) unless it is a duplicate; True when
        it completes the cycle."""
        if self.got[k]:
            self._stats.dropped["duplicate"] += 1
            return False
        plant = self._plant
        drive = plant.drives[k]
        if not drive.accept(mode, value, plant.t, plant.cycle):
            # (a latched drive refuses every command: counted by the drive)
            self._stats.dropped["drive_faulted" if drive.fault else "refused_by_drive"] += 1
        self.got[k] = True
        if self.present[k]:
            self.pending -= 1
            return self.pending == 0
        return False


class _Cycles:
    """The per-cycle steps shared by both clocks: begin (sample, publish) and finish (held
    commands, absences, events, record, integrate, fault policy)."""

    def __init__(self, plant: PlantSimulator, port: PlantPort, recorder: Recorder,
                 joints: Sequence[str], cycles: int, opts: LoopOptions, *,
                 stats: BusStats, on_fault: OnFault | None = None,
                 modes: Sequence[str] | None = None,
                 desired: Callable[[], Sequence[float]] | None = None) -> None:
        self.plant, self.port, self.recorder = plant, port, recorder
        # each cycle's q_d per joint, where the loop knows it (desired()). (Fewer than 30
        # attributes here: CPython 3.11 keeps an instance's attribute reads specialized only
        # up to that.)
        self._desired = desired
        self.joints, self.cycles, self.opts = joints, cycles, opts
        self._last = cycles - 1  # the run's last cycle
        self.on_fault, self.stats = on_fault, stats
        # a port that drives the loop delivers every command on the loop's own thread
        self.collector = CommandCollector(plant, stats, len(joints), modes,
                                          one_thread=port.drives_loop)
        n = len(joints)
        self.present = [True] * n
        self.last_heard = [time.perf_counter()] * n
        self.c = 0
        self.t_sent = 0.0
        self.t_closed = 0.0  # when finish() closed the cycle (its last command in)
        self.sample: tuple[list[float], list[float], list[float], list[int]] | None = None
        self.finished = False  # the run is over (all cycles, or stopped by policy)
        self._next_resend = (-1, 0.0)  # (cycle, wait [s]) of the next state sent again
        self.payloads: list[bytes] = []  # the open cycle's states (re-sent to a lost agent)
        self._exact = plant.measures_state  # the drives report the state itself
        # a port that drives the loop delivers on the thread that writes the telemetry: the
        # recorder flushes itself, in blocks, as it records
        self._autoflush = port.drives_loop
        # the bus figures (latencies_s, step_s): a run over a bus reports them; a port that
        # drives the loop has no bus to measure (and the clock read per cycle is saved)
        self.timed = not port.drives_loop
        self._latencies = stats.latencies_s.block  # per cycle: the block array's append
        self._abort_on_missing = opts.on_missing == "abort"
        # a cycle's states out (the port's method, bound once: the in-process port's is its
        # queue's append)
        self._publish = port.publish_state_payloads
        self._events = port.event_queue  # (the port's, for its life: contract.ports)
        self._stop_on_fault = opts.fault_policy == "stop"

    def begin(self, c: int) -> None:
        """Sample the plant and publish cycle c's states (after opening the collector): every
        state is encoded first, then they go out back to back."""
        plant = self.plant
        q = plant.q.tolist()
        qdot = plant.qdot.tolist()
        cur = plant.current.tolist()
        if not _isfinite(sum(q) + sum(qdot) + sum(cur)):
            raise self._diverged(c, q, qdot, cur)
        drives = plant.drives
        faults = list(map(_fault_of, drives))
        self.c = c
        self.sample = (q, qdot, cur, faults)
        # what the drives report (the state itself if they are ideal)
        if self._exact:
            mq, mqdot, mcur = q, qdot, cur
        else:
            mq, mqdot, mcur = plant.measure()
        t = c * plant.control_period_s
        self.collector.open(c, self.present)
        self.payloads = payloads = state_payloads(c, t, mq, mqdot, mcur, faults,
                                                  list(map(_command_cycle_of, drives)))
        if self.timed:
            self.t_sent = time.perf_counter()
        self._publish(payloads)

    def turn_here(self) -> None:
        """``finish(True, False)`` then, unless the run is over, ``begin(c + 1)``: the cycle's
        turn for a port that drives the loop (one thread, the collector unlocked, no bus
        figures), the same steps in the same order with finish's usual case inlined (the
        per-cycle path in process)."""
        self.t_closed = now = _perf_counter()
        collector = self.collector
        got = collector.close()
        present = self.present
        if False not in got and False not in present and True not in collector.back:
            self.last_heard = [now] * len(got)  # _book_answers: every joint heard, none back
        else:
            self._book_answers(got, now)
        events = self._events
        if events is None or events:  # (an empty queue: recv has nothing to return)
            _handle_events(self.port, self.plant, self.joints, present, self.last_heard, now,
                           self.stats)
        if self._abort_on_missing and False in present:
            self.check_grace(now)
        self._integrate()
        if not self.finished:
            self.begin(self.c + 1)

    def _diverged(self, c: int, q: list[float], qdot: list[float],
                  cur: list[float]) -> PlantRunError:
        bad = [j for k, j in enumerate(self.joints)
               if not all(math.isfinite(x[k]) for x in (q, qdot, cur))]
        exc = PlantRunError(f"{', '.join(bad)}: the plant diverged (non-finite state) at "
                            f"cycle {c} (t = {c * self.plant.control_period_s:.4f} s)")
        exc.outcome = "diverged"
        return exc

    def finish(self, complete: bool, deadline_miss: bool) -> None:
        """Close cycle ``self.c`` and integrate it."""
        self.t_closed = now = time.perf_counter()
        if self.timed:
            self._latencies.append(now - self.t_sent)
        got = self.collector.close()
        self._book_answers(got, now)
        if not complete:
            self._book_missing(got, now, deadline_miss)
        _handle_events(self.port, self.plant, self.joints, self.present, self.last_heard, now,
                       self.stats)
        if self._abort_on_missing and not all(self.present):
            self.check_grace(now)
        self._integrate()

    def _book_answers(self, got: list[bool], now: float) -> None:
        """Who was heard this cycle: an absent agent's command (even late) re-admits it."""
        back, present, last_heard = self.collector.back, self.present, self.last_heard
        for k in range(len(got)):
            if got[k] or back[k]:
                last_heard[k] = now
                if not present[k]:
                    _readmit(self.plant, self.joints, present, self.stats, k, "command")
                back[k] = False

    def _book_missing(self, got: list[bool], now: float, deadline_miss: bool) -> None:
        """The present joints whose command is missing: held; silent for long, absent."""
        stats, c = self.stats, self.c
        missing = [k for k in range(len(got)) if self.present[k] and not got[k]]
        if deadline_miss:
            stats.deadline_misses += 1
            stats.miss_cycles.append(c)
        stats.dropped["missing"] += len(missing)
        for k in missing:
            if now - self.last_heard[k] > self.opts.agent_timeout_s:
                self.present[k] = False
                stats.absences.append({"joint": self.joints[k], "cycle": c,
                                       "t_s": c * self.plant.control_period_s})

    def _integrate(self) -> None:
        """Record the closed cycle, integrate it, and apply the fault policy."""
        q, qdot, cur, faults = self.sample  # type: ignore[misc] # (set by begin())
        plant = self.plant
        command = list(map(_command_value_of, plant.drives))
        desired = self._desired
        if desired is None:  # (a recorder that samples the references takes no q_d)
            self.recorder.record(q, qdot, cur, command, faults, self._autoflush)
        else:
            self.recorder.record(q, qdot, cur, command, faults, self._autoflush, desired())
        latched = plant.advance()
        if latched:
            self._latched(latched)
        elif self.c >= self._last:
            self.finished = True

    def _latched(self, latched: list[int]) -> None:
        plant = self.plant
        if self.on_fault is not None:
            for k in latched:
                self.on_fault(k, plant)
        if self._stop_on_fault:
            plant.stop_all()
            drives = plant.drives
            self.stats.stopped_by_policy = {"joint": self.joints[latched[0]], "t_s": plant.t}
            self.recorder.record(*_sample(plant), [d.command_value for d in drives],
                                 [d.fault for d in drives], autoflush=False)
            self.finished = True
        elif self.c + 1 >= self.cycles:
            self.finished = True

    def check_grace(self, now: float) -> None:
        """Realtime, policy abort: an agent absent for longer than ``rejoin_grace_s`` (after
        the ``agent_timeout_s`` that made it absent) ends the run."""
        opts = self.opts
        for k, here in enumerate(self.present):
            silent = now - self.last_heard[k]
            if not here and silent > opts.agent_timeout_s + opts.rejoin_grace_s:
                raise PlantRunError(
                    f"{self.joints[k]}: its agent was lost at cycle {self._lost_cycle(k)} and "
                    f"did not rejoin within the grace of {opts.rejoin_grace_s:g} s "
                    f"(on_missing abort); run stopped at cycle {self.c}")

    def _lost_cycle(self, k: int) -> int:
        return next((a["cycle"] for a in reversed(self.stats.absences)
                     if a["joint"] == self.joints[k]), self.c)

    def wait_for_rejoin(self, waited: float) -> None:
        """Lockstep, a cycle's command missing for ``agent_timeout_s`` or more: handle ready and
        clear-fault events, and send the open cycle's state again (every 0.25 s) to each
        missing joint, so that an agent that was paused, or restarted and subscribed after the
        state went out, can answer it. An agent that already had it drops the copy as stale.
        """
        cycle, at = self._next_resend
        if cycle == self.c and waited < at:
            return
        self._next_resend = (self.c, waited + 0.25)
        _handle_events(self.port, self.plant, self.joints, self.present, self.last_heard,
                       time.perf_counter(), self.stats)
        for k, got in enumerate(self.collector.got):
            if not got:
                self.port.publish_state_payload(k, self.payloads[k])
                self.stats.resent_states += 1

    def missing_text(self) -> str:
        got = self.collector.got
        return ", ".join(j for k, j in enumerate(self.joints) if self.present[k] and not got[k])


def serve_plant(plant: PlantSimulator, port: PlantPort, recorder: Recorder,
                joints: Sequence[str], modes: Sequence[str], cycles: int, opts: LoopOptions,
                on_fault: OnFault | None = None, should_stop: Callable[[], bool] = lambda: False,
                progress: Progress | None = None,
                desired: Callable[[], Sequence[float]] | None = None,
                stats: BusStats | None = None) -> BusStats:
    """Run ``cycles`` control cycles of ``plant`` over ``port``.

    Lockstep is event driven: the bus thread that delivers the last command of cycle c
    integrates it and publishes cycle c+1 at once (no thread hand-off per cycle); this
    thread only watches for timeouts, signals and telemetry flushes. Realtime is paced here,
    on the wall clock.

    Parameters
    ----------
    plant : PlantSimulator
    port : plant port (see module doc)
    recorder : RunRecorder
    joints, modes : list of str
        Joint names and the mode each agent selected.
    cycles : int
    opts : LoopOptions
    on_fault : callable(joint_index, plant), optional
        Called when a drive latches a watchdog fault.
    should_stop : callable() -> bool
        Polled by this thread (signals).
    progress : object with ``update(n)``, optional
        A progress bar, advanced by the cycles done (from this thread).
    desired : callable() -> sequence of float, optional
        Each cycle's ``q_d`` per joint, recorded with it (in process: the agents' own);
        None: the recorder samples the references.
    stats : BusStats, optional
        Where the loop puts its figures (a fresh one if None; the plant process gives one
        whose cycle latencies stream to a file).

    Returns
    -------
    BusStats
    """
    stats = BusStats() if stats is None else stats
    run = _Cycles(plant, port, recorder, joints, cycles, opts, stats=stats, on_fault=on_fault,
                  modes=modes, desired=desired)
    collector = run.collector
    try:
        if cycles > 0:
            if opts.clock == "realtime":
                _realtime(run, port, recorder, opts, should_stop, progress)
            else:
                _lockstep(run, port, recorder, opts, should_stop, progress)
    except PlantRunError as exc:
        exc.stats = stats  # what was measured up to the error still goes to metrics.json
        raise
    except DivergedError as exc:  # a state the bus cannot carry (float32 frames): diverged
        err = PlantRunError(str(exc))
        err.outcome, err.stats = "diverged", stats
        raise err from None
    finally:
        port.on_command(None)
        collector.on_complete = None
    return stats


class _ProgressFeed:
    def __init__(self, bar: Progress | None, recorder: Recorder) -> None:
        self.bar, self.recorder, self.shown = bar, recorder, 0

    def __call__(self) -> None:
        if self.bar is not None:
            n = self.recorder.count
            if n > self.shown:
                self.bar.update(n - self.shown)
                self.shown = n


class SlackWriter:
    """Telemetry written in a real-time cycle's slack, ``max_cycles`` cycles a write. A write
    is begun only while the slack left exceeds what a write takes: the longest of the recent
    writes (at least ``floor_s``, at most ``cap_s``), so that a write never runs into the next
    cycle's start (on a 1 kHz loop a 4-cycle write of a six-joint robot takes about half a
    period: begun with less slack, it made the next cycle start late and its commands
    missed). The estimate decays by ``decay`` each cycle, so one slow write (a machine
    pause during it) does not stop the writes; what a loop never has the slack for is
    written at its close."""

    def __init__(self, recorder: Recorder, floor_s: float, cap_s: float, max_cycles: int = 4,
                 decay: float = 0.98, clock: Callable[[], float] = time.perf_counter) -> None:
        self.recorder, self.floor_s, self.cap_s = recorder, floor_s, cap_s
        self.max_cycles, self.decay, self.clock = max_cycles, decay, clock
        self.need_s = floor_s  # the slack a write needs, as measured

    def __call__(self, until: float) -> int:
        """Write while the slack before ``until`` (on ``clock``) allows; the writes made."""
        recorder, clock = self.recorder, self.clock
        need = max(self.floor_s, self.need_s * self.decay)
        writes = 0
        while recorder.pending() and until - clock() > need:
            t = clock()
            recorder.flush(max_cycles=self.max_cycles)
            need = min(self.cap_s, max(need, clock() - t))
            writes += 1
        self.need_s = need
        return writes


def _lockstep(run: _Cycles, port: PlantPort, recorder: Recorder, opts: LoopOptions,
              should_stop: Callable[[], bool], progress: Progress | None = None) -> None:
    lock = threading.Lock()  # one cycle step at a time (bus thread or this thread)
    done_some = threading.Event()
    errors: list[BaseException] = []
    stop_requested = [False]

    flush_at = recorder.flush_cycles

    step_s = run.stats.step_s.block  # per cycle: the block array's append
    timed = run.timed

    def advance(complete: bool) -> None:  # with `lock` held
        run.finish(complete, deadline_miss=False)
        if run.finished or stop_requested[0]:
            done_some.set()
            return
        run.begin(run.c + 1)
        if timed:
            step_s.append(run.t_sent - run.t_closed)  # the clock reads the cycle takes anyway
        # wake this thread only when there is telemetry to write (a wake-up per cycle costs
        # the bus thread a GIL hand-off inside the next cycle's window); it polls anyway
        if recorder.pending() >= flush_at:
            done_some.set()

    def on_complete(cycle: int) -> None:  # bus thread: cycle's last command is in
        lock.acquire()
        try:
            if run.finished or errors or stop_requested[0] or cycle != run.c \
                    or run.collector.cycle != cycle:
                return
            advance(True)
        except BaseException as exc:  # noqa: BLE001 - re-raised by the plant thread
            errors.append(exc)
            done_some.set()
        finally:
            lock.release()

    def on_complete_here(cycle: int) -> None:  # a port that drives the loop: this thread,
        # inside its pump. advance(True) without the lock (nothing else runs a cycle step),
        # the step times (not kept) and the flush check (the recorder flushes itself); the
        # collector, on this thread too, completes only its open cycle (no test of its own)
        if run.finished or errors or stop_requested[0] or cycle != run.c:
            return
        try:
            run.turn_here()  # finish(True), begin(c + 1) unless the run is over
            if run.finished:
                done_some.set()
        except BaseException as exc:  # noqa: BLE001 - re-raised after the pump
            errors.append(exc)
            done_some.set()

    run.collector.on_complete = on_complete_here if port.drives_loop else on_complete
    port.on_command(run.collector.handler)
    port.send_control("start")
    with lock:
        run.begin(0)
    tolerate = opts.on_missing == "hold"
    feed = _ProgressFeed(progress, recorder)
    # a port that drives the loop (in process) delivers on this thread: the cycles run in
    # its pump until there is telemetry to write or the run is over
    pump = port.pump if port.drives_loop else None
    # the pump stops at an error (bool(errors)); the run's end queues no state, so the pump
    # returns by itself there. A C-level callable, asked once a cycle (Event.is_set, a Python
    # method, was a frame a cycle)
    stop_pump = functools.partial(bool, errors)
    try:
        c_seen = -1
        while True:
            if pump is not None:
                pump(stop_pump)
            else:
                done_some.wait(min(opts.cycle_timeout_s, 0.1))
            done_some.clear()
            progressed = run.c != c_seen  # a cycle was done since the last look
            c_seen = run.c
            feed()
            if errors:
                raise errors[0]
            if recorder.pending() >= recorder.flush_cycles:
                recorder.flush()
            run.stats.fold()
            with lock:
                if run.finished:
                    break
                if should_stop():
                    stop_requested[0] = True
                    break
                if progressed:
                    continue
                if pump is not None:  # nothing queued and the cycle open: what is missing
                    advance(False)  # will not come (delivery is synchronous): held
                    continue
                waited = time.perf_counter() - run.t_sent
                if waited >= opts.agent_timeout_s:
                    run.wait_for_rejoin(waited)
                if waited < opts.cycle_timeout_s:
                    continue
                if not tolerate:
                    if waited < opts.cycle_timeout_s + opts.rejoin_grace_s:
                        continue  # the grace: a paused or restarted agent may still answer
                    raise PlantRunError(f"lockstep: no command from agent(s) {run.missing_text()} "
                                        f"for cycle {run.c} within {opts.cycle_timeout_s:g} s and "
                                        f"the rejoin grace of {opts.rejoin_grace_s:g} s "
                                        f"(on_missing abort)")
                advance(False)  # hold the missing commands
            if errors:
                raise errors[0]
    finally:
        with lock:  # however this thread leaves (a telemetry write that failed, ...), the
            stop_requested[0] = True  # bus thread begins no cycle after it: no state
            # follows the stop the caller sends


def _realtime(run: _Cycles, port: PlantPort, recorder: Recorder, opts: LoopOptions,
              should_stop: Callable[[], bool], progress: Progress | None = None) -> None:
    """Cycles start on the wall clock every ``Tc``. The bus thread that delivers a cycle's last
    command closes the cycle at once (record, integrate: no thread hand-off on the measured
    path); this thread paces the starts, closes a cycle whose deadline passes with the late
    joints' commands held, and writes telemetry in the slack."""
    Tc = run.plant.control_period_s
    window = opts.realtime_deadline_fraction * Tc
    pause = opts.realtime_pause_s
    lock = threading.Lock()  # one of the two threads closes each cycle
    closed = threading.Event()
    errors: list[BaseException] = []

    def close(complete: bool, deadline_miss: bool) -> None:  # with `lock` held
        try:
            run.finish(complete, deadline_miss)
        except BaseException as exc:  # noqa: BLE001 - re-raised by the plant thread
            errors.append(exc)
        closed.set()

    def on_complete(cycle: int) -> None:  # bus thread: the cycle's last command is in
        with lock:
            if not closed.is_set() and cycle == run.c and run.collector.cycle == cycle:
                close(True, False)

    feed = _ProgressFeed(progress, recorder)
    # telemetry goes out in the slack of each cycle, a few records at a time (one block
    # written at once would stall the loop for tens of milliseconds)
    write = SlackWriter(recorder, floor_s=0.3 * Tc, cap_s=window)
    run.collector.on_complete = on_complete
    port.on_command(run.collector.handler)
    port.send_control("start")
    t_start = time.perf_counter()
    c = 0
    while not run.finished and not should_stop():
        with lock:
            closed.clear()
            run.begin(c)
            if run.collector.pending == 0:  # every agent absent: nothing to wait for
                close(True, False)
        # cycle 0 is waited for like a lockstep cycle (it absorbs the set-up of the bus
        # routes); the wall clock paces every cycle after it
        deadline = t_start + c * Tc + window if c > 0 else run.t_sent + opts.cycle_timeout_s
        closed.wait(max(deadline - time.perf_counter(), 0.0))
        if not closed.is_set() and c > 0:
            held_up = time.perf_counter() - deadline
            if held_up > pause:
                # this thread woke far past its deadline: the plant (on a small VM, the
                # whole machine) was not running, nor were the agents. Grant them the window
                # the pause took once, and count the pause, rather than hold commands
                # that were being computed
                run.stats.pauses.append({"cycle": c, "held_up_s": held_up})
                closed.wait(min(held_up, window))
        if not closed.is_set():
            with lock:
                if not closed.is_set():
                    close(False, c > 0)  # the late joints' commands are held
        if errors:
            raise errors[0]
        if c % 100 == 0:
            feed()
            run.stats.fold()
        if c == 0:
            t_start = time.perf_counter() - Tc
        c += 1
        write(t_start + c * Tc)
        now = time.perf_counter()
        late = now - (t_start + c * Tc)
        if late > 0.5 * window:
            # overrun (the machine paused, or the last cycle ran long): re-base the schedule so
            # that this cycle still gets its window, rather than start cycles back to back
            # with no time left for the agents (their commands would all be held)
            run.stats.overruns.append({"cycle": c, "late_s": late})
            t_start = now - c * Tc
        elif late < 0:
            time.sleep(-late)


def _sample(plant: PlantSimulator) -> tuple[list[float], list[float], list[float]]:
    return plant.q.tolist(), plant.qdot.tolist(), plant.current.tolist()


def _readmit(plant: PlantSimulator, joints: Sequence[str], present: list[bool],
             stats: BusStats, k: int, by: str) -> None:
    """Joint k's absent agent is back (``by``: its command, or its ready)."""
    present[k] = True
    stats.readmissions.append({"joint": joints[k], "cycle": plant.cycle, "t_s": plant.t,
                               "by": by})


def _handle_events(port: PlantPort, plant: PlantSimulator, joints: Sequence[str],
                   present: list[bool], last_heard: list[float], now: float,
                   stats: BusStats) -> None:
    """Between cycles: a ready message from an absent agent re-admits it (restart); a
    clear-fault request re-arms its drive; a drive that left the run's state (a CAN port's
    ``drive_fault``: an Estop, IDLE, another control mode) ends the run ``faulted``."""
    while (ev := port.recv(0.0)) is not None:
        kind, k, payload = ev
        if kind == "ready" and not present[k]:
            try:
                ReadyMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            last_heard[k] = now
            _readmit(plant, joints, present, stats, k, "ready")
        elif kind == "drive_fault":  # a CAN drive left the run's state: the run ends here
            what = payload.decode("utf-8", "replace")
            exc = PlantRunError(f"{joints[k]}: {what}; the run was stopped at cycle "
                                f"{plant.cycle} (t = {plant.t:.4f} s)")
            exc.outcome = "faulted"
            raise exc
        elif kind == "clear_fault":
            try:
                ClearFaultMsg.decode(payload)
            except MessageError:
                stats.dropped["malformed"] += 1
                continue
            if plant.drives[k].fault:
                plant.drives[k].clear_fault(plant.t)
                stats.fault_clears.append({"joint": joints[k], "cycle": plant.cycle,
                                           "t_s": plant.t, "wall_clock": time.time()})
