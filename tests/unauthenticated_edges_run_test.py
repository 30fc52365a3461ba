"""The edges of a run that credentials do not cover, with real processes on loopback.

- ``--no-auth``: the supervisor still hands each agent a session token and the plant the same
  tokens, so a rogue session that sends its ``ready`` before the real agent binds nothing
  (it was bound to the first ready: a rogue connected 0.77 s after the plant listened
  drove joint2 for the whole run); a plant started by hand without tokens says on stderr that
  its first ready binds.
- The run's credentials folder (``apac-auth-<pid>-*`` in the temporary directory) does not
  outlive the run: a supervisor killed by SIGKILL leaves it to its plant, which removes it as
  it exits; a folder whose processes are all gone is removed by the next run's start.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from bus.zenoh.secure import AUTH_DIR_PREFIX, make_auth_dir, sweep_stale_auth_dirs
from bus.zenoh.session import endpoint, free_tcp_port, key, zenoh_config
from contract.messages import CommandMsg, ReadyMsg, StateMsg

from .conftest import CONFIGS, alive, inproc_metrics, wait_for

CFG = CONFIGS / "two_link.toml"
DURATION = "0.3"


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


class Rogue:
    """A client of the plant, without credentials, that sends joint2's ready every 5 ms from
    the moment the plant listens, and answers each of joint2's states with a huge command."""

    def __init__(self, ep: str) -> None:
        self.session = zenoh.open(zenoh_config(mode="client", connect=[ep]))
        self.readies = self.commands = 0
        self.done = threading.Event()
        s = self.session
        cmd, ready = key("two_link", "joint2", "cmd"), key("two_link", "joint2", "ready")
        token = b"rogue-token-0000"

        def on_state(sample: zenoh.Sample) -> None:
            st = StateMsg.decode(sample.payload.to_bytes())
            s.put(cmd, CommandMsg(st.cycle, "torque", 1e3).encode(), attachment=token)
            self.commands += 1

        self.sub = s.declare_subscriber(key("two_link", "joint2", "state"), on_state)

        def readies() -> None:
            while not self.done.wait(0.005):
                s.put(ready, ReadyMsg("joint2", "torque", 1).encode(), attachment=token)
                self.readies += 1

        self.thread = threading.Thread(target=readies, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.done.set()
        self.thread.join(5)
        self.session.close()


def _run(run_apac, out, *extra):
    p = run_apac("run", CFG, "--duration", DURATION, "--out", out, "--no-plots",
                 "--no-progress", "--no-auth", *extra, out_dir=out)
    return p


@pytest.mark.system
@pytest.mark.timeout(240)
def test_no_auth_a_rogue_ready_first_binds_nothing(run_apac, tmp_path):
    # the clean run in this process: a lockstep run equals it to the last bit
    # (tests/zenoh_run_test.py), so the rogue's run must too
    ref = inproc_metrics(CFG, duration_s=float(DURATION))
    port = free_tcp_port()
    out = tmp_path / "rogue"
    p = _run(run_apac, out, "--listen", endpoint(port))
    wait_for(lambda: _listening(port), 60, "the plant to listen")
    rogue = Rogue(endpoint(port))
    try:
        _, err = p.communicate(timeout=150)
    finally:
        rogue.close()
    m = json.loads((out / "metrics.json").read_text())
    assert p.returncode == 0, err
    assert rogue.readies > 10 and rogue.commands > 100
    assert m["outcome"] == "ok" and m["authenticated"] is False
    assert m["rms_error_deg"] == ref["rms_error_deg"]  # changed nothing, to the last bit
    dropped = m["dropped_by_reason"]
    assert set(dropped) == {"unbound_sender"}, dropped
    assert dropped["unbound_sender"] >= rogue.commands  # each rogue message counted
    print(f"--no-auth rogue: {rogue.readies} readies, {rogue.commands} commands sent; "
          f"plant dropped {dropped}; rms equal to the clean run")


@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_plant_by_hand_without_tokens_says_its_first_ready_binds(run_apac, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("APAC_SESSION")}
    plant = run_apac("plant", CFG, "--listen", endpoint(free_tcp_port()), "--duration",
                     DURATION, "--out", tmp_path / "p", "--no-progress", "--no-plots",
                     env=env)
    assert plant.stdout.readline().startswith("APAC-PLANT-READY")
    plant.send_signal(signal.SIGINT)
    _, err = plant.communicate(timeout=60)
    assert "the first ready of each joint binds it" in err, err


def _auth_dirs(tmp):
    return sorted(p.name for p in tmp.glob(f"{AUTH_DIR_PREFIX}*"))


@pytest.mark.system
@pytest.mark.timeout(240)
def test_a_killed_supervisor_leaves_no_credentials(run_apac, tmp_path):
    """SIGKILL of the supervisor mid-run: its plant (stopped by PR_SET_PDEATHSIG) removes the
    credentials folder as it exits; nothing named ``apac-auth-*`` is left."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    out = tmp_path / "out"
    p = run_apac("run", CFG, "--duration", "60", "--out", out, "--no-plots", "--no-progress",
                 out_dir=out, env=dict(os.environ, TMPDIR=str(tmp)))
    # the cycles running (a plant killed while it still starts, before it could register the
    # removal, leaves the folder to the next run's start: the test below)
    wait_for(lambda: (out / "telemetry.mcap").exists(), 60, "the run to start")
    pids = json.loads((out / "processes.json").read_text())
    assert len(_auth_dirs(tmp)) == 1, _auth_dirs(tmp)
    time.sleep(0.5)
    os.kill(p.pid, signal.SIGKILL)
    p.wait(10)
    wait_for(lambda: not any(alive(x) for x in pids.values()), 60, "the children to exit")
    assert _auth_dirs(tmp) == []


def test_the_next_run_removes_a_folder_whose_processes_are_gone(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f"{AUTH_DIR_PREFIX}{dead.pid}-abc"
    stale.mkdir(mode=0o700)
    (stale / "credentials.txt").write_text("plant:secret\n")
    live = tmp_path / f"{AUTH_DIR_PREFIX}{os.getpid()}-def"  # a running supervisor's
    live.mkdir(mode=0o700)
    other = tmp_path / "apac-other"
    other.mkdir()
    assert sweep_stale_auth_dirs(str(tmp_path)) == [stale]
    fresh = make_auth_dir(str(tmp_path))
    assert fresh.name.startswith(f"{AUTH_DIR_PREFIX}{os.getpid()}-")
    assert fresh.stat().st_mode & 0o077 == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [live.name, other.name, fresh.name])
