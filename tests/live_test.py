"""``apac run --live``: a WebSocket client (a minimal RFC 6455 client on the stdlib, speaking
Foxglove's ``foxglove.sdk.v1`` protocol) connects to a live in-process run on loopback,
subscribes, receives joint states, reads and sets joint1's ``K`` and sees the law apply it:
logged with its cycle in metrics.json and on ``/apac/params``, the commands equal to the plain
run's bit for bit before that cycle and different from it on."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

pytest.importorskip("foxglove")

from apac.config import load_config  # noqa: E402
from apac.runtime.inproc import run_inproc  # noqa: E402
from apac.telemetry import PARAMS_TOPIC, read_mcap_cycles  # noqa: E402
from benchmarks.ws_client import WsClient, connect, text_message, until  # noqa: E402
from bus.zenoh.session import free_tcp_port  # noqa: E402

from .conftest import CONFIGS, ROOT, apac_cmd  # noqa: E402

DURATION_S = 6.0  # paced to real time: the client has seconds to connect and set K


# the stdlib WebSocket client speaking foxglove.sdk.v1 (shared with the benchmarks)
_connect, _until, _text = connect, until, text_message


def _set_and_see(ws: WsClient, name: str, value: float, what: str) -> dict:
    """Set parameter ``name`` to ``value`` and wait until the server publishes it back."""
    ws.send_json({"op": "setParameters", "id": "s", "parameters": [
        {"name": name, "value": value, "type": "float64"}]})

    def applied(o, p):
        msg = _text(o, p, "parameterValues")
        return msg and any(x["name"] == name and x["value"] == value
                           for x in msg["parameters"])

    return _until(ws, applied, what)


def served_joint_states(ws: WsClient, sub_id: int, n: int = 5) -> tuple[dict, list]:
    """The server's parameters capability and its four channels advertised, then ``n`` joint
    states of a subscription (id ``sub_id``) to ``/joint_states``: the channels by topic and
    the states, in the order they came."""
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
    ws.send_json({"op": "subscribe",
                  "subscriptions": [{"id": sub_id, "channelId": channels["/joint_states"]["id"]}]})
    states = []

    def joint_state(o, p):
        if o == 2 and p[0] == 1:  # opcode 1: message data
            sub, _ts = struct.unpack_from("<IQ", p, 1)
            assert sub == sub_id
            states.append(json.loads(p[13:]))
        return len(states) >= n

    _until(ws, joint_state, f"{n} joint states")
    return channels, states


def _see_the_channels_and_joint_states(ws: WsClient) -> None:
    """:func:`served_joint_states`, the joint states' schema, and five of them with both
    joints' position and effort, in time order."""
    channels, states = served_joint_states(ws, 7)
    js = channels["/joint_states"]
    assert js["schemaName"] == "foxglove.JointStates" and js["encoding"] == "json"
    assert all([j["name"] for j in s["joints"]] == ["joint1", "joint2"] for s in states)
    assert all({"position", "effort"} <= set(j) for s in states for j in s["joints"])
    stamps = [s["timestamp"]["sec"] * 1e9 + s["timestamp"]["nsec"] for s in states]
    assert stamps == sorted(stamps) and stamps[-1] > stamps[0]


def _read_and_set_K(ws: WsClient, K0: float) -> None:
    """The live gains read back, a refused change (K < 0, rho not live), then joint1's K set to
    2 K0 and published back."""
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


def _assert_the_K_change_is_logged(metrics: dict, cfg, K0: float) -> tuple[list, int]:
    """metrics.json holds the one change of joint1's K with its cycle, and the refused names;
    returns the changes and the cycle."""
    changes = metrics["param_changes"]
    assert len(changes) == 1, changes
    ch = changes[0]
    assert (ch["joint"], ch["name"], ch["value"]) == ("joint1", "K", 2.0 * K0)
    c = ch["cycle"]
    assert 0 < c < cfg.cycles
    assert sorted(metrics["live_rejected"]) == ["joint1/K", "joint1/rho"]
    return changes, c


def _assert_the_law_changes_at(cfg, out, tmp_path, c: int) -> np.ndarray:
    """The commands: the plain run's bit for bit before cycle c, another law from c on;
    returns the live run's commands."""
    live_cmd = np.array([m["command"] for m in read_mcap_cycles(out / "telemetry.mcap")])
    plain = run_inproc(cfg, "apac", tmp_path / "plain", progress=False, warn=lambda _: None)
    plain_cmd = plain.recorder.command[: plain.recorder.count]
    assert live_cmd.shape == plain_cmd.shape
    assert np.array_equal(live_cmd[:c], plain_cmd[:c])
    assert live_cmd[c, 0] != plain_cmd[c, 0]  # joint1's law: -2 K0 s instead of -K0 s
    assert live_cmd[c, 1] == plain_cmd[c, 1]  # joint2's law is its own (same state at c)
    assert "param_changes" not in plain.metrics
    return live_cmd


def _assert_the_replay_equals_the_live_run(run_apac, out, replay, live_cmd, changes) -> None:
    """Reproducible from the log: --params-from replays the change at its cycle, to the bit."""
    r = run_apac.run(apac_cmd("run", CONFIGS / "two_link.toml", "--transport", "inproc",
                                "--duration", DURATION_S, "--params-from", out / "metrics.json",
                                "--out", replay, "--no-plots", "--no-progress"),
                       timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    replay_cmd = np.array([m["command"] for m in read_mcap_cycles(replay / "telemetry.mcap")])
    assert np.array_equal(replay_cmd, live_cmd)
    assert json.loads((replay / "metrics.json").read_text())["param_changes"] == changes


def live_run_with_K_set(run_apac, tmp_path, transport: str, duration_s: float, see, set_K,
                        connect_s: float, wait_s: float, **run_kw) -> tuple:
    """``apac run configs/two_link.toml --live PORT`` over ``transport`` for ``duration_s``: a
    client connects (within ``connect_s``), ``see(ws)`` checks what it is served and
    ``set_K(ws, K0)`` changes joint 1's K; the run exits 0 within ``wait_s`` and names its
    server. Returns its output folder, its stderr, its config and K0. ``run_kw``: the
    ``run_apac`` fixture's (``out_dir=True``: the output folder is the run's own)."""
    port = free_tcp_port()
    out = tmp_path / "live"
    if run_kw.pop("out_dir", False):
        run_kw["out_dir"] = out
    proc = run_apac("run", CONFIGS / "two_link.toml", "--transport", transport, "--duration",
                    duration_s, "--live", port, "--out", out, "--no-plots", "--no-progress",
                    cwd=ROOT, **run_kw)
    cfg = load_config(CONFIGS / "two_link.toml", duration_s=duration_s)
    K0 = cfg.joints[0].apac.K
    ws = _connect(port, proc, connect_s)
    try:
        see(ws)
        set_K(ws, K0)
    finally:
        ws.close()
    _, err = proc.communicate(timeout=wait_s)
    assert proc.returncode == 0, err
    assert f"live: Foxglove WebSocket on ws://127.0.0.1:{port}" in err
    return out, err, cfg, K0


@pytest.mark.timeout(120)
def test_live_run_serves_joint_states_and_applies_K_at_a_cycle_boundary(run_apac, tmp_path):
    out, err, cfg, K0 = live_run_with_K_set(run_apac, tmp_path, "inproc", DURATION_S,
                                            _see_the_channels_and_joint_states, _read_and_set_K,
                                            30.0, 60.0)

    metrics = json.loads((out / "metrics.json").read_text())
    changes, c = _assert_the_K_change_is_logged(metrics, cfg, K0)
    live_cmd = _assert_the_law_changes_at(cfg, out, tmp_path, c)
    _assert_the_replay_equals_the_live_run(run_apac, out, tmp_path / "replay", live_cmd, changes)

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
