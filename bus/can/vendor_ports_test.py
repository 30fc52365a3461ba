"""Unit tests of the vendor ports (``bus/can/vendor_ports.py``) and of each protocol's port
logic (``bus/can/odrive/port.py``, ``bus/can/moteus/port.py``), in one process, no Zenoh:

- the logic objects sans-IO (frames in, actions and frames out);
- the live ports over python-can's ``virtual`` bus, with a bare ``virtual`` bus in the test
  standing in for the other side (the drives of the plant, or an agent's drive): the exact
  frames each port sends, every drop counted by reason, the right joint for each node, the
  handler called once per command and per state.

The multi-process runs are ``tests/vendor_clients_test.py`` / ``tests/vendor_run_test.py``.
"""

from __future__ import annotations

import itertools
import math
import struct
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import can
import pytest
from can.bus import CanProtocol

from bus.can.drive_link import DriveLink
from bus.can.errors import CanFrameError
from bus.can.moteus import codec as mt
from bus.can.moteus.port import QUERY_RETRY_TICKS, MoteusClient, MoteusDrives
from bus.can.odrive import codec as od
from bus.can.odrive.port import OdriveClient, OdriveDrives
from bus.can.settings import CanSettings
from bus.can.vendor_ports import VendorAgentPort, VendorPlantPort
from bus.can.vendor_run import (
    RUN_FRAME_ID,
    RUN_STOP_COMPLETE,
    RUN_STOP_ERROR,
    RUN_TICK,
    decode_run_frame,
    encode_run_frame,
)
from bus.errors import BusConfigError, BusError
from contract.messages import CommandMsg, ControlMsg, DriveCapabilities, ReadyMsg, StateMsg
from contract.vocabulary import FAULT_WATCHDOG

PERIOD_S = 0.002
DEADLINE_S = 5.0
TURN = 2.0 * math.pi
_channels = itertools.count()


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def caps(joint: str, kind: str = "torque") -> DriveCapabilities:
    return DriveCapabilities(joint=joint, kind=kind, has_current_servo=True,
                             torque_constant_known=True, torque_constant=0.5,
                             command_unit={"torque": "N m", "current": "A", "voltage": "V"}[kind],
                             max_command=10.0, watchdog_s=0.05, current_bandwidth_hz=None)


def state(cycle: int, q: float = 0.25, qdot: float = -1.5, current: float | None = 0.75,
          fault: int = 0) -> StateMsg:
    return StateMsg(cycle, cycle * PERIOD_S, q, qdot, current, fault, None)


def wait_until(predicate: Callable[[], Any], what: str) -> None:
    deadline = time.monotonic() + DEADLINE_S
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.002)


def drain(bus: can.BusABC, quiet_s: float = 0.05) -> list[can.Message]:
    """Every frame ``bus`` gets until it has been quiet for ``quiet_s``."""
    out = []
    while (m := bus.recv(quiet_s)) is not None:
        out.append(m)
    return out


def ids(frames: list[can.Message]) -> list[int]:
    return [m.arbitration_id for m in frames]


def std(arb: int, data: bytes = b"", remote: bool = False) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False,
                       is_remote_frame=remote, dlc=8 if remote else len(data), check=False)


def ext(arb: int, data: bytes, fd: bool = False) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=True, is_fd=fd,
                       check=False)


@pytest.fixture
def rig() -> Iterator[Callable[..., Any]]:
    """``rig(fd)`` -> (settings, a bare virtual bus on the same channel); all closed at the end."""
    opened: list[Any] = []

    def make(fd: bool = False) -> tuple[CanSettings, can.BusABC]:
        channel = f"vendor-unit-{next(_channels)}"
        s = CanSettings(interface="virtual", channel=channel, fd=fd,
                        data_bitrate=5e6 if fd else None, allow_overload=True)
        peer = can.Bus(interface="virtual", channel=channel,
                       protocol=CanProtocol.CAN_FD if fd else CanProtocol.CAN_20)
        opened.append(peer)
        return s, peer

    def add(port: Any) -> Any:
        opened.append(port)
        return port

    make.add = add  # type: ignore[attr-defined]
    yield make
    for p in reversed(opened):
        if isinstance(p, can.BusABC):
            p.shutdown()
        else:
            p.close()


# ----------------------------------------------------------------------------- sans-IO logic


def test_odrive_drives_map_each_node_to_its_joint_and_count_answers():
    drives = OdriveDrives([3, 7], [0.5, 0.5], PERIOD_S)
    assert drives.on_message(std(*od.encode_set_controller_mode(7)), False) == []
    assert drives.on_message(std(*od.encode_set_axis_state(7, od.CLOSED_LOOP_CONTROL)),
                             False) == [("ready", 1, None)]
    [(kind, k, frame)] = drives.on_message(std(od.arbitration_id(3, od.GET_VERSION),
                                               remote=True), False)
    assert (kind, k, frame) == ("answer", 0, od.encode_version(3))
    assert drives.on_message(std(*od.encode_set_input_torque(7, 0.5)), True) == [
        ("command", 1, 0.5)]  # armed, torque control: the torque is applied
    with pytest.raises(CanFrameError) as e:
        drives.on_message(std(*od.encode_set_input_torque(5, 0.5)), True)
    assert e.value.reason == "wrong_node"
    with pytest.raises(CanFrameError) as e:
        drives.on_message(ext(od.arbitration_id(3, od.SET_INPUT_TORQUE), b"\0" * 8), True)
    assert e.value.reason == "unknown_id"


def test_odrive_drives_send_a_heartbeat_on_a_change_and_every_100_ms():
    drives = OdriveDrives([3], [0.5], PERIOD_S)
    assert drives.hb_every == 50
    hb, iq, enc = (od.arbitration_id(3, c) for c in (od.HEARTBEAT, od.GET_IQ,
                                                     od.GET_ENCODER_ESTIMATES))
    sent = [[a for a, _ in drives.state(0, state(c), 0.75)] for c in range(1, 52)]
    assert sent[0] == [hb, iq, enc]  # the first: a change from nothing
    assert sent[1:48] == [[iq, enc]] * 47
    assert sent[49] == [hb, iq, enc]  # cycle 50: the period
    watchdog = drives.state(0, state(52, fault=FAULT_WATCHDOG), 0.75)
    assert [a for a, _ in watchdog] == [hb, iq, enc]
    assert od.decode(*watchdog[0]).values["Axis_Error"] == od.ERROR_WATCHDOG_TIMER_EXPIRED
    _, data = drives.state(0, state(53, q=TURN, qdot=-TURN), 0.75)[-1]
    assert struct.unpack("<ff", data) == (1.0, -1.0)  # turns on the wire


def test_odrive_client_reads_its_axis_and_refuses_other_modes():
    client = OdriveClient(4)
    assert client.on_message(std(*od.encode_version(4))).alive
    assert client.on_message(std(*od.encode_iq(4, 0.0, 1.25))).state is None
    hb = client.on_message(std(*od.encode_heartbeat(4, od.ERROR_WATCHDOG_TIMER_EXPIRED,
                                                     od.IDLE)))
    assert hb.alive and client.fault == FAULT_WATCHDOG
    reading = client.on_message(std(*od.encode_encoder_estimates(4, 0.5, -0.25)))
    assert reading.state == (0.5 * TURN, -0.25 * TURN, 1.25, FAULT_WATCHDOG)
    client.on_tick(2)
    assert client.iq is None  # this cycle's Get_Iq is still to come
    with pytest.raises(CanFrameError) as e:
        client.on_message(std(*od.encode_encoder_estimates(5, 0.5, -0.25)))
    assert e.value.reason == "wrong_node"
    with pytest.raises(CanFrameError) as e:
        client.on_message(std(*od.encode_set_input_torque(4, 0.5)))
    assert e.value.reason == "wrong_kind"
    with pytest.raises(CanFrameError) as e:
        client.command("current", 1.0, 3)
    assert e.value.reason == "wrong_mode"
    assert client.command("torque", 0.5, 3) == [od.encode_set_input_torque(4, 0.5)]
    assert client.capabilities_request() == (od.arbitration_id(4, od.GET_VERSION), b"", False,
                                             False, True)


def test_moteus_drives_reply_once_per_published_state():
    drives = MoteusDrives([2, 9], [0.5, 0.5])
    query = ext(mt.command_id(9), mt.query_only(), fd=True)
    assert drives.on_message(query, False) == [("ready", 1, None)]  # before the first state
    assert drives.pending == [None, mt.AGENT_QUERY]
    [reply] = drives.state(1, state(0), 0.75)  # the waiting query is answered now
    assert reply[0] == mt.command_id(mt.HOST_ID, 9, reply=False) and reply[2:] == (True, True)
    q, qdot, i, fault = mt.decode_state(mt.parse(reply[1]).replies)
    assert (q, qdot, i, fault) == pytest.approx((0.25, -1.5, 0.75, 0))
    assert drives.state(1, state(0), 0.75) == []  # one reply per query
    command = ext(mt.command_id(9), mt.position_torque(1.5), fd=True)
    assert drives.on_message(command, True) == [("command", 1, ("torque", 1.5))]  # pending
    assert drives.pending[1] is not None and drives.state(0, state(1), 0.0) == []  # joint 0
    [(kind, k, frame)] = drives.on_message(ext(mt.command_id(2), mt.query_only(), fd=True),
                                           True)
    assert (kind, k) == ("send", 0)  # joint 0's state 1 was not replied to yet
    assert [f[0] for f in drives.state(1, state(1), 0.0)] == [
        mt.command_id(mt.HOST_ID, 9, reply=False)]
    identity = ext(mt.command_id(2), mt.query_only(
        {mt.MODEL_NUMBER: mt.INT32, mt.FIRMWARE_VERSION: mt.INT32}), fd=True)
    [(kind, k, frame)] = drives.on_message(identity, True)
    assert (kind, k) == ("answer", 0)  # answered at once, counted as a request
    assert mt.parse(frame[1]).replies[mt.MODEL_NUMBER] == mt.MODEL
    for bad, reason in ((ext(mt.command_id(5), mt.query_only(), fd=True), "wrong_node"),
                        (ext(RUN_FRAME_ID, encode_run_frame(1)[1]), "unknown_id"),
                        (std(0x102, remote=True), "remote_frame")):
        with pytest.raises(CanFrameError) as e:
            drives.on_message(bad, True)
        assert e.value.reason == reason


def test_moteus_client_polls_when_no_query_is_open_or_it_went_unanswered():
    client = MoteusClient(2)
    poll = (mt.command_id(2), mt.query_only(), True, True)
    assert client.on_tick(0, first=True) == []  # no poll at the first tick
    assert client.on_tick(1) == [poll] and client.requeries == 1  # no query open
    assert [client.on_tick(c) for c in (2, 3)] == [[], []]  # open, sent at tick 1
    assert client.on_tick(1 + QUERY_RETRY_TICKS) == [poll] and client.requeries == 2
    reply = mt.MoteusServo(2, 0.5)
    reply.sample = mt.ServoSample(0.5, 1.0, 0.25, 0)
    got = client.on_message(ext(mt.command_id(0, 2, reply=False),
                                reply.reply(mt.AGENT_QUERY), fd=True))
    assert got.state == pytest.approx((0.5, 1.0, 0.25, 0), abs=1e-6)
    assert not client.query_open
    assert client.on_tick(5) == [poll]  # answered: the next tick polls (no command came)
    assert client.command("torque", 1.5, 6) == [(mt.command_id(2), mt.position_torque(1.5),
                                                 True, True)]
    assert client.on_tick(7) == [] and client.query_cycle == 6
    assert client.on_message(ext(mt.command_id(0, 2, reply=False),
                                 reply.reply({mt.MODEL_NUMBER: mt.INT32}), fd=True)).alive
    assert client.clear() == [(mt.command_id(2, reply=False), mt.stop(), True, True)]


# ----------------------------------------------------------------------------- live ports


def odrive_plant(rig: Any, peer_fd: bool = False) -> tuple[VendorPlantPort, can.BusABC, list]:
    s, peer = rig(peer_fd)
    plant = rig.add(VendorPlantPort(s, ["hip", "knee"], PERIOD_S, [caps("hip"), caps("knee")],
                                    [DriveLink("odrive", 3), DriveLink("odrive", 7)],
                                    ["torque", "torque"]))
    got: list[tuple[int, CommandMsg]] = []
    plant.on_command(lambda k, c: got.append((k, CommandMsg.decode(c))))
    return plant, peer, got


def test_odrive_plant_port_frames_events_commands_and_drops(rig):
    plant, peer, got = odrive_plant(rig)
    peer.send(std(*od.encode_set_controller_mode(7)))
    peer.send(std(*od.encode_set_axis_state(7, od.CLOSED_LOOP_CONTROL)))
    event = plant.recv(DEADLINE_S)
    assert event[:2] == ("ready", 1)
    assert ReadyMsg.decode(event[2]) == ReadyMsg("knee", "torque", 1)
    peer.send(std(*od.encode_set_input_torque(7, 0.5)))  # before the first state: dropped
    wait_until(lambda: plant.dropped["before_start"] == 1, "before_start")

    plant.publish_state(1, state(0))
    frames = drain(peer)
    assert ids(frames) == [RUN_FRAME_ID, od.arbitration_id(7, od.HEARTBEAT),
                           od.arbitration_id(7, od.GET_IQ),
                           od.arbitration_id(7, od.GET_ENCODER_ESTIMATES)]
    assert frames[0].is_extended_id and decode_run_frame(bytes(frames[0].data)) == (0, RUN_TICK)
    assert struct.unpack("<ff", frames[3].data) == (f32(0.25 / TURN), f32(-1.5 / TURN))
    plant.publish_state(0, state(0))  # same cycle: no second tick
    assert ids(drain(peer))[0] == od.arbitration_id(3, od.HEARTBEAT)

    peer.send(std(*od.encode_set_input_torque(7, 0.5)))
    wait_until(lambda: got, "the command")
    assert got == [(1, CommandMsg(0, "torque", 0.5))]
    assert plant.commands_accepted == 1 and plant.commands_by_joint == [0, 1]

    peer.send(std(od.arbitration_id(3, od.GET_VERSION), remote=True))
    [answer] = drain(peer)
    assert (answer.arbitration_id, bytes(answer.data)) == od.encode_version(3)
    assert plant.requests_answered == 1

    peer.send(std(*od.encode_set_input_torque(5, 0.5)))  # no such node
    peer.send(can.Message(arbitration_id=0, is_error_frame=True, check=False))
    peer.send(std(od.arbitration_id(3, 0x1F), b"\0" * 8))  # not in the profile
    wait_until(lambda: plant.frames_received == 8, "every frame")
    assert plant.counters() == {
        "sent": 8, "received": 8, "accepted": 5,
        "dropped": {"before_start": 1, "error_frame": 1, "unknown_id": 1, "wrong_node": 1}}
    # (before_start is counted in dropped, yet the frame was read: it counts as accepted)
    extra = plant.metrics_extra()["can"]
    assert extra["protocol"] == "odrive" and extra["cycles"] == 1
    assert extra["frames_per_cycle_measured"] == 8 + 1 - 1
    assert extra["commands_by_joint"] == {"hip": 0, "knee": 1}

    plant.send_control("stop", "run complete")
    [stop] = drain(peer)
    assert decode_run_frame(bytes(stop.data)) == (0, RUN_STOP_COMPLETE)
    plant.send_control("stop", "the plant diverged")
    assert decode_run_frame(bytes(drain(peer)[0].data)) == (0, RUN_STOP_ERROR)
    with pytest.raises(BusError, match="joint knee does not fit the float32 frames"):
        plant.publish_state(1, state(1, q=1e40))


def test_odrive_plant_port_clears_and_drops_a_handler_bug(rig, capsys):
    plant, peer, got = odrive_plant(rig)
    peer.send(std(*od.encode_clear_errors(3)))
    assert plant.recv(DEADLINE_S)[:2] == ("clear_fault", 0)
    plant.on_command(lambda k, c: 1 / 0)
    plant.publish_state(0, state(4))
    drain(peer)
    peer.send(std(*od.encode_set_input_torque(3, 0.5)))
    wait_until(lambda: plant.dropped["handler_error"] == 1, "a handler error")
    plant.publish_state(0, state(5))  # (one command per node and run tick in lockstep)
    drain(peer)
    peer.send(std(*od.encode_set_input_torque(3, 0.25)))
    wait_until(lambda: plant.dropped["handler_error"] == 2, "two handler errors")
    assert capsys.readouterr().err.count("frame handler failed: ZeroDivisionError") == 1


def test_moteus_plant_port_replies_to_the_query_of_each_state(rig):
    s, peer = rig(True)
    plant = rig.add(VendorPlantPort(s, ["hip"], PERIOD_S, [caps("hip")],
                                    [DriveLink("moteus", 2)], ["torque"]))
    got: list[tuple[int, CommandMsg]] = []
    plant.on_command(lambda k, c: got.append((k, CommandMsg.decode(c))))
    peer.send(ext(mt.command_id(2), mt.query_only(), fd=True))
    assert plant.recv(DEADLINE_S)[:2] == ("ready", 0)
    assert drain(peer) == []  # no state yet: the query waits
    plant.publish_state(0, state(0))
    tick, reply = drain(peer)
    assert tick.arbitration_id == RUN_FRAME_ID and not tick.is_fd
    assert reply.arbitration_id == mt.command_id(mt.HOST_ID, 2, reply=False)
    assert reply.is_fd and reply.is_extended_id and reply.bitrate_switch
    assert mt.decode_state(mt.parse(bytes(reply.data)).replies) == pytest.approx(
        (0.25, -1.5, 0.75, 0), abs=1e-6)
    peer.send(ext(mt.command_id(2), mt.position_torque(1.5), fd=True))
    wait_until(lambda: got, "the command")
    assert got == [(0, CommandMsg(0, "torque", 1.5))]
    assert drain(peer) == []  # state 0 was replied to: the reply waits for state 1
    plant.publish_state(0, state(1))
    assert ids(drain(peer)) == [RUN_FRAME_ID, mt.command_id(mt.HOST_ID, 2, reply=False)]
    assert plant.requests_answered == 0 and plant.counters()["dropped"] == {}


def odrive_agent(rig: Any) -> tuple[VendorAgentPort, can.BusABC, list[StateMsg]]:
    s, peer = rig(False)
    agent = rig.add(VendorAgentPort(s, "knee", 1, PERIOD_S, DriveLink("odrive", 4),
                                    caps("knee")))
    states: list[StateMsg] = []
    agent.on_state(lambda p: states.append(StateMsg.decode(p)))
    return agent, peer, states


def test_odrive_agent_port_queries_arms_delivers_and_commands(rig):
    agent, peer, states = odrive_agent(rig)
    answer = threading.Thread(target=lambda: (peer.recv(DEADLINE_S),
                                              peer.send(std(*od.encode_version(4)))))
    answer.start()
    assert agent.query_capabilities(DEADLINE_S) == caps("knee")
    answer.join()
    drain(peer)
    agent.announce_ready("torque", 99)
    assert [(m.arbitration_id, bytes(m.data)) for m in drain(peer)] == [
        od.encode_set_controller_mode(4), od.encode_set_axis_state(4, od.CLOSED_LOOP_CONTROL)]
    with pytest.raises(BusConfigError, match="current mode refused"):
        agent.announce_ready("current", 99)

    peer.send(ext(*encode_run_frame(10)))
    event = agent.recv(DEADLINE_S)
    assert event[0] == "control" and ControlMsg.decode(event[1]) == ControlMsg("start")
    peer.send(std(*od.encode_iq(4, 0.0, 1.25)))
    peer.send(std(*od.encode_encoder_estimates(4, 0.5, -0.25)))
    wait_until(lambda: states, "the state")
    assert states == [StateMsg(10, 10 * PERIOD_S, 0.5 * TURN, -0.25 * TURN, 1.25, 0, None)]
    peer.send(std(*od.encode_encoder_estimates(4, 0.5, -0.25)))  # a second in cycle 10
    peer.send(std(*od.encode_encoder_estimates(5, 0.5, -0.25)))  # filtered out: node 5
    peer.send(ext(*encode_run_frame(10)))  # the same tick again
    wait_until(lambda: agent.frames_received == 6, "the frames")
    assert agent.dropped == {"duplicate": 2}

    agent.send_command(CommandMsg(10, "torque", 0.25))
    agent.send_command(CommandMsg(10, "current", 0.25))
    agent.send_command(CommandMsg(10, "torque", 1e39))  # beyond float32: its float32 extreme
    assert [(m.arbitration_id, bytes(m.data)) for m in drain(peer)] == [
        od.encode_set_input_torque(4, 0.25), od.encode_set_input_torque(4, 3.4028234663852886e38)]
    assert agent.dropped == {"duplicate": 2, "wrong_mode": 1}
    assert agent.commands_cut == 1
    peer.send(std(*od.encode_heartbeat(4, od.ERROR_WATCHDOG_TIMER_EXPIRED, od.IDLE)))
    peer.send(ext(*encode_run_frame(11)))
    peer.send(std(*od.encode_encoder_estimates(4, 0.0, 0.0)))
    wait_until(lambda: len(states) == 2, "the second state")
    assert states[1] == StateMsg(11, 11 * PERIOD_S, 0.0, 0.0, None, FAULT_WATCHDOG, None)
    agent.clear_fault()
    assert [(m.arbitration_id, bytes(m.data)) for m in drain(peer)] == [
        od.encode_clear_errors(4), od.encode_set_axis_state(4, od.CLOSED_LOOP_CONTROL)]
    peer.send(ext(*encode_run_frame(11, RUN_STOP_ERROR)))
    assert ControlMsg.decode(agent.recv(DEADLINE_S)[1]) == ControlMsg(
        "stop", "the plant stopped with an error (see its log)")


def test_odrive_agent_port_without_a_handler_queues_states_and_refuses_early_ones(rig):
    agent, peer, _ = odrive_agent(rig)
    agent.on_state(None)
    peer.send(std(*od.encode_encoder_estimates(4, 0.5, -0.25)))  # before the first tick
    wait_until(lambda: agent.dropped["before_sync"] == 1, "before_sync")
    peer.send(ext(*encode_run_frame(3)))
    assert agent.recv(DEADLINE_S)[0] == "control"
    peer.send(std(*od.encode_encoder_estimates(4, 0.5, -0.25)))
    kind, st = agent.recv(DEADLINE_S)
    assert kind == "state" and StateMsg.decode(st).cycle == 3 and agent.states == 1
    assert agent.query_capabilities(0.05) is None  # the drive never answers


def test_moteus_agent_port_commands_with_its_query_and_polls(rig):
    s, peer = rig(True)
    agent = rig.add(VendorAgentPort(s, "hip", 0, PERIOD_S, DriveLink("moteus", 2),
                                    caps("hip")))
    states: list[StateMsg] = []
    agent.on_state(lambda p: states.append(StateMsg.decode(p)))
    agent.announce_ready("torque", 1)
    [ready] = drain(peer)
    assert (ready.arbitration_id, bytes(ready.data)) == (mt.command_id(2), mt.query_only())
    assert ready.is_fd and ready.bitrate_switch and ready.is_extended_id
    servo = mt.MoteusServo(2, 0.5)
    servo.sample = mt.ServoSample(0.5, 1.0, 0.25, 0)
    peer.send(ext(*encode_run_frame(0)))
    peer.send(ext(mt.command_id(0, 2, reply=False), servo.reply(mt.AGENT_QUERY), fd=True))
    wait_until(lambda: states, "the state")
    assert (states[0].cycle, states[0].q, states[0].current) == pytest.approx((0, 0.5, 0.25))
    agent.send_command(CommandMsg(0, "torque", 1.5))
    assert [(m.arbitration_id, bytes(m.data)) for m in drain(peer)] == [
        (mt.command_id(2), mt.position_torque(1.5))]
    peer.send(ext(*encode_run_frame(1)))  # the query is open: no poll
    assert drain(peer) == [] and agent.requeries == 0
    agent.clear_fault()
    assert [(m.arbitration_id, bytes(m.data)) for m in drain(peer)] == [
        (mt.command_id(2, reply=False), mt.stop())]
    for c in range(2, 2 + QUERY_RETRY_TICKS):
        peer.send(ext(*encode_run_frame(c)))
    assert ids(drain(peer)) == [mt.command_id(2)] and agent.requeries == 1


# ----------------------------------------------------------------------------- second senders


def test_odrive_axis_reports_a_state_change_during_the_run_and_applies_it():
    """Estop, IDLE, another control mode: before the run the old actions (a zero torque);
    during it the same change is applied and reported (``state_change``); the frames that
    keep the run's state (the same mode, re-arming) are no change."""
    ax = od.OdriveAxis(2, 0.5)
    f = {name: od.decode(*encoder(2)) for name, encoder in (
        ("torque_mode", od.encode_set_controller_mode),
        ("arm", lambda n: od.encode_set_axis_state(n, od.CLOSED_LOOP_CONTROL)),
        ("idle", lambda n: od.encode_set_axis_state(n, od.IDLE)),
        ("position", lambda n: od.encode_set_controller_mode(n, od.POSITION_CONTROL)),
        ("estop", od.encode_estop), ("clear", od.encode_clear_errors))}
    assert ax.on_frame(f["torque_mode"]) == [] and ax.on_frame(f["arm"]) == [("ready", None)]
    assert ax.on_frame(f["torque_mode"], running=True) == []  # a restarted agent's arming
    assert ax.on_frame(f["arm"], running=True) == [("ready", None)]
    assert ax.on_frame(f["idle"], running=True) == [("state_change", "Set_Axis_State(IDLE)")]
    assert not ax.armed and ax.on_frame(f["idle"], running=True) == [("command", 0.0)]
    ax.on_frame(f["arm"], running=True)
    assert ax.on_frame(f["position"], running=True) == [
        ("state_change", "Set_Controller_Mode(POSITION_CONTROL, PASSTHROUGH)")]
    assert ax.applied_torque() == 0.0  # limp, as an ODrive in position mode with no setpoint
    ax.on_frame(f["torque_mode"])
    assert ax.on_frame(f["estop"], running=True) == [("state_change", "Estop")]
    assert not ax.armed and ax.on_frame(f["estop"]) == [("command", 0.0)]
    assert ax.on_frame(f["clear"], running=True) == [("clear", None)]


def test_moteus_stop_of_a_servo_without_fault_during_the_run_is_a_state_change():
    s = mt.MoteusServo(2, 0.5)
    stop = mt.parse(mt.stop()).writes
    assert s.on_writes(stop) == [("clear", None), ("command", (None, 0.0))]  # before the run
    assert s.on_writes(stop, running=True) == [("state_change", "stop (mode 0)")]
    s.sample = mt.ServoSample(0.0, 0.0, 0.0, FAULT_WATCHDOG)  # a latched timeout: the clear
    assert s.on_writes(stop, running=True) == [("clear", None), ("command", (None, 0.0))]


def test_odrive_plant_port_ends_the_run_on_a_state_change_and_flags_second_senders(rig):
    """During the run (after the first tick): an Estop of node 7 is a ``drive_fault`` event
    (the plant ends the run ``faulted``) and a record in ``drive_faults``; a second
    Set_Input_Torque of a node in one run tick (ODrive frames carry no cycle: the count per
    tick is what can be checked) and a run frame this plant did not send are
    ``bus_conflict`` records, dropped."""
    plant, peer, got = odrive_plant(rig)
    peer.send(std(*od.encode_set_controller_mode(7)))
    peer.send(std(*od.encode_set_axis_state(7, od.CLOSED_LOOP_CONTROL)))
    assert plant.recv(DEADLINE_S)[:2] == ("ready", 1)
    plant.publish_state(1, state(3))
    drain(peer)
    peer.send(std(*od.encode_set_input_torque(7, 0.5)))
    peer.send(std(*od.encode_set_input_torque(7, 0.25)))  # a replay, or a forger's
    peer.send(ext(*encode_run_frame(3 + 500)))  # a forged run tick
    wait_until(lambda: plant.frames_received == 5, "the frames")
    assert [(k, m.value) for k, m in got] == [(1, 0.5)]
    assert plant.dropped == {"bus_conflict": 1, "wrong_kind": 1}
    assert plant.conflicts == [
        {"node": 7, "joint": "knee", "cycle": 3, "what": "second command of node 7 in run tick 3"},
        {"node": 0, "joint": None, "cycle": 3, "what": "a run frame that this plant did not send"}]
    plant.publish_state(1, state(4))
    drain(peer)
    peer.send(std(*od.encode_set_input_torque(7, 0.125)))  # the next tick's: the first
    peer.send(std(*od.encode_estop(7)))
    event = plant.recv(DEADLINE_S)
    assert event == ("drive_fault", 1, b"Estop (node 7) during the run")
    assert plant.drive_faults == [{"node": 7, "joint": "knee", "cycle": 4,
                                   "what": "Estop (node 7) during the run"}]
    extra = plant.metrics_extra()["can"]
    assert extra["drive_faults"] == plant.drive_faults and len(extra["bus_conflicts"]) == 2
    assert [(k, m.value) for k, m in got] == [(1, 0.5), (1, 0.125)]


def test_odrive_agent_port_ignores_a_forged_tick_far_ahead(rig):
    agent, peer, states = odrive_agent(rig)
    agent.now = lambda: 0.0
    for frame in (encode_run_frame(10), encode_run_frame(510), encode_run_frame(11)):
        peer.send(ext(*frame))
        peer.send(std(*od.encode_encoder_estimates(4, 0.5, -0.25)))
    wait_until(lambda: len(states) == 2, "the two states")
    assert [s.cycle for s in states] == [10, 11]
    assert agent.dropped == {"cycle_jump": 1, "duplicate": 1}  # (510's state: no open cycle)
