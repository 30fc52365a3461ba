"""The ``apac`` command.

``apac run CONFIG``      run the system (in-process, or plant + one process per joint agent)
``apac compare CONFIG``  APAC against PD, in process, plots on the same axes
``apac plant CONFIG``    start the plant simulator process by hand
``apac agent CONFIG --joint NAME``  start one joint agent by hand

Errors in the input end the program with one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from bus import registry
from contract.errors import EXIT_INTERRUPTED, ApacError, InputError
from contract.vocabulary import CLOCKS, DRIVE_KINDS, MODES

from .config import RunConfig, load_config
from .run.options import Options

if TYPE_CHECKING:
    from .run.common import RunOutcome
    from .telemetry import RunRecorder


class UsageError(InputError):
    """A user error detected outside the config loader (one line, exit 2)."""


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="run configuration (TOML)")
    p.add_argument("--controller", choices=("apac", "pd"), default="apac")
    p.add_argument("--drive", choices=DRIVE_KINDS, default=None,
                   help="set every drive's kind for this run (overrides the config)")
    p.add_argument("--mode", choices=("auto", *MODES), default=None,
                   help="agent mode (default: the config's, usually auto)")
    p.add_argument("--duration", type=float, default=None, metavar="S")
    p.add_argument("--control-period", type=float, default=None, metavar="S",
                   help="override simulation.control_period_s")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def make_parser() -> argparse.ArgumentParser:
    """The argument parser of ``apac``."""
    ap = argparse.ArgumentParser(prog="apac", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the system and write metrics, telemetry and plots")
    _add_common(r)
    r.add_argument("--transport", choices=registry.names(), default="zenoh")
    r.add_argument("--clock", choices=CLOCKS, default="lockstep")
    r.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default runs/<robot>-<controller>-<transport>)")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--external", default=None, metavar="JOINT",
                   help="CAN, odrive / moteus drives: start no agent for JOINT and wait for an "
                        "outside controller on it (real-time clock)")
    _add_transport_args(r)
    c = sub.add_parser("compare", help="APAC against PD in process, plots on the same axes")
    _add_common(c)
    c.add_argument("--out", default=None, metavar="DIR")
    p = sub.add_parser("plant", help="start the plant simulator process")
    _add_common(p)
    p.add_argument("--clock", choices=CLOCKS, default="lockstep")
    p.add_argument("--out", default=None, metavar="DIR")
    p.add_argument("--transport", choices=registry.distributed_names(), default="zenoh")
    _add_transport_args(p)
    a = sub.add_parser("agent", help="start one joint agent process")
    _add_common(a)
    a.add_argument("--joint", required=True, help="joint name (URDF)")
    a.add_argument("--transport", choices=registry.distributed_names(), default="zenoh")
    a.add_argument("--resume", action="store_true",
                   help="restore the adaptive state from the joint's checkpoint and re-arm "
                        "its drive (clear-fault)")
    a.add_argument("--checkpoint-dir", default="checkpoints", metavar="DIR",
                   help="where <robot>-<joint>.ckpt is written (agent.checkpoint_interval_s)")
    _add_transport_args(a)
    return ap


def _add_transport_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on (tcp/127.0.0.1:PORT)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="Zenoh JSON5 config (router/client mode across hosts)")
    p.add_argument("--can-interface", default=None, metavar="I",
                   help="CAN: socketcan | virtual | zenoh_can (overrides transport.can.interface)")
    p.add_argument("--can-channel", default=None, metavar="C",
                   help="CAN channel, e.g. vcan0 (overrides transport.can.channel)")
    # CAN: run even if the bus-load check fails (transport.can.allow_overload for one run)
    p.add_argument("--can-allow-overload", action="store_true",
                   help="CAN: run although the bus load exceeds transport.can.utilisation_limit")


def options(args: argparse.Namespace) -> Options:
    """The typed options of a parsed command line (the only place that reads ``args``)."""
    get = vars(args).get
    out = get("out")
    return Options(
        config=Path(args.config), controller=args.controller, drive=args.drive, mode=args.mode,
        duration_s=args.duration, control_period_s=args.control_period,
        transport=get("transport") or "inproc", clock=get("clock") or "lockstep",
        out=Path(out) if out else None, plots=not get("no_plots", False),
        progress=not args.no_progress, listen=tuple(get("listen") or ()),
        connect=tuple(get("connect") or ()), zenoh_config=get("zenoh_config"),
        can_interface=get("can_interface"), can_channel=get("can_channel"),
        can_allow_overload=bool(get("can_allow_overload", False)), joint=get("joint"),
        external=get("external"),
        resume=bool(get("resume", False)),
        checkpoint_dir=Path(get("checkpoint_dir") or "checkpoints"))


def _load(opts: Options) -> RunConfig:
    return load_config(opts.config, duration_s=opts.duration_s, drive_kind=opts.drive,
                       mode=opts.mode, control_period_s=opts.control_period_s)


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def cmd_run(opts: Options) -> int:
    cfg = _load(opts)
    if opts.external is not None:
        from .run.supervisor import check_external

        opts = check_external(cfg, opts)
    out = opts.out or Path("runs") / f"{cfg.robot}-{opts.controller}-{opts.transport}"
    if not registry.get(opts.transport).distributed:
        if opts.clock != "lockstep":
            raise UsageError("--clock realtime: the in-process run has no wall clock; use "
                             "--transport zenoh or can")
        from .run.inproc import run_inproc

        outcome = run_inproc(cfg, opts.controller, out, progress=opts.progress, warn=_warn)
    else:
        from .run.supervisor import run_distributed

        outcome = run_distributed(cfg, opts, out, warn=_warn)
    if opts.plots:
        _plots(cfg, outcome, out)
    _print_summary(outcome.metrics, out)
    if outcome.metrics.get("error"):
        print(f"apac: error: {outcome.metrics['error']}", file=sys.stderr)
    return 0 if outcome.metrics.get("completed", True) else 1


def _plots(cfg: RunConfig, outcome: RunOutcome, out: Path) -> None:
    """errors.png, commands.png, and for a multi-joint robot the paper's Fig. 10-11 style
    plots (errors, armature voltages) and a stick figure of its motion."""
    from .plots import plot_cycle_latency, plot_run

    plot_run(outcome.recorder, outcome.metrics, out)
    if out is not None and (out / "cycle_latency_s.npy").exists():  # a bus run
        import numpy as np

        plot_cycle_latency(np.load(out / "cycle_latency_s.npy"), outcome.metrics, out)
    if len(cfg.joints) >= 3 and outcome.recorder.count > 0:
        from .build import build_model
        from .stick_figure import plot_biped_figures

        plot_biped_figures(outcome.recorder, build_model(cfg), out, outcome.metrics)


def _print_summary(m: dict, out: Path) -> None:
    rms = ", ".join(f"{j} {e:.4g}" for j, e in zip(m["joints"], m["rms_error_deg"]))
    rtf = m.get("real_time_factor")
    print(f"{m['robot']} {m['controller']} [{', '.join(m['modes'])}] over {m['transport']}/"
          f"{m['clock']}: {m['cycles']} cycles, rms error 2nd half [deg]: {rms}; "
          f"wall {m['wall_s']:.2f} s" + (f" ({rtf:.2f}x real time)" if rtf else ""))
    print(f"wrote {out}/metrics.json, telemetry.mcap, plots")


def cmd_compare(opts: Options) -> int:
    from .plots import plot_comparison
    from .run.inproc import run_inproc

    cfg = _load(opts)
    out = opts.out or Path("runs") / f"{cfg.robot}-compare"
    recs: dict[str, RunRecorder]
    summary: dict[str, Any]
    recs, summary = {}, {}
    for ctrl in ("apac", "pd"):
        o = run_inproc(cfg, ctrl, out / ctrl, progress=opts.progress, warn=_warn)
        recs[ctrl.upper()] = o.recorder
        summary[ctrl] = {k: o.metrics[k] for k in ("modes", "rms_error_deg", "max_error_deg",
                                                  "max_abs_command", "command_unit")}
        _print_summary(o.metrics, out / ctrl)
    ratio = [p / a if a > 0 else None for a, p in zip(summary["apac"]["rms_error_deg"],
                                                      summary["pd"]["rms_error_deg"])]
    summary["pd_over_apac_rms"] = ratio
    summary["joints"] = cfg.joint_names
    (out / "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
    units = "/".join(sorted(set(summary["apac"]["command_unit"])))
    plot_comparison(recs, cfg.robot, out, units)
    print("PD/APAC rms ratio per joint: " + ", ".join(
        f"{j} {r:.1f}x" for j, r in zip(cfg.joint_names, ratio) if r is not None))
    return 0


def cmd_plant(opts: Options) -> int:
    from .run.plant_process import plant_main

    return plant_main(_load(opts), opts)


def cmd_agent(opts: Options) -> int:
    from .run.agent_process import agent_main

    return agent_main(_load(opts), opts)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``apac`` console script: the exit code (0 ok, 1 a failed run, 2 bad
    input, 130 interrupted)."""
    args = make_parser().parse_args(argv)
    handler = {"run": cmd_run, "compare": cmd_compare, "plant": cmd_plant,
               "agent": cmd_agent}[args.command]
    try:
        return handler(options(args))
    except ApacError as exc:
        print(f"apac: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("apac: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
