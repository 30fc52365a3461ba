"""Tests of the ``zenoh_can`` python-can interface: in process, between processes, and
through python-can's own ``can.logger`` / ``can.player``.

Every process a test starts has a deadline and is killed by its PID in a ``finally``;
every endpoint is ``tcp/127.0.0.1:<free port>`` and multicast scouting is off.
"""

from __future__ import annotations

import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import can
import pytest

from bus.can.apac import codec as cc
from bus.can.interfaces.zenoh_can import ENV_ENDPOINT, ZenohCanBus, decode_wire, encode_wire
from contract.vocabulary import FAULT_WATCHDOG

REPO = Path(__file__).resolve().parents[3]
DEADLINE_S = 15.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def to_message(encoded: tuple[int, bytes], fd: bool = False) -> can.Message:
    arb, data = encoded
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False, is_fd=fd,
                       bitrate_switch=fd)


def child_env(tmp_path: Path, **extra: str) -> dict[str, str]:
    """Environment for a child: the repo importable, the plugin registered, no stray endpoint.

    When the project is installed (``pip install -e .``) the entry point already exists;
    otherwise a minimal ``*.dist-info`` declaring it is put on ``PYTHONPATH``.
    """
    env = {k: v for k, v in os.environ.items() if k != ENV_ENDPOINT}
    paths = [str(REPO)]
    if "zenoh_can" not in can.interfaces.BACKENDS:
        info = tmp_path / "shim" / "apac_bus_test_shim-0.dist-info"
        info.mkdir(parents=True, exist_ok=True)
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: apac-bus-test-shim\n"
                                       "Version: 0\n")
        (info / "entry_points.txt").write_text(
            "[can.interface]\nzenoh_can = bus.can.interfaces.zenoh_can:ZenohCanBus\n")
        paths.append(str(tmp_path / "shim"))
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


def _default_sigint() -> None:
    """SIGINT at its default action in a child (``tests/conftest.py``'s ``default_sigint``):
    the logger stops on SIGINT even when the suite was started with SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class Child:
    """A started process with a line reader on stdout (stderr kept for failure messages)."""

    def __init__(self, cmd: list[str], env: dict[str, str], cwd: Path) -> None:
        self.proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True,
                                     preexec_fn=_default_sigint)
        self.lines: queue.Queue[str] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_line(self, prefix: str, timeout: float = DEADLINE_S) -> str:
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no line {prefix!r} from pid {self.proc.pid} "
                             f"(rc={self.proc.poll()}): {self.stderr()}")

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        return self.proc.stderr.read()[-2000:]

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(timeout=5)


@contextmanager
def started(cmd: list[str], env: dict[str, str], cwd: Path):
    child = Child(cmd, env, cwd)
    try:
        yield child
    finally:
        child.kill()


# ----------------------------------------------------------------------------- pure wire


@pytest.mark.parametrize("msg", [
    can.Message(arbitration_id=0x04E, data=b"\x00\x00\xc0?\x07\x00\x00\x00",
                is_extended_id=False),
    can.Message(arbitration_id=0x030, data=bytes(range(20)), is_extended_id=False, is_fd=True,
                bitrate_switch=True, error_state_indicator=True),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"", is_extended_id=True),
    can.Message(arbitration_id=0x021, is_remote_frame=True, dlc=8, is_extended_id=False),
    can.Message(arbitration_id=0, is_error_frame=True, data=b"\x01\x02", is_extended_id=False),
])
def test_wire_round_trip(msg):
    back, sender = decode_wire(encode_wire(msg, 12.5, 99), channel="c")
    assert sender == 99 and back.timestamp == 12.5 and back.channel == "c" and back.is_rx
    assert back.equals(msg, timestamp_delta=None, check_channel=False, check_direction=False)


def test_wire_rejects_garbage():
    good = encode_wire(can.Message(arbitration_id=1, data=b"\x01", is_extended_id=False), 0, 1)
    for bad in (b"", good[:10], bytes([2]) + good[1:], good + b"\x00"):
        with pytest.raises(ValueError):
            decode_wire(bad)


# ----------------------------------------------------------------------------- in process


def test_two_buses_in_one_process():
    ep = endpoint()
    a = ZenohCanBus("inproc", endpoint=ep)
    assert not a.wait_for_receivers(0.05)  # alone on the bus
    b = ZenohCanBus("inproc", endpoint=ep, fd=True, receive_own_messages=True)
    other = ZenohCanBus("other", endpoint=ep, wait_for_receivers_s=0)
    try:
        assert (a.role, b.role) == ("listening", "connected")
        assert b.wait_for_receivers(5) and a.wait_for_receivers(5)
        a.send(to_message(cc.encode_command(2, "torque", 1.5, 7)))
        got = b.recv(2)
        assert got is not None and got.is_rx and got.channel == "inproc"
        assert cc.decode_frame(got.arbitration_id, got.data) == cc.CommandFrame(
            2, "torque", 1.5, 7)
        assert a.recv(0.2) is None  # no echo of own frames by default
        assert other.recv(0.05) is None  # another channel sees nothing

        b.send(to_message(cc.encode_state_fd(1, 0.5, 0.0, 0.0, 3), fd=True))
        own = b.recv(2)
        assert own is not None and not own.is_rx and own.is_fd  # receive_own_messages
        deadline = time.monotonic() + 2
        while a.rx_dropped["fd_on_classical"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert a.recv(0.05) is None and a.rx_dropped["fd_on_classical"] == 1
        with pytest.raises(can.CanOperationError):
            a.send(to_message(cc.encode_state_fd(1, 0.5, 0.0, 0.0, 3), fd=True))

        a.set_filters([{"can_id": 0x000, "can_mask": 0x7FF}])  # SYNC only
        b.send(to_message(cc.encode_clear_errors(1)))
        b.send(to_message(cc.encode_sync(9)))
        got = a.recv(2)
        assert got is not None and cc.decode_frame(got.arbitration_id, got.data).cycle == 9
    finally:
        for bus in (a, b, other):
            bus.shutdown()
    a.shutdown()  # idempotent
    with pytest.raises(can.CanOperationError):
        a.send(to_message(cc.encode_sync(1)))


def test_can_bus_factory_and_env_endpoint(monkeypatch):
    if "zenoh_can" not in can.interfaces.BACKENDS:
        pytest.skip("entry point not registered: pip install -e . first")
    ep = endpoint()
    monkeypatch.setenv(ENV_ENDPOINT, ep)
    with can.Bus(interface="zenoh_can", channel="factory") as a, \
            can.Bus(interface="zenoh_can", channel="factory", bitrate=1_000_000) as b:
        assert isinstance(a, ZenohCanBus) and a.endpoint == ep and b.role == "connected"
        b.send(to_message(cc.encode_sync(5)))
        got = a.recv(2)
        assert got is not None and got.data == cc.encode_sync(5)[1]


def test_unreachable_endpoint_is_a_one_line_error():
    # a port that is listened on by a non-Zenoh socket: listen fails, connect fails
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        with pytest.raises(can.CanInitializationError) as info:
            ZenohCanBus("x", endpoint=f"tcp/127.0.0.1:{port}", connect_timeout_s=0.3)
    assert "\n" not in str(info.value) and str(port) in str(info.value)
    with pytest.raises(can.CanInitializationError):
        ZenohCanBus("no/slashes", endpoint=endpoint())


# ----------------------------------------------------------------------------- two processes

DRIVE_CHILD = """
import sys
import can
from bus.can.apac import codec as cc
from bus.can.interfaces.zenoh_can import ZenohCanBus

bus = ZenohCanBus("robot", endpoint=sys.argv[1], fd=True)
print("ready", bus.role, flush=True)
commands = 0
try:
    while True:
        msg = bus.recv(5.0)
        if msg is None:
            break
        frame = cc.decode_frame(msg.arbitration_id, msg.data, msg.is_fd)
        if isinstance(frame, cc.SyncFrame):
            k = frame.cycle
            arb, data = cc.encode_state_fd(1, 0.5 * k, -1.0 * k, 0.25, k)
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=False,
                                 is_fd=True, bitrate_switch=True))
        elif isinstance(frame, cc.CommandFrame):
            commands += 1
        elif isinstance(frame, cc.ClearErrorsFrame):
            break
finally:
    print("commands", commands, flush=True)
    bus.shutdown()
"""


def receive(msg: can.Message, node: int, cycle: int) -> cc.Frame:
    """What a receiver does with a frame: decode, then check node and cycle."""
    return cc.check_frame(cc.decode_frame(msg.arbitration_id, msg.data, msg.is_fd), node, cycle)


@pytest.mark.system
def test_two_processes_exchange_frames(tmp_path):
    ep = endpoint()
    cycles = 200
    bus = ZenohCanBus("robot", endpoint=ep, fd=True)
    try:
        cmd = [sys.executable, "-c", DRIVE_CHILD, ep]
        with started(cmd, child_env(tmp_path), tmp_path) as child:
            assert child.wait_line("ready") == "ready connected"
            assert bus.wait_for_receivers(DEADLINE_S)
            accepted = 0
            rtt = []
            for k in range(cycles):
                t0 = time.perf_counter()
                bus.send(to_message(cc.encode_sync(k)))
                msg = bus.recv(5.0)
                rtt.append(time.perf_counter() - t0)
                assert msg is not None, f"no state for cycle {k}: {child.stderr()}"
                state = receive(msg, 1, k)  # raises CanFrameError on a frame to drop
                accepted += 1
                assert state == cc.StateFrame(1, 0.5 * k, -1.0 * k, 0.25, k, 0)
                bus.send(to_message(cc.encode_command_fd(1, "torque", 0.1 * k, k), fd=True))
            bus.send(to_message(cc.encode_clear_errors(1)))
            assert child.wait_line("commands") == f"commands {cycles}"
            assert child.proc.wait(timeout=DEADLINE_S) == 0
            assert accepted == cycles
    finally:
        bus.shutdown()
    rtt.sort()
    print(f"SYNC -> State_FD round trip between two processes: median "
          f"{rtt[len(rtt) // 2] * 1e6:.0f} us, p90 {rtt[int(0.9 * len(rtt))] * 1e6:.0f} us, "
          f"max {rtt[-1] * 1e6:.0f} us")


# ----------------------------------------------------------------------------- python-can tools


@pytest.mark.system
def test_can_logger_captures_frames_decodable_with_the_dbc(tmp_path):
    ep = endpoint()
    log = tmp_path / "capture.log"
    bus = ZenohCanBus("logged", endpoint=ep, fd=True)
    sent = [
        (cc.encode_sync(1), False),
        (cc.encode_command(2, "torque", 1.5, 1), False),
        (cc.encode_encoder_estimates(3, 0.25, -0.5), False),
        (cc.encode_heartbeat(4, FAULT_WATCHDOG, "idle", "voltage"), False),
        (cc.encode_state_fd(1, 1.0, 2.0, 0.5, 1), True),
    ]
    try:
        cmd = [sys.executable, "-m", "can.logger", "-i", "zenoh_can", "-c", "logged", "--fd",
               "-f", str(log), "--bus-kwargs", f"endpoint={ep}"]
        with started(cmd, child_env(tmp_path), tmp_path) as logger:
            assert "zenoh_can channel logged (connected" in logger.wait_line("Connected to")
            assert bus.wait_for_receivers(DEADLINE_S)
            for encoded, fd in sent:
                bus.send(to_message(encoded, fd))
            time.sleep(0.3)
            os.kill(logger.proc.pid, signal.SIGINT)  # python-can's logger stops on Ctrl-C
            assert logger.proc.wait(timeout=DEADLINE_S) == 0, logger.stderr()
    finally:
        bus.shutdown()

    frames = list(can.LogReader(str(log)))
    assert [(m.arbitration_id, bytes(m.data), m.is_fd) for m in frames] == [
        (arb, data, fd) for (arb, data), fd in sent]
    db = cc.database()
    decoded = [db.decode_message(m.arbitration_id, m.data) for m in frames]
    assert decoded[0] == {"Cycle": 1}
    assert decoded[1] == {"Input_Torque": 1.5, "Cycle": 1}
    assert decoded[2] == {"Pos_Estimate": 0.25, "Vel_Estimate": -0.5}
    assert decoded[3]["Fault_Watchdog"] == 1 and decoded[3]["Drive_Kind"] == "VOLTAGE"
    assert db.get_message_by_frame_id(frames[4].arbitration_id).name == "Node1_State_FD"
    assert decoded[4]["Pos_Estimate"] == 1.0 and decoded[4]["Cycle"] == 1


@pytest.mark.system
def test_can_player_replays_through_the_env_endpoint(tmp_path):
    ep = endpoint()
    log = tmp_path / "replay.log"
    frames = [to_message(cc.encode_sync(k)) for k in range(5)]
    frames.append(to_message(cc.encode_command_fd(3, "voltage", -2.0, 4), fd=True))
    with can.CanutilsLogWriter(str(log), channel="replay") as writer:
        for k, msg in enumerate(frames):
            msg.timestamp = 100.0 + 0.001 * k
            writer.on_message_received(msg)
    bus = ZenohCanBus("replay", endpoint=ep, fd=True)
    try:
        cmd = [sys.executable, "-m", "can.player", "-i", "zenoh_can", "-c", "replay", "--fd",
               str(log)]
        env = child_env(tmp_path, **{ENV_ENDPOINT: ep})
        with started(cmd, env, tmp_path) as player:
            got = []
            while len(got) < len(frames):
                msg = bus.recv(DEADLINE_S)
                assert msg is not None, player.stderr()
                got.append(msg)
            assert player.proc.wait(timeout=DEADLINE_S) == 0, player.stderr()
    finally:
        bus.shutdown()
    assert [(m.arbitration_id, bytes(m.data), m.is_fd) for m in got] == [
        (m.arbitration_id, bytes(m.data), m.is_fd) for m in frames]
    assert cc.decode_frame(got[-1].arbitration_id, got[-1].data, True) == cc.CommandFrame(
        3, "voltage", -2.0, 4, fd=True)


# ----------------------------------------------------------------------------- socketcan


def _has_vcan0() -> bool:
    ip = shutil.which("ip")
    if ip is None:
        return False
    done = subprocess.run([ip, "link", "show", "vcan0"], capture_output=True, timeout=5)
    return done.returncode == 0


@pytest.mark.skipif(not _has_vcan0(), reason="kernel has no vcan module")
def test_socketcan_vcan0_carries_codec_frames():
    with can.Bus(interface="socketcan", channel="vcan0", fd=True) as a, \
            can.Bus(interface="socketcan", channel="vcan0", fd=True) as b:
        a.send(to_message(cc.encode_command(2, "torque", 1.5, 7)))
        a.send(to_message(cc.encode_state_fd(1, 1.0, 2.0, 0.5, 1), fd=True))
        first, second = b.recv(2), b.recv(2)
        assert cc.decode_frame(first.arbitration_id, first.data).value == 1.5
        assert cc.decode_frame(second.arbitration_id, second.data, second.is_fd).cycle == 1


NEVER_SHUT_DOWN = """
import can
ep = {ep!r}
listener = can.Bus(interface="zenoh_can", channel="left-open", endpoint=ep)
talker = can.Bus(interface="zenoh_can", channel="left-open", endpoint=ep)
talker.send(can.Message(arbitration_id=0x11, data=[1, 2], is_extended_id=False))
print("received", listener.recv(5.0) is not None, flush=True)
# no shutdown(): the program ends here, as python-can's own interfaces let it
"""


def test_a_bus_never_shut_down_does_not_keep_its_process_alive(tmp_path):
    script = tmp_path / "left_open.py"
    script.write_text(NEVER_SHUT_DOWN.format(ep=endpoint()))
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, str(script)], env=child_env(tmp_path), cwd=tmp_path,
                       capture_output=True, text=True, timeout=DEADLINE_S)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "received True"
    assert time.monotonic() - t0 < DEADLINE_S
