"""``configs/biped6_1khz.toml``: the six-link biped at Tc = 1 ms, the real-time configuration
over a bus. The same robot, actuators, drives and reference as ``biped6.toml``; gains the
sampled-data checks accept at 1 ms (the config's comments give the argument); tracking in
process in every mode, and the seven-process lockstep run equal to it to the bit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from apac.build import build_model, sampled_data_warnings
from apac.config import load_config
from apac.runtime.inproc import run_inproc
from apac.sampled import coupled_loop_radius
from apac.telemetry import read_mcap_cycles

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
KHZ = CONFIGS / "biped6_1khz.toml"
DRIVES = ["torque", "current", "voltage"]


def worst_coupled_radius(cfg, Tc: float, late: int = 0, extra_gain=0.0) -> float:
    """The largest radius of the six joints' coupled sampled loop along the reference
    (``extra_gain``: added to every K, as the sliding term inside its boundary layer)."""
    model = build_model(cfg)
    data = model.create_data()
    refs = [j.make_reference() for j in cfg.joints]
    K = np.array([j.apac.K for j in cfg.joints]) + extra_gain
    lam = np.array([j.apac.Lambda for j in cfg.joints])
    return max(coupled_loop_radius(model.mass_matrix(data, np.array(
        [r.sample(float(t))[0] for r in refs])), K, lam, Tc, late)
        for t in np.linspace(0.0, 1.0, 21))


def test_the_biped_of_biped6_at_1_ms_with_the_papers_loop_gains():
    paper, khz = load_config(CONFIGS / "biped6.toml"), load_config(KHZ)
    assert khz.joint_names == paper.joint_names and khz.urdf == paper.urdf
    for a, b in zip(paper.joints, khz.joints):
        assert a.actuator == b.actuator and a.drive == b.drive and a.trajectory == b.trajectory
        assert (b.apac.K, b.apac.Lambda, b.apac.Q_D, b.apac.Q_C, b.apac.Q_Delta) == (
            a.apac.K, a.apac.Lambda, a.apac.Q_D, a.apac.Q_C, a.apac.Q_Delta)
        assert (b.apac.rho, b.apac.K_v, b.apac.Q_h) == (a.apac.rho, 25.0, 0.01)
        assert (b.apac.boundary_layer, b.apac.sigma) == (0.1, 0.02)
        assert b.apac.basis_period_s == b.make_reference().period_s  # the reference's phase
    assert khz.control_period_s == 0.001 and khz.cycles == 10_000
    assert not khz.transport.pin_cpus


@pytest.mark.parametrize("drive", DRIVES)
def test_no_sampled_data_warning_at_1_ms(drive):
    cfg = load_config(KHZ, drive_kind=drive)
    assert sampled_data_warnings(cfg, build_model(cfg), [drive] * 6) == []


def test_the_coupled_sampled_loop_keeps_the_margins_the_config_states():
    cfg = load_config(KHZ)
    # stable at 1 ms, also with every command a period late (held) ...
    assert worst_coupled_radius(cfg, 1e-3) < 1.0
    assert worst_coupled_radius(cfg, 1e-3, late=1) < 1.0
    # ... lost at 2.8 ms (stable to 2.76 ms), and at 1.4 ms with every command late (1.37 ms)
    assert worst_coupled_radius(cfg, 2.8e-3) > 1.0
    assert worst_coupled_radius(cfg, 1.4e-3, late=1) > 1.0
    assert worst_coupled_radius(cfg, 2.7e-3) < 1.0 and worst_coupled_radius(
        cfg, 1.35e-3, late=1) < 1.0


def test_the_sliding_term_inside_its_boundary_layer_keeps_the_sampled_loop_stable():
    """Inside the layer, Gamma^ sat(s / b) is the gain Gamma^ / b on s: with the Gamma^ of a
    10 s run (N m, from its telemetry) b = 0.1 rad/s keeps the loop stable at 1 ms, while
    biped6.toml's b = 0.01 makes it a sampling-rate limit cycle."""
    cfg = load_config(KHZ)
    gamma = np.array([123.0, 120.0, 26.0, 17.0, 24.0, 5.4])
    assert worst_coupled_radius(cfg, 1e-3, extra_gain=gamma / 0.1) < 1.0
    assert worst_coupled_radius(cfg, 1e-3, extra_gain=gamma / 0.01) > 2.0


@pytest.mark.system  # a whole robot's 10 s run per drive, in process
@pytest.mark.parametrize("drive", DRIVES)
def test_tracks_in_process_in_every_mode(drive):
    cfg = load_config(KHZ, drive_kind=drive)
    warnings: list[str] = []
    m = run_inproc(cfg, "apac", None, progress=False, warn=warnings.append).metrics
    assert warnings == [] and m["stable"] and m["modes"] == [drive] * 6
    assert m["duration_s"] == pytest.approx(10.0)
    assert max(m["rms_error_deg"]) < 0.1, m["rms_error_deg"]  # 0.058-0.089 deg measured


@pytest.mark.system
def test_pd_with_the_same_gains_is_far_worse():
    cfg = load_config(KHZ)
    apac = run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None).metrics
    pd = run_inproc(cfg, "pd", None, progress=False, warn=lambda line: None).metrics
    for a, p in zip(apac["rms_error_rad"], pd["rms_error_rad"]):
        assert p >= 10.0 * a, (apac["rms_error_deg"], pd["rms_error_deg"])  # 12-47x measured


@pytest.mark.timeout(240)
def test_seven_processes_in_lockstep_equal_inproc_to_the_bit(run_apac, tmp_path):
    out = tmp_path / "z"
    p = run_apac("run", KHZ, "--transport", "zenoh", "--duration", "0.2", "--out", out,
                 "--no-plots", out_dir=out)
    _, stderr = p.communicate(timeout=200)
    assert p.returncode == 0, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["outcome"] == "ok" and m["cycles"] == 200
    assert len(json.loads((out / "processes.json").read_text())) == 7
    ref = run_inproc(load_config(KHZ, duration_s=0.2), "apac", None, progress=False,
                     warn=lambda line: None)
    assert m["rms_error_rad"] == ref.metrics["rms_error_rad"]
    assert m["max_error_rad"] == ref.metrics["max_error_rad"]
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    for c in (0, 100, 199):
        assert cycles[c]["q"] == ref.recorder.q[c].tolist()
        assert cycles[c]["command"] == ref.recorder.command[c].tolist()
