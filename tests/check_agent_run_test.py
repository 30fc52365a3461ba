"""``apac check-agent``: the example agent meets every requirement of the wire specification,
and each broken copy of it (one line changed) fails on its own requirement, the others met,
not applicable or not judged (a run that never starts leaves nothing to judge them on).
"""

from __future__ import annotations

import json
import sys

import pytest

from .conftest import apac_cmd, realtime_100hz_config
from .outside_agent_run_test import EXAMPLE, variant

PUT = "        cmd_pub.put(answer, attachment=TOKEN)\n        commands += 1\n"
BROKEN = {  # name -> (replacements of the example, the requirement it breaks, clock)
    "no_ready": ([("            ready_pub.put(ready, attachment=TOKEN)\n",
                   "            pass  # never ready\n")], "ready", "lockstep"),
    "twice": ([(PUT, PUT.replace("        commands", "        cmd_pub.put(answer, "
                                 "attachment=TOKEN)\n        commands"))],
              "one_command_per_cycle", "lockstep"),
    "wrong_mode": ([('"mode": mode, "value"', '"mode": "voltage", "value"')],
                   "mode_and_unit", "lockstep"),
    "no_token": ([('TOKEN = bytes.fromhex(conn["session_token"])', "TOKEN = None")],
                 "token", "lockstep"),
    "slow": ([(PUT, '        time.sleep(0.9 * conn["control_period_s"])\n' + PUT)],
             "deadline", "realtime"),
    "ignores_stop": ([('if msg.get("kind") == "stop":', 'if msg.get("kind") == "never":')],
                     "leaves_at_stop", "lockstep"),
    "foreign_put": ([(PUT, PUT + '        session.put(keys["cmd"].replace(joint, "joint1"), '
                      'answer, attachment=TOKEN)\n')], "own_joint_only", "lockstep"),
}


# the agent's ready and the run's start, from launching the agent: the agents whose run never
# starts (no ready, no token) are judged at the end of it (8 s); for every other agent it is
# only a limit, which a loaded host's start-up (a plant, a supervisor and the agent's
# interpreter) went over once at 8 s (load 10 to 20; the run then had no cycle to judge)
NEVER_READY_TIMEOUT_S = 8
READY_TIMEOUT_S = 60
# a lockstep plant that gets no valid command waits cycle_timeout_s and then the rejoin grace
# (10 s each by default) before it aborts, sending the open cycle's state again every 0.25 s:
# the wrong-mode agent answers each copy with a refused command (20 s of them). 1 s each
# here: the run still aborts on the refused commands (6 of them to judge: 24 s -> 7 s)
SHORT_WAIT = ("[transport]\n", "[transport]\ncycle_timeout_s = 1.0\n"), \
    ("[agent]\n", "[transport.faults]\nrejoin_grace_s = 1.0\n\n[agent]\n")


def _check(run_apac, tmp_path, script: str, clock: str, name: str,
           max_error_deg: float = 90.0):
    cfg = realtime_100hz_config(tmp_path, max_error_deg=max_error_deg)
    if name == "wrong_mode":
        text = cfg.read_text()
        for old, new in SHORT_WAIT:
            assert old in text, old
            text = text.replace(old, new, 1)
        cfg.write_text(text)
    out = tmp_path / f"check-{name}"
    ready_timeout = NEVER_READY_TIMEOUT_S if name in ("no_ready", "no_token") \
        else READY_TIMEOUT_S
    done = run_apac.run(apac_cmd("check-agent", cfg, "--joint", "joint2", "--controller", "pd",
                                 "--clock", clock, "--duration", "1", "--out", out,
                                 "--ready-timeout", ready_timeout, "--", sys.executable,
                                 script),
                        timeout=240)
    report = json.loads((out / "check.json").read_text())
    return done, {r["name"]: r for r in report["requirements"]}, report


@pytest.mark.timeout(300)
@pytest.mark.parametrize("clock", ["lockstep",
                                   pytest.param("realtime", marks=pytest.mark.realtime)])
def test_check_agent_passes_the_example(run_apac, tmp_path, clock):
    done, reqs, report = _check(run_apac, tmp_path, str(EXAMPLE), clock, "example")
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert report["all_met"] and report["outcome"] == "ok"
    assert "check-agent: every requirement met" in done.stdout
    expected_deadline = "not applicable" if clock == "lockstep" else "met"
    assert {n: r["status"] for n, r in reqs.items()} == {
        "ready": "met", "one_command_per_cycle": "met", "mode_and_unit": "met",
        "token": "met", "deadline": expected_deadline, "leaves_at_stop": "met",
        "own_joint_only": "met"}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.realtime) if b[2] == "realtime" else n
    for n, b in BROKEN.items()])
def test_check_agent_fails_each_broken_agent_on_its_own_requirement(run_apac, tmp_path,
                                                                    name):
    replacements, broken, clock = BROKEN[name]
    script = variant(tmp_path, name, replacements)
    done, reqs, report = _check(run_apac, tmp_path, script, clock, name)
    assert done.returncode == 1, done.stdout[-3000:] + done.stderr[-2000:]
    assert not report["all_met"]
    failed = {n for n, r in reqs.items() if r["status"] == "failed"}
    assert failed == {broken}, {n: (r["status"], r["detail"]) for n, r in reqs.items()}
    assert f"check-agent: not met: {broken}" in done.stdout  # the failed one, first
    print(f"{name}: {broken}: {reqs[broken]['detail']}")


@pytest.mark.timeout(300)
def test_a_compliant_agent_in_a_failed_run_does_not_exit_0(run_apac, tmp_path):
    """Every rule followed, but the run loses tracking (the 100 Hz PD gains against a 5 deg
    bound): the report says so and the exit code is 1."""
    done, reqs, report = _check(run_apac, tmp_path, str(EXAMPLE), "lockstep", "lost",
                                max_error_deg=5.0)
    assert report["all_met"] and report["outcome"] == "tracking_lost"
    assert done.returncode == 1
    assert "every requirement met; but the run's outcome is tracking_lost" in done.stdout
