"""The supervisor's CPU layout (``transport.pin_cpus``) and its wait for the children's
exits."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from apac.runtime.supervisor import cpu_split, write_processes

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def test_the_agent_of_the_last_state_shares_the_plants_cpu(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    assert cpu_split(True, 2) == ({0}, [{1}, {0}])  # joint1's state goes out first
    assert cpu_split(True, 6) == ({0}, [{1}, {0}, {1}, {0}, {1}, {0}])
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {2, 3, 5})
    assert cpu_split(True, 4) == ({2}, [{3}, {5}, {2}, {3}])


def test_no_pinning_when_off_or_on_one_cpu(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    assert cpu_split(False, 2) == (None, [None, None])
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0})
    assert cpu_split(True, 3) == (None, [None, None, None])


def test_external_over_zenoh_keeps_the_clock_and_refuses_what_cannot_authenticate():
    from pathlib import Path

    import pytest

    from apac.config import load_config
    from apac.runtime.options import Options
    from apac.runtime.supervisor import UsageError, check_external, reference_info

    path = Path(__file__).resolve().parents[2] / "configs" / "two_link.toml"
    cfg = load_config(path)
    opts = Options(config=path, transport="zenoh", external=("joint2",))
    assert check_external(cfg, opts) == opts  # lockstep stays lockstep
    rt = opts.replace(clock="realtime")
    assert check_external(cfg, rt).clock == "realtime"
    for bad in (opts.replace(no_auth=True), opts.replace(zenoh_config="x.json5"),
                opts.replace(listen=("tcp/127.0.0.1:7447",))):
        with pytest.raises(UsageError, match="not with --no-auth, --zenoh-config or --listen"):
            check_external(cfg, bad)
    with pytest.raises(UsageError, match="no such joint; joints: joint1, joint2"):
        check_external(cfg, opts.replace(external=("elbow",)))
    with pytest.raises(UsageError, match="a joint given twice"):
        check_external(cfg, opts.replace(external=("joint2", "joint2")))
    assert check_external(cfg, opts.replace(external=("joint1", "joint2"))).external == (
        "joint1", "joint2")  # over zenoh: any number
    with pytest.raises(UsageError, match="over CAN: one joint"):
        check_external(load_config(path.with_name("two_link_moteus.toml")),
                       opts.replace(transport="can", external=("joint1", "joint2")))
    with pytest.raises(UsageError, match="needs --transport zenoh, or --transport can"):
        check_external(cfg, opts.replace(transport="inproc"))
    ref = reference_info(cfg.joints[1].make_reference())
    assert ref["kind"] == "cosine" and ref["frequency_hz"] == 1.0
    assert set(ref) == {"kind", "amplitude_rad", "frequency_hz", "offset_rad", "phase_rad",
                        "period_s"}


@pytest.mark.timeout(60)
def test_the_watch_wakes_at_a_childs_exit_and_then_no_longer_waits_on_it():
    from .supervisor import _ChildExits

    quick = subprocess.Popen([sys.executable, "-c", "pass"])
    slow = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        with _ChildExits([quick, slow]) as exits:
            assert len(exits.fds) == 2
            t0 = time.monotonic()
            exits.wait(20.0)  # ends with the quick child's exit, long before 20 s
            assert time.monotonic() - t0 < 10.0 and quick.poll() == 0
            assert len(exits.fds) == 1  # the ended child's fd: not waited on again
            t0 = time.monotonic()
            exits.wait(0.2)  # the slow one still runs: a real wait, not a busy loop
            assert time.monotonic() - t0 >= 0.15
        assert exits.fds == []
    finally:
        slow.kill()
        slow.wait()


def _arm_telemetry(tmp_path, cycles: int):
    """The arm's configuration of ``cycles`` cycles, and a telemetry file of its joints."""
    from apac import api
    from apac.telemetry import RunRecorder

    cfg = api.resolve(api.run_options(CONFIGS / "two_link.toml",
                                      {"duration": 0.0005 * 400, "control_period": 0.0005}))
    assert cfg.cycles == 400
    refs = [j.make_reference() for j in cfg.joints]
    path = tmp_path / "telemetry.mcap"
    rec = RunRecorder(cfg.joint_names, refs, cfg.control_period_s, cfg.cycles, path, 50)
    for c in range(cycles):
        rec.record([0.001 * c, -0.002 * c], [0.1, 0.2 * c], [0.0, 0.5], [c * 1e-4, 2.0], [0, 0])
    rec.close()
    return cfg, refs, path


@pytest.mark.parametrize("cycles", [400, 250])  # the whole run; a run cut short
def test_the_series_recorded_as_the_file_grows_are_those_of_the_whole_file(tmp_path,
                                                                          cycles):
    from apac.runtime.supervisor import TailedRecorder
    from apac.telemetry import RunRecorder

    cfg, refs, path = _arm_telemetry(tmp_path, cycles)
    data = path.read_bytes()
    growing = tmp_path / "growing" / "telemetry.mcap"
    growing.parent.mkdir()
    tail = TailedRecorder(cfg, growing)
    tail.poll()  # not there yet
    with open(growing, "wb") as f:
        for cut in range(0, len(data), 997):  # a prime: records cut anywhere
            f.write(data[f.tell():cut])
            f.flush()
            tail.poll()
        f.write(data[f.tell():])
    got = tail.recorder()
    want = RunRecorder.from_mcap(path, refs, cfg.control_period_s)
    assert got is not None and got.count == want.count == cycles
    assert (got is tail._recorder) == (cycles == 400)  # recorded as it grew: the whole run
    assert got.joint_names == want.joint_names
    for name in ("q", "qdot", "current", "command", "fault"):
        assert getattr(got, name).shape == getattr(want, name).shape, name
        assert getattr(got, name).tobytes() == getattr(want, name).tobytes(), name
    assert got.errors().tobytes() == want.errors().tobytes()


def test_processes_json_is_written_whole_and_replaces_the_last(tmp_path):
    """The PIDs go out by a rename: a reader sees the last whole file or the new whole one,
    never a part; no temporary file is left."""
    write_processes(tmp_path, {"plant": 11, "agent-joint1": 12})
    first_inode = (tmp_path / "processes.json").stat().st_ino
    write_processes(tmp_path, {"plant": 11, "agent-joint1": 12, "agent-joint2": 13})
    assert json.loads((tmp_path / "processes.json").read_text()) == {
        "plant": 11, "agent-joint1": 12, "agent-joint2": 13}
    assert (tmp_path / "processes.json").stat().st_ino != first_inode  # a new file, renamed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["processes.json"]
