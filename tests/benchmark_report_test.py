"""``benchmarks/report.py``: one cheap benchmark in ``--quick`` mode writes its raw JSON and
its table in RESULTS.md, with the host, the command and the date beside it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REPORT = ROOT / "benchmarks" / "report.py"


HOST = {"cpu_model": "a CPU", "cpus": 2, "cpus_usable": 2, "kernel": "Linux 6",
        "python": "3.11", "libraries": {}, "git_commit": "0123456789abcdef", "git_dirty": False}
"""The host of a hand-made benchmark record (the render tests)."""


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


def test_the_bipeds_real_time_misses_are_their_own_entry_rendered_with_its_echo_count(tmp_path):
    listing = _report("--list", timeout=30).stdout
    assert ("realtime_misses_biped python benchmarks/realtime_misses.py --runs 5 --config "
            "configs/biped6_1khz.toml") in listing
    run = {"misses": 12, "cycles": 10000, "fraction": 0.0012, "p50_us": 410.0, "p99_us": 690.0,
           "outcome": "ok", "exit": 0}
    echo = {"misses": 15, "cycles": 10000, "fraction": 0.0015, "p50_us": 380.0, "p99_us": 650.0}
    result = {"config": "biped6_1khz.toml", "agents": 6, "echoes": 6, "duration_s": 10.0,
              "rate_hz": 1000.0, "plant": [run], "echo": [echo],
              "median_miss_fraction_plant": 0.0012, "median_miss_fraction_echo": 0.0015,
              "ratio": 0.8, "median_p50_us_plant": 410.0, "median_p50_us_echo": 380.0}
    host = HOST
    record = {"name": "realtime_misses_biped", "title": "t", "quick": False,
              "command": "python benchmarks/realtime_misses.py --runs 5 --config "
                         "configs/biped6_1khz.toml", "started_utc": "2026-12-24T19:00:00+00:00",
              "elapsed_s": 200.0, "exit_code": 0, "load_average_before": [0.1, 0.2, 0.3],
              "load_average_after": [0.4, 0.5, 0.6], "host": host, "result": result}
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "realtime_misses_biped.json").write_text(json.dumps(record))
    p = _report("--render", "--out", str(tmp_path), timeout=30)
    assert p.returncode == 0, p.stdout + p.stderr
    md = (tmp_path / "RESULTS.md").read_text()
    section = md.split('<a id="realtime-misses-biped"></a>', 1)[1]
    assert ("`biped6_1khz.toml`: 6 agents against 6 zero-work echoes, 1000 Hz, 10 s a run."
            in section)
    assert "| zero-work 6-echo misses |" in section
    assert ("| 1 | 0.12 % of 10000 | 410 / 690 | ok (exit 0) | 0.15 % of 10000 | 380 / 650 |"
            in section)
    assert "(ratio 0.80; target <= 1)" in section
    assert "Not measured yet: `python benchmarks/report.py --only realtime_misses`." in md
    assert "doing the run's work" not in section  # a record without the worked echo

    # with the echo doing the run's work: its column, what it spun, its median
    result.update(work={"plant_step_us": 19.9, "writer_process_us": 18.3},
                  worked_echo=[dict(echo, fraction=0.004, p50_us=400.0, p99_us=700.0,
                                    spin_us=6.5)],
                  median_miss_fraction_worked_echo=0.004)
    (tmp_path / "results" / "realtime_misses_biped.json").write_text(json.dumps(record))
    p = _report("--render", "--out", str(tmp_path), timeout=30)
    assert p.returncode == 0, p.stdout + p.stderr
    section = (tmp_path / "RESULTS.md").read_text().split(
        '<a id="realtime-misses-biped"></a>', 1)[1]
    assert "| 6-echo doing the run's work: misses | its cycle p50 / p99 [us] |" in section
    assert "| 380 / 650 | 0.40 % | 400 / 700 |" in section
    assert "(6.5 us in the runs), the plant spinning 19.9 us after each close" in section
    assert ", the echo doing the run's work 0.40 %;" in section


FAILING = "def test_passes():\n    pass\n\n\ndef test_fails():\n    assert 1 == 2\n"


def test_the_suite_time_counts_from_the_junit_report_names_a_failure_and_renders(tmp_path):
    (tmp_path / "one_failing_test.py").write_text(FAILING)
    raw = tmp_path / "suite.json"
    p = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "suite_time.py"), "--kinds",
                        "unit", "--busy", "1", "--pytest-args",
                        f"{tmp_path / 'one_failing_test.py'} -n 0", "--json", str(raw)],
                       cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)
    assert p.returncode == 1, p.stdout + p.stderr  # a run that was not green
    result = json.loads(raw.read_text())
    (row,) = result["rows"]
    assert (row["passed"], row["failed"], row["skipped"], row["exit"]) == (1, 1, 0, 1)
    # (the class name is the file's dotted path from pytest's root: where tmp_path is)
    (name,) = row["failed_tests"]
    assert name.endswith("one_failing_test::test_fails") and row["busy"] == 1
    assert row["failure_messages"] == ["assert 1 == 2"]
    assert result["green"] == {"unit": 0}

    record = {"name": "suite_time_loaded", "title": "t", "quick": False, "command": "c",
              "started_utc": "2026-12-24T19:00:00+00:00", "elapsed_s": 3.0, "exit_code": 1,
              "load_average_before": [0.1, 0.2, 0.3], "load_average_after": [0.4, 0.5, 0.6],
              "host": HOST, "result": result}
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "suite_time_loaded.json").write_text(json.dumps(record))
    p = _report("--render", "--out", str(tmp_path), timeout=30)
    assert p.returncode == 0, p.stdout + p.stderr
    section = (tmp_path / "RESULTS.md").read_text().split('<a id="suite-time-loaded"></a>')[1]
    assert "| unit | 1 | 1 |" in section and "one_failing_test::test_fails" in section
    assert "green in 0 of 1 with 1 busy loops beside it" in section
    assert f"- unit run 1: `{name}`: assert 1 == 2" in section
