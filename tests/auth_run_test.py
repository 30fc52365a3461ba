"""Authentication by default, with real processes on loopback.

``apac run`` over Zenoh is authenticated unless ``--no-auth``: per-run usrpwd credentials and
an ACL on the listening plant (``bus/zenoh/secure.py``), every joint bound to its agent's
session token. The by-hand recipe uses the same files (``write_direct_configs``, as
``configs/zenoh/secure/make_configs.py --direct`` writes them). Forged commands from an
independent session, without credentials, with another agent's credentials, and even with
the joint's own credentials but without its agent's token, change nothing: the attacked run's
rms equals the clean run's to the last bit, and what reached the plant is counted.
"""

from __future__ import annotations

import json
import os
import threading

import pytest
import zenoh

from bus.zenoh.secure import TOKEN_ENV, TOKENS_ENV, write_direct_configs
from bus.zenoh.session import endpoint, free_tcp_port, key, zenoh_config
from contract.messages import ClearFaultMsg, CommandMsg, ReadyMsg, StateMsg

from .conftest import CONFIGS, LOCKSTEP_DURATION, zenoh_lockstep_args

CFG = CONFIGS / "two_link.toml"
DURATION = LOCKSTEP_DURATION
# the default run (authenticated): tests/zenoh_run_test.py's lockstep run too, run once
AUTHENTICATED = zenoh_lockstep_args("torque")


def _metrics(out):
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.timeout(120)
def test_a_run_is_authenticated_by_default_and_no_auth_says_so(run_apac, shared_run,
                                                               tmp_path):
    b = tmp_path / "noauth"
    a = shared_run(*AUTHENTICATED)
    assert a.returncode == 0, a.stderr
    assert "NOT authenticated" not in a.stderr
    q = run_apac("run", *AUTHENTICATED, "--out", b, "--no-auth", out_dir=b)
    _, err = q.communicate(timeout=100)
    assert q.returncode == 0, err
    assert "--no-auth: this Zenoh run is NOT authenticated" in err
    ma, mb = a.metrics, _metrics(b)
    assert ma["authenticated"] is True and mb["authenticated"] is False
    assert ma["rms_error_deg"] == mb["rms_error_deg"]  # the same arithmetic, bit for bit
    assert ma["dropped_by_reason"] == {} == mb["dropped_by_reason"]


def test_the_generated_files_are_private(tmp_path):
    sec = write_direct_configs("two_link", ["joint1", "joint2"], tmp_path / "s",
                               "tcp/127.0.0.1:7447")
    for p in [sec.dictionary, sec.plant_config, *sec.agent_configs.values()]:
        assert p.stat().st_mode & 0o077 == 0, p
    assert (tmp_path / "s").stat().st_mode & 0o077 == 0
    assert len(sec.dictionary.read_text().splitlines()) == 3
    assert len(set(sec.tokens.values())) == 2
    c = zenoh_config(config_file=sec.plant_config)
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("access_control/default_permission")) == "deny"


class Forger:
    """Independent Zenoh sessions that try to drive joint2 during the run."""

    def __init__(self, ep: str, sec) -> None:
        self.ep, self.sec = ep, sec
        self.sessions: list[zenoh.Session] = []
        self.refused: list[str] = []
        self.sent = 0
        self.lock = threading.Lock()

    def _open(self, name: str, config_file=None, mode=None) -> zenoh.Session | None:
        try:
            s = zenoh.open(zenoh_config(mode=mode, connect=[self.ep], config_file=config_file))
        except zenoh.ZError:
            self.refused.append(name)
            return None
        self.sessions.append(s)
        return s

    def start(self) -> None:
        k2 = key("two_link", "joint2", "cmd")
        # 1. no credentials: a client is refused; a peer opens but gets no link
        self._open("no-credentials client", mode="client")
        nocred = self._open("no-credentials peer", mode="peer")
        # 2. agent joint1's credentials: the ACL drops whatever it puts on joint2's keys
        other = self._open("agent joint1", self.sec.agent_configs["joint1"])
        # 3. agent joint2's credentials but not its agent's session token: it reads joint2's
        #    states and answers each at once with a huge command (and a wrong token)
        own = self._open("agent joint2", self.sec.agent_configs["joint2"])
        assert own is not None and other is not None and nocred is not None
        senders = [(nocred, None), (other, b"x" * 16), (own, b"forged-token-xxx"), (own, None)]

        def on_state(sample: zenoh.Sample) -> None:
            st = StateMsg.decode(sample.payload.to_bytes())
            for s, token in senders:
                s.put(k2, CommandMsg(st.cycle, "torque", 1e3).encode(), attachment=token)
                s.put(key("two_link", "joint2", "clear_fault"),
                      ClearFaultMsg("joint2").encode(), attachment=token)
            with self.lock:
                self.sent += 1

        own.declare_subscriber(key("two_link", "joint2", "state"), on_state)
        for s, token in senders:
            s.put(key("two_link", "joint2", "ready"), ReadyMsg("joint2", "torque", 1).encode(),
                  attachment=token)

    def close(self) -> None:
        for s in self.sessions:
            s.close()


@pytest.mark.timeout(180)
def test_forged_commands_change_nothing(run_apac, shared_run, tmp_path):
    clean = shared_run(*AUTHENTICATED)  # the same run, unattacked
    assert clean.returncode == 0, clean.stderr
    ep = endpoint(free_tcp_port())
    sec = write_direct_configs("two_link", ["joint1", "joint2"], tmp_path / "secret", ep)
    out = tmp_path / "attacked"
    # the recipe by hand: the plant gets every joint's token, each agent its own
    plant = run_apac("plant", CFG, "--zenoh-config", sec.plant_config, "--listen", ep,
                     "--duration", DURATION, "--out", out, "--no-progress", "--no-plots",
                     env=dict(os.environ, **{TOKENS_ENV: json.dumps(sec.tokens)}))
    assert plant.stdout.readline().startswith("APAC-PLANT-READY")
    forger = Forger(ep, sec)
    try:
        # the real agents first, so that each joint is bound to its own agent by hand too
        agents = [run_apac("agent", CFG, "--joint", j, "--zenoh-config", sec.agent_configs[j],
                           "--duration", DURATION, "--checkpoint-dir", tmp_path / "ck",
                           env=dict(os.environ, **{TOKEN_ENV: sec.tokens[j]}))
                  for j in ("joint1", "joint2")]
        forger.start()  # its forged readies come first: the pre-bound joints ignore them
        stdout, stderr = plant.communicate(timeout=150)
        assert plant.returncode == 0, stderr
        for a in agents:
            assert a.wait(30) == 0
    finally:
        forger.close()
    assert forger.refused == ["no-credentials client"]
    assert forger.sent > 100  # the forger did see joint2's states and answered them
    m, ref = _metrics(out), clean.metrics
    assert m["outcome"] == "ok"
    assert m["rms_error_deg"] == ref["rms_error_deg"]  # changed nothing, to the last bit
    assert m["max_error_deg"] == ref["max_error_deg"]
    dropped = m["dropped_by_reason"]
    # only the forged messages with joint2's own credentials reach the plant (the ACL stops
    # the others): each one is dropped as unbound_sender, none is applied
    assert set(dropped) == {"unbound_sender"}, dropped
    assert dropped["unbound_sender"] > forger.sent
