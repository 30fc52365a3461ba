"""``apac run --live`` with clients that are not this project's code: the npm
``@foxglove/ws-protocol`` FoxgloveClient (node; skipped without node or the package) and the
``websockets`` package speaking the published Foxglove WebSocket protocol. Each subscribes,
decodes messages, sets joint1's K (seen applied) and sees an unstable K refused with the
loader's sampled-data reason; the server's stderr has no ``Callback failed`` line."""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import time

import pytest

pytest.importorskip("foxglove")

from bus.zenoh.session import free_tcp_port  # noqa: E402

from .conftest import CONFIGS, ROOT  # noqa: E402

DURATION_S = 8.0
K0 = 100.0  # two_link.toml's K
GOOD_K = 2.0 * K0
BAD_K = 20.0 * K0  # Tc rho(M^-1 K_eff) = 3.4 > 2: the loader warns, a live change is refused
NPM_CLIENT = ROOT / "tests" / "live_npm_client.js"


def _node_path() -> str | None:
    """Where ``@foxglove/ws-protocol`` and ``ws`` resolve from (``APAC_NODE_MODULES``, a
    ``node_modules`` folder, or ``NODE_PATH``, or the repository's ``node_modules``), None
    when node or the packages are missing."""
    if shutil.which("node") is None:
        return None
    paths = [p for p in (os.environ.get("APAC_NODE_MODULES"), os.environ.get("NODE_PATH"),
                         str(ROOT / "node_modules")) if p]
    env = dict(os.environ, NODE_PATH=os.pathsep.join(paths))
    r = subprocess.run(["node", "-e", "require.resolve('@foxglove/ws-protocol');"
                        "require.resolve('ws')"], env=env, capture_output=True, timeout=30)
    return env["NODE_PATH"] if r.returncode == 0 else None


def _start(run_apac, tmp_path):
    port = free_tcp_port()
    out = tmp_path / "live"
    proc = run_apac("run", CONFIGS / "two_link.toml", "--transport", "inproc", "--duration",
                    DURATION_S, "--live", port, "--out", out, "--no-plots", "--no-progress",
                    cwd=ROOT)
    return port, out, proc


def _wait_port(port: int, proc, timeout: float = 30.0) -> None:
    import socket

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.05)
    raise AssertionError("the live server did not listen")


def _check_run(proc, out) -> dict:
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "Callback failed" not in err, err
    metrics = json.loads((out / "metrics.json").read_text())
    assert [(c["joint"], c["name"], c["value"]) for c in metrics["param_changes"]] == [
        ("joint1", "K", GOOD_K)]
    assert metrics["live_rejected"] == ["joint1/K"]
    reason = metrics["live_rejected_reasons"][0]["reason"]
    assert reason.startswith("sampled-data limit: Tc*rho(M^-1 K_eff)"), reason
    return metrics


@pytest.mark.timeout(120)
def test_the_npm_foxglove_client_subscribes_sets_and_is_refused(run_apac, tmp_path):
    node_path = _node_path()
    if node_path is None:
        pytest.skip("needs node with @foxglove/ws-protocol and ws (npm install them; "
                    "APAC_NODE_MODULES=<their node_modules>)")
    port, out, proc = _start(run_apac, tmp_path)
    _wait_port(port, proc)
    env = dict(os.environ, NODE_PATH=node_path)
    # the npm client's default subprotocol (foxglove.websocket.v1) is not served by
    # foxglove-sdk: the client is given the SDK's (docs/DESIGN.md, live)
    old = subprocess.run(["node", str(NPM_CLIENT), str(port), "foxglove.websocket.v1",
                          str(GOOD_K), str(BAD_K), "5"], env=env, capture_output=True,
                         text=True, timeout=30)
    assert json.loads(old.stdout.splitlines()[0]) == {"event": "refused", "status": 400}
    r = subprocess.run(["node", str(NPM_CLIENT), str(port), "foxglove.sdk.v1", str(GOOD_K),
                        str(BAD_K), "6"], env=env, capture_output=True, text=True, timeout=30)
    (tmp_path / "npm_transcript.jsonl").write_text(r.stdout)
    assert r.returncode == 0, r.stdout + r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines()]
    topics = {e["topic"] for e in events if e["event"] == "advertise"}
    assert {"/apac/joints", "/joint_states", "/tf", "/robot_description"} <= topics
    rates = events[-1]["rates"]
    assert rates["/joint_states"]["messages"] >= 5
    assert 40 <= rates["/apac/joints"]["sim_rate_hz"] <= 60  # LIVE_RATE_HZ of simulated time
    applied = [e for e in events if e["event"] == "parameterValues"
               and any(p["name"] == "joint1/K" and p["value"] == GOOD_K
                       for p in e["parameters"])]
    assert applied
    refused = [e for e in events if e["event"] == "status" and "refused" in e["message"]]
    assert refused and "sampled-data limit" in refused[0]["message"]
    _check_run(proc, out)


def _both_seen(seen: dict[str, int], n: int) -> bool:
    """Both joint-state channels have sent ``n`` messages (as the test asserts at its end)."""
    return seen.get("/joint_states", 0) >= n and seen.get("/apac/joints", 0) >= n


@pytest.mark.timeout(120)
def test_a_websockets_client_subscribes_sets_and_is_refused(run_apac, tmp_path):
    sync = pytest.importorskip("websockets.sync.client")
    port, out, proc = _start(run_apac, tmp_path)
    _wait_port(port, proc)
    with pytest.raises(Exception, match="400"):  # the older subprotocol name: not served
        sync.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"],
                     open_timeout=10).close()
    ws = sync.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                      open_timeout=10).__enter__()  # closed in the finally below
    subs: dict[int, str] = {}
    seen: dict[str, int] = {}
    stage, status = "subscribe", None
    deadline = time.monotonic() + 20.0
    try:
        while time.monotonic() < deadline and status is None:
            msg = ws.recv(timeout=10)
            if isinstance(msg, bytes):
                if msg[0] == 1:  # message data: subscription id, log time, payload
                    sub, _t = struct.unpack_from("<IQ", msg, 1)
                    json.loads(msg[13:])
                    seen[subs[sub]] = seen.get(subs[sub], 0) + 1
                    if stage == "subscribe" and _both_seen(seen, 5):
                        stage = "good"
                        ws.send(json.dumps({"op": "subscribeParameterUpdates",
                                            "parameterNames": ["joint1/K"]}))
                        ws.send(json.dumps({"op": "setParameters", "id": "good", "parameters": [
                            {"name": "joint1/K", "value": GOOD_K, "type": "float64"}]}))
                continue
            m = json.loads(msg)
            if m["op"] == "advertise":
                for c in m["channels"]:
                    subs[len(subs) + 1] = c["topic"]
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": len(subs), "channelId": c["id"]}]}))
            elif m["op"] == "parameterValues" and stage == "good" and any(
                    p["name"] == "joint1/K" and p["value"] == GOOD_K for p in m["parameters"]):
                stage = "bad"
                ws.send(json.dumps({"op": "setParameters", "id": "bad", "parameters": [
                    {"name": "joint1/K", "value": BAD_K, "type": "float64"}]}))
            elif m["op"] == "status" and stage == "bad" and "refused" in m["message"]:
                status = m
    finally:
        ws.close()
    assert status is not None, (stage, seen)
    assert "sampled-data limit" in status["message"]
    assert _both_seen(seen, 5), seen
    _check_run(proc, out)
