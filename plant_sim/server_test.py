"""Tests of the plant's bus loop (``plant_sim.server``) on an in-process stand-in port.

The stand-in port hands each published state to a worker thread per joint (the "agent"),
which answers through the registered command handler after a chosen delay, so the clock
rules can be checked without processes or sockets: lockstep never holds a command, however
slow an agent is; realtime holds a late joint's command, counts the miss and the late
command, and after an overrun re-bases its schedule instead of starting cycles with no time
left for the agents.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from pathlib import Path

import msgpack
import pytest

from apac.build import build_plant
from apac.config import load_config
from apac.telemetry import RunRecorder
from contract.errors import DivergedError
from contract.messages import CommandMsg, command_payload
from contract.ports import PlantPortBase
from plant_sim.server import (
    BusStats,
    CommandCollector,
    LoopOptions,
    PlantRunError,
    SlackWriter,
    serve_plant,
)

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "two_link_1khz.toml"


def command_value(k: int, cycle: int) -> float:
    """What the stand-in agent of joint k commands at ``cycle`` (distinct per cycle)."""
    return 0.01 * cycle + 0.001 * k


class LoopbackPort(PlantPortBase):
    """A plant port whose agents are threads of this process (it sends states as messages:
    ``PlantPortBase`` decodes the loop's payloads for it).

    ``delay(k, cycle) -> seconds`` delays joint k's answer; ``pause(cycle) -> seconds``
    stalls ``publish_state`` of joint 0 (the plant itself held up, as by the machine);
    ``gate(port, k, cycle)`` runs before joint k answers (it may wait for an event of the port:
    :meth:`wait_answered`, :meth:`wait_published`), to order answers without a race.
    """

    def __init__(self, n: int, delay=lambda k, c: 0.0, pause=lambda c: 0.0,
                 silent=lambda k, c: False, gate=lambda port, k, c: None):
        self.handler = None
        self.delay, self.pause, self.silent, self.gate = delay, pause, silent, gate
        self._events: dict[tuple, threading.Event] = {}
        self._events_lock = threading.Lock()
        self.applied: list[dict] = [{} for _ in range(n)]  # joint k: cycle -> applied_cycle
        self.controls: list[str] = []
        self.inboxes = [queue.SimpleQueue() for _ in range(n)]
        self.threads = [threading.Thread(target=self._agent, args=(k,), daemon=True)
                        for k in range(n)]
        for t in self.threads:
            t.start()

    def _agent(self, k: int) -> None:
        while (msg := self.inboxes[k].get()) is not None:
            self.applied[k][msg.cycle] = msg.applied_cycle
            if self.silent(k, msg.cycle):
                continue
            d = self.delay(k, msg.cycle)
            if d:
                time.sleep(d)
            self.gate(self, k, msg.cycle)
            handler = self.handler
            if handler is not None:
                handler(k, CommandMsg(msg.cycle, "torque", command_value(k, msg.cycle)).encode())
            self._event("answered", k, msg.cycle).set()

    def _event(self, *key) -> threading.Event:
        with self._events_lock:
            return self._events.setdefault(key, threading.Event())

    def wait_answered(self, k: int, cycle: int, timeout: float = 10.0) -> None:
        """Until joint k's command for ``cycle`` was handed to the plant."""
        assert self._event("answered", k, cycle).wait(timeout), (k, cycle)

    def wait_published(self, cycle: int, timeout: float = 10.0) -> None:
        """Until the plant published ``cycle``'s states (so it closed the cycle before)."""
        assert self._event("published", cycle).wait(timeout), cycle

    def on_command(self, handler) -> None:
        self.handler = handler

    def publish_state(self, k: int, msg) -> None:
        if k == 0 and (p := self.pause(msg.cycle)):
            time.sleep(p)
        self.inboxes[k].put(msg)
        self._event("published", msg.cycle).set()

    def send_control(self, kind: str, reason: str = "") -> None:
        self.controls.append(kind)

    def recv(self, timeout: float):
        return None

    def close(self) -> None:
        for box in self.inboxes:
            box.put(None)
        for t in self.threads:
            t.join(5)


class SlowClock:
    """The plant as the loop sees it, paced at ``period_s`` of wall clock per cycle (the
    simulation keeps its own period): the clock rules at a scale no machine pause blurs."""

    def __init__(self, plant, period_s: float):
        self._plant = plant
        self.control_period_s = period_s

    def __getattr__(self, name):
        return getattr(self._plant, name)


def serve(cycles: int, clock: str, period_s: float, agent_timeout_s: float = 0.5,
          cycle_timeout_s: float = 5.0, rejoin_grace_s: float = 10.0,
          pause_fraction: float = 0.25, **port_kw):
    cfg = load_config(CONFIG, duration_s=cycles * 0.001)
    plant = SlowClock(build_plant(cfg), period_s)
    recorder = RunRecorder(cfg.joint_names, [j.make_reference() for j in cfg.joints],
                           period_s, cycles)
    port = LoopbackPort(len(cfg.joint_names), **port_kw)
    try:
        stats = serve_plant(plant, port, recorder, cfg.joint_names, ["torque"] * 2, cycles,
                            LoopOptions(clock=clock, cycle_timeout_s=cycle_timeout_s,
                                        agent_timeout_s=agent_timeout_s,
                                        rejoin_grace_s=rejoin_grace_s,
                                        realtime_pause_s=pause_fraction * period_s))
    finally:
        port.close()
    return stats, recorder, port


def held(recorder, k: int, c: int) -> bool:
    """Joint k's applied command at cycle c is the previous cycle's (held)."""
    return recorder.command[c, k] == command_value(k, c - 1)


@pytest.mark.timeout(60)
def test_lockstep_waits_for_every_command_and_never_holds():
    slow = {(1, 3): 0.05, (0, 7): 0.03}  # agent k answers cycle c this late [s]
    stats, rec, port = serve(12, "lockstep", 0.001, delay=lambda k, c: slow.get((k, c), 0.0))
    assert port.controls == ["start"]
    assert rec.count == 12
    for c in range(12):
        for k in range(2):
            assert rec.command[c, k] == command_value(k, c)
    assert stats.deadline_misses == 0 and stats.late_commands == 0
    lat = stats.latencies_s.kept()
    assert lat[3] >= 0.05 and lat[7] >= 0.03


@pytest.mark.timeout(60)
@pytest.mark.realtime
def test_realtime_holds_a_late_command_and_counts_it():
    Tc = 0.02
    stats, rec, port = serve(30, "realtime", Tc, delay=lambda k, c: 3 * Tc if (k, c) == (1, 10)
                             else 0.0)
    assert rec.count == 30
    assert held(rec, 1, 10), "joint 1's late command for cycle 10 must not be applied"
    # the next state tells joint 1's agent that cycle 9's command was in force over cycle 10
    assert port.applied[1][11] == 9 and port.applied[0][11] == 10
    assert port.applied[0][0] is None  # no command before the first cycle
    assert rec.command[10, 0] == command_value(0, 10)
    assert stats.deadline_misses >= 1 and stats.late_commands >= 1
    assert stats.dropped["missing"] >= 1
    # the other cycles are served on time (a machine pause could hold one or two)
    on_time = sum(not held(rec, k, c) for c in range(1, 30) for k in range(2))
    assert on_time >= 2 * 29 - 4


@pytest.mark.timeout(60)
@pytest.mark.realtime
def test_realtime_pause_of_the_plant_is_compensated_then_rebased():
    """The plant held up for 1.7 periods while publishing cycle 12 (as by a machine pause):
    its wait overshoots the deadline, so the agents get the lost window back and cycle 12 is
    served (a pause, not a deadline miss); cycle 13 starts late by more than half the window,
    so the schedule is re-based (an overrun) and the cycles after it get their whole window."""
    Tc = 0.02
    stats, rec, _ = serve(30, "realtime", Tc, pause=lambda c: 1.7 * Tc if c == 12 else 0.0)
    assert rec.count == 30
    pause = [p for p in stats.pauses if p["cycle"] == 12]  # (a real pause may add others)
    assert pause, stats.pauses
    assert 0.5 * Tc < pause[0]["held_up_s"] < 3 * Tc
    assert not held(rec, 0, 12) and not held(rec, 1, 12)
    rebased = [o for o in stats.overruns if o["cycle"] == 13]
    assert rebased, stats.overruns
    assert 0.4 * Tc < rebased[0]["late_s"] < 3 * Tc
    on_time = sum(not held(rec, k, c) for c in range(14, 30) for k in range(2))
    assert on_time >= 2 * 16 - 4


@pytest.mark.timeout(60)
@pytest.mark.realtime
def test_realtime_slow_agent_is_not_mistaken_for_a_pause():
    """An agent 3 periods late while the plant runs on time: a deadline miss, no pause. The
    pause threshold is one period here (20 ms), far above a loaded machine's wake-up lateness
    (a few ms under two busy loops: a true pause of the plant's thread at the 5 ms default of
    this file) and below the agent's lateness past its window (44 ms), which is what a
    plant that took a late agent for a pause of its own would count."""
    Tc = 0.02
    stats, rec, _ = serve(20, "realtime", Tc, delay=lambda k, c: 3 * Tc if (k, c) == (0, 8)
                          else 0.0, pause_fraction=1.0)
    assert held(rec, 0, 8)
    assert 8 not in [p["cycle"] for p in stats.pauses]


@pytest.mark.timeout(60)
@pytest.mark.realtime
def test_realtime_stops_waiting_for_absent_agents():
    """Agents that never answer are declared absent after ``agent_timeout_s``; from then on
    a cycle with nobody to wait for closes at once, without counting misses."""
    Tc = 0.02
    stats, rec, _ = serve(30, "realtime", Tc, agent_timeout_s=0.1,
                          silent=lambda k, c: c >= 1)
    assert rec.count == 30
    assert sorted(a["joint"] for a in stats.absences) == ["joint1", "joint2"]
    gone = max(a["cycle"] for a in stats.absences)
    assert stats.deadline_misses <= gone  # none after both were declared absent
    # closed at once, not at the deadline (0.8 Tc): the median of the cycles after (a loaded
    # host's stall can hold one cycle's thread for longer than half a period)
    after = sorted(stats.latencies_s.kept()[gone + 1:])
    assert len(after) >= 10 and after[len(after) // 2] < 0.5 * Tc


@pytest.mark.timeout(60)
@pytest.mark.realtime
def test_realtime_abort_policy_gives_a_lost_agent_the_grace_then_aborts():
    Tc = 0.02
    t0 = time.monotonic()
    with pytest.raises(PlantRunError) as e:
        serve(200, "realtime", Tc, agent_timeout_s=0.1, rejoin_grace_s=0.3,
              silent=lambda k, c: k == 1 and c >= 5)
    waited = time.monotonic() - t0
    assert str(e.value).startswith("joint2: its agent was lost at cycle ")
    assert "did not rejoin within the grace of 0.3 s (on_missing abort)" in str(e.value)
    assert 0.4 < waited < 2.0  # 5 cycles + 0.1 s absent + 0.3 s grace, not the 4 s run


def _comeback(gate):
    """Realtime: joint2's agent silent over cycles 5-19 (absent after 0.1 s), then it commands
    again from cycle 20 on, its answers ordered by ``gate``."""
    Tc = 0.05  # a wide window: the ordering, not the machine, decides in-window or late
    stats, rec, _ = serve(30, "realtime", Tc, agent_timeout_s=0.1, rejoin_grace_s=5.0,
                          silent=lambda k, c: k == 1 and 5 <= c < 20, gate=gate)
    assert rec.count == 30
    assert [a["joint"] for a in stats.absences] == ["joint2"]
    return stats, rec


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_realtime_an_absent_agent_whose_command_comes_in_its_cycle_is_readmitted():
    """Joint1 answers cycle 20 only after joint2 did: joint2's command is in the open cycle,
    applied, and re-admits it at that cycle."""
    def joint1_after_joint2(port, k, c):
        if k == 0 and c == 20:
            port.wait_answered(1, 20)

    stats, rec = _comeback(joint1_after_joint2)
    assert [(r["joint"], r["by"], r["cycle"]) for r in stats.readmissions] == [
        ("joint2", "command", 20)]
    assert rec.command[20, 1] == command_value(1, 20)


@pytest.mark.realtime
@pytest.mark.timeout(60)
def test_realtime_an_absent_agent_whose_command_comes_late_is_readmitted_at_the_next():
    """Joint2 answers cycle 20 only after the plant closed it (cycle 21 published), and joint1
    answers cycle 21 only after that: the late command is not applied (held), but it tells the
    plant the agent is back, re-admitted when cycle 21 closes."""
    def joint2_after_the_close(port, k, c):
        if k == 1 and c == 20:
            port.wait_published(21)
        elif k == 0 and c == 21:
            port.wait_answered(1, 20)

    stats, rec = _comeback(joint2_after_the_close)
    assert [(r["joint"], r["by"], r["cycle"]) for r in stats.readmissions] == [
        ("joint2", "command", 21)]
    assert rec.command[20, 1] == rec.command[19, 1] != command_value(1, 20)  # held
    assert stats.late_commands >= 1


@pytest.mark.timeout(60)
@pytest.mark.realtime
def test_lockstep_abort_sends_the_open_state_again_then_aborts_after_the_grace():
    with pytest.raises(PlantRunError) as e:
        serve(20, "lockstep", 0.001, agent_timeout_s=0.1, cycle_timeout_s=0.2,
              rejoin_grace_s=0.6, silent=lambda k, c: k == 1 and c >= 3)
    assert str(e.value) == ("lockstep: no command from agent(s) joint2 for cycle 3 within "
                            "0.2 s and the rejoin grace of 0.6 s (on_missing abort)")
    assert 2 <= e.value.stats.resent_states <= 4  # from 0.1 s to 0.8 s, every 0.25 s


def collector_on_two_link(modes=None):
    """A CommandCollector on the two-link plant (the agents' negotiated ``modes``, or none
    known), with the cycles it reported complete."""
    plant = build_plant(load_config(CONFIG, duration_s=0.01))
    stats = BusStats()
    collector = CommandCollector(plant, stats, 2, modes=modes)
    completed: list[int] = []
    collector.on_complete = completed.append
    return plant, stats, collector, completed


def test_collector_takes_each_cycles_command_across_its_blocks_of_heads():
    """The heads of one mode are made 64 cycles at a time: opened in order past several
    blocks, then back, then far ahead, each cycle takes its own command only (the previous
    cycle's is stale)."""
    plant, stats, collector, completed = collector_on_two_link(["torque", "torque"])
    cycles = [*range(1, 150), 3, 64, 63, 1000, 127, 128]
    for c in cycles:
        collector.open(c, [True, True])
        collector(0, command_payload(c - 1, "torque", 0.5))
        collector(0, command_payload(c, "torque", 0.25))
        collector(1, command_payload(c, "torque", -0.25))
        collector.close()
    assert completed == cycles
    assert stats.dropped == {"stale": len(cycles)}


def test_collector_counts_a_command_after_its_cycle_closed_as_late_and_never_applies_it():
    """Cycle 5 is opened and closed (the plant integrates it) before joint 0's command for it
    arrives: the command is late (``late_commands``, ``dropped["stale"]``), the drive keeps its
    command, and nothing completes. Then a command for cycle 4 while cycle 6 is open: stale
    too."""
    plant, stats, collector, completed = collector_on_two_link()
    drive = plant.drives[0]
    collector.open(5, [True, True])
    assert collector.close() == [False, False]
    collector(0, CommandMsg(5, "torque", 3.25).encode())  # msgpack bytes, as over Zenoh
    assert stats.late_commands == 1, f"late_commands = {stats.late_commands}, dropped = " \
                                     f"{dict(stats.dropped)}"
    assert stats.dropped == {"stale": 1}
    assert (drive.command_mode, drive.command_value, drive.command_cycle) == (None, 0.0, None)
    assert completed == [] and collector.got == [False, False]
    collector.open(6, [True, True])
    collector(1, CommandMsg(4, "torque", -1.5).encode())  # as a CAN port encodes its frame
    assert stats.late_commands == 2 and stats.dropped == {"stale": 2}
    assert plant.drives[1].command_mode is None and plant.drives[1].command_value == 0.0
    assert collector.got == [False, False] and collector.pending == 2


def test_collector_drops_a_future_command_and_applies_the_open_cycles_commands():
    """While cycle 5 is open, joint 1's command for cycle 6 is ``dropped["future"]`` (not late,
    not applied); the two commands for cycle 5 are applied, once, and complete the cycle; a
    second command of joint 0 for cycle 5 is a duplicate."""
    plant, stats, collector, completed = collector_on_two_link()
    collector.open(5, [True, True])
    collector(1, CommandMsg(6, "torque", 7.0).encode())
    assert stats.dropped == {"future": 1} and stats.late_commands == 0
    assert plant.drives[1].command_mode is None and plant.drives[1].command_value == 0.0
    assert collector.got == [False, False] and completed == []
    collector(0, CommandMsg(5, "torque", 0.75).encode())
    assert completed == [] and collector.pending == 1
    collector(1, CommandMsg(5, "torque", -0.5).encode())
    assert completed == [5]
    assert [(d.command_mode, d.command_value) for d in plant.drives] == [
        ("torque", 0.75), ("torque", -0.5)]
    collector(0, CommandMsg(5, "torque", 9.0).encode())
    assert plant.drives[0].command_value == 0.75
    assert stats.dropped == {"future": 1, "duplicate": 1} and stats.late_commands == 0
    assert collector.close() == [True, True] and completed == [5]


def test_collector_drops_a_command_in_another_mode_than_the_negotiated_one():
    """A wrong-mode command for the open cycle is ``dropped["wrong_mode"]``: not applied, and
    it does not take the joint's slot (the agent's own command, after it, counts)."""
    plant, stats, collector, completed = collector_on_two_link(modes=["torque", "torque"])
    collector.open(3, [True, True])
    collector(0, CommandMsg(3, "voltage", 1e6).encode())
    assert stats.dropped == {"wrong_mode": 1} and collector.got == [False, False]
    assert plant.drives[0].command_mode is None
    collector(0, CommandMsg(3, "torque", 0.5).encode())
    collector(1, CommandMsg(3, "torque", 0.25).encode())
    assert completed == [3] and stats.dropped == {"wrong_mode": 1}
    assert [d.command_value for d in plant.drives] == [0.5, 0.25]


def test_collector_with_negotiated_modes_takes_every_encoding_of_a_command_alike():
    """With the negotiated modes known, the usual command is checked by one comparison of
    bytes (``command_head``); any other encoding of the same command (a cycle in a wider int
    than msgpack's smallest, keys in another order) goes through the full decoder and is
    applied alike; a NaN value is malformed either way; a duplicate, a wrong mode and a late
    command are dropped as before."""
    plant, stats, collector, completed = collector_on_two_link(modes=["torque", "torque"])
    collector.open(300, [True, True])
    wide = CommandMsg(300, "torque", -0.0).encode().replace(
        b"cycle\xcd\x01\x2c", b"cycle\xce\x00\x00\x01\x2c")  # cycle as a uint32
    assert CommandMsg.decode(wide) == CommandMsg(300, "torque", -0.0)
    collector(0, wide)
    d0 = plant.drives[0]
    assert collector.got == [True, False] and d0.command_mode == "torque"
    assert math.copysign(1.0, d0.command_value) == -1.0
    collector(1, CommandMsg(300, "torque", float.fromhex("0x1.8p-1070")).encode())
    assert completed == [300] and plant.drives[1].command_value == float.fromhex("0x1.8p-1070")
    collector(1, CommandMsg(300, "torque", 1.0).encode())  # the usual form, a duplicate
    assert stats.dropped == {"duplicate": 1} and plant.drives[1].command_value != 1.0
    collector.close()
    collector.open(301, [True, True])
    nan = CommandMsg(301, "torque", 0.0).encode()[:-8] + b"\x7f\xf8" + b"\x00" * 6
    collector(0, nan)
    collector(0, CommandMsg(301, "voltage", 2.0).encode())
    collector(0, CommandMsg(300, "torque", 2.0).encode())
    assert stats.dropped == {"duplicate": 1, "malformed": 1, "wrong_mode": 1, "stale": 1}
    assert collector.got == [False, False] and d0.command_mode == "torque"
    assert math.copysign(1.0, d0.command_value) == -1.0
    reordered = msgpack.packb({"value": 0.5, "mode": "torque", "cycle": 301, "v": 1})
    collector(0, reordered)
    collector(1, CommandMsg(301, "torque", 0.25).encode())
    assert completed == [300, 301]
    assert [d.command_value for d in plant.drives] == [0.5, 0.25]


@pytest.mark.parametrize("one_thread", [False, True])
def test_collector_counts_a_latched_drives_command_and_a_refused_one_and_takes_their_slots(
        one_thread):
    """The usual command of a joint whose drive is latched is ``dropped["drive_faulted"]``
    (the drive counts it ignored, keeps no command) and one its drive refuses (a negotiated
    mode it does not serve) ``dropped["refused_by_drive"]`` (the drive counts it rejected);
    either takes the joint's slot: the cycle completes. Alike with and without the lock."""
    plant = build_plant(load_config(CONFIG, duration_s=0.01))
    stats = BusStats()
    collector = CommandCollector(plant, stats, 2, modes=["voltage", "torque"],
                                 one_thread=one_thread)
    completed: list[int] = []
    collector.on_complete = completed.append
    handler = collector.handler
    d0, d1 = plant.drives
    d1.latch(1, plant.t)
    collector.open(7, [True, True])
    handler(1, command_payload(7, "torque", 0.5))
    assert stats.dropped == {"drive_faulted": 1} and collector.got == [False, True]
    assert (d1.ignored_while_faulted, d1.command_mode, d1.command_value) == (1, None, 0.0)
    handler(0, command_payload(7, "voltage", 2.0))  # a torque drive serves no voltage
    assert stats.dropped == {"drive_faulted": 1, "refused_by_drive": 1}
    assert (d0.rejected, d0.command_mode, d0.command_value) == (1, None, 0.0)
    assert completed == [7] and collector.close() == [True, True]


class _DivergingPort(LoopbackPort):
    """Cycle 5's state does not fit the bus (as a float32 CAN frame beyond its range)."""

    def publish_state(self, k, msg):
        if msg.cycle == 5:
            raise DivergedError(f"the plant diverged at cycle {msg.cycle}: joint {k} does not "
                                "fit the float32 frames")
        super().publish_state(k, msg)


class _DriveFaultPort(LoopbackPort):
    """Joint 1's drive reports a state change (a CAN port's ``drive_fault``) at cycle 3."""

    def __init__(self, n):
        super().__init__(n)
        self.events = []

    def publish_state(self, k, msg):
        if msg.cycle == 3 and k == 1:
            self.events.append(("drive_fault", 1, b"Estop (node 2) during the run"))
        super().publish_state(k, msg)

    def recv(self, timeout):
        return self.events.pop() if self.events else None


@pytest.mark.parametrize("port_class, outcome, text", [
    (_DivergingPort, "diverged", "the plant diverged at cycle 5: joint 0 does not fit"),
    (_DriveFaultPort, "faulted", "joint2: Estop (node 2) during the run; the run was stopped at "
                                 "cycle 3 (t = 0.0030 s)"),
])
def test_a_state_the_bus_cannot_carry_or_a_drive_state_change_ends_the_run_with_counters(
        port_class, outcome, text):
    """Neither is an error of the loop (which would lose what it measured): a
    :class:`contract.errors.DivergedError` of the port is the outcome ``diverged``, a drive's
    state change ``faulted``; both carry the loop's counters."""
    cfg = load_config(CONFIG, duration_s=0.02)
    plant = build_plant(cfg)
    recorder = RunRecorder(cfg.joint_names, [j.make_reference() for j in cfg.joints],
                           cfg.control_period_s, cfg.cycles)
    port = port_class(2)
    try:
        with pytest.raises(PlantRunError) as exc:
            serve_plant(plant, port, recorder, cfg.joint_names, ["torque"] * 2, cfg.cycles,
                        LoopOptions(cycle_timeout_s=5.0))
    finally:
        port.close()
    assert exc.value.outcome == outcome and text in str(exc.value)
    assert exc.value.stats is not None and len(exc.value.stats.latencies_s) >= 4


class _TimedRecorder:
    """A recorder whose writes take ``took_s`` each on a clock the test advances."""

    def __init__(self, pending: int, took_s: float) -> None:
        self.now, self.left, self.took_s, self.writes = 0.0, pending, took_s, 0

    def clock(self) -> float:
        return self.now

    def pending(self) -> int:
        return self.left

    def flush(self, max_cycles: int | None = None) -> None:
        self.now += self.took_s
        self.left = max(0, self.left - (max_cycles or self.left))
        self.writes += 1


def test_slack_writer_begins_no_write_it_has_not_the_slack_for():
    """At 1 kHz (floor 0.3 ms): writes of 0.5 ms each. The first is begun with 0.6 ms of slack
    (nothing measured yet) and ends 0.1 ms before the next start; from then on a write needs
    0.5 ms of slack, so with 0.45 ms none is begun, with 0.9 ms one (a second would end past
    the start), with 1.2 ms two. One slow write (a 5 ms pause) is capped at the window and
    decays back."""
    rec = _TimedRecorder(pending=100, took_s=0.0005)
    write = SlackWriter(rec, floor_s=0.0003, cap_s=0.0008, clock=rec.clock)
    assert write(0.0006) == 1 and rec.now == pytest.approx(0.0005)
    assert write.need_s == pytest.approx(0.0005)
    rec.now = 0.0
    assert write(0.00045) == 0 and rec.writes == 1  # 0.45 ms < 0.49 ms (0.5 decayed once)
    assert write(0.0009) == 1 and rec.now <= 0.0009  # a second would end past the start
    rec.now = 0.0
    assert write(0.0012) == 2 and rec.now <= 0.0012  # 0.7 ms left after the first
    rec.took_s, rec.now = 0.005, 0.0
    assert write(0.001) == 1 and write.need_s == pytest.approx(0.0008)  # capped
    rec.took_s = 0.0001
    for _ in range(60):  # cycles without the slack: the estimate decays to the floor
        rec.now = 0.0
        write(0.0)
    assert write.need_s == pytest.approx(0.0003)
    rec.now = 0.0
    assert write(0.00035) == 1  # 0.1 ms writes, 0.35 ms of slack: one, then 0.25 ms left


def test_slack_writer_writes_nothing_when_nothing_is_pending():
    rec = _TimedRecorder(pending=0, took_s=0.0005)
    write = SlackWriter(rec, floor_s=0.0003, cap_s=0.0008, clock=rec.clock)
    assert write(1.0) == 0 and rec.writes == 0
