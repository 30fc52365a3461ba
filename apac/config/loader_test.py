"""Config validation: one line naming the key, exit code 2, never a traceback."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from apac.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[2]
TWO_LINK = ROOT / "configs" / "two_link.toml"


def variant(tmp_path, old, new):
    text = TWO_LINK.read_text()
    assert old in text, old
    p = tmp_path / "cfg.toml"
    p.write_text(text.replace(old, new, 1))
    (tmp_path / "two_link.urdf").write_text((ROOT / "configs" / "two_link.urdf").read_text())
    return p


def test_shipped_config_loads():
    cfg = load_config(TWO_LINK)
    assert cfg.joint_names == ["joint1", "joint2"]
    assert cfg.cycles == 16000
    j = cfg.joints[0]
    a = j.apac
    assert (a.Lambda, a.K, a.Q_D, a.Q_Delta, a.beta) == (75, 100, 10, 25, 15)
    assert j.apac.horizon_s == 4.0  # default: the run's duration
    assert j.torque_constant_initial == 0.5


@pytest.mark.parametrize("old,new,message", [
    ("K = 100.0", "K = -1.0", r"controller.K = -1.0: must be a number > 0"),
    ("K = 100.0", 'K = "high"', r"controller.K = 'high': must be a number > 0"),
    ("beta = 15", "beta = 15.5", r"controller.beta = 15.5: must be an integer >= 1"),
    ("rho = 1.0", "rho = 1.0\ngamma = 3", r"controller.gamma: unknown key; allowed: "),
    ('kind = "torque"', 'kind = "pwm"', r"drive.kind = 'pwm': must be one of 'torque'"),
    ("control_period_s = 0.00025", "control_period_s = 0", r"control_period_s = 0"),
    ('[joints.joint2]', '[joints.elbow]', r"joints.elbow: no such joint in the URDF"),
    ("amplitude_deg = 45.0", "amplitude = 45.0", r"joints.joint2.trajectory.amplitude: unknown"),
    ("gravity = [0.0, -9.81, 0.0]", "gravity = [0.0, -9.81]", r"robot.gravity: has 2 numbers"),
    ('urdf = "two_link.urdf"', 'urdf = "nope.urdf"', r"robot.urdf = 'nope.urdf': file not found"),
])
def test_config_errors_name_the_key(tmp_path, old, new, message):
    p = variant(tmp_path, old, new)
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_config(p)


@pytest.mark.system
def test_cli_exit_code_2_and_one_line(tmp_path):
    p = variant(tmp_path, "K = 100.0", "K = -5")
    r = subprocess.run([sys.executable, "-m", "apac.cli", "run", str(p), "--transport",
                        "inproc", "--out", str(tmp_path / "o")], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines == ["apac: error: controller.K = -5.0: must be a number > 0"]
    assert "Traceback" not in r.stderr


@pytest.mark.system
def test_cli_refuses_a_mode_the_drive_cannot_serve(tmp_path):
    r = subprocess.run([sys.executable, "-m", "apac.cli", "run", str(TWO_LINK), "--transport",
                        "inproc", "--drive", "voltage", "--mode", "current", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip() == ("apac: error: joint joint1: current mode refused: its voltage "
                                "drive serves only voltage")
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_sampled_data_check_warns_with_the_numbers():
    from apac.build import build_model, sampled_data_warnings

    cfg = load_config(TWO_LINK, control_period_s=0.001)
    w = sampled_data_warnings(cfg, build_model(cfg), ["voltage", "voltage"])
    assert any("Tc*rho(M^-1 K_eff) = 0.001*4743 = 4.74 > 2 (K_eff = K + Lambda d_kk, at q = "
               "[0, 0] rad)" in line and "try Tc <= 0.000422 s" in line for line in w), w
    assert not any("voltage loop" in line for line in w), w  # K_v = 50 holds at 1 ms
    ok = load_config(TWO_LINK)
    assert sampled_data_warnings(ok, build_model(ok), ["torque", "torque"]) == []


def test_fourier_basis_from_the_config(tmp_path):
    cfg = load_config(variant(tmp_path, "rho = 1.0", 'rho = 1.0\nbasis = "fourier"'))
    law = cfg.joints[0].apac
    assert (law.basis_kind, law.basis_period_s) == ("fourier", 1.0)  # the 1 Hz cosine
    p = variant(tmp_path, "rho = 1.0", 'rho = 1.0\nbasis = "fourier"')
    text = p.read_text().replace('trajectory = { kind = "cosine", amplitude_deg = 30.0, '
                                 'frequency_hz = 1.0 }',
                                 'trajectory = { kind = "quintic", start_deg = 0.0, '
                                 'end_deg = 30.0, duration_s = 2.0 }', 1)
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"basis = 'fourier': the quintic trajectory is not "
                                          r"periodic"):
        load_config(p)


def test_defaults_are_stated_once_in_the_settings_dataclasses():
    """Each config key's default is the default of the dataclass field that takes it."""
    import dataclasses

    from apac import config as c
    from bus.can.settings import CanSettings
    from joint_agent.law import APACGains
    from plant_sim.drive import DriveConfig
    from plant_sim.model import ActuatorParams
    from plant_sim.server import LoopOptions

    for schema, cls in ((c.ACTUATOR, ActuatorParams), (c.DRIVE, DriveConfig),
                        (c.TRANSPORT_CAN, CanSettings), (c.SIMULATION, c.SimulationConfig)):
        for f in dataclasses.fields(cls):
            assert schema[f.name].default == f.default, (cls.__name__, f.name)
    assert c.CONTROLLER["K"].default == APACGains.K and c.CONTROLLER["beta"].minimum == 1
    loop = LoopOptions()
    t = c.TransportConfig()
    assert (t.start_timeout_s, t.cycle_timeout_s, t.faults.policy, t.faults.agent_timeout_s) == (
        loop.start_timeout_s, loop.cycle_timeout_s, loop.fault_policy, loop.agent_timeout_s)
    assert c.TransportConfig().loop_options("realtime") == dataclasses.replace(
        loop, clock="realtime")


@pytest.mark.parametrize("value,held", [("0", 0), ("20", 20)])
def test_cpu_dma_latency_is_read(tmp_path, value, held):
    p = variant(tmp_path, "[robot]", f"[transport]\ncpu_dma_latency_us = {value}\n\n[robot]")
    assert load_config(p).transport.cpu_dma_latency_us == held
    assert load_config(TWO_LINK).transport.cpu_dma_latency_us is None  # no request


def test_cpu_dma_latency_range_is_checked(tmp_path):
    p = variant(tmp_path, "[robot]", "[transport]\ncpu_dma_latency_us = -1\n\n[robot]")
    with pytest.raises(ConfigError, match=r"transport.cpu_dma_latency_us = -1: must be an "
                                          r"integer >= 0"):
        load_config(p)


def test_actuator_preset_fills_the_keys_and_explicit_keys_override_it(tmp_path):
    from apac.config.presets import actuator_presets

    p = variant(tmp_path, "[actuator]", '[actuator]\npreset = "cubemars_ak80_9"')
    text = p.read_text()
    start = text.index("[actuator]")
    end = text.index("\n[", start + 1)
    p.write_text(text[:start] + '[actuator]\npreset = "cubemars_ak80_9"\ngear_ratio = 20.0\n'
                 + text[end:])
    a = load_config(p).joints[0].actuator
    ak = actuator_presets()["cubemars_ak80_9"]
    assert (a.torque_constant, a.resistance, a.inductance) == (
        ak["torque_constant"], ak["resistance"], ak["inductance"])
    assert a.gear_ratio == 20.0  # the explicit key over the preset's 9
    p.write_text(p.read_text().replace('"cubemars_ak80_9"', '"no_such_motor"'))
    with pytest.raises(ConfigError, match=r"joints.joint1.actuator.preset = 'no_such_motor': "
                                          r"must be one of 'cubemars_ak80_9', "):
        load_config(p)


def test_every_preset_states_its_source_and_loads():
    import tomllib

    from apac.config.presets import PRESETS_FILE
    from plant_sim.model import ActuatorParams

    data = tomllib.loads(PRESETS_FILE.read_text())
    assert len(data) >= 4
    for name, table in data.items():
        assert "datasheet" in table["source"] or "product page" in table["source"], name
        ActuatorParams(**{k: v for k, v in table.items() if k != "source"})


def _numeric_keys():
    """Every number key of the run-wide tables (``table.key``), from the schema itself."""
    from apac.config.sections import (
        ACTUATOR,
        AGENT,
        CONTROLLER,
        DRIVE,
        SIMULATION,
        TELEMETRY,
    )
    tables = {"simulation": SIMULATION, "controller": CONTROLLER, "actuator": ACTUATOR,
              "drive": DRIVE, "agent": AGENT, "telemetry": TELEMETRY}
    return [(t, k) for t, schema in tables.items() for k, f in schema.items()
            if f.kind in ("float", "int")]


@pytest.mark.parametrize("value", ["1e300", "-1e300", "100000000000000000000000000000"])
def test_every_number_is_bounded_to_a_physical_range(tmp_path, value):
    """No number key takes a value beyond +-1e9 (a frequency of 1e308 Hz gave a math domain
    error inside the trajectory, a huge gain an overflow in the run): one line naming the
    key, whatever its declared bounds."""
    keys = _numeric_keys()
    assert len(keys) > 40
    text = TWO_LINK.read_text()
    (tmp_path / "two_link.urdf").write_text((ROOT / "configs" / "two_link.urdf").read_text())
    for table, name in keys:
        p = tmp_path / "cfg.toml"
        mine = re.sub(rf"(?m)^{name}\s*=.*$", "", text)  # the shipped value, if any
        head = rf"(?m)^\[{table}\].*$"
        line = f"{name} = {value}"
        p.write_text(re.sub(head, lambda m, line=line: f"{m[0]}\n{line}", mine, count=1)
                     if re.search(head, mine) else mine + f"\n[{table}]\n{name} = {value}\n")
        with pytest.raises(ConfigError) as e:
            load_config(p)
        line = str(e.value)
        assert "\n" not in line and len(line) < 300, line
        assert line.startswith(f"{table}.{name} = "), line


def test_a_huge_frequency_is_one_line(tmp_path):
    p = variant(tmp_path, "frequency_hz = 1.0", "frequency_hz = 1e308")
    with pytest.raises(ConfigError, match=r"frequency_hz = 1e\+308: must be a number > 0 "
                                          r"and <= 1000"):
        load_config(p)


@pytest.mark.parametrize("old,new", [
    ('integrator = "rk4"', 'integrator = "' + "x" * 100_000 + '"'),
    ("K = 100.0", "K = [" + ", ".join(["1.0"] * 20_000) + "]"),
    ("rho = 1.0", "rho = 1.0\n" + "g" * 50_000 + " = 3"),
    ('name = "two_link"', 'name = "' + "n" * 50_000 + '"'),
    ('gravity = [0.0, -9.81, 0.0]', "gravity = [" + ", ".join(["1e300"] * 10_000) + "]"),
])
def test_an_error_line_cuts_the_value_to_60_characters(tmp_path, old, new):
    """An error line shows at most 60 characters of the value it refuses (lines of 10-100 KB
    echoed the whole value)."""
    with pytest.raises(ConfigError) as e:
        load_config(variant(tmp_path, old, new))
    line = str(e.value)
    assert "\n" not in line and len(line) < 400, line[:500]
    assert "..." in line


def test_a_urdf_name_too_long_is_one_line(tmp_path):
    """A 300-character ``robot.urdf`` gave ``OSError: File name too long``."""
    p = variant(tmp_path, 'urdf = "two_link.urdf"', 'urdf = "' + "u" * 300 + '.urdf"')
    with pytest.raises(ConfigError, match=r"robot.urdf = 'uuu[^ ]*\.\.\.'?: "):
        load_config(p)
