"""The Python API (``apac.api``, exported by ``import apac``): overrides checked as the CLI
checks its flags, results typed, the CLI's files and the API's the same."""

from __future__ import annotations

import importlib
import json
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest

import apac
from apac import api
from apac.cli import main

ROOT = Path(__file__).resolve().parents[1]
TWO_LINK = ROOT / "configs" / "two_link.toml"


@pytest.mark.parametrize("overrides, message", [
    ({"drive": "hydraulic"},
     "argument --drive: invalid choice: 'hydraulic' (choose from 'torque', 'current', "
     "'voltage')"),
    ({"transport": "carrier_pigeon"}, "argument --transport: invalid choice: 'carrier_pigeon'"),
    ({"duration": 0}, "--duration = 0.0: must be a number > 0"),
    ({"duration": "long"}, "argument --duration: invalid float value: 'long'"),
    ({"live": 70000}, "argument --live: '70000': must be a TCP port in 0 .. 65535"),
    ({"plots": "no"}, "plots = 'no': must be true or false"),
    ({"speed": 2}, "'speed': not an override; allowed: controller, mode, drive, duration"),
])
def test_a_bad_override_raises_the_line_the_cli_prints(overrides, message):
    with pytest.raises(apac.ConfigError) as e:
        apac.load_config(TWO_LINK, **overrides)
    assert str(e.value).startswith(message)
    assert e.value.exit_code == 2 and "\n" not in str(e.value)


def test_the_cli_prints_the_same_line(capsys):
    assert main(["run", str(TWO_LINK), "--duration", "0"]) == 2
    assert capsys.readouterr().err == "apac: error: --duration = 0.0: must be a number > 0\n"


def test_overrides_are_the_flags_of_apac_run():
    cfg = apac.load_config(TWO_LINK, duration=0.5, drive="current", plots=False, no_auth=True,
                           listen=["tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002"],
                           controller="pd", out="runs/x")
    o = cfg.options
    assert (o.duration_s, o.drive, o.plots, o.no_auth, o.controller, o.out) == \
        (0.5, "current", False, True, "pd", Path("runs/x"))
    assert o.listen == ("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7002")
    assert o.progress is False  # a library draws no progress bar unless asked
    assert (o.transport, o.clock) == ("zenoh", "lockstep")  # the CLI's defaults
    assert cfg.cycles == 2000 and cfg.joints[0].drive.kind == "current"
    assert pickle.loads(pickle.dumps(cfg)).cycles == 2000
    again = cfg.replace(duration=1.0)
    assert (again.cycles, again.options.drive, again.options.controller) == (4000, "current",
                                                                              "pd")


def test_a_bad_combination_is_a_config_error_with_the_cli_line(tmp_path):
    with pytest.raises(apac.ConfigError, match=r"^--clock realtime: the in-process run has no "
                                               r"wall clock; use --transport zenoh or can$"):
        apac.run(TWO_LINK, transport="inproc", clock="realtime", out=tmp_path)


def test_the_api_writes_what_the_cli_writes(tmp_path, capsys):
    flags = {"transport": "inproc", "duration": 0.25, "plots": False}
    assert main(["run", str(TWO_LINK), "--transport", "inproc", "--duration", "0.25",
                 "--no-plots", "--no-progress", "--out", str(tmp_path / "cli")]) == 0
    printed = capsys.readouterr().out.splitlines()
    r = apac.run(TWO_LINK, out=tmp_path / "api", **flags)
    assert printed[-2:] == [f"wrote {tmp_path}/cli/metrics.json, telemetry.mcap (no plots)",
                            "outcome: ok"]

    def timeless(m: dict) -> dict:
        return {k: v for k, v in m.items()
                if k not in ("wall_s", "real_time_factor", "phases_s", "loop_wall_clock_s")}

    by_cli = timeless(json.loads((tmp_path / "cli" / "metrics.json").read_text()))
    assert by_cli == timeless(json.loads((tmp_path / "api" / "metrics.json").read_text()))
    assert by_cli == timeless(r.metrics.raw)
    assert (r.outcome, r.reasons, r.exit_code, r.out) == ("ok", (), 0, tmp_path / "api")
    assert r.paths == {n: tmp_path / "api" / n for n in ("metrics.json", "telemetry.mcap")}


def test_metrics_and_telemetry_are_typed_and_agree(tmp_path):
    r = apac.run(TWO_LINK, transport="inproc", duration=0.5, out=tmp_path, plots=False)
    m = r.metrics
    assert (m.robot, m.joints, m.cycles, m.modes, m.error_unit) == (
        "two_link", ("joint1", "joint2"), 2000, ("torque", "torque"), ("deg", "deg"))
    assert m.rms("joint2") == m.rms_error[1] == m.rms_error_deg[1] > 0
    tel = r.telemetry()
    assert tel.joints == m.joints and len(tel) == 2000 and tel.q.shape == (2000, 2)
    j2 = tel["joint2"]
    np.testing.assert_allclose(j2.t, np.arange(2000) * m.control_period_s, rtol=0, atol=1e-12)
    assert np.array_equal(j2.error, j2.q - j2.q_d)
    assert np.degrees(np.max(np.abs(j2.error))) == pytest.approx(m.max_error_deg[1], rel=1e-12)
    assert np.max(np.abs(tel.command), axis=0).tolist() == list(m.max_abs_command)
    with pytest.raises(KeyError, match="'joint3': no such joint; joints: joint1, joint2"):
        tel["joint3"]
    assert apac.RunResult.load(tmp_path).metrics.raw == json.loads(
        (tmp_path / "metrics.json").read_text())


def test_the_metrics_of_a_run_that_ended_early():
    m = apac.Metrics.from_dict({"robot": "r", "joints": ["a", "b"], "cycles": 3})
    assert (m.outcome, m.reasons, m.faults, m.cycles) == ("aborted", (), (), 3)
    assert len(m.rms_error_deg) == 2 and all(np.isnan(m.rms_error_deg))


def test_a_folder_without_a_run_is_one_line(tmp_path):
    with pytest.raises(apac.InputError, match=r"no metrics.json \(not the folder of a run\)"):
        apac.RunResult.load(tmp_path)


def test_a_bad_campaign_argument_is_the_cli_line(tmp_path):
    with pytest.raises(apac.ConfigError, match=r"^--jobs = 0: must be an integer >= 1$"):
        apac.campaign(ROOT / "configs" / "campaigns" / "smoke.toml", out=tmp_path, jobs=0)


def test_import_apac_is_light(apac_runner):
    code = ("import sys, apac; heavy = {'numba', 'pinocchio', 'zenoh', 'matplotlib'}; "
            "print(sorted(heavy & set(sys.modules))); apac.run; "
            "print(sorted({'numba', 'matplotlib'} & set(sys.modules)))")
    p = apac_runner.spawn([sys.executable, "-c", code])
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert out.splitlines() == ["[]", "[]"]  # nor does apac.run until a run needs it


def test_apac_campaign_is_the_function_after_the_module_is_imported():
    module = importlib.import_module("apac.campaign")  # sets the package's attribute
    from apac.campaign import load_campaign

    assert apac.campaign is api.campaign
    assert module.load_campaign is load_campaign and module is sys.modules["apac.campaign"]


def test_every_name_exported_is_there():
    assert set(apac.__all__) <= set(dir(apac))
    for name in apac.__all__:
        assert getattr(apac, name) is not None
    assert apac.ConfigError is api.ConfigError
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        apac.nothing  # noqa: B018
