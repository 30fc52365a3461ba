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

from joint_agent.checkpoint import CheckpointError
from joint_agent.law import ControllerError
from joint_agent.modes import ModeError
from plant_sim.drive import DriveError
from plant_sim.model import ModelError
from plant_sim.simulator import SimulatorError

from .config import ConfigError, load_config

TRANSPORTS = ("inproc", "zenoh", "can")
CLOCKS = ("lockstep", "realtime")
USER_ERRORS = (ConfigError, ModeError, ControllerError, DriveError, ModelError, SimulatorError,
               CheckpointError)


class UsageError(Exception):
    """A user error detected outside the config loader (one line)."""


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="run configuration (TOML)")
    p.add_argument("--controller", choices=("apac", "pd"), default="apac")
    p.add_argument("--drive", choices=("torque", "current", "voltage"), default=None,
                   help="set every drive's kind for this run (overrides the config)")
    p.add_argument("--mode", choices=("auto", "torque", "current", "voltage"), default=None,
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
    r.add_argument("--transport", choices=TRANSPORTS, default="zenoh")
    r.add_argument("--clock", choices=CLOCKS, default="lockstep")
    r.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default runs/<robot>-<controller>-<transport>)")
    r.add_argument("--no-plots", action="store_true")
    _add_transport_args(r)
    c = sub.add_parser("compare", help="APAC against PD in process, plots on the same axes")
    _add_common(c)
    c.add_argument("--out", default=None, metavar="DIR")
    p = sub.add_parser("plant", help="start the plant simulator process")
    _add_common(p)
    p.add_argument("--clock", choices=CLOCKS, default="lockstep")
    p.add_argument("--out", default=None, metavar="DIR")
    p.add_argument("--transport", choices=("zenoh", "can"), default="zenoh")
    _add_transport_args(p)
    a = sub.add_parser("agent", help="start one joint agent process")
    _add_common(a)
    a.add_argument("--joint", required=True, help="joint name (URDF)")
    a.add_argument("--transport", choices=("zenoh", "can"), default="zenoh")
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


def _load(args):
    return load_config(args.config, duration_s=args.duration, drive_kind=args.drive,
                       mode=args.mode, control_period_s=args.control_period)


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def cmd_run(args) -> int:
    cfg = _load(args)
    out = Path(args.out) if args.out else Path("runs") / (
        f"{cfg.robot}-{args.controller}-{args.transport}")
    if args.transport == "inproc":
        if args.clock != "lockstep":
            raise UsageError("--clock realtime: the in-process run has no wall clock; use "
                             "--transport zenoh or can")
        from .runner import run_inproc

        outcome = run_inproc(cfg, args.controller, out, progress=not args.no_progress,
                             warn=_warn)
    else:
        from .distributed import run_distributed

        outcome = run_distributed(cfg, args, out, warn=_warn)
    if not args.no_plots:
        _plots(cfg, outcome, out)
    _print_summary(outcome.metrics, out)
    return 0 if outcome.metrics.get("completed", True) else 1


def _plots(cfg, outcome, out: Path) -> None:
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


def cmd_compare(args) -> int:
    from .plots import plot_comparison
    from .runner import run_inproc

    cfg = _load(args)
    out = Path(args.out) if args.out else Path("runs") / f"{cfg.robot}-compare"
    recs, summary = {}, {}
    for ctrl in ("apac", "pd"):
        o = run_inproc(cfg, ctrl, out / ctrl, progress=not args.no_progress, warn=_warn)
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


def cmd_plant(args) -> int:
    from .distributed import plant_main

    return plant_main(_load(args), args)


def cmd_agent(args) -> int:
    from .distributed import agent_main

    return agent_main(_load(args), args)


def main(argv=None) -> int:
    """Entry point of the ``apac`` console script."""
    args = make_parser().parse_args(argv)
    handler = {"run": cmd_run, "compare": cmd_compare, "plant": cmd_plant,
               "agent": cmd_agent}[args.command]
    try:
        return handler(args)
    except (*USER_ERRORS, UsageError) as exc:
        print(f"apac: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("apac: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a child of a distributed run failed (message names it)
        from .distributed import ChildFailed, PortError

        if isinstance(exc, ChildFailed):
            print(f"apac: error: {exc}", file=sys.stderr)
            return exc.code
        if isinstance(exc, PortError):
            print(f"apac: error: {exc}", file=sys.stderr)
            return 1
        raise


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
