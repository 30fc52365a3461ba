"""``apac run CONFIG --transport can --external JOINT`` start to end: the run starts the plant
and the other joints' agents, prints the endpoint line, and the user's moteus script
(docs/examples/moteus_external.py, ``moteus.Controller`` over ``zenoh_can``) drives that joint
from a separate process until the run ends. This is also the vendor client across processes
over ``zenoh_can``.

The test config (a variant of configs/two_link_moteus.toml):
- joint 2's reference is constant (``amplitude_deg = 0``): the script holds the starting angle,
  so its error is the sag of its own PD, not a reference it does not follow;
- ``[joints.joint2.acceptance] max_error_deg = 45``: that PD (16 N m/rad, 0.3 N m s/rad) lets
  joint 2 sag under gravity and the coupling of joint 1's 60 deg swing, up to about 27 deg
  measured; the default bound (5 deg) is APAC's;
- ``drive.watchdog_s = 0.5`` (0.05 in the config): a shared 2-core machine can stall a client
  for tens of ms; the latch itself is tested in tests/vendor_clients_test.py.
Every process has a deadline and is killed by its PID at the end.
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time

import pytest

from bus.can.interfaces.zenoh_can import ENV_ENDPOINT
from bus.zenoh.session import free_tcp_port

from .conftest import ROOT, config_variant

DEADLINE_S = 90.0
SCRIPT = ROOT / "docs" / "examples" / "moteus_external.py"


def _lines(stream, out: queue.Queue[str]) -> None:
    for line in stream:
        out.put(line.rstrip("\n"))


def _wait_line(lines: queue.Queue[str], text: str, proc: subprocess.Popen) -> str:
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            if proc.poll() is not None:
                break
            continue
        if text in line:
            return line
    raise AssertionError(f"no line with {text!r} from pid {proc.pid} (rc={proc.poll()})")


@pytest.mark.timeout(240)
@pytest.mark.realtime
def test_external_moteus_script_drives_its_joint_start_to_end(run_apac, tmp_path):
    pytest.importorskip("moteus", reason="the outside controller uses moteus "
                                         "(pip install -e '.[test]')")
    cfg = config_variant(tmp_path, "two_link_moteus.toml", replacements=[
        ("amplitude_deg = 45.0", "amplitude_deg = 0.0"), ("watchdog_s = 0.05", "watchdog_s = 0.5")],
        append="\n[joints.joint2.acceptance]\nmax_error_deg = 45.0\n")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", **{ENV_ENDPOINT: ep})
    out = tmp_path / "out"
    # 1 s (500 cycles), as the ODrive client's run below: the real-time phase is exclusive
    run = run_apac("run", cfg, "--transport", "can", "--external", "joint2", "--duration", "1",
                   "--out", out, "--no-plots", "--no-progress", out_dir=out, env=env, cwd=tmp_path)
    lines: queue.Queue[str] = queue.Queue()
    for stream in (run.stdout, run.stderr):
        threading.Thread(target=_lines, args=(stream, lines), daemon=True).start()
    line = _wait_line(lines, "waiting for an outside controller on joint joint2", run)
    assert "moteus id 2" in line and f"{ENV_ENDPOINT}={ep}" in line, line
    # the script outlives the run (30 s): it drives joint 2 until the run ends
    script = run_apac.start([sys.executable, str(SCRIPT), "30"], env=env, cwd=tmp_path)
    s_out, s_err = script.communicate(timeout=DEADLINE_S)
    rc = run.wait(timeout=DEADLINE_S)
    time.sleep(0.2)  # the readers drain the run's last lines
    said = "\n".join(lines.get() for _ in range(lines.qsize()))
    assert rc == 0, f"run: {said}\nscript: {s_out} {s_err[-2000:]}"
    assert script.returncode == 0, s_err[-2000:]
    words = s_out.split()
    assert words[0] == "moteus_external:" and "run ended" in s_out, s_out
    sent = int(words[1])

    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and m["completed"] and m["clock"] == "realtime"
    assert m["cycles"] == 500 and m["faults"] == []
    by_joint = m["can"]["commands_by_joint"]
    # the script's commands reached the plant (one per reply, so at most one per cycle,
    # plus the final stop), and they were applied: joint 2 was commanded a torque
    assert 0 < by_joint["joint2"] <= sent + 1 and by_joint["joint1"] > 0
    assert m["max_abs_command"][1] > 0.5  # N m: at least a quarter of the gravity load
    assert m["max_error_deg"][1] < 45.0 and m["rms_error_deg"][0] < 5.0
    print(f"external joint2: commands {by_joint}, max error {m['max_error_deg'][1]:.2f} deg, "
          f"deadline misses {m['deadline_misses']} / {m['cycles']}, outcome {m['outcome']}")


ODRIVE_CLIENT = r"""
import asyncio, math, sys
import can
from odrive_can import ODriveCAN

KP, KD = 16.0, 0.3  # N m/rad, N m s/rad: hold the first estimate
TURN = 2 * math.pi
bus = can.Bus(interface="zenoh_can", channel="apac")
odrv = ODriveCAN(axis_id=int(sys.argv[1]), can_bus=bus)
seen = []

def feedback(msg, drv):  # every Get_Encoder_Estimates (turns, turns/s): one torque command
    pos, vel = msg.data["Pos_Estimate"] * TURN, msg.data["Vel_Estimate"] * TURN
    seen.append(pos)
    drv.set_input_torque(KP * (seen[0] - pos) - KD * vel)

async def main():
    odrv.feedback_callback = feedback
    odrv.set_controller_mode("TORQUE_CONTROL", "PASSTHROUGH")
    odrv.set_axis_state_no_wait("CLOSED_LOOP_CONTROL")  # arming: the drive's "ready"
    await asyncio.wait_for(odrv.start(), 60)  # the first heartbeat: the run has started
    odrv.check_alive()
    odrv.check_errors()
    state = odrv.axis_state
    n = -1
    while n != len(seen):  # no estimate for 1 s: the run has ended
        n = len(seen)
        await asyncio.sleep(1.0)
    odrv._running = False
    print("odrive_external:", len(seen), state, flush=True)

asyncio.run(main())
bus.shutdown()
"""


@pytest.mark.timeout(240)
@pytest.mark.realtime
def test_external_odrive_can_client_drives_its_joint_across_processes(run_apac, tmp_path):
    pytest.importorskip("odrive_can", reason="the outside controller uses odrive-can "
                                             "(pip install -e '.[test]')")
    cfg = config_variant(tmp_path, "two_link_odrive.toml", replacements=[
        ("amplitude_deg = 45.0", "amplitude_deg = 0.0"), ("watchdog_s = 0.05", "watchdog_s = 0.5")],
        append="\n[joints.joint2.acceptance]\nmax_error_deg = 45.0\n")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = dict(os.environ, PYTHONUNBUFFERED="1", **{ENV_ENDPOINT: ep})
    out = tmp_path / "out"
    run = run_apac("run", cfg, "--transport", "can", "--external", "joint2", "--duration", "1",
                   "--out", out, "--no-plots", "--no-progress", out_dir=out, env=env, cwd=tmp_path)
    lines: queue.Queue[str] = queue.Queue()
    for stream in (run.stdout, run.stderr):
        threading.Thread(target=_lines, args=(stream, lines), daemon=True).start()
    line = _wait_line(lines, "waiting for an outside controller on joint joint2", run)
    assert "ODrive node 2" in line and f"{ENV_ENDPOINT}={ep}" in line, line
    client = run_apac.start([sys.executable, "-c", ODRIVE_CLIENT, "2"], env=env, cwd=tmp_path)
    c_out, c_err = client.communicate(timeout=DEADLINE_S)
    rc = run.wait(timeout=DEADLINE_S)
    time.sleep(0.2)
    said = "\n".join(lines.get() for _ in range(lines.qsize()))
    assert rc == 0, f"run: {said}\nclient: {c_out} {c_err[-2000:]}"
    assert client.returncode == 0, c_err[-2000:]
    words = c_out.split()
    assert words[0] == "odrive_external:" and words[2] == "CLOSED_LOOP_CONTROL", c_out
    estimates = int(words[1])

    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and m["completed"] and m["can"]["protocol"] == "odrive"
    assert m["cycles"] == 500 and m["faults"] == []
    by_joint = m["can"]["commands_by_joint"]
    # one Set_Input_Torque per estimate the client read, each applied to joint 2
    assert 0 < by_joint["joint2"] <= estimates <= m["cycles"] and by_joint["joint1"] > 0
    assert m["max_abs_command"][1] > 0.5
    assert m["max_error_deg"][1] < 45.0 and m["rms_error_deg"][0] < 5.0
    print(f"external joint2: commands {by_joint}, max error {m['max_error_deg'][1]:.2f} deg, "
          f"deadline misses {m['deadline_misses']} / {m['cycles']}, outcome {m['outcome']}")
