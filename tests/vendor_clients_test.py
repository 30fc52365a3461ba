"""The vendors' own clients against the emulated drives: ``odrive_can.ODriveCAN`` (python-can
and the vendor's DBC) and ``moteus.Controller`` (its python-can transport), both on
python-can's in-process ``virtual`` bus, with the physical plant behind the drives.

Joint 1 is driven by the vendor client; joint 2 by our own client (``VendorAgentPort``)
sending zero commands. Lockstep: the plant advances when both nodes have commanded the cycle,
so the client's n-th state is the plant's cycle n and compares to the recorded plant state
exactly (float32 on the wire). Real time: the moteus timeout latches (mode 11) until stop.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import struct
import threading
from pathlib import Path

import pytest

from apac.build import build_plant
from apac.config import load_config
from apac.runtime.options import Options
from bus.can.settings import CanSettings
from bus.can.vendor_ports import VendorAgentPort, VendorPlantPort
from contract.messages import CommandMsg, StateMsg
from plant_sim.server import LoopOptions, serve_plant, wait_ready

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
_channels = itertools.count()


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


class MemoryRecorder:
    """The plant loop's recorder, in memory."""

    flush_cycles = 10**9

    def __init__(self) -> None:
        self.rows: list[tuple] = []

    @property
    def count(self) -> int:
        return len(self.rows)

    def record(self, q, qdot, current, command, fault, autoflush=True) -> None:
        self.rows.append((list(q), list(qdot), list(current), list(command), list(fault)))

    def pending(self) -> int:
        return 0

    def flush(self, max_cycles=None) -> None:
        pass


def vendor_config(tmp_path: Path, protocol: str, kind: str = "torque"):
    text = (CONFIGS / "two_link_odrive.toml").read_text().replace(
        'urdf = "two_link.urdf"', f'urdf = "{CONFIGS / "two_link.urdf"}"')
    text = text.replace('protocol = "odrive"', f'protocol = "{protocol}"')
    text = text.replace('kind = "torque"', f'kind = "{kind}"')
    if protocol == "moteus":
        text += "\n[transport.can]\nfd = true\ndata_bitrate = 5_000_000\n"
    p = tmp_path / f"{protocol}.toml"
    p.write_text(text)
    return load_config(p)


class Rig:
    """Plant + emulated drives on a virtual bus; joint 2 served by our own client."""

    def __init__(self, cfg, clock: str, cycles: int) -> None:
        self.cfg = cfg
        self.channel = f"vendor{next(_channels)}"
        fd = cfg.joints[0].link.protocol == "moteus"
        self.settings = CanSettings(interface="virtual", channel=self.channel, fd=fd,
                                    data_bitrate=5e6 if fd else None, allow_overload=True)
        ps = Options(config=cfg.path).port_settings(cfg)
        self.ps = ps
        self.plant = build_plant(cfg)
        self.port = VendorPlantPort(self.settings, cfg.joint_names, cfg.control_period_s,
                                    list(ps.capabilities), list(ps.links), list(ps.modes), clock)
        self.other = VendorAgentPort(self.settings, "joint2", 1, cfg.control_period_s,
                                     ps.links[1], ps.capabilities[1])
        self.other.on_state(lambda p: self.other.send_command(
            CommandMsg(StateMsg.decode(p).cycle, ps.modes[1], 0.0)))
        self.recorder = MemoryRecorder()
        self.opts = LoopOptions(clock=clock, cycle_timeout_s=5.0, agent_timeout_s=10.0)
        self.cycles = cycles
        self.stats = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._serve, daemon=True)

    def _serve(self) -> None:
        try:
            wait_ready(self.port, self.cfg.joint_names, 20.0)
            self.stats = serve_plant(self.plant, self.port, self.recorder, self.cfg.joint_names,
                                     list(self.ps.modes), self.cycles, self.opts)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def start(self) -> None:
        self.thread.start()
        assert self.other.query_capabilities(5.0) is not None
        self.other.announce_ready(self.ps.modes[1], 1)

    def close(self) -> None:
        self.thread.join(30)
        self.port.send_control("stop")
        self.other.close()
        self.port.close()
        assert self.error is None, self.error


# ----------------------------------------------------------------------------- ODrive


@pytest.mark.timeout(90)
def test_odrive_can_client_reads_heartbeat_and_estimates_and_commands_torque(tmp_path):
    pytest.importorskip("odrive_can", reason="needs odrive-can (pip install -e '.[test]')")
    import can
    from odrive_can import ODriveCAN

    cfg = vendor_config(tmp_path, "odrive")
    cycles = 120
    rig = Rig(cfg, "lockstep", cycles)
    rig.start()
    bus = can.Bus(interface="virtual", channel=rig.channel)
    odrv = ODriveCAN(axis_id=cfg.joints[0].link.node(0), can_bus=bus)
    seen: list[tuple[float, float]] = []
    sent: list[float] = []

    def feedback(msg, drv) -> None:  # every Get_Encoder_Estimates: one torque command
        seen.append((msg.data["Pos_Estimate"], msg.data["Vel_Estimate"]))
        tau = 20.0 if len(seen) <= 60 else -20.0
        sent.append(tau)
        drv.set_input_torque(tau)

    async def main() -> dict:
        odrv.feedback_callback = feedback
        odrv.set_controller_mode("TORQUE_CONTROL", "PASSTHROUGH")
        odrv.set_axis_state_no_wait("CLOSED_LOOP_CONTROL")
        await asyncio.wait_for(odrv.start(), 20)  # first heartbeat: the run has started
        odrv.check_alive()
        odrv.check_errors()
        assert odrv.axis_state == "CLOSED_LOOP_CONTROL"
        est = await odrv.get_iq()  # a remote (RTR) request (answered like a cyclic Get_Iq)
        while len(seen) < cycles:
            await asyncio.sleep(0.01)
        odrv._running = False
        return est

    try:
        est = asyncio.run(main())
    finally:
        rig.close()
        bus.shutdown()
    rows = rig.recorder.rows
    assert len(rows) == cycles
    turn = 2 * math.pi
    for c, (pos, vel) in enumerate(seen[:cycles]):  # cycle c's estimates = the plant's state c
        assert pos == f32(rows[c][0][0] / turn) and vel == f32(rows[c][1][0] / turn)
    assert math.isfinite(est["Iq_Measured"]) and math.isfinite(est["Iq_Setpoint"])
    assert rig.stats is not None and rig.stats.dropped_messages == 0
    for c in range(cycles):  # the applied torque is the client's, in N m
        assert rows[c][3][0] == sent[c]
    qd = [r[1][0] for r in rows]
    assert qd[60] - qd[5] > 2.0  # +20 N m accelerates joint 1 forward (rad/s)
    assert qd[119] < qd[61]  # -20 N m decelerates it


# ----------------------------------------------------------------------------- moteus


def _moteus(channel: str, node: int):
    moteus = pytest.importorskip("moteus", reason="needs moteus (pip install -e '.[test]')")
    transport = moteus.PythonCan(interface="virtual", channel=channel)
    return moteus, transport, moteus.Controller(id=node, transport=transport)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("kind", ["torque", "current", "voltage"])
def test_moteus_controller_queries_and_commands(tmp_path, kind):
    cfg = vendor_config(tmp_path, "moteus", kind)
    cycles = 80
    rig = Rig(cfg, "lockstep", cycles)
    rig.start()
    moteus, transport, ctrl = _moteus(rig.channel, cfg.joints[0].link.node(0))
    Reg = moteus.Register
    value = {"torque": 20.0, "current": 20.0, "voltage": 24.0}[kind]
    replies = []

    async def command(v: float, query: bool = True):
        if kind == "torque":
            return await ctrl.set_position(position=math.nan, velocity=0.0, kp_scale=0.0,
                                           kd_scale=0.0, feedforward_torque=v, query=query)
        if kind == "current":
            return await ctrl.set_current(q_A=v, d_A=0.0, query=query)
        return await ctrl.set_vfoc(theta=0.0, voltage=v, query=query)

    async def main() -> None:
        try:
            replies.append(await asyncio.wait_for(ctrl.query(), 20))  # state 0
            for _ in range(cycles - 1):  # cycle c's command; its reply is state c + 1
                replies.append(await asyncio.wait_for(command(value), 10))
            await command(value, query=False)  # the last cycle's command
        finally:
            transport.close()

    try:
        asyncio.run(main())
    finally:
        rig.close()
    rows = rig.recorder.rows
    turn = 2 * math.pi
    h = cfg.joints[0].actuator.joint_torque_constant
    expected_mode = {"torque": 10, "current": 9, "voltage": 7}[kind]
    for c, r in enumerate(replies):  # reply c is the plant's state c
        v = r.values
        assert v[Reg.POSITION] == f32(rows[c][0][0] / turn)
        assert v[Reg.VELOCITY] == f32(rows[c][1][0] / turn)
        if rig.ps.capabilities[0].torque_constant is not None:
            assert v[Reg.TORQUE] == pytest.approx(h * rows[c][2][0], rel=1e-6, abs=1e-6)
        else:  # a current drive: h not known to the drive, no torque estimate
            assert math.isnan(v[Reg.TORQUE])
        assert v[Reg.MODE] == (0 if c == 0 else expected_mode)
    assert len(replies) == len(rows) == cycles
    for c in range(cycles):  # the applied command is the client's
        assert rows[c][3][0] == value
    qd = [r[1][0] for r in rows]
    assert qd[-1] - qd[2] > 1.0  # a positive command accelerates joint 1 forward


@pytest.mark.timeout(90)
@pytest.mark.realtime
def test_moteus_timeout_latches_until_stop(tmp_path):
    cfg = vendor_config(tmp_path, "moteus")
    rig = Rig(cfg, "realtime", 400)  # 0.8 s at 500 Hz, watchdog 0.05 s
    rig.start()
    moteus, transport, ctrl = _moteus(rig.channel, cfg.joints[0].link.node(0))
    Reg = moteus.Register
    modes = {}

    async def main() -> None:
        await asyncio.wait_for(ctrl.query(), 20)
        for _ in range(20):  # commanded: position mode
            r = await ctrl.set_position(position=math.nan, kp_scale=0.0, kd_scale=0.0,
                                        feedforward_torque=0.5, query=True)
            await asyncio.sleep(0.005)
        modes["commanded"] = r.values[Reg.MODE]
        await asyncio.sleep(0.2)  # no command for 4 watchdog periods
        modes["silent"] = (await ctrl.query()).values[Reg.MODE]
        r = await ctrl.set_position(position=math.nan, kp_scale=0.0, kd_scale=0.0,
                                    feedforward_torque=0.5, query=True)
        await asyncio.sleep(0.05)
        modes["commanded_again"] = (await ctrl.query()).values[Reg.MODE]
        await ctrl.set_stop()
        await asyncio.sleep(0.02)  # (less than the watchdog: see docs/hil.md, stop mode)
        modes["after_stop"] = (await ctrl.query()).values[Reg.MODE]
        r = await ctrl.set_position(position=math.nan, kp_scale=0.0, kd_scale=0.0,
                                    feedforward_torque=0.5, query=True)
        await asyncio.sleep(0.02)
        modes["rearmed"] = (await ctrl.query()).values[Reg.MODE]
        transport.close()

    try:
        asyncio.run(main())
    finally:
        rig.close()
    assert modes == {"commanded": 10, "silent": 11, "commanded_again": 11, "after_stop": 0,
                     "rearmed": 10}


@pytest.mark.timeout(90)
@pytest.mark.realtime
def test_our_moteus_client_polls_again_after_a_state_it_did_not_answer(tmp_path):
    """Real time: our client on joint 1 drops its fifth state (no command, so no query: a
    moteus servo only answers queries). At the next run tick the port queries alone, and the
    replies go on to the end of the run; joint 1's watchdog (50 ms, 25 cycles) never latches."""
    cfg = vendor_config(tmp_path, "moteus")
    cycles = 250  # 0.5 s at 500 Hz
    rig = Rig(cfg, "realtime", cycles)
    mine = VendorAgentPort(rig.settings, "joint1", 0, cfg.control_period_s, rig.ps.links[0],
                           rig.ps.capabilities[0])
    seen: list[int] = []

    def answer(payload) -> None:
        st = StateMsg.decode(payload)
        seen.append(st.cycle)
        if len(seen) != 5:
            mine.send_command(CommandMsg(st.cycle, rig.ps.modes[0], 0.0))

    mine.on_state(answer)
    try:
        rig.start()
        assert mine.query_capabilities(5.0) is not None
        mine.announce_ready(rig.ps.modes[0], 2)
    finally:
        rig.close()
        mine.close()
    assert mine.requeries >= 1
    assert len(seen) > cycles // 2 and seen[-1] > cycles - 20, seen[-5:]
    assert [r[4][0] for r in rig.recorder.rows] == [0] * len(rig.recorder.rows)  # no latch


@pytest.mark.timeout(60)
def test_our_moteus_client_queries_again_when_its_query_goes_unanswered(tmp_path):
    """The exact frames on the bus: the ready's query goes unanswered (a lost reply); at the
    third run tick after it the client sends a query alone, the same bytes, and no more
    until three ticks later (no frame at the first two ticks: a query is open)."""
    import can

    from bus.can.moteus import codec as mt
    from bus.can.moteus import port as vendor_ports
    from bus.can.vendor_run import RUN_FRAME_ID, encode_run_frame

    cfg = vendor_config(tmp_path, "moteus")
    ps = Options(config=cfg.path).port_settings(cfg)
    channel = f"vendor{next(_channels)}"
    settings = CanSettings(interface="virtual", channel=channel, fd=True, data_bitrate=5e6,
                           allow_overload=True)
    plant = can.Bus(interface="virtual", channel=channel)
    client = VendorAgentPort(settings, "joint1", 0, cfg.control_period_s, ps.links[0],
                             ps.capabilities[0])
    node = ps.links[0].node(0)
    try:
        client.announce_ready(ps.modes[0], 1)

        def frames_after_tick(c: int) -> list[tuple[int, bytes]]:
            arb, data = encode_run_frame(c)
            plant.send(can.Message(arbitration_id=arb, data=data, is_extended_id=True))
            got = []
            while (m := plant.recv(0.2)) is not None:
                got.append((m.arbitration_id, bytes(m.data)))
            return got

        query = (mt.command_id(node), mt.query_only())
        assert plant.recv(1.0) is not None  # the ready's query
        sent = [frames_after_tick(c) for c in range(8)]
        assert sent == [[], [], [], [query], [], [], [query], []]
        assert client.requeries == 2 and vendor_ports.QUERY_RETRY_TICKS == 3
        assert RUN_FRAME_ID not in {a for f in sent for a, _ in f}
    finally:
        client.close()
        plant.shutdown()
