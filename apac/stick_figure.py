"""Stick figures of a run (any fixed-base chain, drawn in a plane) and the paper's biped figures.

:func:`plot_stick_figure` draws a few snapshots of the robot from recorded joint positions, by
Pinocchio forward kinematics (``pin.forwardKinematics`` + ``data.oMi`` for the joint origins,
``data.oMf`` for the URDF's fixed-joint frames), and the paths of a few points (by default a
hip and the end of the chain). Segments join every joint to its parent joint; a fixed-joint
frame of the URDF (a toe, a head, a tool point) is joined to its joint, so a chain ends where
the URDF says; a last joint without such a frame gets a segment to twice its body's centre of
mass (the end of a uniform link). Frames fixed to the base (e.g. the biped's stance heel and
toe) are drawn as the base, with the ground line through their lowest point.

:func:`plot_biped_figures` writes the paper's Fig. 10-11 style plots (position errors and
armature voltages per joint) and the stick figure of the last step of a run.

matplotlib with the Agg backend (files only, no display).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402

AXES = {"x": 0, "y": 1, "z": 2}


def _pin_model(model):
    """A ``pinocchio.Model`` from a :class:`plant_sim.model.RobotModel` or a Pinocchio model."""
    return getattr(model, "pin_model", model)


class ChainGeometry:
    """The drawable points of a fixed-base chain: joint origins, tip frames, base frames.

    Parameters
    ----------
    model : RobotModel or pinocchio.Model
    """

    def __init__(self, model):
        pm = _pin_model(model)
        self.model = pm
        self.data = pm.createData()
        self.joint_names = [str(n) for n in pm.names[1:]]
        self.parents = [int(p) for p in pm.parents]
        # fixed-joint / operational frames of the URDF (not the universe frame itself)
        self.tip_frames = []  # (frame id, name, parent joint)
        for fid, fr in enumerate(pm.frames):
            if fid == 0 or fr.type not in (pin.FrameType.FIXED_JOINT, pin.FrameType.OP_FRAME):
                continue
            self.tip_frames.append((fid, str(fr.name), int(fr.parentJoint)))
        has_child = {p for p in self.parents[1:]}
        has_tip = {j for _, _, j in self.tip_frames}
        # leaf joints with no frame: a segment to twice the body's COM (end of a uniform link)
        self.com_tips = []
        for j in range(1, pm.njoints):
            if j not in has_child and j not in has_tip:
                lever = np.array(pm.inertias[j].lever)
                if np.linalg.norm(lever) > 1e-9:
                    self.com_tips.append((j, 2.0 * lever))

    def point_names(self) -> list[str]:
        """Names of the points :meth:`points` returns, in order."""
        return (["base"] + self.joint_names + [n for _, n, _ in self.tip_frames]
                + [f"{self.joint_names[j - 1]}_end" for j, _ in self.com_tips])

    def points(self, q) -> np.ndarray:
        """World positions (rows x, y, z) of the base, the joints, the tip frames, the COM tips."""
        pm, d = self.model, self.data
        q = np.asarray(q, dtype=float)
        pin.forwardKinematics(pm, d, q)
        pin.updateFramePlacements(pm, d)
        pts = [np.array(d.oMi[i].translation) for i in range(pm.njoints)]
        pts += [np.array(d.oMf[fid].translation) for fid, _, _ in self.tip_frames]
        pts += [np.array(d.oMi[j].act(lever)) for j, lever in self.com_tips]
        return np.array(pts)

    def segments(self) -> list[tuple[int, int]]:
        """Index pairs into :meth:`points` to draw as links."""
        n = self.model.njoints
        segs = [(self.parents[i], i) for i in range(1, n)]
        segs += [(j, n + k) for k, (_, _, j) in enumerate(self.tip_frames)]
        base = n + len(self.tip_frames)
        segs += [(j, base + k) for k, (j, _) in enumerate(self.com_tips)]
        return segs

    def base_points(self) -> list[int]:
        """Indices of the tip frames fixed to the base (the biped's stance heel and toe)."""
        n = self.model.njoints
        return [n + k for k, (_, _, j) in enumerate(self.tip_frames) if j == 0]

    def default_trace(self) -> list[int]:
        """A hip (first joint named ``*hip*``) and the end of the chain: the tip frame of the
        last joint if it has exactly one, else the last joint."""
        out = []
        for i, name in enumerate(self.joint_names, start=1):
            if "hip" in name:
                out.append(i)
                break
        last = self.model.njoints - 1
        n = self.model.njoints
        tips = [n + k for k, (_, _, j) in enumerate(self.tip_frames) if j == last]
        if len(tips) == 1:
            out.append(tips[0])
        else:
            com = [n + len(self.tip_frames) + k for k, (j, _) in enumerate(self.com_tips)
                   if j == last]
            out.append(com[0] if com else last)
        return out

    def index(self, name: str) -> int:
        """Index of a point by joint or frame name."""
        names = self.point_names()
        if name not in names:
            raise ValueError(f"{name!r}: no such joint or frame; have {', '.join(names)}")
        return names.index(name)


def _plane_axes(model, all_points: np.ndarray, plane: str) -> tuple[int, int]:
    if plane != "auto":
        if len(plane) != 2 or any(c not in AXES for c in plane) or plane[0] == plane[1]:
            raise ValueError(f"plane = {plane!r}: must be 'auto' or two of x, y, z (e.g. 'xz')")
        return AXES[plane[0]], AXES[plane[1]]
    g = np.array(_pin_model(model).gravity.linear)
    vertical = int(np.argmax(np.abs(g))) if np.linalg.norm(g) > 0 else 2
    spread = np.ptp(all_points.reshape(-1, 3), axis=0)
    others = [a for a in range(3) if a != vertical]
    horizontal = max(others, key=lambda a: spread[a])
    return horizontal, vertical


def plot_stick_figure(model, q_history, out_path, *, control_period_s: float | None = None,
                      window: tuple[float, float] | None = None, snapshots: int = 6,
                      trace=None, plane: str = "auto", q_desired_history=None,
                      title: str | None = None, ground: float | str | None = "auto") -> Path:
    """Draw snapshots of the robot's motion as a stick figure, with point paths.

    Parameters
    ----------
    model : RobotModel or pinocchio.Model
        The robot (any fixed-base chain of revolute/prismatic joints).
    q_history : array_like, shape (cycles, n)
        Joint positions per cycle (e.g. ``recorder.q[: recorder.count]``) [rad].
    out_path : path-like
        The PNG to write.
    control_period_s : float, optional
        Cycle period (times in the legend and ``window`` in seconds); default: 1 per cycle.
    window : (t0, t1), optional
        Time span of the snapshots and paths [s]; default: the whole history.
    snapshots : int
        Number of evenly spaced snapshots in the window (first and last included).
    trace : list of str, optional
        Joint or frame names whose paths to draw; default: a hip and the end of the chain
        (:meth:`ChainGeometry.default_trace`).
    plane : str
        ``"auto"`` (vertical axis from gravity, horizontal = the axis of largest motion) or two
        axes, e.g. ``"xz"``.
    q_desired_history : array_like, optional
        Desired positions (same shape): drawn as thin dashed figures at the snapshots.
    title : str, optional
    ground : float, "auto" or None
        Height of a ground line; ``"auto"``: through the lowest base frame, if the URDF has
        frames fixed to the base; None: no line.

    Returns
    -------
    Path
        ``out_path``.
    """
    geo = ChainGeometry(model)
    q_hist = np.atleast_2d(np.asarray(q_history, dtype=float))
    if q_hist.shape[1] != geo.model.nq:
        raise ValueError(f"q_history: {q_hist.shape[1]} columns for {geo.model.nq} joints")
    n_cycles = q_hist.shape[0]
    if n_cycles == 0:
        raise ValueError("q_history: empty")
    dt = float(control_period_s) if control_period_s else 1.0
    c0, c1 = _window_cycles(window, dt, n_cycles)
    snaps = np.unique(np.linspace(c0, c1, max(1, int(snapshots))).round().astype(int))
    # paths: at most ~400 samples across the window
    path_cycles = np.unique(np.linspace(c0, c1, min(400, c1 - c0 + 1)).round().astype(int))
    path_pts = np.array([geo.points(q_hist[c]) for c in path_cycles])
    h, v = _plane_axes(model, path_pts, plane)
    trace_idx = geo.default_trace() if trace is None else [geo.index(t) for t in trace]
    names = geo.point_names()
    segs = geo.segments()
    base_idx = geo.base_points()

    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    cmap = plt.get_cmap("viridis")
    q_desired = None if q_desired_history is None else np.asarray(q_desired_history, dtype=float)
    for k, c in enumerate(snaps):
        color = cmap(0.1 + 0.8 * k / max(1, len(snaps) - 1))
        label = f"t = {c * dt:.3g} s" if control_period_s else f"cycle {c}"
        _draw_snapshot(ax, geo, segs, q_hist[c], None if q_desired is None else q_desired[c],
                       (h, v), color, label)
    for i, idx in enumerate(trace_idx):
        ax.plot(path_pts[:, idx, h], path_pts[:, idx, v], lw=1.2, ls=":",
                color=f"C{(i + 1) % 10}", label=f"path of {names[idx]}")
    if base_idx:
        bp = path_pts[0][[0] + base_idx]
        order = np.argsort(bp[:, h])
        ax.plot(bp[order, h], bp[order, v], color="k", lw=3.5, solid_capstyle="butt")
    if ground is not None and (ground != "auto" or base_idx):
        _draw_ground(ax, path_pts, base_idx, ground, (h, v))
    axis = "xyz"
    ax.set_xlabel(f"{axis[h]} [m]")
    ax.set_ylabel(f"{axis[v]} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=7, ncol=2)
    ax.set_title(title or "stick figure")
    fig.tight_layout()
    out_path = Path(out_path)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path


def _window_cycles(window: tuple[float, float] | None, dt: float,
                   n_cycles: int) -> tuple[int, int]:
    """The first and last cycle of ``window`` [s] (cycles of ``dt``), clipped to the history;
    the whole history without a window."""
    if window is None:
        return 0, n_cycles - 1
    c0 = int(np.clip(round(window[0] / dt), 0, n_cycles - 1))
    return c0, int(np.clip(round(window[1] / dt), c0, n_cycles - 1))


def _draw_snapshot(ax, geo: ChainGeometry, segs: list[tuple[int, int]], q, q_desired,
                   plane: tuple[int, int], color, label: str) -> None:
    """One snapshot: the figure at ``q`` (segments and joints) with its legend entry, and the
    figure at ``q_desired`` (if given) thin and dashed."""
    h, v = plane
    pts = geo.points(q)
    for a, b in segs:
        ax.plot([pts[a, h], pts[b, h]], [pts[a, v], pts[b, v]], color=color, lw=2.2,
                solid_capstyle="round")
    ax.plot(pts[1:geo.model.njoints, h], pts[1:geo.model.njoints, v], "o", color=color,
            ms=3.5)
    ax.plot([], [], color=color, lw=2.2, label=label)
    if q_desired is not None:
        dpts = geo.points(q_desired)
        for a, b in segs:
            ax.plot([dpts[a, h], dpts[b, h]], [dpts[a, v], dpts[b, v]], color="0.4",
                    lw=0.8, ls="--")


def _draw_ground(ax, path_pts, base_idx: list[int], ground: float | str,
                 plane: tuple[int, int]) -> None:
    """The ground line at height ``ground`` (``"auto"``: through the lowest base frame) and a
    shaded band under it, across the paths' horizontal extent."""
    h, v = plane
    gz = float(path_pts[0][base_idx, v].min()) if ground == "auto" else float(ground)
    lo, hi = path_pts[:, :, h].min(), path_pts[:, :, h].max()
    pad = 0.1 * (hi - lo + 1e-9)
    ax.axhline(gz, color="0.3", lw=0.8)
    ax.fill_between([lo - pad, hi + pad], gz - 0.03 * (hi - lo + 1e-9), gz, color="0.85",
                    zorder=0)


def armature_voltage(recorder, model) -> np.ndarray:
    """Armature voltage per cycle from the recorded current and velocity,
    ``u = L di/dt + R i + B q'`` (paper Eq. 10c; di/dt by finite differences): the voltage a
    current servo applies in torque and current mode, for Fig. 11 in any mode."""
    n = recorder.count
    i = recorder.current[:n]
    qdot = recorder.qdot[:n]
    di = np.gradient(i, recorder.control_period_s, axis=0) if n > 1 else np.zeros_like(i)
    return model.L * di + model.R * i + model.B * qdot


def _step_window(recorder, step_s: float | None) -> tuple[float, float]:
    """The first ``step_s`` of the last period of the longest periodic reference."""
    periods: list[Any] = [getattr(r, "period_s", None) for r in recorder.references]
    periods = [p for p in periods if p]
    end = (recorder.count - 1) * recorder.control_period_s
    if not periods:
        return (0.0, end) if step_s is None else (max(0.0, end - step_s), end)
    T = max(periods)
    start = max(0.0, end - T)
    return (start, min(end, start + (0.5 * T if step_s is None else step_s)))


def plot_biped_figures(recorder, model, out_dir, metrics: dict | None = None, *,
                       snapshots: int = 6, step_s: float | None = None,
                       prefix: str | None = None, errors: bool = True) -> list[str]:
    """The paper's Fig. 10-11 style plots of a run, and its stick figure.

    Works for any robot (the plots are per joint; the stick figure is drawn in a plane).
    Writes into ``out_dir``:

    - ``<prefix>_errors.png``: angular position errors per joint [deg] (Fig. 10);
    - ``<prefix>_voltages.png``: armature voltages per joint [V] (Fig. 11): the commands in
      voltage mode, else the voltage the current servo applies (:func:`armature_voltage`);
    - ``<prefix>_stick.png``: stick figure of the last step: the first ``step_s`` of the last
      period of the (longest) periodic reference; by default half that period, which is the
      forward step of configs/biped6.toml (its reference mirrors the step back in the second
      half). Without a periodic reference: the whole run (or its last ``step_s``).

    Parameters
    ----------
    recorder : apac.telemetry.RunRecorder
    model : plant_sim.model.RobotModel
        The model the run used (``apac.build.build_model(cfg)``).
    out_dir : path-like
    metrics : dict, optional
        The run's metrics (``modes``, ``controller``, ``robot`` label the plots).
    snapshots : int
        Stick-figure snapshots.
    step_s : float, optional
        Duration of the step drawn by the stick figure [s].
    prefix : str, optional
        File-name prefix (default: the robot's name, e.g. ``biped6``).
    errors : bool
        Write ``<prefix>_errors.png`` (``apac run`` does not: its ``errors.png`` is the same).

    Returns
    -------
    list of str
        The file names written.
    """
    from .plots import plot_series

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = recorder.count
    dt = recorder.control_period_s
    t = np.arange(n) * dt
    m = metrics or {}
    robot = str(m.get("robot", getattr(model, "name", "robot")))
    if prefix is None:
        prefix = "".join(c if c.isalnum() or c in "-_" else "_" for c in robot) or "robot"
    label = str(m.get("controller", "run")).upper()
    modes = list(m.get("modes", []))
    names = recorder.joint_names
    files = []
    if errors:
        plot_series(t, {label: recorder.errors()}, names, "error [deg]",
                    f"{robot}: angular position errors ({label})", out / f"{prefix}_errors.png",
                    scale=180.0 / math.pi)
        files.append(f"{prefix}_errors.png")
    if modes and all(md == "voltage" for md in modes):
        volts, how = recorder.command[:n], "voltage commands"
    else:
        volts, how = armature_voltage(recorder, model), "armature voltage L di/dt + R i + B q'"
        for k, md in enumerate(modes):  # a joint in voltage mode: its command is the voltage
            if md == "voltage":
                volts[:, k] = recorder.command[:n, k]
                how = "armature voltage (commands in voltage mode, else L di/dt + R i + B q')"
    plot_series(t, {label: volts}, names, "u [V]", f"{robot}: {how} ({label})",
                out / f"{prefix}_voltages.png")
    win = _step_window(recorder, step_s)
    plot_stick_figure(model, recorder.q[:n], out / f"{prefix}_stick.png", control_period_s=dt,
                      window=win, snapshots=snapshots,
                      title=f"{robot}: {label} run, t = {win[0]:.3g} .. {win[1]:.3g} s")
    return [*files, f"{prefix}_voltages.png", f"{prefix}_stick.png"]


__all__ = ["ChainGeometry", "armature_voltage", "plot_biped_figures", "plot_stick_figure"]


def main(argv=None) -> int:
    """``python -m apac.stick_figure CONFIG [--drive D] [--controller C] [--out DIR]``: run in
    process and write the Fig. 10-11 style plots and the stick figure (until the CLI does)."""
    import argparse

    from .build import build_model
    from .config import load_config
    from .runtime.inproc import run_inproc

    ap = argparse.ArgumentParser(prog="python -m apac.stick_figure",
                                 description="Fig. 10-11 style plots and a stick figure")
    ap.add_argument("config")
    ap.add_argument("--drive", choices=("torque", "current", "voltage"), default=None)
    ap.add_argument("--controller", default="apac", metavar="NAME",
                    help="an installed controller or module:Class (apac.controllers)")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--snapshots", type=int, default=6)
    ap.add_argument("--step", type=float, default=None, metavar="S",
                    help="duration of the step drawn (default: half the reference period)")
    ap.add_argument("--out", default=None, metavar="DIR")
    args = ap.parse_args(argv)
    cfg = load_config(args.config, drive_kind=args.drive, duration_s=args.duration,
                      controller=args.controller)
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.robot}-figures"
    outcome = run_inproc(cfg, args.controller, None, progress=False,
                         warn=lambda line: print(line))
    files = plot_biped_figures(outcome.recorder, build_model(cfg), out, outcome.metrics,
                               snapshots=args.snapshots, step_s=args.step)
    m = outcome.metrics
    print(f"{m['robot']} {m['controller']} [{', '.join(m['modes'])}]: rms error 2nd half [deg] "
          + ", ".join(f"{j} {e:.4g}" for j, e in zip(m["joints"], m["rms_error_deg"])))
    print("wrote " + ", ".join(str(out / f) for f in files))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
