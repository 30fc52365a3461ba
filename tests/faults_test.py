"""Faults: a killed agent's drive latches its watchdog; restart from a checkpoint; message
loss. Real processes over Zenoh on loopback (started by hand, as `apac plant` / `apac agent`
on several hosts would be), each with a timeout and killed by PID at the end."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time

import msgpack
import pytest

from apac.telemetry import read_mcap_cycles
from bus.zenoh.session import endpoint, free_tcp_port

from .conftest import config_variant, wait_for

# lockstep that tolerates a silent agent: wait cycle_timeout_s per cycle for it, never declare
# it absent (the plant then advances in slow motion and the drive watchdog, on simulated
# time, latches)
TOLERANT = """
[transport]
on_missing = "hold"
cycle_timeout_s = {cycle_timeout_s}
[transport.faults]
agent_timeout_s = 1000.0
policy = "{policy}"
"""


def _apac(run_apac, *args):
    """``apac ...``, its stderr lines collected (``run_apac.stderr[pid]``)."""
    return run_apac(*args, stdout=subprocess.DEVNULL, collect_stderr=True)


def _start(run_apac, cfg, out, ckpt_dir):
    ep = endpoint(free_tcp_port())
    plant = _apac(run_apac, "plant", cfg, "--listen", ep, "--out", out, "--no-progress",
                  "--no-plots")  # the plots: tests/user_facing_test.py
    agents = {j: _apac(run_apac, "agent", cfg, "--joint", j, "--connect", ep, "--checkpoint-dir",
                             ckpt_dir) for j in ("joint1", "joint2")}
    return ep, plant, agents


def _fault_line(run_apac, plant):
    return next((x for x in run_apac.stderr[plant.pid] if "watchdog latched" in x), None)


@pytest.mark.timeout(150)
@pytest.mark.parametrize("policy", ["continue", "stop"])
def test_killed_agent_latches_its_drive_and_the_policy_decides(run_apac, tmp_path, policy):
    # joint2's agent is killed once it has written its first checkpoint, of cycle 400
    # (t = 0.1 s: the run is going); from there on every cycle waits cycle_timeout_s for it
    # (slow motion: 5 ms a cycle, more on a loaded host), so the run lasts 1200 cycles
    # (0.3 s): the latch 200 cycles after the kill and 600 of margin for a late kill. (Killed
    # at the first telemetry flush, 2000 cycles, of a 1.5 s run, it spent 4000 cycles in slow
    # motion: 20 to 40 s.)
    cfg = config_variant(tmp_path, "two_link.toml",
                         [("duration_s = 4.0", "duration_s = 0.3"),
                          ('mode = "auto"', 'mode = "auto"\ncheckpoint_interval_s = 0.1')],
                         append=TOLERANT.format(policy=policy, cycle_timeout_s=0.005))
    out, ckpt_dir = tmp_path / "run", tmp_path / "ckpt"
    _, plant, agents = _start(run_apac, cfg, out, ckpt_dir)
    ckpt = ckpt_dir / "two_link-joint2.ckpt"
    wait_for(lambda: ckpt.exists() and msgpack.unpackb(ckpt.read_bytes())["cycle"] >= 400, 60,
             "the run to be going (a checkpoint after t = 0.1 s)")
    agents["joint2"].send_signal(signal.SIGKILL)
    t_kill = time.time()
    plant.wait(120)
    m = json.loads((out / "metrics.json").read_text())
    assert [f["joint"] for f in m["faults"]] == ["joint2"]
    fault = m["faults"][0]
    assert fault["kind"] == "watchdog"
    wall_to_latch = fault["wall_clock"] - t_kill
    print(f"kill -> latch: {wall_to_latch:.3f} s wall (slow-motion lockstep), "
          f"latched at t = {fault['t_s']:.4f} s")
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    at = next(c for c in cycles if c["fault"][1])  # first cycle that shows the latch
    # zero torque from the latch on; joint1 unaffected
    assert all(c["command"][1] == 0.0 for c in cycles if c["cycle"] >= at["cycle"])
    assert at["fault"][0] == (4 if policy == "stop" else 0)
    if policy == "stop":
        assert m["stopped_by_policy"]["joint"] == "joint2" and not m["completed"]
        assert cycles[-1]["fault"] == [4, 5]  # joint1 stopped by policy, joint2 watchdog+stop
    else:  # every cycle runs; joint2, unpowered, falls: the verdict says so (exit 1)
        assert m["cycles"] == 1200 and m["outcome"] == "faulted" and not m["completed"]
        assert m["reasons"][0].startswith("joint2: drive fault (watchdog) latched at cycle")
        assert m["rms_error_deg"][0] < 0.05  # the other joint goes on tracking
    if policy == "stop":
        assert m["outcome"] == "faulted"
    assert plant.returncode == 1


@pytest.mark.timeout(200)
def test_agent_restart_restores_the_checkpoint_and_recovers(run_apac, tmp_path):
    cfg = config_variant(tmp_path, "two_link.toml",
                         [("duration_s = 4.0", "duration_s = 2.0"),
                          ('mode = "auto"', 'mode = "auto"\ncheckpoint_interval_s = 0.1')],
                         append=TOLERANT.format(policy="continue", cycle_timeout_s=0.05)
                         # joint2 falls while its agent is dead: with its bound at 45 deg the
                         # latch is reported and the run is still ok (policy continue)
                         + "\n[joints.joint2.acceptance]\nmax_error_deg = 45.0\n"
                         # its watchdog 10 ms: the latch 40 slow cycles (2 s) after the kill
                         + "[joints.joint2.drive]\nwatchdog_s = 0.01\n")
    # While joint2's agent is down the plant advances one cycle per cycle_timeout_s of wall
    # time, with joint2's drive latched (limp). The restarted agent takes seconds to come up,
    # more on a busy machine: at 5 ms per cycle an 8 s start left joint2 limp for 0.4 s of
    # simulated time and the plant diverged during the rejoin (reproduced by delaying the
    # restart). At 50 ms per cycle the same 8 s are 0.04 s of simulated time, so what the
    # test checks (restored state, re-arm, recovery within 1 s) no longer depends on the
    # speed of the machine. The latch itself then takes watchdog_s / Tc cycles of 50 ms: 10 s
    # at the 50 ms watchdog of the config, 2 s at joint2's 10 ms here. The run lasts 2 s:
    # the clear comes at about t = 0.55 s, and the recovery is judged from 1 s after it.
    out, ckpt_dir = tmp_path / "run", tmp_path / "ckpt"
    ep, plant, agents = _start(run_apac, cfg, out, ckpt_dir)
    ckpt = ckpt_dir / "two_link-joint2.ckpt"
    wait_for(lambda: ckpt.exists() and msgpack.unpackb(ckpt.read_bytes())["cycle"] >= 2000, 90,
             "a checkpoint after t = 0.5 s")
    agents["joint2"].send_signal(signal.SIGKILL)
    agents["joint2"].wait(10)
    saved = msgpack.unpackb(ckpt.read_bytes())
    wait_for(lambda: _fault_line(run_apac, plant), 90, "the watchdog latch")
    resumed = _apac(run_apac, "agent", cfg, "--joint", "joint2", "--connect", ep, "--resume",
                          "--checkpoint-dir", ckpt_dir)
    assert plant.wait(150) == 0, "".join(run_apac.stderr[plant.pid])
    resumed.wait(30)
    restored = msgpack.unpackb((ckpt_dir / "two_link-joint2.ckpt.restored").read_bytes())
    assert restored == saved["controller"]  # exactly the checkpointed adaptive state
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and "policy 'continue' and every bound held" in m["reasons"][0]
    clear = m["fault_clears"][0]
    assert clear["joint"] == "joint2"
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    after = [c for c in cycles if clear["t_s"] <= c["t"]]
    worst_before = max(abs(c["error"][1]) for c in after[:100])
    settle = [c for c in after if c["t"] >= clear["t_s"] + 1.0]
    assert settle, "the run must last 1 s past the clear"
    bound = math.radians(0.05)
    assert max(abs(c["error"][1]) for c in settle) < bound, (worst_before, bound)
    recovered_at = next(c["t"] for c in after
                        if all(abs(d["error"][1]) < bound for d in after if d["t"] >= c["t"]))
    print(f"restart: fault cleared at t = {clear['t_s']:.3f} s, error back under 0.05 deg "
          f"after {recovered_at - clear['t_s']:.3f} s (peak {math.degrees(worst_before):.2f} deg)")


@pytest.mark.timeout(150)
def test_five_percent_loss_stays_stable(run_apac, tmp_path):
    # 0.5 s (2000 cycles): each lost message is a 6 ms wait, so the run is the losses' time
    # (about 200 states and 200 commands: 2.4 s) plus its cycles; the draws are seeded
    cfg = config_variant(tmp_path, "two_link.toml", [("duration_s = 4.0", "duration_s = 0.5")],
                         append="""
[transport]
on_missing = "hold"
cycle_timeout_s = 0.006
[transport.faults]
drop_state = 0.05
drop_command = 0.05
seed = 7
""")
    out = tmp_path / "run"
    p = _apac(run_apac, "run", cfg, "--transport", "zenoh", "--out", out, "--no-plots",
                    "--no-progress")
    assert p.wait(140) == 0, "".join(run_apac.stderr[p.pid])
    m = json.loads((out / "metrics.json").read_text())
    inj = m["injected"]
    # 2000 cycles x 2 joints x 5 %: about 200 states lost, and 5 % of the rest's commands
    assert 150 < inj["states_dropped"] < 250 and 150 < inj["commands_dropped"] < 250
    # every lost state or command is a held command at the plant; any other held command is
    # one that was merely later than the wait on a loaded machine, and it is then counted
    # when it arrives, as stale
    lost = inj["states_dropped"] + inj["commands_dropped"]
    late = m["dropped_by_reason"].get("stale", 0)
    assert lost <= m["dropped_by_reason"]["missing"] <= lost + late + 2
    assert m["stable"] and max(m["rms_error_deg"]) < 0.05
    print(f"5 % loss: rms error {m['rms_error_deg']} deg, injected {inj}")

