"""``apac run --live`` over Zenoh: the plant process serves Foxglove and forwards each K /
Lambda change, tagged with the cycle it takes effect at, to that joint's agent only.

- the ports under the generated ACL: joint k's change reaches k's agent and no other session,
  not even one with another agent's credentials that subscribes to k's key;
- without authentication a change forged by another session (no token, a wrong one) is
  counted ``forged_param`` and dropped;
- a real distributed run (supervisor, plant, two agents; timeout, cleanup by PID): a stdlib
  WebSocket client subscribes, receives joint states, sets joint1/K and sees it applied at the
  logged cycle (the agent says so, the commands change exactly there); the ``--params-from``
  replays of its log, over Zenoh and in process, reproduce its commands and its rms to the
  last bit.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
import zenoh

from apac.runtime.inproc import run_inproc
from apac.telemetry import PARAMS_TOPIC, read_mcap_cycles
from bus.zenoh.ports import ZenohAgentPort, ZenohPlantPort
from bus.zenoh.secure import TOKENS_ENV, write_direct_configs
from bus.zenoh.session import endpoint, free_tcp_port, key, wait_for_matching, zenoh_config
from contract.messages import DriveCapabilities, ParamMsg

from .conftest import CONFIGS, ROOT, apac_cmd

JOINTS = ["joint1", "joint2"]
CAPS = [DriveCapabilities(joint=j, kind="torque", has_current_servo=True,
                          torque_constant_known=True, torque_constant=1.0, command_unit="N m",
                          max_command=10.0, watchdog_s=0.05, current_bandwidth_hz=2000.0)
        for j in JOINTS]


def _collect(got: list, n: int, timeout: float) -> list:
    deadline = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < deadline:
        time.sleep(0.01)
    return got


def _open_pubs(plant: ZenohPlantPort, agents: list[ZenohAgentPort]) -> None:
    """Declare the plant's param publishers (first send) and wait until each sees its agent."""
    for k in range(len(agents)):
        plant.send_param(k, ParamMsg(0, JOINTS[k], "K", 1.0))
        assert wait_for_matching(plant.__dict__["_param_pubs"][k], 5.0)


@pytest.mark.timeout(60)
def test_a_change_reaches_its_joints_agent_only_under_the_acl(tmp_path, monkeypatch):
    ep = endpoint(free_tcp_port())
    sec = write_direct_configs("two_link", JOINTS, tmp_path / "secret", ep)
    monkeypatch.setenv(TOKENS_ENV, json.dumps(sec.tokens))
    plant = ZenohPlantPort("two_link", JOINTS, CAPS, listen=[ep],
                           config_file=str(sec.plant_config))
    agents, spies = [], []
    try:
        got: dict[str, list] = {j: [] for j in JOINTS}
        for j in JOINTS:
            a = ZenohAgentPort("two_link", j, config_file=str(sec.agent_configs[j]),
                               token=bytes.fromhex(sec.tokens[j]))
            a.on_param(got[j].append)
            agents.append(a)
        assert agents[0].subscribed_keys[-1] == "apac/two_link/joint1/param"
        # agent joint2's credentials, subscribing to joint1's changes: the ACL refuses it
        spied: list = []
        spy = zenoh.open(zenoh_config(config_file=sec.agent_configs["joint2"]))
        spies.append(spy)
        spy.declare_subscriber(key("two_link", "joint1", "param"), spied.append)
        # agent joint1's own credentials cannot put on its param key either (plant only)
        forger = zenoh.open(zenoh_config(config_file=sec.agent_configs["joint1"]))
        spies.append(forger)
        for a in agents:
            assert a.query_capabilities(10.0) is not None
        _open_pubs(plant, agents)
        assert len(_collect(got["joint1"], 1, 5.0)) == 1
        assert len(_collect(got["joint2"], 1, 5.0)) == 1
        time.sleep(0.2)
        forger.put(key("two_link", "joint1", "param"),
                   ParamMsg(7, "joint1", "K", 99.0).encode(),
                   attachment=bytes.fromhex(sec.tokens["joint1"]))
        for c in range(1, 21):
            plant.send_param(0, ParamMsg(c, "joint1", "K", 100.0 + c))
            plant.send_param(1, ParamMsg(c, "joint2", "Lambda", 200.0 + c))
        _collect(got["joint1"], 21, 5.0)
        _collect(got["joint2"], 21, 5.0)
        time.sleep(0.3)
        assert [(m.cycle, m.joint, m.name, m.value) for m in got["joint1"][1:]] == [
            (c, "joint1", "K", 100.0 + c) for c in range(1, 21)]  # its own, all, in order
        assert {m.joint for m in got["joint2"]} == {"joint2"}
        assert len(got["joint2"]) == 21
        assert spied == []  # another agent's session never sees joint1's changes
        assert all(not a.dropped for a in agents)  # the forged put never got through the ACL
    finally:
        for s in spies:
            s.close()
        for a in agents:
            a.close()
        plant.close()


@pytest.mark.timeout(60)
def test_a_forged_change_is_counted_and_dropped(monkeypatch):
    monkeypatch.delenv(TOKENS_ENV, raising=False)
    ep = endpoint(free_tcp_port())
    plant = ZenohPlantPort("two_link", JOINTS[:1], CAPS[:1], listen=[ep])
    ep_agent = endpoint(free_tcp_port())  # peers do not route for each other: the forger
    # connects to the agent itself (the worst case: nothing in between)
    agent = ZenohAgentPort("two_link", "joint1", listen=[ep_agent], connect=[ep],
                           token=b"t" * 16)
    other = zenoh.open(zenoh_config(connect=[ep_agent]))
    try:
        got: list = []
        agent.on_param(got.append)
        assert agent.query_capabilities(10.0) is not None
        agent.announce_ready("torque", 1)  # binds joint1 to the agent's token
        ev = plant.recv(5.0)
        assert ev is not None and ev[0] == "ready"
        _open_pubs(plant, [agent])
        assert len(_collect(got, 1, 5.0)) == 1
        pub = other.declare_publisher(key("two_link", "joint1", "param"))
        assert wait_for_matching(pub, 5.0)
        forged = ParamMsg(9, "joint1", "K", 1e6).encode()
        pub.put(forged)  # no token
        pub.put(forged, attachment=b"x" * 16)  # a wrong one
        pub.put(b"\x00garbage", attachment=b"t" * 16)  # the token, but no ParamMsg
        deadline = time.monotonic() + 5.0
        while sum(agent.dropped.values()) < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert dict(agent.dropped) == {"forged_param": 2, "malformed_param": 1}
        assert len(got) == 1  # none of them was handed on
    finally:
        other.close()
        agent.close()
        plant.close()


DURATION_S = 2.0  # paced to real time while live


def _commands(out) -> np.ndarray:
    return np.array([m["command"] for m in read_mcap_cycles(out / "telemetry.mcap")])


def _see_the_channels_and_joint_states(ws) -> None:
    """The server's parameters capability, its four channels advertised, and five joint states
    of a subscription to ``/joint_states``, of both joints."""
    from .live_test import served_joint_states

    _, states = served_joint_states(ws, 3)
    assert all([j["name"] for j in s["joints"]] == JOINTS for s in states)


def _read_and_set_K(ws, K0: float) -> None:
    """joint1's K read back, a refused change (joint2's K = 0), then joint1's K set to 2 K0 and
    published back once applied."""
    from .live_test import _set_and_see, _text, _until

    ws.send_json({"op": "getParameters", "parameterNames": [], "id": "g"})
    values = _until(ws, lambda o, p: _text(o, p, "parameterValues"), "parameterValues")
    assert {p["name"]: p["value"] for p in values["parameters"]}["joint1/K"] == K0
    ws.send_json({"op": "subscribeParameterUpdates", "parameterNames": ["joint1/K"]})
    ws.send_json({"op": "setParameters", "id": "bad", "parameters": [
        {"name": "joint2/K", "value": 0.0, "type": "float64"}]})
    _set_and_see(ws, "joint1/K", 2.0 * K0, "joint1/K = 2 K0 published back once applied")


def _assert_applied_at_the_tagged_cycle(m: dict, err: str, cfg, K0: float) -> tuple[list, int]:
    """metrics.json holds the one change of joint1's K, tagged 3 cycles ahead, and the refused
    name; joint1's agent applied it at exactly that cycle. Returns the changes and the cycle."""
    assert m["transport"] == "zenoh" and m["authenticated"] is True
    changes = m["param_changes"]
    assert len(changes) == 1, changes
    ch = changes[0]
    assert (ch["joint"], ch["name"], ch["value"]) == ("joint1", "K", 2.0 * K0)
    c = ch["cycle"]
    assert 3 <= c < cfg.cycles and m["param_lead_cycles"] == 3
    assert m["live_rejected"] == ["joint2/K"]
    [delay] = m["param_apply_delay_s"]
    assert delay["cycle"] == c and delay["delay_s"] > 0
    # the agent applied it at exactly the logged cycle, before that cycle's command
    assert f"apac agent joint1: K = {2.0 * K0:g} from cycle {c} (tagged {c})" in err
    assert "apac agent joint2: K" not in err
    # no change dropped (a late, forged or refused one); a copy of a state the plant sent
    # again (a loaded host's cycle that waited past agent_timeout_s) may be, as stale
    assert not any(w in err for w in ("late_param", "forged_param", "refused_param")), err
    return changes, c


def _assert_the_law_changes_at(cfg, m: dict, live_cmd: np.ndarray, tmp_path, c: int) -> None:
    """The commands: the plain in-process run's bit for bit before c, joint1's law changed
    at c."""
    plain = run_inproc(cfg, "apac", tmp_path / "plain", progress=False, warn=lambda _: None)
    plain_cmd = plain.recorder.command[: plain.recorder.count]
    assert live_cmd.shape == plain_cmd.shape
    assert np.array_equal(live_cmd[:c], plain_cmd[:c])
    assert live_cmd[c, 0] != plain_cmd[c, 0] and live_cmd[c, 1] == plain_cmd[c, 1]
    assert m["rms_error_rad"] != plain.metrics["rms_error_rad"]


def _assert_the_replays_equal_the_live_run(run_apac, tmp_path, out, m: dict, changes: list,
                                           live_cmd: np.ndarray) -> None:
    """Reproducible from the log, to the last bit: over Zenoh and in process."""
    for transport in ("zenoh", "inproc"):
        replay = tmp_path / f"replay-{transport}"
        r = run_apac.run(apac_cmd("run", CONFIGS / "two_link.toml", "--transport",
                                    transport, "--duration", DURATION_S, "--params-from",
                                    out / "metrics.json", "--out", replay, "--no-plots",
                                    "--no-progress"),
                           timeout=120, cwd=ROOT)
        assert r.returncode == 0, r.stderr
        rm = json.loads((replay / "metrics.json").read_text())
        assert rm["param_changes"] == changes
        assert rm["rms_error_rad"] == m["rms_error_rad"], transport
        assert rm["max_error_rad"] == m["max_error_rad"], transport
        assert np.array_equal(_commands(replay), live_cmd), transport


@pytest.mark.timeout(240)
def test_distributed_live_run_applies_K_at_the_tagged_cycle_and_replays_to_the_bit(
        run_apac, tmp_path):
    from .live_test import live_run_with_K_set

    out, err, cfg, K0 = live_run_with_K_set(run_apac, tmp_path, "zenoh", DURATION_S,
                                            _see_the_channels_and_joint_states, _read_and_set_K,
                                            60.0, 120.0, out_dir=True)

    m = json.loads((out / "metrics.json").read_text())
    changes, c = _assert_applied_at_the_tagged_cycle(m, err, cfg, K0)
    live_cmd = _commands(out)
    _assert_the_law_changes_at(cfg, m, live_cmd, tmp_path, c)

    from mcap.reader import make_reader
    with open(out / "telemetry.mcap", "rb") as f:
        logged = [json.loads(x.data) for _s, _c, x in
                  make_reader(f).iter_messages(topics=[PARAMS_TOPIC])]
    assert logged == changes

    _assert_the_replays_equal_the_live_run(run_apac, tmp_path, out, m, changes, live_cmd)


NO_LIVE_LAW = """
from contract.controller import JointControllerBase
from joint_agent.law import PDGains


class Law(JointControllerBase):
    name, Params, live_params = "fixed", PDGains, ()

    @classmethod
    def create(cls, ctx):
        law = cls()
        law.mode, law.params = ctx.mode, ctx.params
        return law

    def command(self, t, q, qdot, q_d, qdot_d, qddot_d, current=None, adapt=True):
        return -self.params.K * (q - q_d)
"""


@pytest.mark.parametrize("args,what", [
    (("--transport", "can", "--live"), "--transport zenoh"),
    (("--live", "0", "--controller", "no_live_law:Law"),
     "controller 'no_live_law:Law' has no live parameters")])
def test_live_over_can_or_with_a_law_without_live_parameters_is_one_line(run_apac, tmp_path,
                                                                        args, what):
    (tmp_path / "no_live_law.py").write_text(NO_LIVE_LAW)  # a plug-in on PYTHONPATH
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(tmp_path), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    p = run_apac.run(apac_cmd("run", CONFIGS / "two_link.toml", *args, "--duration", "0.1",
                                "--out", tmp_path / "x"),
                       timeout=60, cwd=ROOT, env=env)
    assert p.returncode == 2
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "--live" in lines[0] and what in lines[0], p.stderr
    assert not (tmp_path / "x").exists()


def test_live_on_a_taken_port_is_one_line_before_anything_starts(run_apac, tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        p = run_apac.run(apac_cmd("run", CONFIGS / "two_link.toml", "--live", port,
                                    "--duration", "0.1", "--out", tmp_path / "x"),
                           timeout=60, cwd=ROOT)
    assert p.returncode == 2
    lines = [x for x in p.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and f"--live = {port}: cannot serve on 127.0.0.1:{port}" in lines[0]
    assert not (tmp_path / "x").exists()
