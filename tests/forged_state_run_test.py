"""Forged plant messages: a far-future ``state`` and a ``control stop`` from an
independent Zenoh session, with real processes on loopback (timeouts, killed by PID).

Without authentication (by hand, no ``--zenoh-config``: what ``--no-auth`` gives) the forged
messages reach the agents, which count and drop them: a state more cycles ahead than the wall
clock allows is ``cycle_jump``; a stop followed by the plant's states is not the plant's
(``stop_while_running``). With authentication (the ``--direct`` files) the ACL refuses them:
no agent user may put ``state`` or ``control``. Either way the trajectory equals the clean
run's to the last bit."""

from __future__ import annotations

import functools
import json
import os
import threading

import pytest
import zenoh

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from bus.zenoh.secure import TOKEN_ENV, TOKENS_ENV, write_direct_configs
from bus.zenoh.session import control_key, endpoint, free_tcp_port, key, zenoh_config
from contract.messages import ControlMsg, StateMsg

from .conftest import CONFIGS

CFG = CONFIGS / "two_link.toml"
DURATION = "1.0"  # 4000 cycles


class StateForger:
    """An independent session that watches joint2's states and, at a few of them, puts a state
    500 cycles ahead on joint2's key and a stop on the control key."""

    AT = (400, 1200, 2000)

    def __init__(self, ep: str, config_file=None, mode: str | None = None) -> None:
        self.session = zenoh.open(zenoh_config(mode=mode, connect=[ep],
                                               config_file=config_file))
        self.states = self.stops = 0
        self.lock = threading.Lock()
        s = self.session
        state_key = key("two_link", "joint2", "state")

        def on_state(sample: zenoh.Sample) -> None:
            st = StateMsg.decode(sample.payload.to_bytes())
            if st.cycle in self.AT:
                forged = StateMsg(st.cycle + 500, st.t + 500 * 0.00025, 1.0, 0.0, 0.0, 0,
                                  st.cycle + 499)
                s.put(state_key, forged.encode())
                s.put(control_key("two_link"), ControlMsg("stop", "forged").encode())
                with self.lock:
                    self.states += 1
                    self.stops += 1

        self.sub = s.declare_subscriber(state_key, on_state)

    def close(self) -> None:
        self.session.close()


def _agent_drops(stderr: str) -> dict:
    line = next((x for x in stderr.splitlines() if ": dropped {" in x), None)
    if line is None:
        return {}
    import ast
    return ast.literal_eval(line.split("dropped ", 1)[1])


@functools.cache
def _clean_metrics() -> dict:
    """The clean run's metrics: in process (what ``apac run --transport inproc`` writes,
    without an interpreter's start-up), once for both tests."""
    cfg = load_config(CFG, duration_s=float(DURATION))
    return run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None).metrics


@pytest.mark.timeout(240)
def test_no_auth_forged_state_and_stop_are_counted_and_change_nothing(run_apac, tmp_path):
    ref = _clean_metrics()
    ep = endpoint(free_tcp_port())
    out = tmp_path / "noauth"
    plant = run_apac("plant", CFG, "--listen", ep, "--duration", DURATION, "--out", out,
                     "--no-progress", "--no-plots")
    assert plant.stdout.readline().startswith("APAC-PLANT-READY")
    # a client: the plant (a peer) routes what its clients put to its other links (a second
    # peer beside it gets no route to the agents, which connect only to the plant)
    forger = StateForger(ep, mode="client")
    try:
        agents = {j: run_apac("agent", CFG, "--joint", j, "--connect", ep, "--duration",
                              DURATION, "--checkpoint-dir", tmp_path / "ck")
                  for j in ("joint1", "joint2")}
        _, stderr = plant.communicate(timeout=200)
        assert plant.returncode == 0, stderr
        errs = {j: a.communicate(timeout=30)[1] for j, a in agents.items()}
        assert all(a.returncode == 0 for a in agents.values()), errs
    finally:
        forger.close()
    assert forger.states == len(StateForger.AT) and forger.stops == len(StateForger.AT)
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and m["cycles"] == 4000
    assert m["rms_error_deg"] == ref["rms_error_deg"]  # to the last bit
    assert m["max_error_deg"] == ref["max_error_deg"]
    d1, d2 = _agent_drops(errs["joint1"]), _agent_drops(errs["joint2"])
    # every forged stop reached both agents and was refused; the forged states only joint2
    assert d2 == {"cycle_jump": 3, "stop_while_running": 3}, errs["joint2"]
    assert d1 == {"stop_while_running": 3}, errs["joint1"]
    print(f"--no-auth: forged {forger.states} states and {forger.stops} stops; joint2 agent "
          f"dropped {d2}, joint1 agent {d1}; rms equal to the clean run")


@pytest.mark.timeout(240)
def test_authenticated_forged_state_and_stop_are_refused_by_the_acl(run_apac, tmp_path):
    ref = _clean_metrics()
    ep = endpoint(free_tcp_port())
    sec = write_direct_configs("two_link", ["joint1", "joint2"], tmp_path / "secret", ep)
    out = tmp_path / "auth"
    plant = run_apac("plant", CFG, "--zenoh-config", sec.plant_config, "--listen", ep,
                     "--duration", DURATION, "--out", out, "--no-progress", "--no-plots",
                     env=dict(os.environ, **{TOKENS_ENV: json.dumps(sec.tokens)}))
    assert plant.stdout.readline().startswith("APAC-PLANT-READY")
    # joint2's own credentials: it may subscribe to joint2's states, not put states or stops
    forger = StateForger(ep, sec.agent_configs["joint2"])
    try:
        agents = {j: run_apac("agent", CFG, "--joint", j, "--zenoh-config",
                              sec.agent_configs[j], "--duration", DURATION, "--checkpoint-dir",
                              tmp_path / "ck", env=dict(os.environ, **{TOKEN_ENV: sec.tokens[j]}))
                  for j in ("joint1", "joint2")}
        _, stderr = plant.communicate(timeout=200)
        assert plant.returncode == 0, stderr
        errs = {j: a.communicate(timeout=30)[1] for j, a in agents.items()}
        assert all(a.returncode == 0 for a in agents.values()), errs
    finally:
        forger.close()
    assert forger.states == len(StateForger.AT)  # it saw the states and sent its forgeries
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and m["rms_error_deg"] == ref["rms_error_deg"]
    # nothing reached the agents: the ACL refused the puts at the plant
    assert _agent_drops(errs["joint1"]) == {} == _agent_drops(errs["joint2"]), errs
    print("authenticated: forged states and stops refused by the ACL; no agent saw one")
