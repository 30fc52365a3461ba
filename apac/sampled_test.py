"""The sampled-data check of voltage mode on both sides: the eigenvalues of the sampled armature
+ law loop (K_v too large for Tc) and the current loop against the velocity loop (K_v too
small). Each case is the paper's two-link arm in voltage mode with one K_v changed; the old
figure K_v Tc / L > 0.5 classified both wrong."""

import dataclasses
from pathlib import Path

import pytest

from apac.build import build_model, sampled_data_warnings
from apac.config import load_config
from apac.sampled import (
    coupled_loop_radius,
    current_loop_margin,
    expm,
    voltage_loop_radius,
    zoh,
)

ROOT = Path(__file__).resolve().parents[1]
TWO_LINK = ROOT / "configs" / "two_link.toml"


def with_kv(K_v: float, duration_s: float | None = None):
    cfg = load_config(TWO_LINK, drive_kind="voltage", duration_s=duration_s)
    return dataclasses.replace(cfg, joints=tuple(
        dataclasses.replace(j, apac=dataclasses.replace(j.apac, K_v=K_v)) for j in cfg.joints))


def voltage_lines(cfg) -> list[str]:
    return [w for w in sampled_data_warnings(cfg, build_model(cfg), ["voltage", "voltage"])
            if "voltage loop" in w]


def test_expm_and_zoh_are_exact_on_a_scalar_and_a_double_integrator():
    import numpy as np

    assert abs(expm(np.array([[-3.0]]))[0, 0] - np.exp(-3.0)) < 1e-14
    Ad, bd = zoh(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([0.0, 1.0]), 0.1)
    assert np.allclose(Ad, [[1.0, 0.1], [0.0, 1.0]]) and np.allclose(bd, [0.005, 0.1])


def test_coupled_loop_is_lost_where_the_first_order_figure_says_and_sooner_when_late():
    import numpy as np

    one = (np.array([[1.0]]), np.array([100.0]), np.array([50.0]))  # K/d + Lambda = 150 rad/s
    assert coupled_loop_radius(*one, Tc=0.0132) < 1.0 < coupled_loop_radius(*one, Tc=0.0135)
    # every command a period late: lost below half that period
    assert coupled_loop_radius(*one, Tc=0.0055, late=1) < 1.0
    assert coupled_loop_radius(*one, Tc=0.006, late=1) > 1.0
    # two joints coupled through M: the loop of M^-1 K_eff, not of the diagonal alone
    M = np.array([[2.0, 0.9], [0.9, 1.0]])
    K, lam = np.array([100.0, 100.0]), np.array([50.0, 50.0])
    rho = max(abs(np.linalg.eigvals(np.linalg.solve(M, np.diag(K + lam * np.diag(M))))))
    assert coupled_loop_radius(M, K, lam, 1.95 / rho) < 1.0 < coupled_loop_radius(
        M, K, lam, 2.05 / rho)


def test_old_limit_warned_a_stable_gain_and_missed_an_unstable_one():
    # K_v = 60: K_v Tc / L = 0.6 > 0.5 warned before; the sampled loop is stable
    assert 60 * 0.00025 / 0.025 > 0.5
    assert voltage_lines(with_kv(60.0)) == []
    # K_v = 10: K_v Tc / L = 0.1, no warning before; the current loop is 2.5x too slow
    assert 10 * 0.00025 / 0.025 < 0.5
    lines = voltage_lines(with_kv(10.0))
    assert lines == ["warning: voltage loop: joint joint2: current loop (R + K_v)/L = 440 rad/s "
                     "< 1 x the velocity loop K/d_min + Lambda = 1088 rad/s: K_v too small, "
                     "the current lags the law (try K_v >= 26.2)"], lines
    # K_v = 220 (0.88 of 2L/Tc): an eigenvalue of the sampled armature loop leaves the circle
    lines = voltage_lines(with_kv(220.0))
    assert len(lines) == 2 and all("spectral radius = 1.2" in w for w in lines), lines


def test_radius_and_margin_on_both_sides_of_the_band():
    kw = dict(d=0.099, h=1.0, B=1.0, B_v=0.5, R=1.0, L=0.025, K=100.0, Lambda=75.0,
              Tc=0.00025, d_hat=0.099, Q_u=50.0, Q_Delta=25.0, phi2=15.0)
    assert voltage_loop_radius(K_v=0.5, **kw) > 1.0       # the lower side, too
    assert voltage_loop_radius(K_v=180.0, **kw) < 1.0
    assert voltage_loop_radius(K_v=220.0, **kw) > 1.0
    assert current_loop_margin(R=1.0, L=0.025, K_v=10.0, K=100.0, Lambda=75.0,
                               d_min=0.099) < 0.5


@pytest.mark.system
@pytest.mark.parametrize(("K_v", "ok"), [(60.0, True), (10.0, False), (220.0, False)])
def test_the_classification_is_what_the_run_does(K_v, ok):
    from apac.runtime.inproc import run_inproc

    cfg = with_kv(K_v, duration_s=2.0)
    m = run_inproc(cfg, "apac", None, progress=False, warn=lambda line: None).metrics
    assert (m["outcome"] == "ok") is ok, m["outcome"]
    assert (voltage_lines(cfg) == []) is ok


BIPED = ROOT / "configs" / "biped6.toml"


def test_auto_substeps_are_what_the_drives_need_and_an_explicit_count_below_the_pll_is_refused():
    from apac.config import ConfigError

    assert load_config(BIPED).substeps == 1                              # ideal drives
    assert load_config(BIPED, drive_profile="moteus_like").substeps == 2  # 2 w_v Tc = 1.005
    assert load_config(BIPED, drive_profile="moteus_like", substeps=5).substeps == 5
    with pytest.raises(ConfigError) as e:
        load_config(BIPED, drive_profile="moteus_like", substeps=1)
    assert str(e.value) == ("simulation.substeps = 1: the drives' PLL needs >= 2 a period "
                            "(2 w_v h <= 1 at h = Tc / substeps); use substeps = \"auto\" (2) "
                            "or --substeps 2")
    # the campaign's rule is the same one: an explicit count is raised to the need
    assert load_config(BIPED, drive_profile="moteus_like", substeps=1,
                       raise_substeps=True).substeps == 2
    with pytest.raises(ConfigError, match=r"--substeps = 0: must be 'auto' or an integer"):
        load_config(BIPED, substeps=0)


def test_cli_substeps_flag_reaches_the_loader(tmp_path, capsys):
    from apac.cli import main

    code = main(["run", str(BIPED), "--transport", "inproc", "--drive-profile", "moteus_like",
                 "--substeps", "1", "--duration", "0.01", "--out", str(tmp_path)])
    assert code == 2
    assert "the drives' PLL needs >= 2" in capsys.readouterr().err


def test_the_children_of_a_distributed_run_get_the_substeps():
    from apac.runtime.options import Options

    argv = Options(config=BIPED, substeps=3).child_argv("plant")
    assert argv[argv.index("--substeps") + 1] == "3"
    assert "--substeps" not in Options(config=BIPED).child_argv()
