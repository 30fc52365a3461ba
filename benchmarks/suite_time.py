"""The test suite's wall time as the README runs it, quiet or beside busy loops.

Runs, ``--repeats`` times each, the README's test command ``python -m pytest -q`` (``full``)
and the unit run ``python -m pytest -q -m "not system"`` (``unit``), from the repository's
root, each with ``--busy N`` processes spinning ``while True: pass`` beside it for the whole
run (started before it, stopped by their PIDs after; 0: none). The counts come from pytest's
JUnit XML (``--junitxml``, into a temporary folder with the run's ``--basetemp``), not from
its printed text; a failed test is named.

    python benchmarks/suite_time.py                              # unit and full, quiet, once
    python benchmarks/suite_time.py --busy 2 --repeats 3 --kinds full   # the loaded check
    python benchmarks/suite_time.py --kinds unit --pytest-args "tests/realtime_room_test.py -n 0"

``--pytest-args`` adds its words to every pytest command (paths, ``-n``). ``--json PATH``
also writes every run and the medians there as JSON. Exit 1 when a run was not green.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = {"unit": ["-m", "not system"], "full": []}
GOALS_S = {"unit": 60.0, "full": 360.0}
"""The unit run in under a minute, the whole suite in under 6 minutes (2 cores)."""


def counts(junit: Path) -> dict:
    """passed / failed / errors / skipped and the failed tests' names, from a JUnit XML."""
    root = ET.parse(junit).getroot()
    suites = [root] if root.tag == "testsuite" else list(root.iter("testsuite"))
    failed: list[str] = []
    messages: list[str] = []  # each failure's message, on one line, cut at 400 characters
    n = {"tests": 0, "failures": 0, "errors": 0, "skipped": 0}
    for s in suites:
        for k in n:
            n[k] += int(s.get(k, 0))
        for case in s.iter("testcase"):
            what = case.find("failure")
            what = case.find("error") if what is None else what
            if what is not None:
                failed.append(f"{case.get('classname')}::{case.get('name')}")
                messages.append(" ".join((what.get("message") or "").split())[:400])
    passed = n["tests"] - n["failures"] - n["errors"] - n["skipped"]
    return {"passed": passed, "failed": n["failures"], "errors": n["errors"],
            "skipped": n["skipped"], "failed_tests": failed, "failure_messages": messages}


def one_run(kind: str, busy: int, extra: list[str], tmp: Path, timeout_s: float) -> dict:
    """One pytest run of ``kind`` with ``busy`` busy loops beside it."""
    junit, basetemp = tmp / "junit.xml", tmp / "basetemp"
    junit.unlink(missing_ok=True)
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *KINDS[kind],
           f"--junitxml={junit}", f"--basetemp={basetemp}", *extra]
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
             for _ in range(busy)]
    load_before = os.getloadavg()[0]
    try:
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, timeout=timeout_s, check=False)
        wall = time.perf_counter() - t0
    finally:
        for p in loops:  # stopped by their PIDs: only what this script started
            p.kill()
            p.wait()
    row = {"kind": kind, "busy": busy, "wall_s": round(wall, 1), "exit": proc.returncode,
           "load_before": load_before}
    try:
        row.update(counts(junit))
    except (OSError, ET.ParseError):  # no report: the run did not get as far as writing it
        row.update(passed=0, failed=0, errors=0, skipped=0, failed_tests=[],
                   failure_messages=[])
    row["green"] = proc.returncode == 0 and row["passed"] > 0
    return row


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kinds", default="unit,full", help="unit, full or both (comma-separated)")
    ap.add_argument("--busy", type=int, default=0, help="busy loops beside each run")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=3600.0, help="a run's limit [s]")
    ap.add_argument("--pytest-args", default="", metavar="ARGS",
                    help="more arguments for every pytest command (paths, -n)")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    args.kinds = [k for k in args.kinds.split(",") if k]
    if any(k not in KINDS for k in args.kinds) or args.busy < 0 or args.repeats < 1:
        ap.error("--kinds takes unit and/or full; --busy >= 0, --repeats >= 1")
    return args


def _print_row(row: dict) -> None:
    print(f"{row['kind']:5} {row['busy']:4d} {row['run']:3d} {row['wall_s']:9.1f} "
          f"{row['passed']:7d} {row['failed'] + row['errors']:7d} {row['skipped']:7d} "
          f"{row['exit']}", flush=True)
    for name, why in zip(row["failed_tests"], row["failure_messages"]):
        print(f"      failed: {name}: {why}", flush=True)


def main(argv: list[str] | None = None) -> int:
    args = _args(argv)
    extra = shlex.split(args.pytest_args)
    rows = []
    print(f"{'kind':5} {'busy':>4} {'run':>3} {'wall [s]':>9} {'passed':>7} {'failed':>7} "
          f"{'skipped':>7} exit", flush=True)
    with tempfile.TemporaryDirectory(prefix="suite-time-") as tmp:
        for r in range(1, args.repeats + 1):
            for kind in args.kinds:
                row = dict(one_run(kind, args.busy, extra, Path(tmp), args.timeout), run=r)
                rows.append(row)
                _print_row(row)
    medians = {k: statistics.median(x["wall_s"] for x in rows if x["kind"] == k)
               for k in args.kinds}
    green = {k: sum(x["green"] for x in rows if x["kind"] == k) for k in args.kinds}
    for k in args.kinds:
        print(f"{k}: median {medians[k]:.1f} s (goal < {GOALS_S[k]:.0f} s), green "
              f"{green[k]} of {args.repeats}")
    if args.json:
        args.json.write_text(json.dumps({"busy": args.busy, "repeats": args.repeats,
                                         "extra_args": extra, "rows": rows,
                                         "median_wall_s": medians, "green": green,
                                         "goals_s": {k: GOALS_S[k] for k in args.kinds}},
                                        indent=1) + "\n")
    return 0 if all(x["green"] for x in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
