"""``benchmarks/report.py``: one cheap benchmark in ``--quick`` mode writes its raw JSON and
its table in RESULTS.md, with the host, the command and the date beside it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "benchmarks" / "report.py"


def _report(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPORT), *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout, check=False)


def test_quick_agent_work_writes_its_json_and_its_table(tmp_path):
    p = _report("--quick", "--only", "agent_work", "--out", str(tmp_path))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "[1/1] agent_work: python benchmarks/agent_work.py" in p.stdout

    record = json.loads((tmp_path / "results" / "agent_work.json").read_text())
    assert record["quick"] is True and record["exit_code"] == 0
    assert record["command"].startswith("python benchmarks/agent_work.py --cycles")
    assert record["host"]["cpus"] >= 1 and record["host"]["python"]
    assert len(record["load_average_before"]) == 3
    rows = record["result"]["rows"]
    assert {r["joint"] for r in rows} == {"joint1", "joint2"}
    assert all(r["p50_us"] > 0 and r["commands"] == r["cycles"] for r in rows)

    md = (tmp_path / "RESULTS.md").read_text()
    assert "## Host" in md and record["host"]["cpu_model"] in md
    assert record["command"] in md and record["started_utc"] in md
    assert "| two_link.toml, torque | joint1 | torque |" in md
    assert "--quick" in md
    assert "Not measured yet: `python benchmarks/report.py --only scaling`." in md
    assert not list((tmp_path / "results").glob("*.part"))

    # --render writes the same Markdown again from the JSON alone
    (tmp_path / "RESULTS.md").unlink()
    assert _report("--render", "--out", str(tmp_path)).returncode == 0
    assert (tmp_path / "RESULTS.md").read_text() == md


def test_an_unknown_benchmark_is_one_line_and_exit_2(tmp_path):
    p = _report("--only", "no_such_bench", "--out", str(tmp_path), timeout=30)
    assert p.returncode == 2
    assert p.stderr.count("\n") == 1 and "no_such_bench" in p.stderr and "scaling" in p.stderr
