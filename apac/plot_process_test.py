"""The process that draws an in-process run's plots (``plot_process.py``): forked before the
run, it draws what it is sent, or ends when told there is nothing to draw; a plot that fails
is one warning line."""

from __future__ import annotations

import numpy as np

from .plot_process import PlotProcess


class _Recorder:
    def __init__(self, n: int = 400) -> None:
        self.count, self.control_period_s, self.joint_names = n, 1e-3, ["joint1", "joint2"]
        self.command = np.column_stack([np.sin(np.arange(n) / 50), np.cos(np.arange(n) / 50)])

    def errors(self) -> np.ndarray:
        return 1e-3 * self.command


_METRICS = {"robot": "two_link", "transport": "inproc", "controller": "apac",
            "command_unit": ["N*m", "N*m"], "modes": ["torque", "torque"]}


def test_what_it_is_sent_is_drawn_before_it_ends(tmp_path):
    p = PlotProcess()
    p.send(_Recorder(), _METRICS, tmp_path)
    assert p.wait() == 0
    assert p.wait() is None  # waited for once
    for name in ("errors.png", "commands.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_told_nothing_it_ends_and_draws_nothing(tmp_path):
    p = PlotProcess()
    assert p.wait() == 0
    assert list(tmp_path.iterdir()) == []


def test_a_plot_it_cannot_write_is_one_warning_line(tmp_path, capfd):
    p = PlotProcess()
    p.send(_Recorder(), _METRICS, tmp_path / "gone")
    assert p.wait() == 1
    err = capfd.readouterr().err.strip().splitlines()
    assert sorted(line.split(":")[1].strip() for line in err) == ["warning", "warning"]
    assert any("errors.png not written" in line for line in err)
    assert any("commands.png not written" in line for line in err)
