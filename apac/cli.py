"""The ``apac`` command.

``apac run CONFIG``      run the system (in-process, or plant + one process per joint agent)
``apac compare CONFIG``  APAC against PD, in process, plots on the same axes
``apac plant CONFIG``    start the plant simulator process by hand
``apac agent CONFIG --joint NAME``  start one joint agent by hand
``apac campaign CAMPAIGN``  a robustness campaign: a grid of in-process runs, locally or on Dask
``apac recover FILE``    rewrite a killed run's telemetry (no footer) as a complete MCAP file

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
from plant_sim.drive import PROFILES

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
    p.add_argument("--drive-profile", choices=tuple(PROFILES), default=None,
                   help="every drive's profile of non-idealities (overrides [drive] profile; "
                        "explicit drive keys still apply)")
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
    g = sub.add_parser("campaign", help="a grid of in-process runs (robots x controllers x "
                                        "drives x profiles x seeds x perturbations)")
    g.add_argument("campaign", help="campaign file (TOML, see apac/campaign.py)")
    g.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default runs/campaign-<name>): runs.csv, summary.md, "
                        "boxplots.png")
    g.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="local worker processes (default: every CPU)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed cluster, e.g. tcp://HOST:8786")
    g.add_argument("--no-plots", action="store_true")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")
    rc = sub.add_parser("recover", help="rewrite a killed run's telemetry.mcap (no footer) "
                                        "as a complete MCAP file")
    rc.add_argument("mcap", help="the telemetry file")
    rc.add_argument("--out", default=None, metavar="FILE",
                    help="where to write (default: <file>.recovered.mcap)")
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
        drive_profile=get("drive_profile"),
        transport=get("transport") or "inproc", clock=get("clock") or "lockstep",
        out=Path(out) if out else None, plots=not get("no_plots", False),
        progress=not args.no_progress, listen=tuple(get("listen") or ()),
        connect=tuple(get("connect") or ()), zenoh_config=get("zenoh_config"),
        can_interface=get("can_interface"), can_channel=get("can_channel"),
        can_allow_overload=bool(get("can_allow_overload", False)), joint=get("joint"),
        resume=bool(get("resume", False)),
        checkpoint_dir=Path(get("checkpoint_dir") or "checkpoints"))


def _load(opts: Options) -> RunConfig:
    return load_config(opts.config, duration_s=opts.duration_s, drive_kind=opts.drive,
                       mode=opts.mode, control_period_s=opts.control_period_s,
                       drive_profile=opts.drive_profile)


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def cmd_run(opts: Options) -> int:
    cfg = _load(opts)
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
        try:
            _plots(cfg, outcome, out)
        except OSError as exc:  # e.g. the disk filled during the run
            print(f"apac: warning: plots not written into {out}: {exc.strerror or exc}",
                  file=sys.stderr)
    _print_summary(outcome.metrics, out)
    return _print_verdict(outcome.metrics)


def _print_verdict(m: dict) -> int:
    """Print the run's outcome and reasons; return the exit code that follows it."""
    from .verdict import exit_code

    verdict = m.get("outcome", "aborted")
    reasons = m.get("reasons") or []
    print(f"outcome: {verdict}", file=sys.stderr if verdict != "ok" else sys.stdout)
    for line in reasons:
        print(f"  {line}", file=sys.stderr if verdict != "ok" else sys.stdout)
    return exit_code(verdict)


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


def cmd_campaign(args: argparse.Namespace) -> int:
    from .campaign import load_campaign, run_campaign, write_reports

    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs = {args.jobs}: must be an integer >= 1")
    campaign = load_campaign(args.campaign)
    out = Path(args.out) if args.out else Path("runs") / f"campaign-{campaign.name}"
    rows = run_campaign(campaign, out, jobs=args.jobs, scheduler=args.scheduler,
                        progress=not args.no_progress)
    write_reports(rows, out, plots=not args.no_plots)
    bad = sum(r["outcome"] != "ok" for r in rows)
    print(f"campaign {campaign.name}: {len(rows)} runs ({bad} not ok); wrote {out}/runs.csv, "
          "summary.md" + ("" if args.no_plots else ", boxplots.png"))
    return 0


def cmd_recover(src: Path, dst: Path | None) -> int:
    """``apac recover``: what is readable of ``src``, as a complete MCAP file."""
    from .telemetry import recover_mcap

    if not src.is_file():
        print(f"apac: error: recover: {str(src)!r}: file not found", file=sys.stderr)
        return 2
    dst = dst or src.with_suffix(".recovered.mcap")
    n = recover_mcap(src, dst)
    print(f"recovered {n} cycles of {src} into {dst}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``apac`` console script: the exit code (0 ok, 1 a failed run, 2 bad
    input, 130 interrupted)."""
    args = make_parser().parse_args(argv)
    if args.command == "recover":
        return cmd_recover(Path(args.mcap), Path(args.out) if args.out else None)
    handler = {"run": cmd_run, "compare": cmd_compare, "plant": cmd_plant,
               "agent": cmd_agent}.get(args.command)
    try:
        if handler is None:  # campaign: its own arguments, no run Options
            return cmd_campaign(args)
        return handler(options(args))
    except ApacError as exc:
        print(f"apac: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("apac: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
