"""An outside agent over Zenoh (``apac run --external JOINT --transport zenoh``), start to end:
the example agent of ``docs/examples/zenoh_agent.py`` (zenoh and msgpack only) drives joint 2
from its connection file, through :func:`apac.start.start`; and the ACL and the session token
keep a misbehaving outside agent off joint 1.

The config: ``realtime_100hz_config`` (the two-link arm at 100 Hz, PD gains K = 4, Lambda = 5
for it, acceptance 90 deg), with ``--controller pd`` on joint 1: the example's law is the same
PD, so in lockstep the run equals the in-process PD run to the bit.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import sys
import time

import pytest

from apac.start import StartError, start

from .conftest import ROOT, alive, inproc_metrics, realtime_100hz_config

EXAMPLE = ROOT / "docs" / "examples" / "zenoh_agent.py"
DEADLINE_S = 120


def variant(tmp_path, name: str, replacements) -> str:
    """A copy of the example agent with text replacements (each must be found)."""
    text = EXAMPLE.read_text()
    for old, new in replacements:
        assert old in text, old
        text = text.replace(old, new)
    p = tmp_path / f"{name}.py"
    p.write_text(text)
    return str(p)


def _drive(run_apac, cfg, tmp_path, script: str, clock: str, out_name: str, duration=1.0):
    with start(cfg, external=["joint2"], clock=clock, out=tmp_path / out_name,
               controller="pd", duration=duration) as run:
        path = run.connection_files["joint2"]
        conn = run.connections["joint2"]
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
        assert conn["joint"] == "joint2" and conn["schema_version"] == 1
        assert conn["keys"]["cmd"] == f"apac/{conn['robot']}/joint2/cmd"
        agent = run_apac.run([sys.executable, script, str(path)], timeout=DEADLINE_S)
        result = run.wait(timeout=DEADLINE_S)
    assert not path.exists()  # the private folder went with the run
    pids = [run.pid, *json.loads((run.out / "processes.json").read_text()).values()]
    assert not [p for p in pids if alive(p)]  # apac.start ended every process it started
    return agent, result


@pytest.mark.timeout(300)
def test_outside_agent_reaches_ok_in_lockstep_and_equals_the_inprocess_run(run_apac,
                                                                              tmp_path):
    cfg = realtime_100hz_config(tmp_path, max_error_deg=90.0)
    agent, result = _drive(run_apac, cfg, tmp_path, str(EXAMPLE), "lockstep", "zenoh")
    assert agent.returncode == 0, agent.stderr[-2000:]
    assert "100 commands, last cycle 99" in agent.stdout
    assert result.outcome == "ok" and result.exit_code == 0, result.reasons
    m = result.metrics
    assert m["authenticated"] and m["cycles"] == 100 and m["dropped_by_reason"] == {}
    assert m["external"] == ["joint2"]
    r = inproc_metrics(cfg, "pd", duration_s=1.0)
    for k in ("rms_error_deg", "max_error_deg", "max_abs_command"):
        assert m[k] == r[k], k  # to the bit
    print(f"outside agent, lockstep: rms {m['rms_error_deg']} deg == in process")


@pytest.mark.realtime
@pytest.mark.timeout(300)
def test_outside_agent_reaches_ok_in_real_time(run_apac, tmp_path):
    cfg = realtime_100hz_config(tmp_path, max_error_deg=90.0)
    agent, result = _drive(run_apac, cfg, tmp_path, str(EXAMPLE), "realtime", "rt", 2.0)
    assert agent.returncode == 0, agent.stderr[-2000:]
    m = result.metrics
    assert result.outcome == "ok", result.reasons
    assert m["clock"] == "realtime" and m["cycles"] == 200
    print(f"outside agent, real time: rms {m['rms_error_deg']} deg, deadline misses "
          f"{m['deadline_misses']} / {m['cycles']}")


SPY = [  # the example, plus a look at joint 1: its state, its info, and puts on its cmd
    ("                                        congestion_control=zenoh.CongestionControl.BLOCK)\n",
     "                                        congestion_control=zenoh.CongestionControl.BLOCK)\n"
     "    other = keys[\"cmd\"].replace(joint, \"joint1\")\n"
     "    spied = []\n"
     "    spy = session.declare_subscriber(keys[\"state\"].replace(joint, \"joint1\"),\n"
     "                                     lambda s: spied.append(1))\n"
     "    infos = list(session.get(keys[\"info\"].replace(joint, \"joint1\"), timeout=1.0))\n"
     "    foreign = 0\n"),
    # the foreign put goes before the joint's own command, as the command goes (express,
    # BLOCK): the last cycle's own command ends the run, and a put after it (a batched one,
    # or one dropped by a full queue under load) could miss a plant that has stopped counting
    ("        cmd_pub.put(answer, attachment=TOKEN)\n        commands += 1\n",
     "        session.put(other, msgpack.packb({\"v\": 1, \"cycle\": c, \"mode\": mode,\n"
     "                                          \"value\": 50.0}), attachment=TOKEN,\n"
     "                    express=True, congestion_control=zenoh.CongestionControl.BLOCK)\n"
     "        foreign += 1\n"
     "        cmd_pub.put(answer, attachment=TOKEN)\n        commands += 1\n"),
    ("    token.undeclare()\n",
     "    token.undeclare()\n    spy.undeclare()\n"
     "    print(f\"spy: states {len(spied)} info {sum(r.ok is not None for r in infos)} \"\n"
     "          f\"foreign {foreign}\", flush=True)\n"),
]


@pytest.mark.timeout(300)
def test_acl_keeps_the_outside_agent_off_another_joint(run_apac, tmp_path):
    """The outside agent of joint 2 subscribes to joint 1's state, asks joint 1's info and
    puts a 50 N m command on joint 1's cmd every cycle: it gets neither the state nor the
    info (ACL), every put is dropped and counted for joint 1, and the run is the clean run to
    the bit."""
    cfg = realtime_100hz_config(tmp_path, max_error_deg=90.0)
    spy = variant(tmp_path, "spy_agent", SPY)
    agent, result = _drive(run_apac, cfg, tmp_path, spy, "lockstep", "spy")
    assert agent.returncode == 0, agent.stderr[-2000:]
    line = next(x for x in agent.stdout.splitlines() if x.startswith("spy:"))
    assert line == "spy: states 0 info 0 foreign 100", line
    m = result.metrics
    assert result.outcome == "ok", result.reasons
    assert m["unbound_sender_by_joint"] == {"joint1": 100}
    drops = dict(m["dropped_by_reason"])
    assert drops.pop("unbound_sender", 0) == 100, m["dropped_by_reason"]
    # on a loaded host a lockstep cycle can wait past agent_timeout_s: the plant sends its
    # state again, the agent answers it again, and the one too many is dropped (duplicate or
    # stale), at most one a state sent again
    assert set(drops) <= {"duplicate", "stale"}, m["dropped_by_reason"]
    assert sum(drops.values()) <= m["resent_states"], (drops, m["resent_states"])
    _, clean = _drive(run_apac, cfg, tmp_path, str(EXAMPLE), "lockstep", "clean")
    for k in ("rms_error_deg", "max_error_deg", "max_abs_command"):
        assert m[k] == clean.metrics[k], k


@pytest.mark.timeout(200)
def test_start_ends_every_process_it_started_when_the_block_is_left_early(run_apac, tmp_path):
    """No agent ever comes: leaving the ``with`` block stops the run waiting at its start
    barrier (interrupted) and leaves no process of it alive; a run that refuses its input
    raises at once, with exit code 2."""
    cfg = realtime_100hz_config(tmp_path, max_error_deg=90.0)
    with start(cfg, external=["joint2"], out=tmp_path / "early", controller="pd") as run:
        assert run.running()
        pids = [run.pid]
        deadline = 30
        while len(pids) < 3 and deadline:  # the plant and joint 1's agent, once recorded
            with contextlib.suppress(OSError, ValueError):
                pids = [run.pid, *json.loads((run.out / "processes.json").read_text())
                        .values()]
            deadline -= 1
            time.sleep(0.5)
        assert len(pids) == 3
    assert not [p for p in pids if alive(p)]
    assert run.stop().outcome in ("interrupted", "aborted") and run.stop().exit_code != 0
    with pytest.raises(StartError) as bad, start(cfg, external=["elbow"],
                                                 out=tmp_path / "bad"):
        pass
    assert bad.value.exit_code == 2 and "no such joint" in str(bad.value)


@pytest.mark.timeout(300)
def test_every_joint_outside_equals_the_inprocess_run(run_apac, tmp_path):
    """``external=["joint1", "joint2"]``: two copies of the example, one per joint, each with
    its own connection file (its own credentials and token only); the run equals the
    in-process PD run to the bit."""
    cfg = realtime_100hz_config(tmp_path, max_error_deg=90.0)
    with start(cfg, external=["joint1", "joint2"], out=tmp_path / "both", controller="pd",
               duration=1.0) as run:
        files = run.connection_files
        assert set(files) == {"joint1", "joint2"}
        c1, c2 = run.connections["joint1"], run.connections["joint2"]
        assert c1["session_token"] != c2["session_token"] and c1["user"] == "agent-joint1"
        assert c2["password"] not in files["joint1"].read_text()
        agents = [run_apac.start([sys.executable, str(EXAMPLE), str(files[j])])
                  for j in ("joint1", "joint2")]
        result = run.wait(timeout=DEADLINE_S)
        for a in agents:
            out, err = a.communicate(timeout=DEADLINE_S)
            assert a.returncode == 0 and "100 commands" in out, err[-2000:]
    assert result.outcome == "ok", result.reasons
    assert json.loads((run.out / "processes.json").read_text()).keys() == {"plant"}
    r = inproc_metrics(cfg, "pd", duration_s=1.0)
    for k in ("rms_error_deg", "max_error_deg", "max_abs_command"):
        assert result.metrics[k] == r[k], k
