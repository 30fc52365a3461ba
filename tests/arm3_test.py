"""Any fixed-base URDF robot: the three-joint spatial arm ``configs/arm3.toml``.

It runs from its config alone (``apac run configs/arm3.toml --transport inproc``) with a
different actuator and drive kind per joint, hence mixed agent modes (current, voltage, torque
with mode = auto), one trajectory of each kind, and tracks within 0.005 deg rms (second half of
4 s) on every joint, at least 10x better than PD with the same gains. A short lockstep run over
Zenoh (a plant and three agent processes, the three modes at once) equals the in-process run to
the bit. The stick figure and the Fig. 10-11 style plots work for it too.
"""

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from apac.build import build_model, sampled_data_warnings
from apac.cli import main
from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.stick_figure import ChainGeometry, plot_biped_figures, plot_stick_figure
from apac.telemetry import read_mcap_cycles

from .conftest import alive

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "arm3.toml"
JOINTS = ["base_yaw", "shoulder_pitch", "elbow_pitch"]
BOUND_DEG = 0.005


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("arm3")
    rc = main(["run", str(CONFIG), "--transport", "inproc", "--out", str(out), "--no-progress"])
    return rc, out, json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def inproc():
    cfg = load_config(CONFIG)
    return cfg, run_inproc(cfg, "apac", None, progress=False), run_inproc(
        cfg, "pd", None, progress=False)


@pytest.mark.system  # a whole robot's run (4 s), in process
def test_runs_from_its_config_alone(cli_run):
    rc, out, m = cli_run
    assert rc == 0
    assert m["joints"] == JOINTS and m["stable"] and m["transport"] == "inproc"
    assert m["duration_s"] == pytest.approx(4.0)
    for name in ("metrics.json", "telemetry.mcap", "errors.png", "commands.png"):
        assert (out / name).stat().st_size > 0
    ph = m["phases_s"]  # the plots, drawn after the verdict, join the phases
    assert set(ph) == {"startup", "loop", "finish", "plots", "total"}
    assert ph["plots"] > 0 and ph["loop"] >= m["wall_s"]


@pytest.mark.system  # a whole robot's run (4 s), in process
def test_modes_are_mixed_as_configured(cli_run):
    m = cli_run[2]
    assert m["drives"] == ["current", "voltage", "torque"]
    assert m["modes"] == ["current", "voltage", "torque"]
    assert m["command_unit"] == ["A", "V", "N m"]


def test_actuators_and_trajectories_differ_per_joint():
    cfg = load_config(CONFIG)
    assert len({j.actuator for j in cfg.joints}) == 3
    assert [j.trajectory["kind"] for j in cfg.joints] == ["cosine", "quintic", "periodic_spline"]
    assert [j.drive.advertise_torque_constant for j in cfg.joints][1] is False
    assert sampled_data_warnings(cfg, build_model(cfg), [j.drive.kind for j in cfg.joints]) == []


def test_the_arm_is_spatial():
    pm = build_model(load_config(CONFIG)).pin_model
    d = pm.createData()
    tool = pm.getFrameId("tool_point")

    def tip(q):
        pin.framesForwardKinematics(pm, d, np.array(q, dtype=float))
        return d.oMf[tool].translation.copy()

    p0 = tip([0, 0, 0])
    assert p0 == pytest.approx([0.75, 0.0, 0.3])
    assert tip([np.pi / 2, 0, 0]) == pytest.approx([0.0, 0.75, 0.3])  # yaw about z
    assert tip([0, np.pi / 2, 0]) == pytest.approx([0.0, 0.0, 1.05])  # positive pitch raises
    assert tip([0, 0, np.pi / 2])[2] == pytest.approx(0.3 + 0.35)


@pytest.mark.system  # a whole robot's run (4 s), in process
def test_tracks_within_the_bound_and_beats_pd(cli_run, inproc):
    m = cli_run[2]
    assert max(m["rms_error_deg"]) <= BOUND_DEG, m["rms_error_deg"]
    _, apac, pd = inproc
    for k, name in enumerate(JOINTS):
        assert pd.metrics["rms_error_rad"][k] >= 10 * apac.metrics["rms_error_rad"][k], name


ZENOH_DURATION = 0.05  # 200 cycles of 0.25 ms


@pytest.mark.timeout(240)
def test_lockstep_zenoh_run_with_mixed_modes_equals_inproc_to_the_bit(run_apac, tmp_path):
    """``apac run configs/arm3.toml --transport zenoh --duration 0.05``: four processes on
    loopback, current, voltage and torque mode at once. In lockstep every cycle's state and
    command equal the in-process run's exactly (telemetry and metrics)."""
    out = tmp_path / "z"
    p = run_apac("run", CONFIG, "--transport", "zenoh", "--duration", ZENOH_DURATION,
                 "--out", out, "--no-plots", "--no-progress", out_dir=out)
    _, stderr = p.communicate(timeout=200)
    assert p.returncode == 0, stderr
    pids = json.loads((out / "processes.json").read_text())
    assert len(pids) == 4 and not any(alive(pid) for pid in pids.values())
    m = json.loads((out / "metrics.json").read_text())
    ref = run_inproc(load_config(CONFIG, duration_s=ZENOH_DURATION), "apac", None,
                     progress=False, warn=lambda line: None)
    assert (m["transport"], m["clock"], m["completed"]) == ("zenoh", "lockstep", True)
    assert m["modes"] == ref.metrics["modes"] == ["current", "voltage", "torque"]
    assert m["cycles"] == ref.recorder.count == 200
    assert m["dropped_messages"] == 0
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    assert len(cycles) == 200
    rec = ref.recorder
    differ = [(c, key) for c in range(200) for key, arr in (
        ("q", rec.q), ("qdot", rec.qdot), ("current", rec.current), ("command", rec.command))
        if cycles[c][key] != arr[c].tolist()]
    assert differ == [], f"{len(differ)} (cycle, signal) differ from inproc, first {differ[:3]}"
    assert m["rms_error_rad"] == ref.metrics["rms_error_rad"]
    assert m["max_error_rad"] == ref.metrics["max_error_rad"]
    assert m["max_abs_command"] == ref.metrics["max_abs_command"]


@pytest.mark.system  # a whole robot's run (4 s), in process
def test_stick_figure_writes_a_png(inproc, tmp_path):
    cfg, apac, _ = inproc
    model = build_model(cfg)
    rec = apac.recorder
    geo = ChainGeometry(model)
    assert geo.point_names()[-1] == "tool_point"
    assert geo.default_trace() == [geo.index("tool_point")]  # no hip: the tool's path
    path = plot_stick_figure(model, rec.q[: rec.count], tmp_path / "stick.png",
                             control_period_s=rec.control_period_s, window=(0.0, 2.0),
                             snapshots=5, plane="xz", title="arm3")
    assert path.stat().st_size > 10_000
    with pytest.raises(ValueError):
        plot_stick_figure(model, rec.q[:10, :2], tmp_path / "bad.png")


@pytest.mark.system  # a whole robot's run (4 s), in process
def test_paper_style_figures_for_any_robot(inproc, tmp_path):
    cfg, apac, _ = inproc
    files = plot_biped_figures(apac.recorder, build_model(cfg), tmp_path, apac.metrics,
                               prefix="arm3")
    assert files == ["arm3_errors.png", "arm3_voltages.png", "arm3_stick.png"]
    for f in files:
        assert (tmp_path / f).stat().st_size > 10_000
