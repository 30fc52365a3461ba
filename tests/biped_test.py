"""Acceptance: the six-link biped in single support (paper Section 4.2; docs/DESIGN.md section 3).

- ``configs/biped6.toml`` (the paper's gains): 4 s, stable in torque and in voltage mode, rms
  error over the second half at least 5x lower than decoupled PD with the same K and Lambda on
  every joint.
- ``configs/biped6_tuned.toml`` (per-joint tuned gains, benchmarks/tune_biped.py): at most
  0.05 deg on every joint in both modes, still at least 5x lower than PD with the same gains,
  and no sampling-rate chatter of the commands.

Every simulation runs at most once per module (a lazy cache), 8 runs of 4 s in all.
"""

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from apac.build import build_model, sampled_data_warnings
from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.stick_figure import plot_biped_figures

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PAPER = CONFIGS / "biped6.toml"
TUNED = CONFIGS / "biped6_tuned.toml"
JOINTS = ["stance_ankle", "stance_knee", "stance_hip", "swing_hip", "swing_knee", "swing_ankle"]
DRIVES = ["torque", "voltage"]


class Runs:
    """Runs each (config, drive, controller) once, on first use."""

    def __init__(self):
        self._cache = {}

    def get(self, path, drive, controller):
        key = (str(path), drive, controller)
        if key not in self._cache:
            warnings = []
            cfg = load_config(path, drive_kind=drive)
            outcome = run_inproc(cfg, controller, None, progress=False, warn=warnings.append)
            self._cache[key] = (outcome, warnings)
        return self._cache[key]


@pytest.fixture(scope="module")
def runs():
    return Runs()


def chatter_index(recorder):
    """Sampling-rate oscillation of each command relative to its size (second half): median
    |second difference| / 4 / rms (benchmarks/tune_biped.py; ~1e-6 when smooth, > 0.05 for a
    limit cycle at the sampling rate; isolated spikes do not count)."""
    u = recorder.command[: recorder.count]
    h = u[len(u) // 2:]
    return np.median(np.abs(np.diff(h, 2, axis=0)), axis=0) / 4.0 / np.sqrt(np.mean(h ** 2, axis=0))


# -- the robot -------------------------------------------------------------------------------

def test_joint_order_axes_and_upright_posture():
    cfg = load_config(PAPER)
    assert cfg.joint_names == JOINTS
    pm = build_model(cfg).pin_model
    assert all(pm.joints[i].shortname() == "JointModelRY" for i in range(1, pm.njoints))
    d = pm.createData()
    pin.forwardKinematics(pm, d, np.zeros(6))
    z = [d.oMi[i].translation[2] for i in range(1, 7)]
    # stance leg and torso up from the fixed foot, swing leg down from the hip
    assert z == pytest.approx([0.0, 0.4, 0.8, 0.8, 0.4, 0.0])
    assert all(abs(d.oMi[i].translation[0]) < 1e-12 and abs(d.oMi[i].translation[1]) < 1e-12
               for i in range(1, 7))
    pin.updateFramePlacements(pm, d)
    assert d.oMf[pm.getFrameId("head_point")].translation[2] == pytest.approx(1.3)


def test_link_table_of_the_design():
    pm = build_model(load_config(PAPER)).pin_model
    table = [(3.0, 0.20, 0.040), (5.0, 0.20, 0.067), (20.0, 0.25, 0.417), (5.0, 0.20, 0.067),
             (3.0, 0.20, 0.040), (1.0, 0.05, 0.002)]
    for i, (m, com, izz) in enumerate(table, start=1):
        inertia = pm.inertias[i]
        assert inertia.mass == pytest.approx(m)
        assert np.linalg.norm(inertia.lever) == pytest.approx(com)
        assert inertia.inertia[1, 1] == pytest.approx(izz)  # about the axis normal to the plane


def test_paper_gains_on_every_joint():
    for j in load_config(PAPER).joints:
        g = j.apac
        assert (g.Lambda, g.Q_D, g.Q_C, g.Q_Delta, g.K, g.K_v, g.Q_u, g.beta) == (
            50.0, 5.0, 5.0, 15.0, 100.0, 50.0, 50.0, 15)
        assert (j.pd.K, j.pd.Lambda) == (100.0, 50.0)


def test_tuned_config_is_the_same_robot_with_per_joint_gains():
    paper, tuned = load_config(PAPER), load_config(TUNED)
    for a, b in zip(paper.joints, tuned.joints):
        assert a.actuator == b.actuator and a.drive == b.drive and a.trajectory == b.trajectory
    assert paper.control_period_s == tuned.control_period_s
    assert len({(j.apac.K, j.apac.Lambda, j.apac.rho, j.apac.Q_Delta) for j in tuned.joints}) > 1


@pytest.mark.parametrize("path", [PAPER, TUNED], ids=["paper", "tuned"])
@pytest.mark.parametrize("drive", DRIVES)
def test_no_sampled_data_warning(path, drive):
    cfg = load_config(path, drive_kind=drive)
    assert sampled_data_warnings(cfg, build_model(cfg), [drive] * 6) == []


def test_reference_is_a_smooth_gait_like_step():
    cfg = load_config(PAPER)
    refs = [j.make_reference() for j in cfg.joints]
    assert all(r.period_s in (0.5, 1.0) for r in refs)
    ts = np.linspace(0.0, 1.0, 1001)
    q = np.array([[r.sample(t)[0] for r in refs] for t in ts])
    span = np.degrees(q.max(0) - q.min(0))
    assert 30 <= span[3] <= 50  # swing hip +-15..25 deg
    assert 20 <= span[4] <= 40  # swing knee
    assert 10 <= span[0] <= 25  # stance ankle ~ +-10 deg
    assert all(abs(r.sample(0.0)[1]) < 1e-9 for r in refs)  # starts at rest
    # the swing foot stays above the ground (z = 0, the stance sole)
    pm = build_model(cfg).pin_model
    d = pm.createData()
    feet = [pm.getFrameId("swing_heel_point"), pm.getFrameId("swing_toe_point")]
    lowest = math.inf
    for row in q:
        pin.framesForwardKinematics(pm, d, row)
        lowest = min(lowest, *(d.oMf[f].translation[2] for f in feet))
    assert lowest > -1e-3


# -- tracking --------------------------------------------------------------------------------

@pytest.mark.parametrize("drive", DRIVES)
@pytest.mark.system  # a whole robot's run (4 s), in process
def test_paper_gains_stable_and_5x_better_than_pd(drive, runs):
    (apac, warnings), (pd, _) = runs.get(PAPER, drive, "apac"), runs.get(PAPER, drive, "pd")
    assert warnings == []
    a, p = apac.metrics, pd.metrics
    assert a["modes"] == [drive] * 6 and p["modes"] == [drive] * 6
    assert a["stable"] and a["duration_s"] == pytest.approx(4.0)
    for k, name in enumerate(JOINTS):
        assert p["rms_error_rad"][k] >= 5.0 * a["rms_error_rad"][k], (
            drive, name, a["rms_error_deg"], p["rms_error_deg"])


@pytest.mark.parametrize("drive", DRIVES)
@pytest.mark.system  # a whole robot's run (4 s), in process
def test_tuned_gains_within_0_05_deg_and_5x_better_than_pd(drive, runs):
    (apac, warnings), (pd, _) = runs.get(TUNED, drive, "apac"), runs.get(TUNED, drive, "pd")
    assert warnings == []
    a, p = apac.metrics, pd.metrics
    assert a["stable"] and a["modes"] == [drive] * 6
    for k, name in enumerate(JOINTS):
        assert a["rms_error_deg"][k] <= 0.05, (drive, name, a["rms_error_deg"])
        assert p["rms_error_rad"][k] >= 5.0 * a["rms_error_rad"][k], (
            drive, name, a["rms_error_deg"], p["rms_error_deg"])
    # a limit cycle at the sampling rate would not show in the rms error: check the commands
    assert np.all(chatter_index(apac.recorder) < 0.01), chatter_index(apac.recorder)


@pytest.mark.system  # a whole robot's run (4 s), in process
def test_tuned_gains_beat_the_paper_gains(runs):
    for drive in DRIVES:
        paper = runs.get(PAPER, drive, "apac")[0].metrics["rms_error_deg"]
        tuned = runs.get(TUNED, drive, "apac")[0].metrics["rms_error_deg"]
        assert max(tuned) < max(paper) / 5.0


@pytest.mark.system  # a whole robot's run (4 s), in process
def test_biped_figures_write_pngs(runs, tmp_path):
    outcome = runs.get(PAPER, "voltage", "apac")[0]
    cfg = load_config(PAPER)
    files = plot_biped_figures(outcome.recorder, build_model(cfg), tmp_path, outcome.metrics)
    assert files == ["biped6_errors.png", "biped6_voltages.png", "biped6_stick.png"]
    for f in files:
        assert (tmp_path / f).stat().st_size > 10_000
