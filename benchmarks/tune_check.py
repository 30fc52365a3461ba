"""APAC and PD tracking of a config as shipped and as ``apac tune`` designs it: rms error per
joint over the second half of the run (deg), and PD / APAC.

    python benchmarks/tune_check.py configs/two_link_geared.toml [--profile odrive_like]
        [--drive voltage] [--duration S] [--tuned-only]

Prints one table per variant (hand-chosen gains, tuned gains); runs are in process and
sequential.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from apac.config import load_config  # noqa: E402
from apac.runtime.inproc import run_inproc  # noqa: E402
from apac.tune import tune  # noqa: E402


def rms(path: Path, controller: str, args) -> tuple[list[float], str]:
    cfg = load_config(path, drive_profile=args.profile, drive_kind=args.drive,
                      duration_s=args.duration)
    m = run_inproc(cfg, controller, None, progress=False, warn=lambda line: None).metrics
    return [float(x) for x in m["rms_error_deg"]], str(m.get("outcome"))


def table(label: str, path: Path, args) -> None:
    a, ao = rms(path, "apac", args)
    p, po = rms(path, "pd", args)
    cfg = load_config(path, drive_profile=args.profile, drive_kind=args.drive)
    print(f"{label}: APAC {ao}, PD {po}")
    print(f"  {'joint':<14} {'K':>8} {'Lambda':>8} {'APAC deg':>11} {'PD deg':>11} {'PD/APAC':>8}")
    for j, x, y in zip(cfg.joints, a, p):
        print(f"  {j.name:<14} {j.apac.K:>8.4g} {j.apac.Lambda:>8.4g} {x:>11.4g} {y:>11.4g} "
              f"{y / x if x else float('inf'):>8.3g}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("config")
    ap.add_argument("--profile", default=None)
    ap.add_argument("--drive", default=None)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--tuned-only", action="store_true")
    ap.add_argument("--as-is", action="store_true",
                    help="only the config as it is (e.g. one that apac tune wrote)")
    args = ap.parse_args()
    src = Path(args.config).resolve()
    print(f"{src.name} profile={args.profile or 'config'} drive={args.drive or 'config'}")
    if args.as_is:
        table("as is", src, args)
        return
    if not args.tuned_only:
        table("hand-chosen", src, args)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / f"{src.stem}_tuned.toml"
        text, _ = tune(src, out, args.profile)
        out.write_text(text)
        table("apac tune", out, args)


if __name__ == "__main__":
    main()
