"""The joint agent's loop over a bus (transport-agnostic shell around JointAgentCore).

The port (``bus.zenoh.ports.ZenohAgentPort`` or the CAN port) calls a state handler on
its bus thread for every state of this joint, delivers ``("control", payload)`` events through
``recv(timeout)``, and sends commands and readiness. Malformed or stale
messages are counted and dropped, never applied.
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from contract.errors import RunError
from contract.messages import (
    ControlMsg,
    MessageError,
    command_payload,
    decode_state_fields,
)

from .kernel_layout import HOT_NONFINITE

if TYPE_CHECKING:
    from contract.ports import AgentEvent, AgentPort

    from .core import JointAgentCore


_clock_ns = time.perf_counter_ns
_monotonic = time.monotonic


class AgentRunError(RunError):
    """The agent cannot go on (one-line message)."""


MAX_CYCLE = 1 << 62
"""The first cycle an agent does not step (its state is counted ``cycle_out_of_range`` and
dropped): the compiled cycle, the basis and the reference rows hold cycles in int64s, with a
block's room ahead. 2**62 periods of 0.1 ms are 14 million years."""

WORK_SAMPLES = 1 << 13
"""At most this many per-cycle work times are kept (the first ones: 2 s at 4 kHz, 8 s at
1 kHz; their percentiles are the work summary's), in arrays of 8-byte ints: 192 KiB for the
three, after which an agent's memory stays flat however long the run (lists of ints up to
2^20 samples took 130 bytes a cycle, 136 MB)."""


@dataclass
class AgentStats:
    """What the agent counted.

    ``work_ns`` holds the agent's own work of each cycle it answered, in ns: from the
    state's arrival in the handler to the return of its command's send (decode, checks, law,
    encode, put), measured in this process (the first :data:`WORK_SAMPLES` cycles)."""

    commands: int = 0
    dropped: Counter = field(default_factory=Counter)
    reannounced: int = 0  # recovery: times the last cycle was opened to a second answer
    last_cycle: int = -1
    work_ns: array = field(default_factory=lambda: array("q"))
    compute_ns: array = field(default_factory=lambda: array("q"))  # up to the send (no put)
    after_ns: array = field(default_factory=lambda: array("q"))  # the compiled cycle: the next
    # cycle's reference and basis row, prepared after the put (joint_agent.hot)

    def work_summary(self, warmup: int = 100) -> dict[str, Any]:
        """p50 / p90 / p99 / max of the own work per cycle in us, after ``warmup`` cycles;
        ``compute_p50_us`` / ``compute_p99_us``: the same without the send (the put);
        ``after_put_p50_us``: what the compiled usual cycle does after the put (the next
        cycle's reference and basis), 0 when no cycle took it."""
        n = len(self.work_ns)
        skip = warmup if n > warmup else 0
        w = sorted(self.work_ns[skip:])
        if not w:
            return {"cycles": 0}
        u = sorted(self.compute_ns[skip:])

        def pct(x: list, p: float) -> float:
            return float(x[min(len(x) - 1, int(round(p / 100 * (len(x) - 1))))]) / 1e3

        return {"cycles": len(w), "warmup": skip, "p50_us": pct(w, 50), "p90_us": pct(w, 90),
                "p99_us": pct(w, 99), "max_us": w[-1] / 1e3, "compute_p50_us": pct(u, 50),
                "compute_p99_us": pct(u, 99),
                "after_put_p50_us": pct(sorted(self.after_ns), 50) if self.after_ns else 0.0}


class StateHandler:
    """Joint k's per-cycle work, run on the bus thread for every state payload: decode,
    check, step the law, send the command (no thread hand-off on the hot path).

    The usual cycle goes through the core's compiled step where it has one
    (``JointAgentCore.compiled_step``, ``joint_agent.hot``): the state's bytes in, the
    command's bytes out, in one call; anything else takes the full path, which says what is
    wrong. ``hot=False`` takes the full path always (the two are the same to the bit);
    ``timed=False`` keeps no work times (``AgentStats.work_ns``: the in-process run).

    The port is given :attr:`handler`: the instance itself, which takes :attr:`lock` (the
    agent's main thread touches the same state, ``_reannounce``), or, with
    ``one_thread=True`` (the states come on the one thread that runs everything, a port that
    drives the loop, and no main thread of an agent runs beside it), the same step without
    the lock. Commands go out by ``port.send_command_payload``, or by ``send`` where given
    (``bus.inproc.InprocAgentPort.outbox``'s append: delivered when the handler returns).

    ``reply=True`` (with ``one_thread``, untimed: the in-process port, whose pump hands a
    handler's returned bytes to the plant as it returns): the handler returns the usual
    cycle's command instead of sending it (:meth:`_reply`); any other cycle's command still
    goes out by ``send`` and the handler returns None.

    ``q_d`` (a list, with ``index``: this joint's element): where every step writes the q_d
    it used (the core's ``reference_position``), for a recorder that reads all the joints'
    at once (the in-process run: ``q_d.copy``, no Python frame a cycle)."""

    def __init__(self, core: JointAgentCore, port: AgentPort, mode: str, stats: AgentStats,
                 on_cycle: Callable[[int], Any] | None = None, hot: bool = True,
                 timed: bool = True, one_thread: bool = False,
                 send: Callable[[bytes], Any] | None = None, reply: bool = False,
                 q_d: list[float] | None = None, index: int = 0) -> None:
        self.core = core
        self.port = port
        self.mode = mode
        self.stats = stats
        self.on_cycle = on_cycle
        self.lock = threading.Lock()
        self.last_time = time.monotonic()
        # the accepted state before the last (its cycle, when it was handled)
        self.previous_cycle = -1
        self.previous_time = self.last_time
        self.error: BaseException | None = None
        # the command's bytes out: the port's send, or ``send`` (the in-process port's outbox)
        self._send = port.send_command_payload if send is None else send
        self._samples = WORK_SAMPLES if timed else 0  # work times kept at most
        self._q_d = q_d if q_d is not None else [0.0]  # (no list given: one of its own)
        self._index = index if q_d is not None else 0
        self._keeps_q_d = q_d is not None
        self._hot: Any = core.compiled_step() if hot else None
        # the last command sent: its cycle and bytes (a state of that cycle handled again,
        # after _reannounce, is answered with these bytes: the law is never stepped twice)
        self._answer_cycle = -1
        self._answer = b""
        self._accepted_payload = b""  # the bytes of the state accepted last
        if self._hot is not None:
            self._hot.prepare(0)
        if reply and not (one_thread and not timed):
            raise ValueError("reply: a one-thread, untimed handler only (the in-process port)")
        self.handler: Callable[[bytes], bytes | None] = (
            self if not one_thread else self._timed_handle if timed
            else self._reply if reply and self._hot is not None else self._handle)

    def _prepare(self, hot: Any, cycle: int) -> None:
        """The compiled cycle's reference and basis for ``cycle``; a failure is the law's
        (reported by the main thread, as one of ``core.step``)."""
        try:
            hot.prepare(cycle)
        except Exception as exc:  # noqa: BLE001 - reported by the main thread
            self.error = exc

    def max_step(self, now: float) -> int:
        """How far the cycle may move forward since the last accepted state; a state beyond
        it is counted (``cycle_jump``) and dropped (docs/DESIGN.md section 4), so a forged
        state far in the future never locks the agent out of the plant's real ones.

        Two, plus 1.5 per control period of wall time that has passed (the cycles a
        real-time plant ran, or a lockstep plant held, while this agent heard nothing), since
        the last accepted state or since the one before it, whichever allows more:
        - the allowance grows faster than the plant's clock: an accepted state that arrived
          late, followed by one of a later cycle on time (a cycle lost in between), would
          otherwise keep every following state one step beyond it, for ever;
        - after a stall of the agent, the first state it handles is an old one, and the
          plant's current state follows at once, many cycles later: measured from the old
          state alone, it would be dropped, and a moteus client, that hears its servo only
          in reply to its own query, would have no state left to answer. Measured from the
          state before, the stall's time counts."""
        tc = self.core.control_period_s
        last = self.stats.last_cycle
        since_last = 2 + math.ceil(1.5 * (now - self.last_time) / tc)
        since_previous = self.previous_cycle - last + 2 + math.ceil(
            1.5 * (now - self.previous_time) / tc)
        return max(since_last, since_previous)

    def _accepted(self, c: int, now: float, payload: bytes = b"") -> None:
        """Book the accepted state of cycle ``c`` (``payload``), handled at ``now``."""
        self._accepted_payload = payload
        stats = self.stats
        self.previous_cycle, self.previous_time = stats.last_cycle, self.last_time
        stats.last_cycle = c
        self.last_time = now

    def __call__(self, payload: bytes) -> None:
        """Handle one state payload (the msgpack bytes every port delivers)."""
        t0 = _clock_ns() if self._samples else 0
        lock = self.lock
        lock.acquire()  # (not `with`: half the cost here, on every state)
        try:
            self._handle(payload, t0)
        finally:
            lock.release()

    def _timed_handle(self, payload: bytes) -> None:
        """:meth:`__call__` without the lock (``one_thread``), work times kept."""
        self._handle(payload, _clock_ns() if self._samples else 0)

    def _handle(self, payload: bytes, t0: int = 0) -> None:
        """One state payload (the lock held, or one thread), arrived at ``t0`` [ns] (0: not
        timed). The usual cycle: the compiled step, booked as :meth:`_accepted`, its command
        (``n`` bytes in ``hot.out``) sent, or a non-finite one counted; else :meth:`_full`."""
        now = time.monotonic()
        hot = self._hot
        stats = self.stats
        if hot is None or hot.cycle <= stats.last_cycle or self.core.rejoin_pending:
            self._full(payload, t0, now)
            return
        c = hot.cycle
        n = hot.kernel(hot.at, payload, c)  # the usual cycle in one compiled call (hot.py)
        if n <= 0 and n != HOT_NONFINITE:
            self._full(payload, t0, now)
            return
        self.core.reference_position = self._q_d[self._index] = hot.q_ds[c - hot.first]
        self.previous_cycle, self.previous_time = stats.last_cycle, self.last_time
        stats.last_cycle = c
        self._accepted_payload = payload  # a second, different state of c: a forgery
        self.last_time = now
        if n == HOT_NONFINITE:  # a diverged law never reaches the bus
            stats.dropped["nonfinite_command"] += 1
            return
        if not self._samples:  # untimed (in process): send, prepare the next cycle
            self._answer = out = hot.out_views[n].tobytes()
            self._answer_cycle = c
            self._send(out)
            stats.commands += 1
            if (after := c + 1) < hot.end:  # prepared already (HotCycle.prepare)
                hot.cycle = after
            else:
                self._prepare(hot, after)
            if self.on_cycle is not None:
                self.on_cycle(c)
            return
        work = stats.work_ns
        timed = len(work) < self._samples
        t1 = _clock_ns() if timed else 0
        self._answer = out = hot.out_views[n].tobytes()
        self._answer_cycle = c
        self._send(out)
        stats.commands += 1
        t2 = _clock_ns() if timed else 0
        self._prepare(hot, c + 1)  # the next cycle's reference and basis
        if timed:
            work.append(t2 - t0)
            stats.compute_ns.append(t1 - t0)
            stats.after_ns.append(_clock_ns() - t2)
        if self.on_cycle is not None:
            self.on_cycle(c)

    def _reply(self, payload: bytes) -> bytes | None:
        """:meth:`_handle`, untimed, on one thread, returning the usual cycle's command (the
        same bookkeeping in the same order; the in-process pump hands the bytes to the plant
        as this returns); None after any other path (its command, if any, sent). Given to
        the port only with a compiled cycle (else :meth:`_handle`)."""
        now = _monotonic()
        hot = self._hot
        stats = self.stats
        if (c := hot.cycle) <= stats.last_cycle or self.core.rejoin_pending:
            self._full(payload, 0, now)
            return None
        n = hot.kernel(hot.at, payload, c)  # the usual cycle in one compiled call (hot.py)
        if n <= 0 and n != HOT_NONFINITE:
            self._full(payload, 0, now)
            return None
        self.core.reference_position = self._q_d[self._index] = hot.q_ds[c - hot.first]
        self.previous_cycle, self.previous_time = stats.last_cycle, self.last_time
        stats.last_cycle = c
        self._accepted_payload = payload  # a second, different state of c: a forgery
        self.last_time = now
        if n == HOT_NONFINITE:  # a diverged law never reaches the bus
            stats.dropped["nonfinite_command"] += 1
            return None
        self._answer = out = hot.out_views[n].tobytes()
        self._answer_cycle = c
        stats.commands += 1
        if (after := c + 1) < hot.end:  # prepared already (HotCycle.prepare)
            hot.cycle = after
        else:
            self._prepare(hot, after)
        if self.on_cycle is not None:
            self.on_cycle(c)
        return out

    def _keep_q_d(self) -> None:
        """The full path's step: the core's q_d into ``q_d`` (where one was given)."""
        if self._keeps_q_d:
            self._q_d[self._index] = self.core.reference_position

    def _admissible(self, c: int, now: float, payload: bytes = b"") -> bool:
        """A state of cycle ``c`` is below :data:`MAX_CYCLE`, newer than the last and not too
        far beyond it. A second state of the last cycle with other bytes than the one accepted
        is counted ``conflicting_state``: the plant sends one state a cycle (a re-sent one is
        the same bytes), so one of the two is not the plant's (without authentication, a state
        one cycle ahead put on the joint's key; docs/DESIGN.md section 4)."""
        stats = self.stats
        last = stats.last_cycle
        if c >= MAX_CYCLE:  # (the schema's cycle goes to 2**64 - 1: a first state there,
            # forged, would fail the law's arithmetic and stop the agent)
            stats.dropped["cycle_out_of_range"] += 1
            return False
        if c <= last:
            conflict = c == last and payload and payload != self._accepted_payload
            stats.dropped["conflicting_state" if conflict else "stale"] += 1
            return False
        # (max_step >= 2: the one next cycle, the usual case, needs no clock arithmetic)
        if last >= 0 and c > last + 2 and c > last + self.max_step(now):
            stats.dropped["cycle_jump"] += 1  # never applied: it would freeze lockstep
            return False
        return True

    def _full(self, payload: bytes, t0: int, now: float) -> None:
        """The full path: decode and check the state, step the core, send the command."""
        stats = self.stats
        try:
            c, _, q, qdot, current, fault, applied = decode_state_fields(payload)
        except MessageError:
            stats.dropped["malformed"] += 1
            return
        if not self._admissible(c, now, payload):
            return
        if c == self._answer_cycle:  # answered already (_reannounce): the same command again
            self._accepted(c, now, payload)
            self._send(self._answer)
            stats.commands += 1
            return
        try:
            value = self.core.step(c, q, qdot, current, fault, applied)
        except Exception as exc:  # noqa: BLE001 - reported by the main thread
            self.error = exc
            self._keep_q_d()
            return
        self._keep_q_d()
        self._accepted(c, now, payload)
        if not math.isfinite(value):  # a diverged law never reaches the bus
            stats.dropped["nonfinite_command"] += 1
            return
        t1 = _clock_ns()
        self._answer = out = command_payload(c, self.mode, value)
        self._answer_cycle = c
        self._send(out)
        stats.commands += 1
        work = stats.work_ns
        if len(work) < self._samples:
            work.append(_clock_ns() - t0)
            stats.compute_ns.append(t1 - t0)
        if self._hot is not None:
            self._prepare(self._hot, c + 1)
        if self.on_cycle is not None:
            self.on_cycle(c)


def run_agent(core: JointAgentCore, port: AgentPort, mode: str, pid: int,
              start_timeout_s: float = 60.0, state_timeout_s: float = 30.0,
              on_cycle: Callable[[int], Any] | None = None,
              should_stop: Callable[[], bool] = lambda: False,
              stats: AgentStats | None = None,
              on_started: Callable[[], Any] | None = None,
              last_cycle: int | None = None, stop_confirm_s: float = 0.5) -> AgentStats:
    """Serve joint ``core.name`` until the plant says stop.

    Parameters
    ----------
    core : JointAgentCore
    port : agent port (see module doc)
    mode : str
        The selected mode (announced in the ready message, sent with every command).
    pid : int
        This process's id (for the plant's supervision and logs).
    start_timeout_s, state_timeout_s : float
        How long to wait for the start, and then between states.
    on_cycle : callable(cycle), optional
        Called after each command is sent (checkpoints), on the bus thread.
    should_stop : callable() -> bool
        Polled by the main thread (signals).
    stats : AgentStats, optional
        Counters to update (a fresh one by default).
    on_started : callable(), optional
        Called once the first command is out (a resumed agent re-arms its drive there).
    last_cycle : int, optional
        The run's last cycle. A stop that comes before it is obeyed only if no newer state
        follows within ``stop_confirm_s``: the plant that sent a stop publishes no more
        states, so a stop followed by states is not the plant's (a forged ``control`` in a
        run without authentication) and is counted (``stop_while_running``) and ignored.
        None: every stop is obeyed at once.

    Returns
    -------
    AgentStats

    Raises
    ------
    AgentRunError
        No start or no state from the plant in time.
    """
    stats = stats or AgentStats()
    handler = StateHandler(core, port, mode, stats, on_cycle)
    # the first ready goes out before any state is handled: a restarted agent may get the
    # plant's (re-sent) state at once, and its first command must follow the ready that
    # re-binds its joint to it (else it is unbound_sender, and the plant waits for ever)
    port.announce_ready(mode, pid)
    port.on_state(handler)
    try:
        if not _await_start(core.name, port, mode, pid, stats, start_timeout_s, should_stop):
            return stats
        if on_started is not None:
            on_started()
        _serve(handler, _Rearm(core, port, mode, pid), state_timeout_s, should_stop,
               last_cycle, stop_confirm_s)
        return stats
    finally:
        port.on_state(None)


def _await_start(joint: str, port: AgentPort, mode: str, pid: int, stats: AgentStats,
                 timeout_s: float, should_stop: Callable[[], bool]) -> bool:
    """The start barrier: announce ready (every 0.1 s) until the plant's start or its first
    state; False when a stop or ``should_stop()`` comes first."""
    deadline = time.monotonic() + timeout_s
    next_announce = time.monotonic() + 0.1
    while stats.last_cycle < 0:
        now = time.monotonic()
        if should_stop():
            return False
        if now >= deadline:
            raise AgentRunError(f"agent {joint}: no start from the plant within "
                                f"{timeout_s:g} s")
        if now >= next_announce:
            port.announce_ready(mode, pid)
            next_announce = now + 0.1
        ev = port.recv(min(0.1, deadline - now))
        if ev is not None and _is_stop(ev, stats):
            return False
        if ev is not None and ev[0] == "control":
            break
    return True


def _serve(handler: StateHandler, rearm: _Rearm, state_timeout_s: float,
           should_stop: Callable[[], bool], last_cycle: int | None,
           stop_confirm_s: float) -> None:
    """After the start, on the main thread (the bus thread handles the states): recovery,
    the law's failures, the plant's stop (confirmed before ``last_cycle``), the signals and
    the plant's silence."""
    core, port, stats = handler.core, handler.port, handler.stats
    next_reannounce = 0.0
    while True:
        ev = port.recv(0.05 if core.recover_s is not None else 0.2)
        rearm()
        if core.recover_s is not None:
            next_reannounce = _reannounce(handler, next_reannounce)
        if handler.error is not None:
            raise AgentRunError(f"agent {core.name}: control law failed: {handler.error}")
        if ev is not None and _is_stop(ev, stats):
            if last_cycle is None or stats.last_cycle >= last_cycle \
                    or not _states_go_on(port, stats, stop_confirm_s, rearm):
                return
            stats.dropped["stop_while_running"] += 1  # not the plant's: states go on
        if should_stop():
            return
        if time.monotonic() - handler.last_time > state_timeout_s:
            raise AgentRunError(f"agent {core.name}: no state from the plant for "
                                f"{state_timeout_s:g} s")


class _Rearm:
    """Recovery, on the main thread (never on the bus thread's hot path): while the core
    reports a latched drive (``core.rearm_wanted``, see ``JointAgentCore.enable_recovery``),
    send this agent's clear-fault and a ready every 0.1 s. The port sends both with this
    agent's session token, so the plant takes them from this agent only; the ready
    re-admits an agent the plant had marked absent (a paused, then resumed, process)."""

    def __init__(self, core: JointAgentCore, port: AgentPort, mode: str, pid: int) -> None:
        self.core, self.port, self.mode, self.pid = core, port, mode, pid
        self.next_s = 0.0

    def __call__(self) -> None:
        if not self.core.rearm_wanted:
            return
        now = time.monotonic()
        if now < self.next_s:
            return
        self.port.clear_fault()
        self.port.announce_ready(self.mode, self.pid)
        self.next_s = now + 0.1


WAITED_FOR_S = 0.5
"""An agent with recovery on that hears no new state for this long may answer again."""


def _reannounce(handler: StateHandler, next_s: float) -> float:
    """Recovery, lockstep: no new state for ``WAITED_FOR_S`` means the plant is waiting for
    this agent's command (or has ended). Its last command may have been refused: a restarted
    agent's first ready and command can come before its predecessor has been silent long
    enough for the plant to re-bind the joint (``unbound_sender``). So the last cycle may be
    answered once more when the plant sends its state again (``_Cycles.wait_for_rejoin``); the
    plant re-binds on that command. The answer is the last command's bytes again, the law is
    not stepped twice (a paused agent whose command the bus had not yet carried would else
    adapt twice on one cycle, and a lockstep run would differ from the clean one). Nothing
    is put from here (a put to a plant that is gone can block this thread). Returns when to
    check next."""
    now = time.monotonic()
    if now < next_s:
        return next_s
    with handler.lock:  # atomic with the bus thread: a state handled meanwhile cancels it
        if handler.stats.last_cycle < 0 or now - handler.last_time < WAITED_FOR_S:
            return next_s
        handler.stats.last_cycle -= 1
        handler.stats.reannounced += 1
    return now + WAITED_FOR_S


STOP_STRAGGLERS = 1
"""States the plant may still have had in flight when it sent its stop (the bus thread can
publish the next cycle while the main thread stops the run): after a stop, only more new
states than this mean that the states go on."""


def _states_go_on(port: AgentPort, stats: AgentStats, window_s: float,
                  rearm: Callable[[], None]) -> bool:
    """After a stop: whether more than :data:`STOP_STRAGGLERS` states newer than the last
    one arrive within ``window_s`` (the bus thread keeps stepping the law meanwhile; control
    events are consumed). A plant that stopped sends none, or one already in flight; one
    that runs on (the stop was not its own) sends one a cycle."""
    seen = stats.last_cycle + STOP_STRAGGLERS
    deadline = time.monotonic() + window_s
    while time.monotonic() < deadline:
        if stats.last_cycle > seen:
            return True
        port.recv(0.02)
        rearm()
    return stats.last_cycle > seen


def _is_stop(ev: AgentEvent, stats: AgentStats) -> bool:
    kind, payload = ev
    if kind != "control":
        return False
    try:
        return ControlMsg.decode(payload).kind == "stop"
    except MessageError:
        stats.dropped["malformed"] += 1
        return False
