"""The agent's usual cycle in one compiled call (``joint_agent.hot``) against its full path:
the same command bytes and the same adaptive state, to the bit, on closed loops that also
take the full path (faults, held commands, stale, malformed and far-future states)."""

from __future__ import annotations

import math
import struct
from collections import Counter

import numpy as np
import pytest

from contract.messages import command_payload, state_payload
from contract.ports import AgentPortBase
from joint_agent import agent as agent_module
from joint_agent.agent import AgentStats, StateHandler
from joint_agent.core import JointAgentCore
from joint_agent.hot import HotCycle, _segments
from joint_agent.kernel_layout import HOT_NONFINITE as NONFINITE
from joint_agent.kernel_layout import HOT_SLOW as SLOW
from joint_agent.law import APACGains, APACJointController, PDGains, PDJointController
from joint_agent.live import LiveGains
from joint_agent.trajectory import CosineReference

TC = 0.00025


class _Port:
    """Captures every command as its payload bytes, whichever send the handler uses."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []

    def send_command_payload(self, payload: bytes) -> None:
        self.sent.append(payload)

    def send_command(self, msg) -> None:
        self.sent.append(msg.encode())


def _core(mode: str) -> JointAgentCore:
    gains = APACGains(horizon_s=3.0)
    if mode == "current":
        law = APACJointController(gains, mode, TC, torque_constant_initial=0.5)
    else:
        law = APACJointController(gains, mode, TC, torque_constant=1.0)
    return JointAgentCore("j", law, CosineReference(math.radians(40), 1.0), TC)


def _closed_loop(mode: str, hot: bool, cycles: int = 6000) -> tuple[list[bytes], Counter,
                                                                   JointAgentCore]:
    """One joint ``d q'' + b q' + g sin q = h i`` under the handler; the plant reports a
    fault now and then, holds a command now and then, repeats a state, sends a malformed one
    and a forged one far ahead, and has no current sensor in torque mode."""
    core, port, stats = _core(mode), _Port(), AgentStats(dropped=Counter())
    handler = StateHandler(core, port, mode, stats, hot=hot)
    assert (handler._hot is not None) == hot
    taken = Counter()
    if hot:  # count what the compiled call took
        kernel = handler._hot.kernel
        handler._hot.kernel = lambda w, p, c: taken.update([(n := kernel(w, p, c)) > 0]) or n
    rng = np.random.default_rng(7)
    d, g, b, L, R, B = 0.2, 2.0, 0.3, 0.025, 1.0, 1.0
    q = qd = i = 0.0
    u = 0.0
    applied: int | None = None
    for c in range(cycles):
        fault = 1 if 2000 <= c < 2010 else 0
        cur = None if mode == "torque" else i + 1e-3 * rng.standard_normal()
        payload = state_payload(c, c * TC, q + 1e-5 * rng.standard_normal(), qd, cur, fault,
                                applied)
        n = len(port.sent)
        handler(payload)
        if c % 997 == 5:
            handler(payload)  # a repeat: stale
        if c == 3001:
            handler(payload[:-3])  # malformed
            handler(state_payload(c + 500, 0.0, 0.0, 0.0, cur, 0, None))  # forged, far ahead
        # a command in time is applied; now and then one is late and the drive holds the last
        if len(port.sent) > n and c % 1500 != 700:
            u = _value(port.sent[-1])
            applied = c
        if fault:
            u = 0.0
        h = TC / 4
        for _ in range(4):
            if mode == "voltage":
                i += h * (u - R * i - B * qd) / L
            elif mode == "current":
                i = u
            else:
                i = u
            qdd = (i - g * math.sin(q) - b * qd) / d
            qd += h * qdd
            q += h * qd
    if hot:
        assert taken[True] > 0.9 * cycles and taken[False] > 20  # both paths ran
    return port.sent, stats.dropped, core


def _value(payload: bytes) -> float:
    import msgpack

    return float(msgpack.unpackb(payload)["value"])


@pytest.mark.parametrize("mode", ["torque", "current", "voltage"])
def test_hot_cycle_equals_the_full_path_to_the_bit(mode: str) -> None:
    hot_sent, hot_dropped, hot_core = _closed_loop(mode, hot=True)
    ref_sent, ref_dropped, ref_core = _closed_loop(mode, hot=False)
    assert len(hot_sent) == len(ref_sent) > 5000
    assert hot_sent == ref_sent
    assert hot_dropped == ref_dropped
    assert hot_dropped["stale"] == 7 and hot_dropped["malformed"] == 1
    assert hot_dropped["cycle_jump"] == 1
    a, b = hot_core.controller, ref_core.controller
    assert np.array_equal(a._W, b._W) and np.array_equal(a._state, b._state)
    assert hot_core.held_steps == ref_core.held_steps > 0
    assert hot_core.reference_position == ref_core.reference_position


def test_hot_step_takes_only_the_usual_cycle_and_changes_nothing_otherwise() -> None:
    core = _core("voltage")
    hot = HotCycle(core)
    hot.prepare(10)
    ctl = core.controller
    W0, s0 = ctl._W.copy(), ctl._state.copy()
    usual = dict(cycle=10, t=10 * TC, q=0.1, qdot=0.0, current=0.2, fault=0, applied_cycle=9)
    others = [
        {**usual, "cycle": 11},  # not the prepared cycle
        {**usual, "fault": 1},  # a fault
        {**usual, "applied_cycle": 8},  # a held command
        {**usual, "current": None},  # voltage mode without its current
        {**usual, "q": math.nan},
        {**usual, "t": math.inf},
    ]
    for fields in others:
        assert hot.step(state_payload(*fields.values())) == SLOW, fields
    good = state_payload(*usual.values())
    for bad in (good[:-1], good + b"\x00", b"", b"\x88" + good[1:5],
                good.replace(b"qdot", b"qdox")):
        assert hot.step(bad) == SLOW
    assert np.array_equal(ctl._W, W0) and np.array_equal(ctl._state, s0)
    n = hot.step(good)  # the applied cycle may also be absent (not reported)
    assert n > 0 and hot.out[:n].tobytes() == command_payload(10, "voltage", _value(
        hot.out[:n].tobytes()))
    hot.prepare(11)
    assert hot.step(state_payload(11, 11 * TC, 0.1, 0.0, 0.2, 0, None)) > 0


@pytest.mark.parametrize("cycle", [0, 127, 128, 255, 256, 65535, 65536, 2**32 - 1, 2**32,
                                   2**63 - 1])
def test_hot_command_bytes_for_every_int_width(cycle: int) -> None:
    core = _core("torque")
    hot = HotCycle(core)
    hot.prepare(cycle)
    t = cycle * TC
    n = hot.step(state_payload(cycle, t, 0.0, 0.0, None, 0, cycle - 1 if cycle else None))
    assert n > 0
    data = hot.out[:n].tobytes()
    assert data == command_payload(cycle, "torque", _value(data))


def test_a_nonfinite_command_is_reported_not_written() -> None:
    core = _core("torque")
    core.controller._W[0, :] = math.inf  # a diverged law
    hot = HotCycle(core)
    hot.prepare(0)
    assert hot.step(state_payload(0, 0.0, 0.1, 0.0, None, 0, None)) == NONFINITE


def test_pd_and_live_gains_take_the_full_path() -> None:
    pd = JointAgentCore("j", PDJointController(PDGains(), "torque", TC),
                        CosineReference(0.5, 1.0), TC)
    assert pd.compiled_step() is None
    assert StateHandler(pd, _Port(), "torque", AgentStats())._hot is None
    live = LiveGains(_core("torque"))  # its step applies gain changes first
    assert StateHandler(live, _Port(), "torque", AgentStats())._hot is None
    with pytest.raises(ValueError, match="compiled APAC law"):
        HotCycle(pd)


def test_a_port_that_sends_messages_gets_the_compiled_cycles_command_decoded() -> None:
    class _MessagesOnly(AgentPortBase):
        def __init__(self) -> None:
            self.sent: list = []

        def send_command(self, msg):
            self.sent.append(msg)

    port = _MessagesOnly()
    h = StateHandler(_core("torque"), port, "torque", AgentStats())
    assert h._hot is not None
    h(state_payload(0, 0.0, 0.1, 0.0, None, 0, None))
    assert [(m.cycle, m.mode) for m in port.sent] == [(0, "torque")]


def test_the_byte_runs_come_from_the_contract_encoders() -> None:
    tpl, ends = _segments()
    runs = [bytes(tpl[a:b]) for a, b in zip([0, *ends[:-1]], ends)]
    assert runs[0] + b"\x05" + runs[1] == state_payload(5, 0.0, 0.0, 0.0, None, 0, None)[:14]
    assert runs[7] + b"\x05" + runs[8 + 2] + b"\x00" * 8 == command_payload(5, "voltage", 0.0)


def test_the_agent_monotonic_clock_is_read_once_per_state(monkeypatch) -> None:
    calls = [0]

    def monotonic() -> float:
        calls[0] += 1
        return 100.0 + calls[0] * TC

    core, port = _core("torque"), _Port()
    h = StateHandler(core, port, "torque", AgentStats())
    monkeypatch.setattr(agent_module.time, "monotonic", monotonic)
    h(state_payload(0, 0.0, 0.0, 0.0, None, 0, None))
    assert calls[0] == 1 and len(port.sent) == 1


def test_a_failure_while_preparing_the_next_cycle_is_the_laws() -> None:
    """The next cycle's reference is sampled after the put: if it fails, the handler reports
    it like a failure of the law (the main thread ends the agent with it), not lost in the
    bus callback."""

    class _Failing(CosineReference):
        def sample(self, t: float) -> tuple[float, float, float]:
            if t > 2.5 * TC:
                raise ValueError("reference broke")
            return super().sample(t)

    core = _core("torque")
    core.reference = _Failing(math.radians(40), 1.0)
    port = _Port()
    h = StateHandler(core, port, "torque", AgentStats())
    for c in range(2):
        h(state_payload(c, c * TC, 0.0, 0.0, None, 0, c - 1 if c else None))
    assert h.error is None and len(port.sent) == 2
    h(state_payload(2, 2 * TC, 0.0, 0.0, None, 0, 1))  # its command goes out; cycle 3 fails
    assert len(port.sent) == 3 and "reference broke" in str(h.error)


@pytest.mark.parametrize("hot", [True, False])
def test_a_forged_state_one_cycle_ahead_is_named_when_the_real_one_comes(hot: bool) -> None:
    """Without authentication a state one cycle ahead (q + 0.5 rad) reaches the agent before
    the plant's: the agent cannot tell it from the plant's then, but the plant's state of that
    cycle arrives with other bytes and is counted ``conflicting_state`` (it was a plain
    ``stale``: nothing named the forgery); the same bytes again are ``stale`` as before."""
    port, stats = _Port(), AgentStats()
    h = StateHandler(_core("torque"), port, "torque", stats, hot=hot)
    assert (h._hot is not None) == hot
    for c in range(3):
        h(state_payload(c, c * TC, 0.1, 0.0, None, 0, c - 1 if c else None))
    forged = state_payload(3, 3 * TC, 0.6, 0.0, None, 0, 2)
    real = state_payload(3, 3 * TC, 0.1, 0.0, None, 0, 2)
    h(forged)
    h(real)
    h(forged)  # the accepted bytes again: a re-sent state, not a conflict
    assert stats.dropped == {"conflicting_state": 1, "stale": 1}
    assert len(port.sent) == 4


def _bytewise(payload: bytes, cycle: int, voltage: bool) -> tuple | None:
    """What a byte-by-byte reading of the contract's runs (:func:`_segments`) takes as the
    usual state of ``cycle``: (t, q, qdot, current, applied cycle), or None. The rules of the
    compiled parse, written plainly: the runs' bytes in order, the cycle's int (any msgpack
    form below 2**63), float64 values, current nil (not in voltage mode) or a float64, fault 0,
    the applied cycle nil or the cycle before, then the payload's end."""
    tpl, ends = _segments()
    runs = [bytes(tpl[a:b]) for a, b in zip([0, *ends[:-1]], ends)]
    size = len(payload)

    def uint(pos: int) -> tuple[int, int]:
        if pos >= size:
            return -1, -1
        b = payload[pos]
        if b < 0x80:
            return b, pos + 1
        n = {0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8}.get(b, 0)
        if not n or pos + 1 + n > size or (n == 8 and payload[pos + 1] >= 0x80):
            return -1, -1
        return int.from_bytes(payload[pos + 1:pos + 1 + n], "big"), pos + 1 + n

    if not payload.startswith(runs[0]):
        return None
    c, pos = uint(len(runs[0]))
    if pos < 0 or c != cycle:
        return None
    values: list = []
    for k in (1, 2, 3):
        if not payload.startswith(runs[k], pos) or pos + len(runs[k]) + 8 > size:
            return None
        pos += len(runs[k])
        values.append(struct.unpack_from(">d", payload, pos)[0])
        pos += 8
    if not payload.startswith(runs[4], pos) or pos + len(runs[4]) >= size:
        return None
    pos += len(runs[4])
    if payload[pos] == 0xC0 and not voltage:
        values.append(None)
        pos += 1
    elif payload[pos] == 0xCB and pos + 9 <= size:
        values.append(struct.unpack_from(">d", payload, pos + 1)[0])
        pos += 9
    else:
        return None
    tail = runs[5] + b"\x00" + runs[6]
    if not payload.startswith(tail, pos) or pos + len(tail) >= size:
        return None
    pos += len(tail)
    if payload[pos] == 0xC0:
        return (*values, None) if pos + 1 == size else None
    applied, end = uint(pos)
    return (*values, applied) if end == size and applied == cycle - 1 else None


@pytest.mark.parametrize("mode, cycle, current, applied", [
    ("torque", 5, None, 4), ("voltage", 300, 0.2, 299), ("current", 70000, 0.3, None),
    ("current", 2**32 + 1, -0.1, 2**32)])
def test_every_single_byte_corruption_is_refused_or_read_as_the_byte_rules_read_it(
        mode: str, cycle: int, current: float | None, applied: int | None) -> None:
    """The compiled parse reads its words at once; against the byte-by-byte rules
    (:func:`_bytewise`), every one-byte change of a usual payload (each byte, each of its 255
    other values), each truncation and each byte appended: refused where the rules refuse
    (or the values are not finite, t < 0), else the command and law state of the payload the
    rules read, to the bit."""
    core = _core(mode)
    hot = HotCycle(core)
    hot.prepare(cycle)
    law = core.controller._arrays
    law0 = law.copy()
    voltage = mode == "voltage"
    good = state_payload(cycle, cycle * TC, 0.1, -0.2, current, 0, applied)

    def run(payload: bytes) -> tuple[int, bytes, bytes]:
        law[:] = law0
        n = hot.step(payload)
        return n, hot.out[:max(n, 0)].tobytes(), law.tobytes()

    bads = [good[:k] for k in range(len(good))] + [good + bytes([v]) for v in range(256)]
    bads += [good[:i] + bytes([v]) + good[i + 1:] for i in range(len(good)) for v in range(256)
             if v != good[i]]
    taken = 0
    for bad in bads:
        got = run(bad)
        read = _bytewise(bad, cycle, voltage)
        if read is None or not all(math.isfinite(x) for x in read[:4] if x is not None) \
                or read[0] < 0.0:
            assert got[0] == SLOW, bad
            continue
        taken += 1
        t, q, qdot, cur, app = read
        assert got == run(state_payload(cycle, t, q, qdot, cur, 0, app)), bad
        assert got[0] > 0 or got[0] == NONFINITE
    # the floats' bytes (most of their values), current's nil (not in voltage mode) and
    # applied's nil are read
    assert taken > 3 * 8 * 200
    assert _bytewise(good, cycle, voltage) is not None and run(good)[0] > 0


def test_the_law_vector_moves_into_the_work_buffer_once() -> None:
    """The compiled cycle keeps the law's vector in its work buffer (one array to unbox a
    call): its values are carried over, the controller's arrays are views of it (its step and
    the compiled one change the same numbers), and a second compiled cycle of the same
    controller is refused (it would leave the first a stale copy): its handler takes the full
    path."""
    core = _core("torque")
    ctl = core.controller
    ctl._W[1, 2] = 0.5
    before = ctl._arrays.copy()
    hot = HotCycle(core)
    assert np.shares_memory(ctl._W, hot.work) and np.shares_memory(ctl._state, hot.work)
    assert np.array_equal(ctl._arrays, before)
    hot.prepare(0)
    assert hot.step(state_payload(0, 0.0, 0.1, 0.0, None, 0, None)) > 0
    assert not np.array_equal(ctl._arrays, before)  # the compiled step adapted the law
    with pytest.raises(ValueError, match="compiled cycle's buffer already"):
        HotCycle(core)
    assert HotCycle.of(core) is None
    assert StateHandler(core, _Port(), "torque", AgentStats())._hot is None
    with pytest.raises(ValueError, match="contiguous float64s"):
        _core("torque").controller.move_law_into(np.zeros(3))
