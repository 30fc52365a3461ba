"""Recovery of a paused agent: SIGSTOP joint2's agent of an ``apac run`` (Zenoh, authenticated)
for ``--pause`` seconds at ``--at`` seconds of wall time, SIGCONT, then print from the telemetry:
the re-arm time (the plant's clear, wall clock, less the SIGCONT), joint2's rms and max error
over [resume + 1 s, resume + 2 s) (the resume on the plant's clock: the clear's time less the
wall time from SIGCONT to it), and the largest joint2 command after the resume beside the one
of [1 s, 2 s). Joint2's acceptance bound is widened to 360 deg (it falls while limp).

    python benchmarks/pause_resume.py [--config two_link_1khz.toml] [--clock realtime]
        [--pause 0.2] [--at 2.5] [--duration 5] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.telemetry import read_mcap_cycles  # noqa: E402


def once(config: str, clock: str, pause_s: float, at_s: float, duration: float) -> str:
    p, out = _start_run(config, clock, duration)
    if not _started(p, out):
        p.kill()
        return "the run did not start"
    pid = json.loads((out / "processes.json").read_text())["agent joint2"]
    time.sleep(at_s)
    try:
        os.kill(pid, signal.SIGSTOP)
        time.sleep(pause_s)
        os.kill(pid, signal.SIGCONT)
    except ProcessLookupError:
        p.wait(60)
        return "the run ended before the pause (diverged on a loaded host?)"
    t_cont = time.time()
    p.communicate(timeout=300)
    return _report(out, t_cont)


def _start_run(config: str, clock: str, duration: float) -> tuple[subprocess.Popen, Path]:
    """``apac run`` of a copy of ``config`` (with its URDFs) whose joint2 acceptance bound is
    360 deg, in a temporary folder: the process and its output folder."""
    tmp = Path(tempfile.mkdtemp(prefix="apac-pause-"))
    for urdf in (ROOT / "configs").glob("*.urdf"):
        (tmp / urdf.name).write_text(urdf.read_text())
    cfg = tmp / config
    cfg.write_text((ROOT / "configs" / config).read_text()
                   + "\n[joints.joint2.acceptance]\nmax_error_deg = 360.0\n")
    out = tmp / "out"
    p = subprocess.Popen([sys.executable, "-m", "apac.cli", "run", str(cfg), "--clock", clock,
                          "--duration", str(duration), "--out", str(out), "--no-plots",
                          "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    return p, out


def _started(p: subprocess.Popen, out: Path, timeout_s: float = 60.0) -> bool:
    """True once the run has written its process list and telemetry file; False if it ends
    or ``timeout_s`` passes first."""
    deadline = time.monotonic() + timeout_s
    while not ((out / "processes.json").exists() and (out / "telemetry.mcap").exists()):
        if time.monotonic() > deadline or p.poll() is not None:
            return False
        time.sleep(0.05)
    return True


def _report(out: Path, t_cont: float) -> str:
    """The line of a finished run (module doc) whose joint2 got SIGCONT at ``t_cont``."""
    m = json.loads((out / "metrics.json").read_text())
    clears = [c for c in m["fault_clears"]
              if c["joint"] == "joint2" and c["wall_clock"] >= t_cont - 0.01]
    if not clears:
        return f"outcome {m['outcome']}: joint2 not re-armed after the resume"
    clear = clears[0]
    rearm = clear["wall_clock"] - t_cont
    again = sum(1 for f in m["faults"]
                if f["joint"] == "joint2" and f["wall_clock"] > clear["wall_clock"])
    t_res = clear["t_s"] - rearm
    cycles = read_mcap_cycles(out / "telemetry.mcap")
    win = [c["error"][1] for c in cycles if t_res + 1.0 <= c["t"] < t_res + 2.0]
    before = max(abs(c["command"][1]) for c in cycles if 1.0 <= c["t"] < 2.0)
    after = max(abs(c["command"][1]) for c in cycles if c["t"] >= t_res)
    rms = math.degrees(math.sqrt(sum(e * e for e in win) / len(win))) if win else math.nan
    mx = math.degrees(max(map(abs, win))) if win else math.nan
    return (f"outcome {m['outcome']}, re-armed {rearm:.3f} s after SIGCONT; joint2 error over "
            f"[resume + 1 s, + 2 s): rms {rms:.4f} deg, max {mx:.4f} deg; max |command| after "
            f"the resume {after:.2f} (clean [1, 2) s: {before:.2f}); deadline misses "
            f"{m['deadline_misses']}; joint2 latched again {again} time(s) after the re-arm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="two_link_1khz.toml")
    ap.add_argument("--clock", default="realtime")
    ap.add_argument("--pause", type=float, default=0.2)
    ap.add_argument("--at", type=float, default=2.5)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args()
    for _ in range(a.repeats):
        print(f"{a.config} {a.clock}, pause {a.pause:g} s: "
              f"{once(a.config, a.clock, a.pause, a.at, a.duration)}", flush=True)


if __name__ == "__main__":
    main()
