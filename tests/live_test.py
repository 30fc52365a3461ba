"""``apac run --live``: a WebSocket client (a minimal RFC 6455 client on the stdlib, speaking
Foxglove's ``foxglove.sdk.v1`` protocol) connects to a live in-process run on loopback,
subscribes, receives joint states, reads and sets joint1's ``K`` and sees the law apply it:
logged with its cycle in metrics.json and on ``/apac/params``, the commands equal to the plain
run's bit for bit before that cycle and different from it on."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import subprocess
import time

import numpy as np
import pytest

pytest.importorskip("foxglove")

from apac.config import load_config  # noqa: E402
from apac.runtime.inproc import run_inproc  # noqa: E402
from apac.telemetry import PARAMS_TOPIC, read_mcap_cycles  # noqa: E402
from bus.zenoh.session import free_tcp_port  # noqa: E402

from .conftest import CONFIGS, ROOT, apac_cmd  # noqa: E402

DURATION_S = 6.0  # paced to real time: the client has seconds to connect and set K


class WsClient:
    """A blocking WebSocket client (text and binary frames, masked as a client must)."""

    def __init__(self, port: int, timeout: float = 10.0) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                           "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                           "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        self.buf = b""
        while b"\r\n\r\n" not in self.buf:
            chunk = self.sock.recv(4096)
            assert chunk, "closed during the handshake"
            self.buf += chunk
        head, self.buf = self.buf.split(b"\r\n\r\n", 1)
        assert head.startswith(b"HTTP/1.1 101"), head
        assert b"foxglove.sdk.v1" in head

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise EOFError("the server closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def recv(self) -> tuple[int, bytes]:
        """The next data message: (opcode 1 text / 2 binary, payload)."""
        data, first = b"", None
        while True:
            b0, b1 = self._read(2)
            op, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            payload = self._read(n)  # a server does not mask
            if op == 8:
                raise EOFError("close frame")
            if op == 9:  # ping
                self._send(10, payload)
                continue
            if op == 10:
                continue
            first = op if first is None else first
            data += payload
            if b0 & 0x80:
                return first, data

    def _send(self, op: int, payload: bytes) -> None:
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | op])
        head += (bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n))
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def send_json(self, msg: dict) -> None:
        self._send(1, json.dumps(msg).encode())

    def close(self) -> None:
        self.sock.close()


def _connect(port: int, proc: subprocess.Popen, timeout: float) -> WsClient:
    deadline = time.monotonic() + timeout
    while True:
        try:
            return WsClient(port)
        except (ConnectionRefusedError, AssertionError):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _until(ws: WsClient, pred, what: str, timeout: float = 10.0):
    """Receive until ``pred(op, payload)`` returns something truthy."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        op, payload = ws.recv()
        v = pred(op, payload)
        if v:
            return v
    raise AssertionError(f"timed out waiting for {what}")


def _text(op: int, payload: bytes, kind: str) -> dict | None:
    if op != 1:
        return None
    msg = json.loads(payload)
    return msg if msg.get("op") == kind else None


def _set_and_see(ws: WsClient, name: str, value: float, what: str) -> dict:
    """Set parameter ``name`` to ``value`` and wait until the server publishes it back."""
    ws.send_json({"op": "setParameters", "id": "s", "parameters": [
        {"name": name, "value": value, "type": "float64"}]})

    def applied(o, p):
        msg = _text(o, p, "parameterValues")
        return msg and any(x["name"] == name and x["value"] == value
                           for x in msg["parameters"])

    return _until(ws, applied, what)


@pytest.mark.timeout(120)
def test_live_run_serves_joint_states_and_applies_K_at_a_cycle_boundary(run_apac, tmp_path):
    port = free_tcp_port()
    out = tmp_path / "live"
    proc = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--duration",
                    DURATION_S, "--live", port, "--out", out, "--no-plots", "--no-progress",
                    cwd=ROOT)
    cfg = load_config(CONFIGS / "two_link.toml", duration_s=DURATION_S)
    K0 = cfg.joints[0].apac.K
    ws = _connect(port, proc, 30.0)
    try:
        info = _until(ws, lambda o, p: _text(o, p, "serverInfo"), "serverInfo")
        assert "parameters" in info["capabilities"]
        channels: dict[str, dict] = {}

        def advertised(o, p):
            msg = _text(o, p, "advertise")
            if msg:
                channels.update({c["topic"]: c for c in msg["channels"]})
            return {"/joint_states", "/tf", "/apac/joints", "/robot_description"} <= set(
                channels)

        _until(ws, advertised, "the four channels")
        js = channels["/joint_states"]
        assert js["schemaName"] == "foxglove.JointStates" and js["encoding"] == "json"
        ws.send_json({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": js["id"]}]})
        states = []

        def joint_state(o, p):
            if o == 2 and p[0] == 1:  # opcode 1: message data
                sub, _ts = struct.unpack_from("<IQ", p, 1)
                assert sub == 7
                states.append(json.loads(p[13:]))
            return len(states) >= 5

        _until(ws, joint_state, "5 joint states")
        assert all([j["name"] for j in s["joints"]] == ["joint1", "joint2"] for s in states)
        assert all({"position", "effort"} <= set(j) for s in states for j in s["joints"])
        stamps = [s["timestamp"]["sec"] * 1e9 + s["timestamp"]["nsec"] for s in states]
        assert stamps == sorted(stamps) and stamps[-1] > stamps[0]

        ws.send_json({"op": "getParameters", "parameterNames": [], "id": "g"})
        values = _until(ws, lambda o, p: _text(o, p, "parameterValues"), "parameterValues")
        by_name = {p["name"]: p["value"] for p in values["parameters"]}
        assert set(by_name) == {"joint1/K", "joint1/Lambda", "joint2/K", "joint2/Lambda"}
        assert by_name["joint1/K"] == K0

        ws.send_json({"op": "subscribeParameterUpdates", "parameterNames": ["joint1/K"]})
        ws.send_json({"op": "setParameters", "id": "bad", "parameters": [
            {"name": "joint1/K", "value": -5.0, "type": "float64"},
            {"name": "joint1/rho", "value": 2.0, "type": "float64"}]})
        _set_and_see(ws, "joint1/K", 2.0 * K0, "joint1/K = 2 K0 published back")
    finally:
        ws.close()
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert f"ws://127.0.0.1:{port}" in err

    metrics = json.loads((out / "metrics.json").read_text())
    changes = metrics["param_changes"]
    assert len(changes) == 1, changes
    ch = changes[0]
    assert (ch["joint"], ch["name"], ch["value"]) == ("joint1", "K", 2.0 * K0)
    c = ch["cycle"]
    assert 0 < c < cfg.cycles
    assert sorted(metrics["live_rejected"]) == ["joint1/K", "joint1/rho"]

    # the commands: the plain run's bit for bit before cycle c, another law from c on
    live_cmd = np.array([m["command"] for m in read_mcap_cycles(out / "telemetry.mcap")])
    plain = run_inproc(cfg, "apac", tmp_path / "plain", progress=False, warn=lambda _: None)
    plain_cmd = plain.recorder.command[: plain.recorder.count]
    assert live_cmd.shape == plain_cmd.shape
    assert np.array_equal(live_cmd[:c], plain_cmd[:c])
    assert live_cmd[c, 0] != plain_cmd[c, 0]  # joint1's law: -2 K0 s instead of -K0 s
    assert live_cmd[c, 1] == plain_cmd[c, 1]  # joint2's law is its own (same state at c)
    assert "param_changes" not in plain.metrics

    # reproducible from the log: --params-from replays the change at its cycle, to the bit
    replay = tmp_path / "replay"
    r = run_apac.run(apac_cmd("run", CONFIGS / "two_link.toml", "--transport", "inproc",
                                "--duration", DURATION_S, "--params-from", out / "metrics.json",
                                "--out", replay, "--no-plots", "--no-progress"),
                       timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    replay_cmd = np.array([m["command"] for m in read_mcap_cycles(replay / "telemetry.mcap")])
    assert np.array_equal(replay_cmd, live_cmd)
    assert json.loads((replay / "metrics.json").read_text())["param_changes"] == changes

    from mcap.reader import make_reader
    with open(out / "telemetry.mcap", "rb") as f:
        logged = [json.loads(m.data) for _s, _c, m in
                  make_reader(f).iter_messages(topics=[PARAMS_TOPIC])]
    assert logged == changes


def test_live_port_out_of_range_is_one_line(run_apac, tmp_path):
    p = run_apac.run(apac_cmd("run", CONFIGS / "two_link.toml", "--transport", "inproc",
                                "--live", "70000", "--out", tmp_path / "x"),
                       timeout=60, cwd=ROOT)
    assert p.returncode == 2 and "0 .. 65535" in p.stderr
    assert not (tmp_path / "x").exists()
