"""The campaign runner: grid, rows, resume by config hash, perturbations, and the Dask path
(a LocalCluster on loopback) giving the same rows as the local runner."""

from __future__ import annotations

from pathlib import Path

import pytest

from apac.campaign import (
    PERTURBATIONS,
    ROW_COLUMNS,
    load_campaign,
    perturbed_plant,
    read_rows,
    run_campaign,
    summary_table,
    write_reports,
)
from apac.config import ConfigError, load_config

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SMOKE = CONFIGS / "campaigns" / "smoke.toml"


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def _tiny(tmp_path, **over):
    text = SMOKE.read_text().replace("duration_s = 0.3", "duration_s = 0.05")
    for k, v in over.items():
        text = "\n".join(f"{k} = {v}" if line.startswith(f"{k} =") else line
                         for line in text.splitlines())
    p = CONFIGS / "campaigns" / f"_test_{tmp_path.name}.toml"
    p.write_text(text)
    return p


@pytest.fixture
def tiny(tmp_path):
    p = _tiny(tmp_path)
    yield p
    p.unlink()


def test_grid_and_hashes_are_stable_and_distinct():
    c = load_campaign(SMOKE)
    specs = c.specs()
    assert len(specs) == 16
    hashes = [s["config_hash"] for s in specs]
    assert len(set(hashes)) == 16 and hashes == [s["config_hash"] for s in c.specs()]
    assert [PERTURBATIONS[p] for p in ("kt+20",)] == [(1.0, 1.0, 1.0, 1.2)]
    for all_paper in (load_campaign(CONFIGS / "campaigns" / "paper.toml"),):
        assert len(all_paper.profiles) == 4 and len(all_paper.seeds) == 5


def test_an_edit_of_the_robots_toml_or_urdf_reruns_its_rows(tmp_path):
    """The resume key covers the bytes of the robot's TOML and of its URDF: after an edit of
    either, the key changes, no row of ``runs.csv`` matches it, and the run is run again."""
    urdf = tmp_path / load_config(CONFIGS / "two_link_geared.toml").urdf.name
    urdf.write_text((CONFIGS / urdf.name).read_text())
    robot = tmp_path / "two_link_geared.toml"
    robot.write_text((CONFIGS / "two_link_geared.toml").read_text())
    campaign = tmp_path / "c.toml"
    campaign.write_text('[campaign]\nrobots = ["two_link_geared.toml"]\ncontrollers = ["pd"]\n'
                        "duration_s = 0.02\n")
    out = tmp_path / "out"

    def rerun() -> tuple[str, int]:
        ran: list[dict] = []
        run_campaign(load_campaign(campaign), out, jobs=1, progress=False, on_row=ran.append)
        (spec,) = load_campaign(campaign).specs()
        return spec["config_hash"], len(ran)

    first, n = rerun()
    assert n == 1 and rerun() == (first, 0)  # nothing changed: the row is reused
    robot.write_text(robot.read_text() + "\n# edited\n")
    after_toml, n = rerun()
    assert after_toml != first and n == 1
    urdf.write_text(urdf.read_text() + "\n<!-- edited -->\n")
    after_urdf, n = rerun()
    assert after_urdf not in (first, after_toml) and n == 1
    assert [r["config_hash"] for r in read_rows(out / "runs.csv")] == [after_urdf]


def test_bad_campaign_keys_are_one_line(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[campaign]\nrobots = ["x.toml"]\nprofiles = ["fast"]\n')
    with pytest.raises(ConfigError, match=r"campaign.profiles: 'fast': must be one of ideal"):
        load_campaign(p)
    p.write_text('[campaign]\nrobots = ["x.toml"]\nspeed = 1\n')
    with pytest.raises(ConfigError, match=r"campaign.speed: unknown key"):
        load_campaign(p)


def test_perturbations_change_the_plant_not_the_drives():
    cfg = load_config(CONFIGS / "two_link_geared.toml")
    nom, heavy = perturbed_plant(cfg, "nominal"), perturbed_plant(cfg, "mass+20")
    m0 = [i.mass for i in nom.model.pin_model.inertias[1:]]
    m1 = [i.mass for i in heavy.model.pin_model.inertias[1:]]
    assert m1 == pytest.approx([1.2 * m for m in m0])
    pay = perturbed_plant(cfg, "payload-20")
    assert [i.mass for i in pay.model.pin_model.inertias[1:]] == pytest.approx(
        [m0[0], 0.8 * m0[1]])
    kt = perturbed_plant(cfg, "kt-20")
    assert kt.model.h == pytest.approx(0.8 * nom.model.h)  # the motors
    assert kt.drives[0].capabilities.torque_constant == pytest.approx(0.83)  # nominal, known
    fr = perturbed_plant(cfg, "friction_x2")
    assert fr.model.coulomb == pytest.approx(2 * nom.model.coulomb)


def test_rows_resume_and_reports(tiny, tmp_path):
    out = tmp_path / "c"
    seen = []

    class StopError(Exception):
        pass

    def interrupt(row):
        seen.append(row)
        if len(seen) == 5:
            raise StopError

    with pytest.raises(StopError):
        run_campaign(load_campaign(tiny), out, jobs=1, progress=False, on_row=interrupt)
    assert len(read_rows(out / "runs.csv")) == 5
    resumed = []
    rows = run_campaign(load_campaign(tiny), out, jobs=1, progress=False,
                        on_row=resumed.append)
    assert len(resumed) == 11 and len(rows) == 16  # the 5 finished rows were skipped
    assert tuple(rows[0]) == ROW_COLUMNS
    assert [r["config_hash"] for r in rows] == [s["config_hash"]
                                                for s in load_campaign(tiny).specs()]
    assert all(r["outcome"] == "ok" for r in rows)
    kt = [r for r in rows if r["perturbation"] == "kt+20"]
    nominal = [r for r in rows if r["perturbation"] == "nominal"]
    assert kt[0]["rms_error_deg"] != nominal[0]["rms_error_deg"]
    write_reports(rows, out)
    assert (out / "boxplots.png").stat().st_size > 10_000
    table = summary_table(rows)
    assert "| two_link_geared | odrive_like | torque | joint1 |" in table


@pytest.mark.timeout(240)
@pytest.mark.system
def test_dask_local_cluster_gives_the_rows_of_the_local_runner(tiny, tmp_path):
    distributed = pytest.importorskip("distributed")
    local = run_campaign(load_campaign(tiny), tmp_path / "local", jobs=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                                  protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:  # loopback only
        remote = run_campaign(load_campaign(tiny), tmp_path / "dask", progress=False,
                              scheduler=cluster.scheduler_address)
    assert len(remote) == 16
    assert _strip(remote) == _strip(local)


def test_a_perturbed_plant_from_the_nominal_robot_equals_one_from_the_urdf():
    """Built from a copy of the loaded nominal robot (the campaign's path: no URDF read per
    run), every perturbation gives the plant read from the URDF gives, and the nominal robot
    stays nominal."""
    from apac.campaign import _loaded, _loaded_key

    c = load_campaign(SMOKE)
    spec = c.specs()[0]
    cfg, nominal = _loaded(spec)  # its URDF was in a folder that is gone
    on_disk = load_config(CONFIGS / "two_link_geared.toml", duration_s=spec["duration_s"],
                          drive_kind=spec["drive"], drive_profile=spec["profile"],
                          raise_substeps=True)
    masses = [i.mass for i in nominal.pin_model.inertias]
    for name in PERTURBATIONS:
        read, copied = perturbed_plant(on_disk, name), perturbed_plant(cfg, name, nominal)
        assert copied.model.pin_model == read.model.pin_model, name
        for attr in ("h", "B", "R", "L", "coulomb", "viscous"):
            assert getattr(copied.model, attr).tolist() == getattr(read.model, attr).tolist()
        assert copied.model.joint_names == read.model.joint_names
    assert [i.mass for i in nominal.pin_model.inertias] == masses
    assert perturbed_plant(cfg, "mass+20", nominal).model.pin_model.inertias[1].mass == (
        1.2 * masses[1])
    assert _loaded(spec) == (cfg, nominal)  # loaded once a process
    edited = {**spec, "files": {k: v + b"\n" if k == spec["config_file"] else v
                                for k, v in spec["files"].items()}}
    assert _loaded_key(edited) != _loaded_key(spec)  # other bytes: loaded again
    assert _loaded_key({**spec, "profile": "noisy"}) != _loaded_key(spec)


def test_warm_up_loads_each_config_and_leaves_failures_to_the_runs(tiny):
    """``warm_up`` (before a pool forks) runs a few cycles of one grid point per controller,
    drive kind and profile; a grid point that cannot run does not stop it, its own run
    raises."""
    from apac.campaign import _LOADED, _loaded_key, run_one, warm_up

    specs = load_campaign(tiny).specs()
    _LOADED.clear()
    warm_up(specs)
    assert {_loaded_key(s) for s in specs} == set(_LOADED)  # both profiles of the grid
    broken = {**specs[0], "controller": "no_such_module:Law"}
    warm_up([broken])  # no exception
    with pytest.raises(ConfigError, match="no_such_module"):
        run_one(broken)
    first = run_one(specs[0])
    assert _strip([first]) == _strip([run_one(specs[0])])  # a cached config, the same row


@pytest.mark.timeout(240)
@pytest.mark.system
def test_two_local_workers_give_the_rows_of_one_and_resume_after_an_interrupt(tiny, tmp_path):
    """Two workers (forked after the parent warmed up) give the in-process rows; a campaign
    interrupted after its second row keeps those two (its queued runs are cancelled) and
    then resumes to the same rows."""
    one = run_campaign(load_campaign(tiny), tmp_path / "one", jobs=1, progress=False)
    two = run_campaign(load_campaign(tiny), tmp_path / "two", jobs=2, progress=False)
    assert _strip(two) == _strip(one)

    class StopError(Exception):
        pass

    seen: list[dict] = []

    def interrupt(row):
        seen.append(row)
        if len(seen) == 2:
            raise StopError

    out = tmp_path / "cut"
    with pytest.raises(StopError):
        run_campaign(load_campaign(tiny), out, jobs=2, progress=False, on_row=interrupt)
    assert len(read_rows(out / "runs.csv")) == 2
    resumed: list[dict] = []
    rows = run_campaign(load_campaign(tiny), out, jobs=2, progress=False, on_row=resumed.append)
    assert len(resumed) == 14 and _strip(rows) == _strip(one)


@pytest.mark.timeout(240)
@pytest.mark.system
def test_workers_started_afresh_warm_up_in_their_initializer(tiny, tmp_path, monkeypatch):
    """Where processes do not fork (``spawn``), each worker warms up in its initializer and
    the rows are the in-process ones."""
    import importlib
    import multiprocessing

    module = importlib.import_module("apac.campaign")
    real = multiprocessing.get_context
    monkeypatch.setattr(module.multiprocessing, "get_context",
                        lambda method=None: real(method or "spawn"))
    one = run_campaign(load_campaign(tiny), tmp_path / "one", jobs=1, progress=False)
    module._LOADED.clear()
    spawned = run_campaign(load_campaign(tiny), tmp_path / "spawn", jobs=2, progress=False)
    assert _strip(spawned) == _strip(one)
    assert not module._LOADED  # no warm-up here: the workers did theirs
