"""apac tune: the design rule's numbers, and a tuned config that loads, passes the
sampled-data check and gives APAC and PD the same K and Lambda."""

import math
import tomllib
from pathlib import Path

import pytest

from apac.build import build_model, sampled_data_warnings
from apac.cli import main
from apac.config import load_config
from apac.tune import MARKER, JointFacts, design_joint, tune, velocity_loop

ROOT = Path(__file__).resolve().parents[1]
GEARED = ROOT / "configs" / "two_link_geared.toml"


def facts(**kw) -> JointFacts:
    base = dict(name="j", mode="torque", d_min=0.12, d_max=0.78, accel_rms=22.0, speed_rms=3.5,
                current_rms=8.0, h=0.83, R=0.2, L=1e-4, Tc=0.001, duration_s=4.0, beta=15)
    return JointFacts(**{**base, **kw})


def test_the_velocity_loop_takes_the_tightest_bound():
    assert velocity_loop(facts()) == (250.0, "sampled: w_s Tc <= 0.25")
    w, why = velocity_loop(facts(velocity_bandwidth=1000.0))
    assert (w, why) == (200.0, "PLL: w_v / 5")
    w, why = velocity_loop(facts(current_bandwidth=2 * math.pi * 100.0))
    assert why == "current loop: omega_c / 5" and w == pytest.approx(125.66, rel=1e-4)


def test_design_numbers_follow_the_rule():
    d = design_joint(facts(velocity_bandwidth=1000.0, position_step=2 * math.pi / 81920))
    lam, K = d["Lambda"][0], d["K"][0]
    assert (lam, K) == (100.0, 12.0)                     # w_s/2 and d_min w_s/2
    K_eff = K + lam * 0.12
    assert d["Q_Delta"][0] == pytest.approx(0.3 * 200 * K_eff / 7.5, rel=1e-3)
    assert d["Q_D"][0] == pytest.approx(0.002 * 200 * K_eff / (7.5 * 22.0 ** 2), rel=1e-2)
    assert d["boundary_layer"][0] == pytest.approx((2000 + 50) * 2 * math.pi / 81920, rel=1e-2)
    assert d["boundary_layer"][1] == "one encoder count through the PLL"
    # coupling divides the bandwidth of every joint
    assert design_joint(facts(), 2.0)["Lambda"][0] == 62.5
    # voltage mode: the armature bounds the loop and K_v sits inside both sides of the check
    v = design_joint(facts(mode="voltage", L=0.025, R=1.0, Tc=0.00025))
    kv = v["K_v"][0]
    assert 2.0 * 0.025 * 2 * v["Lambda"][0] - 1.0 <= kv


def test_tuned_config_loads_shares_K_and_Lambda_with_pd_and_passes_the_check(tmp_path):
    out = tmp_path / "sub" / "geared_tuned.toml"
    out.parent.mkdir()
    text, fs = tune(GEARED, out)
    out.write_text(text)
    assert MARKER in text and "# WHY THESE GAINS" in text  # the source's text kept
    cfg = load_config(out)  # the URDF path made relative to the new folder
    for j in cfg.joints:
        assert (j.pd.K, j.pd.Lambda) == (j.apac.K, j.apac.Lambda)
    assert [j.apac.Lambda for j in cfg.joints] == [62.4, 62.4]  # coupled: 250 / 2.0 / 2
    assert sampled_data_warnings(cfg, build_model(cfg), ["torque", "torque"]) == []
    # every designed value has its reason on its line
    table = text.split("[joints.joint2.controller]", 1)[1]
    assert all("  # " in line for line in table.strip().splitlines())
    # tuning the tuned file again gives the same gains
    again, _ = tune(out, out)
    assert again.split(MARKER, 1)[1].splitlines()[6:] == text.split(MARKER, 1)[1].splitlines()[6:]


def test_tuned_arm3_passes_the_check_in_its_three_modes(tmp_path):
    out = tmp_path / "arm3_tuned.toml"
    text, fs = tune(ROOT / "configs" / "arm3.toml", out)
    assert [f.mode for f in fs] == ["current", "voltage", "torque"]
    out.write_text(text)
    (tmp_path / "arm3.urdf").write_text((ROOT / "configs" / "arm3.urdf").read_text())
    cfg = load_config(out)
    assert sampled_data_warnings(cfg, build_model(cfg), [f.mode for f in fs]) == []


def test_a_profile_redesigns_and_a_config_with_joint_gains_is_rewritten(tmp_path):
    text, fs = tune(ROOT / "configs" / "biped6_tuned.toml", tmp_path / "b.toml", "odrive_like")
    raw = tomllib.loads(text)
    assert raw["drive"]["profile"] == "odrive_like"
    assert all(f.velocity_bandwidth == 1000.0 for f in fs)
    (tmp_path / "biped6.urdf").write_text((ROOT / "configs" / "biped6.urdf").read_text())
    (tmp_path / "b.toml").write_text(text)
    cfg = load_config(tmp_path / "b.toml")
    assert cfg.joints[0].apac.K == raw["joints"]["stance_ankle"]["controller"]["K"]


def test_cli_prints_the_tuned_toml(capsys):
    # apac.cli.main: the entry point of ``apac`` (in this process: the same parsing, output
    # and exit code as the console script, without a Python start-up per case)
    assert main(["tune", str(GEARED)]) == 0
    out = capsys.readouterr().out
    assert "[joints.joint1.controller]" in out
    assert "Lambda = 62.4" in out


def test_cli_bad_input_is_one_line(tmp_path, capsys):
    assert main(["tune", str(GEARED), "--write", str(tmp_path / "no" / "such" / "x.toml")]) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f"apac: error: --write {str(tmp_path / 'no' / 'such' / 'x.toml')!r}: "
        "No such file or directory"]
    assert main(["tune", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err
    assert "file not found" in err and "Traceback" not in err
