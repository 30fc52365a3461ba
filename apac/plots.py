"""PNG plots of a run: position errors and commands per joint (paper Fig. 6-8, 10-11)."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402

from .runtime.forked import collector_paused  # noqa: E402


def _grid(n):
    cols = 1 if n <= 3 else 2
    rows = math.ceil(n / cols)
    return rows, cols


def plot_series(t, series: dict, joint_names, ylabel, title: str, path,
                scale: float = 1.0, faults=None) -> None:
    """One subplot per joint; ``series`` maps a label to an array (cycles x joints).

    ``ylabel`` is one label or one per joint (e.g. each joint's command unit); ``faults``
    lists ``(joint_index, t_s, text)`` of latched faults, marked on the joint's panel."""
    with collector_paused():  # a figure makes some 100,000 short-lived objects
        _plot_series(t, series, joint_names, ylabel, title, path, scale, faults)


def _plot_series(t, series: dict, joint_names, ylabel, title: str, path, scale: float,
                 faults) -> None:
    n = len(joint_names)
    rows, cols = _grid(n)
    fig, axes = plt.subplots(rows, cols, figsize=(7 * cols, 2.2 * rows + 0.8), sharex=True,
                             squeeze=False)
    for k, name in enumerate(joint_names):
        ax = axes[k // cols][k % cols]
        for label, arr in series.items():
            ax.plot(t, np.asarray(arr)[:, k] * scale, label=label, lw=0.9)
        label_k = ylabel if isinstance(ylabel, str) else ylabel[k]
        ax.set_ylabel(f"{name}\n{label_k}")
        ax.grid(True, alpha=0.3)
        for fk, ft, text in faults or ():
            if fk == k:
                ax.axvline(ft, color="tab:red", lw=1.0, ls="--")
                right = len(t) > 0 and ft > 0.7 * float(t[-1])  # keep the text in the axes
                ax.annotate(text, (ft, 1.0), xycoords=("data", "axes fraction"),
                            xytext=(-3 if right else 3, -3), textcoords="offset points",
                            va="top", ha="right" if right else "left", fontsize=7,
                            color="tab:red")
        if k == 0 and len(series) > 1:
            ax.legend(loc="upper right", fontsize=8)
    for k in range(n, rows * cols):
        axes[k // cols][k % cols].axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fault_marks(metrics: dict, joint_names) -> list[tuple[int, float, str]]:
    """``(joint_index, t_s, text)`` of each latched fault of ``metrics['faults']`` (and of a
    stop by the fault policy), for :func:`plot_series`."""
    index = {j: k for k, j in enumerate(joint_names)}
    marks = [(index[f["joint"]], float(f["t_s"]), f"{f.get('kind', 'fault')} latched")
             for f in metrics.get("faults") or () if f.get("joint") in index]
    stop = metrics.get("stopped_by_policy")
    if stop:
        marks += [(k, float(stop["t_s"]), "stopped by policy") for k in range(len(joint_names))
                  if joint_names[k] != stop.get("joint")]
    return marks


def _run_label(metrics: dict) -> str:
    ctrl = str(metrics.get("controller") or "unknown")  # a plant by hand cannot know it
    return (f"{ctrl.upper()} ({metrics['transport']})" if ctrl != "unknown"
            else f"over {metrics['transport']}")


def plot_errors(recorder, metrics: dict, out_dir) -> list[str]:
    """``errors.png`` of one run (the paper's Fig. 6-8 errors)."""
    t = np.arange(recorder.count) * recorder.control_period_s
    label = _run_label(metrics)
    plot_series(t, {label: recorder.errors()}, recorder.joint_names, "error [deg]",
                f"{metrics['robot']}: position errors, {label}", out_dir / "errors.png",
                scale=180.0 / math.pi, faults=fault_marks(metrics, recorder.joint_names))
    return ["errors.png"]


def plot_commands(recorder, metrics: dict, out_dir) -> list[str]:
    """``commands.png`` of one run (each joint's command in its mode's unit)."""
    t = np.arange(recorder.count) * recorder.control_period_s
    label = _run_label(metrics)
    plot_series(t, {label: recorder.command[: recorder.count]}, recorder.joint_names,
                [f"command [{u}]" for u in metrics["command_unit"]],
                f"{metrics['robot']}: commands ({', '.join(metrics['modes'])})",
                out_dir / "commands.png", faults=fault_marks(metrics, recorder.joint_names))
    return ["commands.png"]


def plot_run(recorder, metrics: dict, out_dir) -> list[str]:
    """``errors.png`` and ``commands.png`` of one run; returns the file names."""
    return plot_errors(recorder, metrics, out_dir) + plot_commands(recorder, metrics, out_dir)


def plot_comparison(recorders: dict, robot: str, out_dir, units) -> list[str]:
    """APAC against PD (or any set of runs) on the same axes: errors and commands (``units``:
    one y label, or one per joint)."""
    first = next(iter(recorders.values()))
    t = np.arange(first.count) * first.control_period_s
    plot_series(t, {k: r.errors() for k, r in recorders.items()}, first.joint_names,
                "error [deg]", f"{robot}: position errors, " + " vs ".join(recorders),
                out_dir / "compare_errors.png", scale=180.0 / math.pi)
    plot_series(t, {k: r.command[: r.count] for k, r in recorders.items()}, first.joint_names,
                units, f"{robot}: commands, " + " vs ".join(recorders),
                out_dir / "compare_commands.png")
    return ["compare_errors.png", "compare_commands.png"]


def plot_cycle_latency(latencies_s, metrics: dict, out_dir, events=None) -> list[str]:
    """``cycle_latency.png`` of a bus run: every cycle's latency (state out -> last command
    in) over time, and its distribution, with the real-time deadline when there is one.

    ``events`` (``cycle_events.npz`` of the plant: ``misses``, ``pauses``, ``overruns``, cycle
    numbers) marks exactly the cycles the title counts."""
    lat = np.asarray(latencies_s, dtype=float) * 1e6
    if lat.size == 0:
        return []
    with collector_paused():  # a figure makes some 100,000 short-lived objects
        _plot_cycle_latency(lat, metrics, out_dir, events)
    return ["cycle_latency.png"]


def _plain_log_ticks(axis) -> None:
    """A log axis labelled in plain numbers (100, 1000: no mathtext to typeset), with minor
    ticks at 2 and 5 of each decade: the figure's time was mostly its tick objects and the
    typesetting of their labels."""
    axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _pos: f"{v:g}"))
    axis.set_minor_locator(matplotlib.ticker.LogLocator(subs=(2.0, 5.0)))
    axis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def _plot_cycle_latency(lat: np.ndarray, metrics: dict, out_dir, events) -> None:
    Tc = metrics["control_period_s"]
    t = np.arange(lat.size) * Tc
    realtime = metrics.get("clock") == "realtime"
    deadline = metrics.get("realtime_deadline_us")
    fig, (ax, hx) = plt.subplots(1, 2, figsize=(12, 3.8), gridspec_kw={"width_ratios": [3, 1]})
    ax.plot(t, lat, ",", color="tab:blue", alpha=0.6)
    if deadline:
        ax.axhline(deadline, color="tab:red", lw=0.8, ls="--", label="deadline")
        if events is not None:
            for name, color, what in (("misses", "tab:red", "deadline misses"),
                                      ("pauses", "tab:orange", "pauses of the plant")):
                cyc = np.asarray(events[name], dtype=np.int64)
                cyc = cyc[(cyc >= 0) & (cyc < lat.size)]
                ax.plot(t[cyc], lat[cyc], ".", color=color, ms=3, label=f"{cyc.size} {what}")
        else:
            late = lat >= 0.999 * deadline
            ax.plot(t[late], lat[late], ".", color="tab:red", ms=3,
                    label=f"{int(late.sum())} cycles at or past the deadline")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_yscale("log")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("cycle latency [us]")
    ax.grid(True, alpha=0.3, which="both")
    p50, p99 = np.percentile(lat, [50, 99])
    bins = np.logspace(np.log10(max(lat.min(), 1.0) / 1.2), np.log10(lat.max() * 1.2), 60)
    counts, _ = np.histogram(lat, bins=bins)
    hx.stairs(counts, bins, fill=True, color="tab:blue")  # one patch, not one a bin
    hx.set_xscale("log")
    hx.set_yscale("log")
    for axis in (ax.yaxis, hx.xaxis, hx.yaxis):
        _plain_log_ticks(axis)
    hx.axvline(p50, color="k", lw=0.9, ls=":", label=f"p50 {p50:.0f} us")
    hx.axvline(p99, color="tab:purple", lw=0.9, ls="--", label=f"p99 {p99:.0f} us")
    if deadline:
        hx.axvline(deadline, color="tab:red", lw=0.8, ls="--")
    # the labels go in a legend above the axes: never on the bars
    hx.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=2, fontsize=7, frameon=False)
    hx.set_xlabel("latency [us]")
    hx.set_ylabel("cycles")
    clock = "real time" if realtime else "lockstep"
    extra = (f", {metrics.get('deadline_misses', 0)} deadline misses, "
             f"{metrics.get('paused_cycles', 0)} pauses, {metrics.get('overruns', 0)} overruns"
             if realtime else "")
    fig.suptitle(f"{metrics['robot']} over {metrics['transport']}, {clock} at "
                 f"{1.0 / Tc:g} Hz: {lat.size} cycles{extra}", fontsize=10)
    # fixed margins (what tight_layout finds for this figure, whose labels do not depend on
    # the run): tight_layout measured every tick label first, a third of the figure's time
    fig.subplots_adjust(left=0.062, right=0.985, bottom=0.16, top=0.82, wspace=0.14)
    fig.savefig(out_dir / "cycle_latency.png", dpi=110)
    plt.close(fig)
