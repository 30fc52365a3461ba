"""``metrics.json`` of a run (``docs/DESIGN.md`` section 5)."""

from __future__ import annotations

import errno
import json
import math
from pathlib import Path

import numpy as np

from contract.vocabulary import COMMAND_UNITS

from .run_statistics import RunStatistics

SCHEMA_VERSION = 1


def tracking_summary(errors: np.ndarray) -> dict:
    """rms over the second half of the run and max over the whole run, per joint [rad]."""
    return RunStatistics.of_arrays(errors).tracking_summary()


def run_statistics(cfg, recorder) -> RunStatistics:
    """The statistics of the recorder's cycles (``apac.run_statistics``) with the joints'
    tracking bounds: kept as it recorded (a plant process, its rows streamed), or taken from
    its arrays (in process, the plots read them)."""
    return recorder.statistics([j.max_error for j in cfg.joints])


def latency_summary(latencies_s) -> dict:
    """p50 / p99 / max of cycle latencies, in microseconds (of an array; the plant's own
    figures are :meth:`plant_sim.cycle_times.CycleTimes.summary_us`, the same form)."""
    a = np.asarray(latencies_s, dtype=float)
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None, "samples": 0}
    return {"p50": float(np.percentile(a, 50) * 1e6), "p99": float(np.percentile(a, 99) * 1e6),
            "max": float(a.max() * 1e6), "samples": int(a.size)}


def bus_metrics(stats, loop, control_period_s: float) -> dict:
    """The bus entries of ``metrics.json`` from what the plant loop measured.

    Parameters
    ----------
    stats : plant_sim.server.BusStats
    loop : plant_sim.server.LoopOptions
    control_period_s : float

    Returns
    -------
    dict
        Cycle latency p50 / p99 / max, the plant's own step between cycles (lockstep; p50 /
        p99 / max), deadline misses, overruns and pauses (real time), late
        and dropped messages (by reason), absences, re-admissions, fault clears, the policy,
        and ``realtime_saturated`` (half the cycles or more used their whole window).
    """
    realtime = loop.clock == "realtime"
    latency = stats.latencies_s.summary_us()
    window = loop.realtime_deadline_fraction * control_period_s
    return {"cycle_latency_us": latency,
            # lockstep: the plant's own step between cycles (outside the cycle latency)
            "plant_step_us": stats.step_s.summary_us() if stats.step_s else None,
            "deadline_misses": stats.deadline_misses,
            "overruns": stats.overruns.total,
            "worst_overrun_s": stats.overruns.worst,
            "realtime_deadline_us": 1e6 * window if realtime else None,
            "realtime_saturated": bool(realtime and (latency["p50"] or 0.0) >= 0.999e6 * window),
            "paused_cycles": stats.pauses.total,
            "worst_pause_s": stats.pauses.worst,
            "late_commands": stats.late_commands,
            "dropped_messages": stats.dropped_messages,
            "dropped_by_reason": dict(stats.dropped),
            "absences": list(stats.absences), "readmissions": list(stats.readmissions),
            "fault_clears": list(stats.fault_clears), "resent_states": stats.resent_states,
            "stopped_by_policy": stats.stopped_by_policy,
            "fault_policy": loop.fault_policy}


def build_metrics(cfg, recorder, *, controller: str, modes, transport: str, clock: str,
                  wall_s: float, faults=None, extra: dict | None = None) -> dict:
    """Assemble the metrics dict of a finished (or interrupted) run."""
    stats = run_statistics(cfg, recorder)
    summary = stats.tracking_summary()
    duration = recorder.count * cfg.control_period_s
    m = {
        "schema": SCHEMA_VERSION,
        "robot": cfg.robot,
        "joints": cfg.joint_names,
        "controller": controller,
        "modes": list(modes),
        "drives": [j.drive.kind for j in cfg.joints],
        "transport": transport,
        "clock": clock,
        "duration_s": duration,
        "control_period_s": cfg.control_period_s,
        "cycles": int(recorder.count),
        **summary,
        "rms_error_deg": [math.degrees(x) for x in summary["rms_error_rad"]],
        "max_error_deg": [math.degrees(x) for x in summary["max_error_rad"]],
        "max_abs_command": stats.max_abs_commands(),
        "command_unit": [COMMAND_UNITS[m_] for m_ in modes],
        "wall_s": wall_s,
        "real_time_factor": duration / wall_s if wall_s > 0 else None,
        "faults": list(faults or []),
        "stable": stats.stable,
    }
    if extra:
        m.update(extra)
    return m


def judge_run(cfg, recorder, metrics: dict, *, fault_policy: str, diverged: str | None = None,
              aborted=(), interrupted_by: int | None = None) -> dict:
    """Add the verdict (``outcome``, ``reasons``; ``apac.verdict``) of a run to its
    ``metrics`` and return them; ``completed`` and ``stable`` stay for compatibility
    (``completed``: every cycle ran and the outcome is ``ok``)."""
    from .verdict import judge

    n = recorder.count
    v = judge(run_statistics(cfg, recorder), cfg.control_period_s, cfg.joint_names,
              [j.max_error for j in cfg.joints], units=[j.error_unit for j in cfg.joints],
              cycles_expected=cfg.cycles, faults=metrics.get("faults") or (),
              fault_policy=fault_policy, stopped_by_policy=metrics.get("stopped_by_policy"),
              diverged=diverged, aborted=aborted, interrupted_by=interrupted_by)
    metrics.update(v.as_metrics())
    metrics["error_unit"] = [j.error_unit for j in cfg.joints]
    # each joint's errors in its own unit: degrees (revolute) or metres (prismatic; its
    # *_error_deg entries are radians-to-degrees of metres, kept only for compatibility)
    for name in ("rms_error", "max_error"):
        rad = metrics.get(f"{name}_rad")
        if rad is not None:
            metrics[name] = [x if j.error_unit == "m" else math.degrees(x)
                             for x, j in zip(rad, cfg.joints)]
    metrics["acceptance_max_error"] = [j.max_error for j in cfg.joints]
    metrics["completed"] = bool(metrics.get("completed", n == cfg.cycles)) and v.outcome == "ok"
    if v.outcome != "ok" and not metrics.get("error"):
        metrics["error"] = f"{v.outcome}: {v.reasons[0]}" if v.reasons else v.outcome
    return metrics


RESERVE_NAME = ".apac-reserve"
"""A file of ``RESERVE_BYTES`` that the output folder keeps for the run: deleted to make room
for ``metrics.json`` when the disk filled up during the run."""
RESERVE_BYTES = 256 * 1024


def write_metrics(path, metrics: dict) -> None:
    """Write ``metrics.json`` atomically (NaN written as null); on a full disk, the folder's
    reserve (``RESERVE_NAME``) makes room for it."""
    try:
        _write_metrics(path, metrics)
    except OSError as exc:
        reserve = Path(path).parent / RESERVE_NAME
        if exc.errno != errno.ENOSPC or not reserve.exists():
            raise
        reserve.unlink()
        _write_metrics(path, metrics)


def _write_metrics(path, metrics: dict) -> None:
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    path = Path(path)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(clean(metrics), indent=2) + "\n")
    tmp.replace(path)
