"""What a user sees, with real processes on loopback (each test has a timeout and kills what
it started by PID): the by-hand plant (summary, plots, signals while it waits), an agent with
another --duration, the router recipe through ``apac run --zenoh-config``, ``apac ls`` against
a live run, name validation, and a second plant of the same robot on one network."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from apac.config import load_config
from apac.runtime.inproc import run_inproc
from bus.zenoh.session import endpoint, free_tcp_port, open_session

from .conftest import CONFIGS, ROOT, alive, apac_cmd, config_variant, wait_for


def _lines(text: str) -> list[str]:
    return [x for x in text.splitlines() if x.strip()]


@pytest.fixture
def router():
    """A Zenoh router on a free loopback port (a Python session in router mode: zenohd may
    not be installed), from configs/zenoh/router.json5 with the port replaced."""
    ep = endpoint(free_tcp_port())
    session = open_session(config_file=CONFIGS / "zenoh" / "router.json5", listen=[ep])
    yield ep
    session.close()


def _client_config(tmp_path: Path, ep: str) -> Path:
    """configs/zenoh/client.json5 with the router's port (the shipped file names 7447)."""
    text = (CONFIGS / "zenoh" / "client.json5").read_text()
    assert '"tcp/127.0.0.1:7447"' in text
    p = tmp_path / "client.json5"
    p.write_text(text.replace('"tcp/127.0.0.1:7447"', f'"{ep}"'))
    return p


@pytest.mark.timeout(60)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_waiting_plant_obeys_sigterm_and_sigint(run_apac, tmp_path, sig):
    p = run_apac("plant", CONFIGS / "two_link.toml", "--listen", endpoint(free_tcp_port()),
                 "--out", tmp_path / "p", "--no-progress")
    assert p.stdout is not None
    assert p.stdout.readline().startswith("APAC-PLANT-READY")  # waiting for its agents
    t0 = time.monotonic()
    p.send_signal(sig)
    rc = p.wait(20)  # far less than the 60 s start barrier it would otherwise wait
    print(f"signal -> exit: {time.monotonic() - t0:.3f} s")
    assert rc == 130
    err = _lines(p.stderr.read())
    # a plant by hand without session tokens says that its first ready binds each joint
    assert len(err) == 2 and "first ready of each joint binds it" in err[0], err
    assert "interrupted" in err[1], err


@pytest.mark.timeout(120)
def test_an_agent_with_another_duration_is_refused(run_apac, tmp_path):
    ep = endpoint(free_tcp_port())
    cfg = CONFIGS / "two_link.toml"
    plant = run_apac("plant", cfg, "--listen", ep, "--duration", "1", "--out", tmp_path / "p",
                     "--no-progress")
    assert plant.stdout.readline().startswith("APAC-PLANT-READY")
    agent = run_apac("agent", cfg, "--joint", "joint1", "--connect", ep, "--duration", "2")
    assert agent.wait(60) == 2
    err = _lines(agent.stderr.read())
    assert len(err) == 1, err
    assert "--duration = 2 s" in err[0] and "runs 1 s" in err[0] and "(4000 cycles)" in err[0]
    plant.send_signal(signal.SIGTERM)
    assert plant.wait(20) == 130


@pytest.mark.timeout(180)
def test_the_plant_by_hand_prints_the_summary_and_writes_plots(run_apac, tmp_path):
    ep = endpoint(free_tcp_port())
    cfg = CONFIGS / "two_link.toml"
    out = tmp_path / "manual"
    plant = run_apac("plant", cfg, "--listen", ep, "--duration", "0.3", "--out", out,
                     "--no-progress")
    agents = [run_apac("agent", cfg, "--joint", j, "--connect", ep, "--duration", "0.3",
                       "--checkpoint-dir", tmp_path / "ckpt") for j in ("joint1", "joint2")]
    stdout, stderr = plant.communicate(timeout=150)
    assert plant.returncode == 0, stderr
    for a in agents:
        assert a.wait(30) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] and m["cycles"] == 1200
    summary = [x for x in stdout.splitlines() if "rms error 2nd half" in x]
    assert len(summary) == 1 and "1200 cycles" in summary[0], stdout
    assert f"wrote {out}/metrics.json" in stdout
    for png in ("errors.png", "commands.png", "cycle_latency.png"):
        assert (out / png).stat().st_size > 10_000, png


@pytest.mark.timeout(240)
def test_the_router_recipe_runs_through_apac_run(run_apac, tmp_path, router):
    """apac run --zenoh-config client.json5: every child is a client of the router named in
    the file (the supervisor adds no endpoint of its own), and the lockstep run still equals
    the in-process run to the last bit."""
    cfg = CONFIGS / "two_link.toml"
    client = _client_config(tmp_path, router)
    zen = tmp_path / "zenoh"
    p = run_apac("run", cfg, "--zenoh-config", client, "--duration", "0.4", "--out", zen,
                 "--no-plots", "--no-progress", out_dir=zen)
    _, err = p.communicate(timeout=200)
    assert p.returncode == 0, err
    # the in-process run, in this process (as tests/zenoh_run_test.py's reference)
    r = run_inproc(load_config(cfg, duration_s=0.4), "apac", None, progress=False,
                   warn=lambda line: None).metrics
    m = json.loads((zen / "metrics.json").read_text())
    assert m["completed"] and m["cycles"] == 1600
    assert m["rms_error_rad"] == r["rms_error_rad"] and m["max_error_rad"] == r["max_error_rad"]


def _ls(run_apac, *args) -> list[dict]:
    out = run_apac.run(apac_cmd("ls", "--json", "--timeout", "5", *args), timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.timeout(240)
def test_apac_ls_lists_a_live_run_and_a_second_plant_of_the_robot_is_refused(
        run_apac, tmp_path, router):
    cfg = CONFIGS / "two_link.toml"
    client = _client_config(tmp_path, router)
    out = tmp_path / "live"
    run = run_apac("run", cfg, "--zenoh-config", client, "--duration", "60", "--out", out,
                   "--no-plots", "--no-progress", out_dir=out)

    def both_agents():  # (a listing taken as the run comes up may have no joint yet: all()
        # of none is true)
        found = _ls(run_apac, "--zenoh-config", client)
        ok = found and len(found[0]["joints"]) == 2 and all(j["agent_alive"]
                                                            for j in found[0]["joints"])
        return found if ok else None

    found = wait_for(both_agents, 120, "apac ls to show the run and both agents")
    assert len(found) == 1
    r = found[0]
    assert (r["robot"], r["cycles"], r["clock"]) == ("two_link", 240000, "lockstep")
    assert [(j["joint"], j["drive_kind"], j["command_unit"], j["agent_mode"])
            for j in r["joints"]] == [("joint1", "torque", "N m", "torque"),
                                      ("joint2", "torque", "N m", "torque")]
    # the info queryables answer a wildcard query once per joint, each under its own key
    with open_session(config_file=client) as s:
        keys = sorted(str(x.ok.key_expr) for x in s.get("apac/two_link/*/info", timeout=5)
                      if x.ok is not None)
    assert keys == ["apac/two_link/joint1/info", "apac/two_link/joint2/info"]
    # a second run of the same robot on this network is refused at start, in one line
    second = run_apac("plant", cfg, "--zenoh-config", client, "--out", tmp_path / "second",
                      "--no-progress")
    _, err = second.communicate(timeout=60)
    assert second.returncode == 2
    err_lines = _lines(err)
    assert len(err_lines) == 1 and "another plant of this robot" in err_lines[0], err_lines
    assert alive(run.pid) and run.poll() is None  # the first run goes on
    run.send_signal(signal.SIGINT)
    run.wait(60)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("bad", ["joint 1", "joint/1", "joint*"])
def test_joint_names_that_are_no_key_expression_chunk_are_refused_at_load(run_apac, tmp_path,
                                                                          bad):
    cfg = config_variant(tmp_path, "two_link.toml")
    urdf = tmp_path / "two_link.urdf"
    urdf.write_text(urdf.read_text().replace('name="joint1"', f'name="{bad}"'))
    text = cfg.read_text().replace("[joints.joint1]", f'[joints."{bad}"]')
    cfg.write_text(text)
    out = run_apac.run(apac_cmd("run", cfg, "--transport", "inproc", "--no-plots",
                                  "--out", tmp_path / "o"), timeout=50)
    assert out.returncode == 2
    err = _lines(out.stderr)
    assert len(err) == 1 and f"joint {bad!r}" in err[0] and "without whitespace" in err[0], err
