"""The Python API of APAC-bus (``import apac``): load a configuration, run it, read what it
wrote, compare APAC with PD, run a campaign. ``apac run``, ``apac compare`` and
``apac campaign`` are built on these functions: one path, the CLI only prints.

>>> import apac
>>> cfg = apac.load_config("configs/two_link.toml", duration=1.0, transport="inproc")
>>> result = apac.run(cfg, out="runs/api-example")            # doctest: +SKIP
>>> result.outcome, result.metrics.rms_error_deg                # doctest: +SKIP

Overrides are the flags of ``apac run`` as keywords (``control_period=0.002`` for
``--control-period 0.002``, ``plots=False`` for ``--no-plots``); they are checked by the same
parser, so a bad value raises :class:`ConfigError` with the line the CLI prints. A library
shows no progress bar unless asked (``progress=True``).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bus import registry
from contract.errors import InputError

from .config import ConfigError, RunConfig
from .config import load_config as _load_run_config
from .runtime.options import Options

if TYPE_CHECKING:
    import numpy as np

    from .campaign import Campaign
    from .plot_process import PlotProcess
    from .runtime.outcome import RunOutcome

Warn = Callable[[str], Any]


class UsageError(ConfigError):
    """A bad combination of options, found outside the config loader (one line, exit 2)."""


def _stderr(line: str) -> None:
    print(line, file=sys.stderr)


# -- configuration --------------------------------------------------------------------------

# keyword -> the flag of ``apac run`` it stands for; a value given is passed as that flag's
# argument (a list or tuple: the flag repeated)
VALUE_FLAGS = {
    "controller": "--controller", "mode": "--mode", "drive": "--drive",
    "duration": "--duration", "control_period": "--control-period",
    "drive_profile": "--drive-profile", "substeps": "--substeps", "transport": "--transport",
    "clock": "--clock",
    "out": "--out", "log_time": "--log-time", "external": "--external", "live": "--live",
    "params_from": "--params-from", "listen": "--listen", "connect": "--connect",
    "zenoh_config": "--zenoh-config", "can_interface": "--can-interface",
    "can_channel": "--can-channel",
}
# keyword -> (flag, the value that gives the flag): ``plots=False`` is ``--no-plots``
SWITCH_FLAGS = {"plots": ("--no-plots", False), "progress": ("--no-progress", False),
                "no_auth": ("--no-auth", True),
                "can_allow_overload": ("--can-allow-overload", True)}
OVERRIDES = (*VALUE_FLAGS, *SWITCH_FLAGS)


def _argv(overrides: Mapping[str, Any]) -> list[str]:
    """The ``apac run`` arguments of ``overrides`` (None: not given)."""
    argv: list[str] = []
    for key, value in overrides.items():
        if key not in OVERRIDES:
            raise ConfigError(f"{key!r}: not an override; allowed: {', '.join(OVERRIDES)}")
        if value is None:
            continue
        if key in SWITCH_FLAGS:
            flag, on = SWITCH_FLAGS[key]
            if not isinstance(value, bool):
                raise ConfigError(f"{key} = {value!r}: must be true or false")
            argv += [flag] if value == on else []
            continue
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            argv += [VALUE_FLAGS[key], str(v)]
    return argv


class _ParseError(Exception):
    pass


def _raising(parser: Any) -> None:
    """Make ``parser`` and its subcommands raise instead of printing usage and exiting."""

    def error(message: str) -> None:
        raise _ParseError(message)

    parser.error = error
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):  # the subcommands' parsers
            for sub in action.choices.values():
                _raising(sub)


def run_options(config: str | os.PathLike[str], overrides: Mapping[str, Any]) -> Options:
    """The :class:`Options` that ``apac run CONFIG`` with the flags of ``overrides`` gives
    (the CLI's own parser: the same checks, the same one-line messages)."""
    from .cli import make_parser, options

    parser = make_parser()
    _raising(parser)
    try:
        args = parser.parse_args(["run", os.fspath(config), *_argv(overrides)])
    except _ParseError as exc:
        raise ConfigError(str(exc)) from None
    return options(args)


def resolve(opts: Options) -> RunConfig:
    """Read and check ``opts.config`` with the overrides of ``opts`` (one line on bad input)."""
    cfg = _load_run_config(opts.config, duration_s=opts.duration_s, drive_kind=opts.drive,
                           mode=opts.mode, control_period_s=opts.control_period_s,
                           drive_profile=opts.drive_profile, substeps=opts.substeps,
                           controller=opts.controller or None)
    if opts.log_time is not None:  # --log-time over [telemetry] log_time
        cfg = dataclasses.replace(cfg, telemetry=dataclasses.replace(cfg.telemetry,
                                                                     log_time=opts.log_time))
    return cfg


@dataclass(frozen=True)
class Config:
    """A checked run configuration and the options of its run.

    Attributes
    ----------
    path : Path
        The TOML file.
    overrides : dict
        The keywords given (``apac run`` flags, see :data:`OVERRIDES`).
    options : Options
        What ``apac run`` would run with (transport, clock, controller, out, ...).
    run_config : RunConfig
        The validated configuration (robot, joints, gains, drives); its attributes are also
        this object's (``cfg.robot``, ``cfg.joint_names``, ``cfg.cycles``).
    """

    path: Path
    overrides: dict
    options: Options
    run_config: RunConfig

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_") or name in Config.__dataclass_fields__:  # not set yet (copy)
            raise AttributeError(name)
        return getattr(self.run_config, name)

    def replace(self, **overrides: Any) -> Config:
        """This configuration with more (or other) overrides, checked again."""
        return load_config(self.path, **{**self.overrides, **overrides})


def load_config(path: str | os.PathLike[str], **overrides: Any) -> Config:
    """Read and check a run configuration, with the overrides of ``apac run``'s flags.

    Parameters
    ----------
    path : path-like
        The TOML file, e.g. ``configs/two_link.toml``.
    **overrides
        ``drive``, ``controller``, ``mode``, ``duration``, ``control_period``,
        ``drive_profile``, ``transport``, ``clock``, ``out``, ``plots``, ``progress``
        (default False here), ``log_time``, ``external``, ``live``, ``params_from``,
        ``no_auth``, ``listen``, ``connect``, ``zenoh_config``, ``can_interface``,
        ``can_channel``, ``can_allow_overload``.

    Raises
    ------
    ConfigError
        A bad key or value: the one line that ``apac`` prints for it.
    """
    given = {"progress": False, **overrides}
    opts = run_options(path, given)
    return Config(Path(path), dict(overrides), opts, resolve(opts))


# -- results --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Metrics:
    """A typed view of ``metrics.json`` (the entries every run writes; ``raw`` holds them all,
    the transport's counters and timings too). Lists are per joint, in ``joints`` order."""

    robot: str
    joints: tuple[str, ...]
    controller: str
    modes: tuple[str, ...]
    drives: tuple[str, ...]
    transport: str
    clock: str
    duration_s: float
    control_period_s: float
    cycles: int
    outcome: str
    reasons: tuple[str, ...]
    rms_error_deg: tuple[float, ...]
    max_error_deg: tuple[float, ...]
    rms_error: tuple[float, ...]
    max_error: tuple[float, ...]
    error_unit: tuple[str, ...]
    max_abs_command: tuple[float, ...]
    command_unit: tuple[str, ...]
    wall_s: float
    real_time_factor: float | None
    faults: tuple[dict, ...]
    stable: bool
    raw: dict = field(repr=False)

    @classmethod
    def from_dict(cls, m: Mapping[str, Any]) -> Metrics:
        """The view of a metrics dict (a run that ended early may lack entries)."""
        n = len(m.get("joints") or ())
        values: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name == "raw":
                continue
            v = m.get(f.name)
            if "tuple" in str(f.type):
                v = tuple(v) if v is not None else (() if f.name in ("reasons", "faults")
                                                    else (float("nan"),) * n)
            values[f.name] = v
        values.setdefault("outcome", "aborted")
        if values["outcome"] is None:
            values["outcome"] = "aborted"
        return cls(**values, raw=dict(m))

    def rms(self, joint: str) -> float:
        """The rms error of ``joint`` over the second half of the run, in its unit (deg, or m
        for a prismatic joint)."""
        return self.rms_error[self.joints.index(joint)]


@dataclass(frozen=True)
class JointSeries:
    """One joint's telemetry: one entry per cycle (SI units: rad or m, rad/s, A; the
    command in its mode's unit, N m, A or V)."""

    name: str
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    q_d: np.ndarray
    error: np.ndarray
    command: np.ndarray
    current: np.ndarray
    fault: np.ndarray


class Telemetry:
    """The per-cycle telemetry of a run, read from its MCAP file (``telemetry.mcap``), as
    numpy arrays: ``tel["joint1"].q``, or ``tel.q`` (cycles x joints)."""

    FIELDS = ("t", "q", "qdot", "q_d", "error", "command", "current", "fault")

    def __init__(self, path: str | os.PathLike[str]) -> None:
        import numpy as np

        from .telemetry.reader import read_mcap_cycles

        self.path = Path(path)
        msgs = read_mcap_cycles(self.path)
        self.joints: tuple[str, ...] = tuple(msgs[0]["joints"]) if msgs else ()
        self.cycle = np.array([m["cycle"] for m in msgs], dtype=np.int64)
        n = len(self.joints)
        self._arrays: dict[str, np.ndarray] = {"t": np.array([m["t"] for m in msgs], float)}
        for name in self.FIELDS[1:]:
            dtype = np.int64 if name == "fault" else float
            rows = [m[name] for m in msgs]
            self._arrays[name] = np.array(rows, dtype) if rows else np.zeros((0, n), dtype)

    def __len__(self) -> int:
        return len(self.cycle)

    def __getattr__(self, name: str) -> np.ndarray:
        if name in Telemetry.FIELDS:
            return self._arrays[name]
        raise AttributeError(name)

    def __getitem__(self, joint: str) -> JointSeries:
        if joint not in self.joints:
            raise KeyError(f"{joint!r}: no such joint; joints: {', '.join(self.joints)}")
        i = self.joints.index(joint)
        a = self._arrays
        return JointSeries(joint, a["t"], *(a[k][:, i] for k in self.FIELDS[1:]))


@dataclass(frozen=True)
class RunResult:
    """What a run gave: its verdict, its metrics and the files it wrote.

    Attributes
    ----------
    outcome : str
        ``ok``, ``tracking_lost``, ``diverged``, ``faulted``, ``aborted`` or ``interrupted``.
    reasons : tuple of str
        One line each, why the outcome is not ``ok`` (empty when ok).
    exit_code : int
        What ``apac run`` exits with: 0 ok, 130 interrupted, 1 otherwise.
    metrics : Metrics
    out : Path
        The output folder; ``paths`` the files in it by name (``metrics.json``,
        ``telemetry.mcap``, the plots).
    """

    outcome: str
    reasons: tuple[str, ...]
    exit_code: int
    metrics: Metrics
    out: Path
    paths: dict[str, Path]

    @property
    def ok(self) -> bool:
        return self.outcome == "ok"

    def telemetry(self) -> Telemetry:
        """The run's ``telemetry.mcap`` as per-joint numpy arrays."""
        if "telemetry.mcap" not in self.paths:
            raise FileNotFoundError(f"{self.out}: the run wrote no telemetry.mcap")
        return Telemetry(self.paths["telemetry.mcap"])

    @classmethod
    def load(cls, out: str | os.PathLike[str], metrics: Mapping[str, Any] | None = None,
             ) -> RunResult:
        """The result of the run that wrote ``out`` (its ``metrics.json``)."""
        from .verdict import exit_code

        out = Path(out)
        if metrics is None:
            try:
                metrics = json.loads((out / "metrics.json").read_text())
            except FileNotFoundError:
                raise InputError(f"{out}: no metrics.json (not the folder of a run)") from None
        m = Metrics.from_dict(metrics)
        return cls(m.outcome, m.reasons, exit_code(m.outcome), m, out, _written(out))


def _written(out: Path) -> dict[str, Path]:
    files = [out / n for n in ("metrics.json", "telemetry.mcap", "comparison.json")]
    return {p.name: p for p in [*files, *sorted(out.glob("*.png"))] if p.exists()}


# -- running --------------------------------------------------------------------------------


def default_out(robot: str, opts: Options, *parts: str) -> Path:
    """The default output folder of a run: ``runs/<robot>-<parts...>`` plus every variant
    option given on the command line (``drive_<kind>``, ``profile_<name>``, ``mode_<mode>``,
    the clock when not lockstep, ``dur_<S>s``, ``tc_<S>s``), so that two variants of one
    config never write into the same folder while the main job keeps its name
    (``runs/two_link-apac-zenoh``).

    A name per variant (not a timestamp) keeps the folders of the README and of scripts
    stable and says what the run was; the same variant run twice reuses its folder.
    """
    name = [robot, *parts]
    if opts.drive is not None:
        name.append(f"drive_{opts.drive}")
    if opts.drive_profile is not None:
        name.append(f"profile_{opts.drive_profile}")
    if opts.mode is not None and "mode" not in parts:
        name.append(f"mode_{opts.mode}")
    if opts.clock != "lockstep":
        name.append(opts.clock)
    if opts.duration_s is not None:
        name.append(f"dur_{opts.duration_s:g}s")
    if opts.control_period_s is not None:
        name.append(f"tc_{opts.control_period_s:g}s")
    if opts.substeps is not None:
        name.append(f"substeps_{opts.substeps}")
    if opts.live_port is not None:  # its gains may change: not the plain run's numbers
        name.append("live")
    if opts.params_from is not None:
        name.append("params")
    return Path("runs") / "-".join(name)


def _param_schedule(cfg: RunConfig, opts: Options) -> dict | None:
    """``--params-from``: the replay schedule, checked (one line, exit 2)."""
    if opts.params_from is None:
        return None
    from .live import load_param_schedule

    live = _live_names(cfg, "--params-from")
    return load_param_schedule(opts.params_from, cfg.joint_names, cfg.cycles, live)


def _live_names(cfg: RunConfig, flag: str) -> tuple[str, ...]:
    """The live parameters of the run's law; a law without any refuses ``flag``."""
    from .controllers import load_plugin

    live = tuple(load_plugin(cfg.controller).live_params)
    if not live:
        raise UsageError(f"{flag}: controller {cfg.controller!r} has no live parameters")
    return live


def _check_distributed_live(cfg: RunConfig, opts: Options) -> None:
    """``--live`` / ``--params-from`` over a bus: the plant process serves and forwards the
    changes over Zenoh (a CAN run has no key for them): refused otherwise, one line."""
    flag = "--live" if opts.live_port is not None else "--params-from"
    if opts.transport != "zenoh":
        raise UsageError(f"{flag}: gain changes are forwarded over --transport zenoh (or run "
                         f"in process: --transport inproc), not {opts.transport}")
    _live_names(cfg, flag)
    if opts.external:
        raise UsageError(f"{flag}: not with --external")
    _param_schedule(cfg, opts)
    if opts.live_port is not None:
        from .live import check_live_port

        check_live_port(opts.live_port)


def write_plots(cfg: RunConfig, outcome: RunOutcome, out: Path,
                painter: PlotProcess | None = None) -> None:
    """errors.png, commands.png, and for a multi-joint robot the paper's Fig. 10-11 style
    plots (errors, armature voltages) and a stick figure of its motion; for a bus run
    cycle_latency.png. Each of cycle_latency.png (it needs no telemetry: drawn while the
    telemetry is read back) and commands.png is drawn in a process of its own
    (:func:`apac.plot_process.drawn_beside`): on 2 cores the three figures take about the
    time of the telemetry's reading and one figure. With ``painter`` (an in-process run's),
    that process draws errors.png and commands.png, and is waited for."""
    if painter is not None:
        recorder = outcome.recorder
        if recorder.count == 0:  # nothing recorded
            return
        painter.send(recorder, outcome.metrics, out)
        _biped_figures(cfg, recorder, outcome.metrics, out)
        painter.wait()
        return
    from .plot_process import drawn_beside
    from .plots import plot_commands, plot_cycle_latency, plot_errors

    latency = out / "cycle_latency_s.npy"
    draw_latency = None
    if outcome.metrics.get("transport") != "inproc" and latency.exists():
        def draw_latency() -> None:
            import numpy as np

            ev = out / "cycle_events.npz"
            plot_cycle_latency(np.load(latency), outcome.metrics, out,
                               events=dict(np.load(ev)) if ev.exists() else None)

    with drawn_beside(draw_latency, f"cycle_latency.png not written into {out}"):
        recorder = outcome.recorder  # a bus run's telemetry is read back here
        if recorder.count == 0:  # nothing recorded (the disk filled at once)
            return
        with drawn_beside(lambda: plot_commands(recorder, outcome.metrics, out),
                           f"commands.png not written into {out}"):
            plot_errors(recorder, outcome.metrics, out)
        _biped_figures(cfg, recorder, outcome.metrics, out)


def _biped_figures(cfg: RunConfig, recorder: Any, metrics: dict[str, Any], out: Path) -> None:
    """A robot of 3 joints or more: the paper's Fig. 10-11 style plots and its stick figure
    (errors.png is already the paper's Fig. 10: no <robot>_errors.png beside it)."""
    if len(cfg.joints) >= 3:
        from .build import build_model
        from .stick_figure import plot_biped_figures

        plot_biped_figures(recorder, build_model(cfg), out, metrics, errors=False)


def run_with(cfg: RunConfig, opts: Options, warn: Warn = _stderr) -> RunResult:
    """Run ``cfg`` as ``opts`` say (what ``apac run`` does, without printing its summary)."""
    opts = opts.replace(controller=cfg.controller)
    if opts.external:
        from .runtime.supervisor import check_external

        opts = check_external(cfg, opts)
    law = opts.controller.rpartition(":")[2]  # module:Class -> Class
    out = opts.out or default_out(cfg.robot, opts, law, opts.transport)
    if not registry.get(opts.transport).distributed:
        if opts.clock != "lockstep":
            raise UsageError("--clock realtime: the in-process run has no wall clock; use "
                             "--transport zenoh or can")
        from .runtime.inproc import run_inproc

        schedule = _param_schedule(cfg, opts)
        painter = _plot_process() if opts.plots else None
        try:
            outcome = run_inproc(cfg, opts.controller, out, progress=opts.progress, warn=warn,
                                 live_port=opts.live_port, param_schedule=schedule)
            if opts.plots:
                _plots_timed(cfg, outcome, out, warn, painter)
        finally:
            if painter is not None:
                painter.wait()  # at once when its plots are drawn; else told to end
        return RunResult.load(out, outcome.metrics)
    if opts.live_port is not None or opts.params_from is not None:
        _check_distributed_live(cfg, opts)
    from .runtime.supervisor import run_distributed

    outcome = run_distributed(cfg, opts, out, warn=warn)
    if opts.plots:
        _plots_timed(cfg, outcome, out, warn)
    return RunResult.load(out, outcome.metrics)


def _plot_process() -> PlotProcess | None:
    """The process that draws an in-process run's plots, forked now to import matplotlib
    while the run goes (``apac/plot_process.py``), where a fork is safe (else None)."""
    from .runtime.forked import can_fork

    if not can_fork():
        return None
    from .plot_process import PlotProcess

    try:
        return PlotProcess()
    except OSError:  # no process to be had (EAGAIN): drawn here, after the run
        return None


def _plots_timed(cfg: RunConfig, outcome: RunOutcome, out: Path, warn: Warn,
                 painter: PlotProcess | None = None) -> None:
    """The plots, drawn after the verdict is written (``painter``: by that process); their
    time (a bus run's telemetry read back, the drawing) joins ``phases_s``."""
    import time

    from .metrics import write_metrics
    from .runtime.phases import with_plots

    t0 = time.perf_counter()
    try:
        write_plots(cfg, outcome, out, painter)
    except Exception as exc:  # noqa: BLE001 - the disk filled, a telemetry of nothing
        # (the verdict is written already: plots are never worth a traceback)
        text = getattr(exc, "strerror", None) or " ".join(str(exc).split())[:200]
        warn(f"apac: warning: plots not written into {out}: {text or type(exc).__name__}")
        return
    m = outcome.metrics
    if m.get("phases_s") and (out / "metrics.json").exists():
        m["phases_s"] = with_plots(m["phases_s"], time.perf_counter() - t0)
        with contextlib.suppress(OSError):
            write_metrics(out / "metrics.json", m)


def run(cfg: Config | str | os.PathLike[str], *, warn: Warn = _stderr,
        **overrides: Any) -> RunResult:
    """Run a configuration: in process, or a plant and one process per joint agent over
    Zenoh or CAN, as ``apac run`` does (same files in ``out``; no summary printed).

    Parameters
    ----------
    cfg : Config or path-like
        From :func:`load_config`, or a TOML file.
    warn : callable
        Receives the run's warning lines (default: printed on stderr).
    **overrides
        More ``apac run`` flags (see :func:`load_config`): ``transport="zenoh"``,
        ``clock="realtime"``, ``out="runs/x"``, ``controller="pd"``, ...

    Returns
    -------
    RunResult
        A failed run is a result (``outcome`` not ``ok``, ``exit_code`` 1), not an exception.

    Raises
    ------
    ConfigError
        Bad input (exit code 2 for the CLI).
    """
    if not isinstance(cfg, Config):
        cfg = load_config(cfg, **overrides)
    elif overrides:
        cfg = cfg.replace(**overrides)
    return run_with(cfg.run_config, cfg.options, warn)


# -- APAC against PD ------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """APAC and PD on one configuration (``apac compare``): both results, the PD / APAC rms
    ratio per joint (None where APAC's rms is 0) and ``comparison.json``."""

    apac: RunResult
    pd: RunResult
    ratio: tuple[float | None, ...]
    out: Path
    summary: dict = field(repr=False)


def compare(cfg: Config | str | os.PathLike[str], *, warn: Warn = _stderr,
            on_run: Callable[[RunResult], Any] | None = None, **overrides: Any) -> Comparison:
    """APAC against PD in process, as ``apac compare`` does: ``out/apac``, ``out/pd``,
    ``out/comparison.json`` and the plots on the same axes (``on_run`` is called with each
    result as it is done)."""
    from .plots import plot_comparison
    from .runtime.inproc import run_inproc

    if not isinstance(cfg, Config):
        cfg = load_config(cfg, **overrides)
    elif overrides:
        cfg = cfg.replace(**overrides)
    rc, opts = cfg.run_config, cfg.options
    out = opts.out or default_out(rc.robot, opts, "compare")
    recs: dict[str, Any] = {}
    summary: dict[str, Any] = {}
    results: dict[str, RunResult] = {}
    for ctrl in ("apac", "pd"):
        o = run_inproc(rc, ctrl, out / ctrl, progress=opts.progress, warn=warn)
        recs[ctrl.upper()] = o.recorder
        summary[ctrl] = {k: o.metrics[k] for k in ("modes", "rms_error_deg", "max_error_deg",
                                                  "max_abs_command", "command_unit")}
        results[ctrl] = RunResult.load(out / ctrl, o.metrics)
        if on_run is not None:
            on_run(results[ctrl])
    ratio = [p / a if a > 0 else None for a, p in zip(summary["apac"]["rms_error_deg"],
                                                      summary["pd"]["rms_error_deg"])]
    summary["pd_over_apac_rms"] = ratio
    summary["joints"] = rc.joint_names
    (out / "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
    plot_comparison(recs, rc.robot, out,
                    [f"command [{u}]" for u in summary["apac"]["command_unit"]])
    return Comparison(results["apac"], results["pd"], tuple(ratio), out, summary)


# -- campaigns ------------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignResult:
    """A campaign's rows (one dict per run, ``runs.csv``'s columns) and its files."""

    name: str
    rows: list[dict[str, str]] = field(repr=False)
    out: Path
    paths: dict[str, Path]

    @property
    def not_ok(self) -> int:
        """How many runs did not end ``ok``."""
        return sum(r["outcome"] != "ok" for r in self.rows)


def campaign(path: str | os.PathLike[str] | Campaign, *,
             out: str | os.PathLike[str] | None = None, jobs: int | None = None,
             scheduler: str | None = None, plots: bool = True,
             progress: bool = False) -> CampaignResult:
    """A robustness campaign, as ``apac campaign`` runs it: every grid point not yet in
    ``out/runs.csv`` (default ``runs/campaign-<name>``), then ``summary.md`` and (``plots``)
    ``boxplots.png``; ``jobs`` local worker processes or a Dask ``scheduler``."""
    from .campaign import Campaign, load_campaign, run_campaign, write_reports

    if jobs is not None and (not isinstance(jobs, int) or jobs < 1):
        raise UsageError(f"--jobs = {jobs}: must be an integer >= 1")
    c = path if isinstance(path, Campaign) else load_campaign(path)
    folder = Path(out) if out else Path("runs") / f"campaign-{c.name}"
    rows = run_campaign(c, folder, jobs=jobs, scheduler=scheduler, progress=progress)
    write_reports(rows, folder, plots=plots)
    names = ("runs.csv", "summary.md", "boxplots.png")
    return CampaignResult(c.name, rows, folder,
                          {n: folder / n for n in names if (folder / n).exists()})


__all__ = ["CampaignResult", "Comparison", "Config", "ConfigError", "JointSeries", "Metrics",
           "RunResult", "Telemetry", "UsageError", "campaign", "compare", "load_config", "run"]
