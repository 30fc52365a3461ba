"""A user's own law, installed as a separate package (docs/examples/apac_sliding_mode): found
by its entry point in ``apac.controllers``, run in process, over Zenoh in lockstep (equal to
the bit) and on a campaign's controllers axis beside APAC and PD.

How the package is installed here, so that CI (``pip install -e ".[test]"``, then pytest,
maybe without a network) runs it: the test writes the package's distribution metadata
(``<name>.dist-info`` with the ``entry_points.txt`` of its own pyproject.toml) into a
temporary folder and puts that folder and the package's source on ``PYTHONPATH`` of the
processes it starts. ``importlib.metadata`` finds a dist-info on the path as it finds one
that pip wrote, so ``--controller sliding_mode`` resolves through the same entry-point
lookup as after ``pip install docs/examples/apac_sliding_mode``, without a build backend,
a download, or a change to the test's own interpreter.
"""

from __future__ import annotations

import csv
import json
import os
import tomllib
from pathlib import Path

import pytest

from apac.telemetry import read_mcap_cycles

from .conftest import CONFIGS, apac_cmd

EXAMPLE = Path(__file__).resolve().parents[1] / "docs" / "examples" / "apac_sliding_mode"
DURATION = "0.25"


def install_example(site: Path) -> dict[str, str]:
    """The example's dist-info under ``site``; the environment of a process that has it
    installed."""
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    dist = site / f"{project['name'].replace('-', '_')}-{project['version']}.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\n"
                                   f"Version: {project['version']}\n")
    lines = [f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items())
             for group, eps in project["entry-points"].items()]
    (dist / "entry_points.txt").write_text("\n".join(lines))
    path = os.pathsep.join([str(site), str(EXAMPLE), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path.rstrip(os.pathsep)}


def run_ok(run_apac, env, *args, out: Path, timeout: float = 150) -> dict:
    p = run_apac("run", *args, "--out", out, "--no-plots", "--no-progress", out_dir=out,
                 env=env)
    _, stderr = p.communicate(timeout=timeout)
    assert p.returncode == 0, stderr
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.timeout(240)
@pytest.mark.parametrize("drive", ["torque", "voltage"])
def test_the_installed_plugin_over_zenoh_equals_in_process_to_the_bit(run_apac, tmp_path, drive):
    env = install_example(tmp_path / "site")
    common = (CONFIGS / "two_link.toml", "--controller", "sliding_mode", "--drive", drive,
              "--duration", DURATION)
    ref = run_ok(run_apac, env, *common, "--transport", "inproc", out=tmp_path / "i")
    m = run_ok(run_apac, env, *common, "--transport", "zenoh", out=tmp_path / "z")
    assert m["controller"] == ref["controller"] == "sliding_mode"
    assert m["modes"] == ref["modes"] == [drive, drive] and m["outcome"] == "ok"
    assert m["rms_error_rad"] == ref["rms_error_rad"]
    assert m["max_error_rad"] == ref["max_error_rad"]
    z, i = (read_mcap_cycles(tmp_path / d / "telemetry.mcap") for d in ("z", "i"))
    assert len(z) == len(i) == 1000
    assert [c["command"] for c in z] == [c["command"] for c in i]
    assert [c["q"] for c in z] == [c["q"] for c in i]


@pytest.mark.timeout(240)
def test_the_plugin_is_a_controller_of_the_campaign_grid(run_apac, tmp_path):
    env = install_example(tmp_path / "site")
    camp = tmp_path / "c.toml"
    camp.write_text(f'[campaign]\nname = "plug"\nrobots = ["{CONFIGS / "two_link.toml"}"]\n'
                    'controllers = ["apac", "pd", "sliding_mode"]\ndrives = ["torque"]\n'
                    'profiles = ["ideal"]\nseeds = [1]\nperturbations = ["nominal"]\n'
                    f"duration_s = {DURATION}\n")
    out = tmp_path / "out"
    r = run_apac.run(apac_cmd("campaign", camp, "--out", out, "--jobs", "1", "--no-plots",
                              "--no-progress"), env=env, timeout=200)
    assert r.returncode == 0, r.stderr
    with open(out / "runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["controller"] for r in rows] == ["apac", "pd", "sliding_mode"]
    assert all(r["outcome"] == "ok" for r in rows)
    assert "sliding_mode median" in (out / "summary.md").read_text()
    # the row's figures are the plug-in's own run (not APAC's or PD's)
    assert len({r["rms_error_deg"] for r in rows}) == 3


def test_a_plugin_not_installed_is_one_line_exit_2(run_apac, tmp_path):
    out = tmp_path / "o"
    p = run_apac("run", CONFIGS / "two_link.toml", "--controller", "no_such_law",
                 "--transport", "inproc", "--out", out, out_dir=out,
                 env={k: v for k, v in os.environ.items() if k != "PYTHONPATH"})
    _, stderr = p.communicate(timeout=60)
    assert p.returncode == 2
    assert stderr.startswith("apac: error: --controller = 'no_such_law': not an installed "
                             "controller") and stderr.count("\n") == 1, stderr


@pytest.mark.timeout(240)
def test_the_plugins_live_parameters_replay_over_zenoh_as_in_process(run_apac, tmp_path):
    env = install_example(tmp_path / "site")
    changes = [{"cycle": 300, "joint": "joint1", "name": "eta", "value": 20.0},
               {"cycle": 600, "joint": "joint2", "name": "K", "value": 150.0}]
    schedule = tmp_path / "changes.json"
    schedule.write_text(json.dumps({"param_changes": changes}))
    common = (CONFIGS / "two_link.toml", "--controller", "sliding_mode", "--duration", DURATION)
    plain = run_ok(run_apac, env, *common, "--transport", "inproc", out=tmp_path / "p")
    i = run_ok(run_apac, env, *common, "--transport", "inproc", "--params-from", schedule,
               out=tmp_path / "i")
    z = run_ok(run_apac, env, *common, "--transport", "zenoh", "--params-from", schedule,
               out=tmp_path / "z")
    for m in (i, z):
        assert [{k: c[k] for k in ("cycle", "joint", "name", "value")}
                for c in m["param_changes"]] == changes
    assert z["rms_error_rad"] == i["rms_error_rad"] != plain["rms_error_rad"]
    zc, ic, pc = (read_mcap_cycles(tmp_path / d / "telemetry.mcap") for d in ("z", "i", "p"))
    assert [c["command"] for c in zc] == [c["command"] for c in ic]
    assert ic[299]["command"] == pc[299]["command"] and ic[300]["command"] != pc[300]["command"]
