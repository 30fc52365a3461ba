"""The PNG plots of a run: what they plot, read back from the figures' artists.

The plotting functions save and close their figures; :func:`capture_figures` wraps
``Figure.savefig`` so that a test gets every saved figure (a closed figure keeps its axes and
lines) while the PNG is still written as usual.
"""

import math

import numpy as np
import pytest
from matplotlib.figure import Figure

from apac.plots import plot_comparison, plot_cycle_latency, plot_run
from apac.telemetry import RunRecorder
from joint_agent.trajectory import CosineReference

METRICS = {"robot": "two_link_1khz", "transport": "zenoh", "clock": "realtime",
           "control_period_s": 0.001, "realtime_deadline_us": 800.0, "deadline_misses": 2,
           "paused_cycles": 1, "overruns": 1}
TC = 0.002
CYCLES = 300


@pytest.fixture
def capture_figures(monkeypatch):
    """``{file name: Figure}`` of every figure saved while the test runs."""
    saved = {}
    original = Figure.savefig

    def savefig(self, fname, *args, **kwargs):
        saved[str(getattr(fname, "name", fname)).rsplit("/", 1)[-1]] = self
        return original(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return saved


def deviation(plotted, expected) -> float:
    """Largest absolute difference between a line's data and the expected values."""
    plotted, expected = np.asarray(plotted, dtype=float), np.asarray(expected, dtype=float)
    assert plotted.shape == expected.shape, (plotted.shape, expected.shape)
    return float(np.max(np.abs(plotted - expected)))


def recorder_with_known_errors(error_scale: float = 1.0):
    """Two joints tracking cosines with known errors ``e_k(t)`` [rad] and commands."""
    refs = [CosineReference(math.radians(30), 1.0), CosineReference(math.radians(45), 1.0)]
    rec = RunRecorder(["joint1", "joint2"], refs, TC, CYCLES)
    t = np.arange(CYCLES) * TC
    err = error_scale * np.column_stack([1e-3 * np.sin(7.0 * t), -2e-3 * np.cos(3.0 * t) * t])
    cmd = np.column_stack([5.0 + np.sin(t), -3.0 * t])
    for c in range(CYCLES):
        q = [refs[k].sample(c * TC)[0] + err[c, k] for k in range(2)]
        rec.record(q, [0.0, 0.0], [0.0, 0.0], cmd[c], [0, 0])
    return rec, t, err, cmd


def run_metrics(controller="apac"):
    return {"robot": "two_link", "controller": controller, "transport": "inproc",
            "modes": ["torque", "torque"], "command_unit": ["N m", "N m"]}


def test_run_plots_show_the_errors_in_degrees_and_the_commands(tmp_path, capture_figures):
    rec, t, err, cmd = recorder_with_known_errors()
    assert plot_run(rec, run_metrics(), tmp_path) == ["errors.png", "commands.png"]
    for name in ("errors.png", "commands.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    errors_fig, commands_fig = capture_figures["errors.png"], capture_figures["commands.png"]
    for k, joint in enumerate(["joint1", "joint2"]):
        ax = errors_fig.axes[k]
        assert ax.get_ylabel() == f"{joint}\nerror [deg]"
        (line,) = ax.get_lines()
        assert np.array_equal(line.get_xdata(), t)
        dev = deviation(line.get_ydata(), np.degrees(err[:, k]))
        assert dev < 1e-10, f"{joint}: errors.png is {dev:.3g} deg off the errors in deg"
        (cline,) = commands_fig.axes[k].get_lines()
        assert commands_fig.axes[k].get_ylabel() == f"{joint}\ncommand [N m]"
        assert np.array_equal(cline.get_xdata(), t)
        assert np.array_equal(cline.get_ydata(), cmd[:, k])
    assert errors_fig.axes[-1].get_xlabel() == "t [s]"
    assert errors_fig.get_suptitle() == "two_link: position errors, APAC (inproc)"


def test_comparison_plots_one_line_per_run_on_each_joint(tmp_path, capture_figures):
    apac, t, err_a, cmd = recorder_with_known_errors()
    pd, _, err_p, _ = recorder_with_known_errors(error_scale=20.0)
    files = plot_comparison({"APAC": apac, "PD": pd}, "two_link", tmp_path, "N m")
    assert files == ["compare_errors.png", "compare_commands.png"]
    fig = capture_figures["compare_errors.png"]
    for k in range(2):
        lines = fig.axes[k].get_lines()
        assert [ln.get_label() for ln in lines] == ["APAC", "PD"]
        assert deviation(lines[0].get_ydata(), np.degrees(err_a[:, k])) < 1e-10
        assert deviation(lines[1].get_ydata(), np.degrees(err_p[:, k])) < 1e-9
        clines = capture_figures["compare_commands.png"].axes[k].get_lines()
        assert np.array_equal(clines[0].get_ydata(), cmd[:, k])


def test_each_command_panel_has_its_joints_unit_and_faults_are_marked(tmp_path,
                                                                      capture_figures):
    rec, t, _, _ = recorder_with_known_errors()
    m = {**run_metrics(), "modes": ["torque", "voltage"], "command_unit": ["N m", "V"],
         "faults": [{"joint": "joint2", "kind": "watchdog", "t_s": 0.25, "cycle": 125}]}
    plot_run(rec, m, tmp_path)
    cmd_axes = capture_figures["commands.png"].axes
    assert [ax.get_ylabel() for ax in cmd_axes] == ["joint1\ncommand [N m]",
                                                     "joint2\ncommand [V]"]
    for fig in (capture_figures["errors.png"], capture_figures["commands.png"]):
        j1, j2 = fig.axes
        assert len(j1.get_lines()) == 1  # joint1 did not fault: no mark
        mark = j2.get_lines()[1]
        assert list(mark.get_xdata()) == [0.25, 0.25]
        assert [x.get_text() for x in j2.texts] == ["watchdog latched"]


def test_cycle_latency_plot_shows_every_cycle_in_microseconds(tmp_path, capture_figures):
    lat = np.full(500, 350e-6)
    lat[[10, 20]] = 800e-6  # closed at the deadline
    lat[30] = 0.05  # a pause
    lat[40] = 799.5e-6  # complete just before the deadline: neither a miss nor a pause
    events = {"misses": np.array([10, 20]), "pauses": np.array([30]),
              "overruns": np.array([31])}
    assert plot_cycle_latency(lat, METRICS, tmp_path, events) == ["cycle_latency.png"]
    png = (tmp_path / "cycle_latency.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    fig = capture_figures["cycle_latency.png"]
    ax, hx = fig.axes
    every, deadline, misses, pauses = ax.get_lines()
    assert deviation(every.get_xdata(), np.arange(500) * 0.001) < 1e-15
    dev = deviation(every.get_ydata(), lat * 1e6)
    assert dev < 1e-6, f"the latency line is {dev:.3g} us off the latencies in us"
    assert list(deadline.get_ydata()) == [800.0, 800.0]
    # the marked cycles are exactly those the title counts (2 misses + 1 pause)
    assert list(misses.get_xdata()) == pytest.approx([0.010, 0.020])
    assert list(pauses.get_ydata()) == pytest.approx([50_000.0])
    assert misses.get_label() == "2 deadline misses"
    assert pauses.get_label() == "1 pauses of the plant"
    assert "2 deadline misses, 1 pauses" in fig.get_suptitle()
    (bars,) = hx.patches
    assert bars.get_data().values.sum() == 500  # the histogram holds every cycle
    # p50 / p99 in a legend above the histogram, not as text over its bars
    assert len(hx.texts) == 0
    legend = hx.get_legend()
    p99 = np.percentile(lat * 1e6, 99)
    assert [x.get_text() for x in legend.get_texts()] == ["p50 350 us", f"p99 {p99:.0f} us"]
    fig.canvas.draw()
    box, axes_box = legend.get_window_extent(), hx.get_window_extent()
    assert box.y0 >= axes_box.y1 - 1.0


def test_lockstep_and_empty_runs(tmp_path, capture_figures):
    lock = {**METRICS, "clock": "lockstep", "realtime_deadline_us": None}
    assert plot_cycle_latency(np.full(50, 3e-4), lock, tmp_path) == ["cycle_latency.png"]
    ax, _ = capture_figures["cycle_latency.png"].axes
    (every,) = ax.get_lines()  # no deadline, no late cycles drawn
    assert deviation(every.get_ydata(), np.full(50, 300.0)) < 1e-9
    assert plot_cycle_latency([], lock, tmp_path / "nowhere") == []


def test_figures_are_made_with_the_collector_off_and_leave_it_as_it_was(tmp_path, monkeypatch):
    import gc

    seen = []
    original = Figure.savefig

    def savefig(self, *args, **kwargs):
        seen.append(gc.isenabled())
        return original(self, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", savefig)
    rec, *_ = recorder_with_known_errors()
    assert gc.isenabled()
    plot_run(rec, run_metrics(), tmp_path)
    plot_cycle_latency(np.full(50, 1e-4), dict(METRICS, clock="lockstep"), tmp_path)
    assert seen == [False, False, False] and gc.isenabled()
