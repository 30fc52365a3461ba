"""The cost of authentication: lockstep cycle latency with per-run credentials + ACL, beside
``--no-auth``, for the two-link (2 agents) and the biped (6 agents), in one run.

Runs are interleaved (on, off, on, off, ...) so that a change of host load hits both alike;
each line gives the median over the repeats of each run's p50 (and p99) cycle latency.

``--json PATH`` also writes the rows there as JSON.

    python benchmarks/auth_cost.py [--duration 1] [--repeats 3] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def lockstep(config: Path, duration: float, out: Path, auth: bool) -> dict:
    cmd = [sys.executable, "-m", "apac.cli", "run", str(config), "--transport", "zenoh",
           "--duration", str(duration), "--out", str(out), "--no-plots", "--no-progress"]
    if not auth:
        cmd.append("--no-auth")
    subprocess.run(cmd, check=True, timeout=900, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    m = json.loads((out / "metrics.json").read_text())
    assert m["authenticated"] is auth
    return m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=1.0, help="simulated seconds per run")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    rows = []
    print(f"{'config':14} {'auth':5} {'p50 us':>8} {'p99 us':>8} {'p50s of the runs'}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("two_link", "biped6"):
            config = ROOT / "configs" / f"{name}.toml"
            got: dict[bool, list[dict]] = {True: [], False: []}
            for r in range(args.repeats):
                for auth in (True, False):
                    m = lockstep(config, args.duration, Path(tmp) / f"{name}-{auth}-{r}", auth)
                    got[auth].append(m["cycle_latency_us"])
            p50 = {a: statistics.median(x["p50"] for x in got[a]) for a in got}
            for auth in (True, False):
                p99 = statistics.median(x["p99"] for x in got[auth])
                runs = ", ".join(f"{x['p50']:.0f}" for x in got[auth])
                print(f"{name:14} {'on' if auth else 'off':5} {p50[auth]:8.0f} {p99:8.0f} "
                      f"{runs}", flush=True)
                rows.append({"config": name, "auth": auth, "p50_us_median": p50[auth],
                             "p99_us_median": p99, "p50_us_runs": [x["p50"] for x in got[auth]],
                             "ratio_auth_to_no_auth_p50": p50[True] / p50[False],
                             "duration_s": args.duration, "repeats": args.repeats})
            print(f"{name:14} auth/no-auth p50: {p50[True] / p50[False]:.3f}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
