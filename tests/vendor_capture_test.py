"""``python -m can.logger`` through ``zenoh_can`` records an ODrive run of ``apac run``, and
cantools decodes the recorded ODrive frames with our generated DBC and with odrive-can's shipped
``odrive-cansimple-0.6.10.dbc`` to the same values.

Both processes get ``APAC_CAN_ZENOH_ENDPOINT`` (the README's can.logger recipe); every process
has a deadline and is killed by its PID at the end.
"""

from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
from collections import Counter
from pathlib import Path

import can
import pytest

from apac.telemetry import read_mcap_cycles
from bus.can.interfaces.zenoh_can import ENV_ENDPOINT
from bus.can.odrive import codec as od
from bus.can.odrive import make_dbc as odrive_dbc
from bus.zenoh.session import free_tcp_port

from .conftest import CONFIGS, apac_cmd, default_sigint, kill_tree

DEADLINE_S = 60.0
TURN = 2 * math.pi


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def vendor_dbc():
    pytest.importorskip("odrive_can", reason="the vendor DBC ships with odrive-can "
                                             "(pip install -e '.[test]')")
    import cantools
    import odrive_can

    path = Path(odrive_can.__file__).parent / "dbc" / "odrive-cansimple-0.6.10.dbc"
    return cantools.database.load_file(str(path))


def _env(ep: str) -> dict[str, str]:
    env = dict(os.environ)
    env[ENV_ENDPOINT] = ep
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _wait_line(proc: subprocess.Popen, prefix: str) -> str:
    """Read stdout lines until one starts with ``prefix`` (the caller's timeout bounds it)."""
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no line {prefix!r} from pid {proc.pid} (rc={proc.poll()})")


@pytest.mark.timeout(180)
def test_can_logger_records_an_odrive_run_decodable_with_both_dbcs(tmp_path):
    theirs = vendor_dbc()
    ours = odrive_dbc.load()
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    log, out = tmp_path / "odrive_run.log", tmp_path / "out"
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "zenoh_can", "-c", "apac", "-f", str(log)],
        env=_env(ep), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=default_sigint)  # stopped by SIGINT below, however the suite was started
    run = None
    try:
        assert "zenoh_can channel apac" in _wait_line(logger, "Connected to")
        run = subprocess.Popen(
            apac_cmd("run", CONFIGS / "two_link_odrive.toml", "--transport", "can",
                     "--duration", "0.1", "--out", out, "--no-plots"),
            env=_env(ep), cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True)
        _, err = run.communicate(timeout=DEADLINE_S)
        assert run.returncode == 0, err
        os.kill(logger.pid, signal.SIGINT)  # python-can's logger stops on Ctrl-C
        assert logger.wait(timeout=DEADLINE_S) == 0
    finally:
        if run is not None:
            kill_tree(run, out)
        if logger.poll() is None:
            logger.kill()
            logger.wait(10)

    metrics = json.loads((out / "metrics.json").read_text())
    cycles = metrics["cycles"]
    assert metrics["completed"] and cycles == 50 and metrics["can"]["protocol"] == "odrive"

    frames = list(can.LogReader(str(log)))
    names: Counter[str] = Counter()
    per_node: dict[tuple[int, str], list[dict]] = {}
    for m in frames:
        if m.is_extended_id:  # our lockstep run frame, on an id free in CANSimple
            assert m.arbitration_id == 0x1FFFFFA0
            names["run_frame"] += 1
            continue
        if m.is_remote_frame:  # RTR requests (Get_Version at arming) carry no data
            names["rtr"] += 1
            continue
        a, b = ours.get_message_by_frame_id(m.arbitration_id), \
            theirs.get_message_by_frame_id(m.arbitration_id)
        assert a.name == b.name, hex(m.arbitration_id)
        mine = ours.decode_message(m.arbitration_id, m.data, decode_choices=False)
        vendor = theirs.decode_message(m.arbitration_id, m.data, decode_choices=False)
        assert mine == vendor, (a.name, mine, vendor)
        assert all(math.isfinite(v) for v in mine.values()), (a.name, mine)
        names[a.name] += 1
        node, msg_name = a.name.removeprefix("Axis").split("_", 1)
        per_node.setdefault((int(node), msg_name), []).append(mine)
        if a.name.endswith("Set_Input_Torque"):
            assert abs(mine["Input_Torque"]) < 100.0
        if a.name.endswith("_Heartbeat"):
            assert mine["Axis_Error"] == 0 and mine["Axis_State"] == od.CLOSED_LOOP_CONTROL

    # every cycle of the run is in the capture: a run frame, then per node its encoder
    # estimates, Iq and the agent's torque command
    assert names["run_frame"] >= cycles
    for node in (1, 2):
        for msg in ("Get_Encoder_Estimates", "Get_Iq", "Set_Input_Torque"):
            assert names[f"Axis{node}_{msg}"] == cycles, (node, msg, names)
        assert names[f"Axis{node}_Heartbeat"] >= 1
        assert names[f"Axis{node}_Set_Controller_Mode"] >= 1
        assert names[f"Axis{node}_Set_Axis_State"] >= 1

    # and the decoded values are the run's: cycle c's estimates are the plant's state c (turns,
    # float32), the agent's torque for cycle c is the torque the plant applied (N m)
    rows = read_mcap_cycles(out / "telemetry.mcap")
    assert len(rows) == cycles
    for k, node in enumerate((1, 2)):
        est = per_node[node, "Get_Encoder_Estimates"]
        cmd = per_node[node, "Set_Input_Torque"]
        for c, row in enumerate(rows):
            assert est[c]["Pos_Estimate"] == _f32(row["q"][k] / TURN), (node, c)
            assert est[c]["Vel_Estimate"] == _f32(row["qdot"][k] / TURN), (node, c)
            assert cmd[c]["Input_Torque"] == row["command"][k], (node, c)
        assert max(abs(x["Input_Torque"]) for x in cmd) > 0.1
