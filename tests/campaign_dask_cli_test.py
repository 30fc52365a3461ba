"""``apac campaign --scheduler``: a Dask scheduler and workers started with the ``dask``
command line, as a user would (127.0.0.1, free ports, no dashboard, killed by PID at the
end). The workers run in an empty folder and the client's config files are deleted once the
tasks are out, so every run reads only what its task carries; one worker is killed after the
first row, and the campaign still completes on the other: the same rows as the local runner,
each naming its robot."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

from apac.campaign import load_campaign, run_campaign  # noqa: E402
from bus.zenoh.session import free_tcp_port  # noqa: E402

from .conftest import CONFIGS, ROOT, alive, apac_cmd  # noqa: E402


def _dask(run_apac, *args: str, cwd: Path) -> subprocess.Popen:
    """``dask scheduler`` / ``dask worker`` as a user starts them (the test's harness stops
    them by PID at teardown)."""
    exe = Path(sys.executable).with_name("dask")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "distributed.cli.dask_spec"]
    return run_apac.start([*cmd, *args], cwd=cwd, stdout=subprocess.DEVNULL,
                          start_new_session=True)


def _wait_workers(address: str, n: int, timeout: float = 60.0) -> None:
    from distributed import Client

    with Client(address, timeout=timeout) as client:
        client.wait_for_workers(n, timeout=timeout)


def _cluster(run_apac, empty: Path, n_workers: int) -> tuple[str, list[subprocess.Popen]]:
    """A ``dask scheduler`` and ``n_workers`` ``dask worker`` processes started in the folder
    ``empty`` (no configs), on loopback; the scheduler's address and the workers."""
    empty.mkdir()
    port = free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    _dask(run_apac, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
          cwd=empty)
    workers = [_dask(run_apac, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                     "--no-nanny", "--no-dashboard", "--name", f"w{i}", cwd=empty)
               for i in range(n_workers)]
    _wait_workers(address, n_workers)
    return address, workers


def _campaign(tmp: Path) -> Path:
    """The smoke campaign (0.05 s runs) and its robot in ``tmp`` (deleted mid-campaign)."""
    (tmp / "campaigns").mkdir(parents=True)
    for name in ("two_link_geared.toml", "two_link.urdf"):
        shutil.copy(CONFIGS / name, tmp / name)
    text = (CONFIGS / "campaigns" / "smoke.toml").read_text()
    p = tmp / "campaigns" / "smoke.toml"
    p.write_text(text.replace("duration_s = 0.3", "duration_s = 0.05"))
    return p


def _strip(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.mark.timeout(300)
def test_cli_started_workers_without_the_files_give_the_local_rows(run_apac, tmp_path):
    empty = tmp_path / "empty"
    address, workers = _cluster(run_apac, empty, 2)

    campaign = _campaign(tmp_path / "client")
    local = run_campaign(load_campaign(campaign), tmp_path / "local", jobs=1,
                         progress=False)
    c = load_campaign(campaign)
    seen = []

    def after_row(row):  # the tasks are out: the client's files go, a worker dies
        seen.append(row)
        if len(seen) == 1:
            shutil.rmtree(tmp_path / "client")
            os.kill(workers[0].pid, signal.SIGKILL)
            workers[0].wait(10)

    remote = run_campaign(c, tmp_path / "dask", progress=False, scheduler=address,
                          on_row=after_row)
    assert not (tmp_path / "client").exists() and not alive(workers[0].pid)
    assert len(remote) == 16
    assert _strip(remote) == _strip(local)
    assert {r["robot"] for r in remote} == {"two_link_geared"}
    assert os.listdir(empty) == [] or all(n.startswith("dask-") for n in os.listdir(empty))


@pytest.mark.timeout(300)
def test_the_cli_campaign_on_a_cli_cluster_names_the_robot(run_apac, tmp_path):
    """``apac campaign ... --scheduler`` (the command) against the same kind of cluster."""
    address, _ = _cluster(run_apac, tmp_path / "empty", 1)
    campaign = _campaign(tmp_path / "client")
    out = tmp_path / "out"
    t0 = time.monotonic()
    r = run_apac.run(apac_cmd("campaign", campaign, "--scheduler", address, "--out", out,
                              "--no-plots", "--no-progress"), timeout=240, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 < 240
    from apac.campaign import read_rows

    rows = read_rows(out / "runs.csv")
    assert len(rows) == 16 and {row["robot"] for row in rows} == {"two_link_geared"}
    assert not (out / "boxplots.png").exists()
