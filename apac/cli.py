"""apac: decentralized adaptive joint control (APAC) of a simulated robot, one process per
joint agent, over Zenoh or CAN.

``apac run CONFIG``      run the system (in-process, or plant + one process per joint agent)
``apac compare CONFIG``  APAC against PD, in process, plots on the same axes
``apac plant CONFIG``    start the plant simulator process by hand
``apac agent CONFIG --joint NAME``  start one joint agent by hand
``apac campaign CAMPAIGN``  a robustness campaign: a grid of in-process runs, locally or on Dask
``apac recover FILE``    rewrite a killed run's telemetry (no footer) as a complete MCAP file
``apac ls``              list the runs on a Zenoh network (robots, joints, drives, agents)
``apac check-agent CONFIG --joint J -- COMMAND``  check an outside agent of joint J

Errors in the input end the program with one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import json
import os
import sys
import threading
from pathlib import Path
from typing import Any, NoReturn

from bus import registry
from contract.errors import EXIT_INTERRUPTED, ApacError
from contract.vocabulary import CLOCKS, DRIVE_KINDS, MODES
from plant_sim.drive import PROFILES

from . import api
from .api import UsageError as UsageError  # the CLI's own usage errors raise it too
from .api import default_out
from .api import resolve as _load
from .live import DEFAULT_LIVE_PORT
from .runtime.options import Options

DESCRIPTION = """\
Decentralized adaptive joint control of a simulated robot (APAC, Al-Shuka & Song, in torque,
current or voltage mode, against the paper's PD baseline): one process per joint agent, each
talking to an emulated motor drive of a Pinocchio plant over Zenoh or CAN, or everything in
one process. Each run writes metrics.json, telemetry.mcap and plots.

Bad input ends with one line on stderr and exit code 2; a failed run exits 1, an
interrupted one 130."""

EPILOG = """\
examples:
  apac run configs/two_link.toml                      the main job (plant + 2 agents, Zenoh)
  apac run configs/two_link.toml --transport inproc   one process, the reference
  apac compare configs/two_link.toml --drive current  APAC vs PD on the same axes
  apac ls --connect tcp/127.0.0.1:7447                what runs on a Zenoh network
'command --help' shows each command's options."""


class _Refused(argparse.Action):
    """An option a command does not take, refused with the reason (exit 2)."""

    def __init__(self, option_strings: list[str], dest: str, why: str = "",
                 **kw: Any) -> None:
        self.why = why
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kw)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        parser.error(f"{option_string}: {self.why}")


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the description's line breaks and states every option's default: appended as
    ``(default: X)`` unless the help text already says what the default is."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if ("default" not in text and action.default not in (None, False, argparse.SUPPRESS)
                and action.option_strings):
            text += " (default: %(default)s)"
        return text


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("apac-bus")
    except PackageNotFoundError:  # pragma: no cover - run from a source tree
        return "unknown"


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument("config", help="run configuration (TOML), e.g. configs/two_link.toml")
    p.add_argument("--drive", choices=DRIVE_KINDS, default=None,
                   help="set every drive's kind for this run (default: each joint's "
                        "drive.kind in the config)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated length of the run in s (default: the config's "
                        "simulation.duration_s)")
    p.add_argument("--drive-profile", choices=tuple(PROFILES), default=None,
                   help="every drive's profile of sensor and supply non-idealities (default: "
                        "each joint's drive.profile in the config; explicit drive keys still "
                        "apply)")
    p.add_argument("--control-period", type=float, default=None, metavar="S",
                   help="control period in s (default: the config's "
                        "simulation.control_period_s)")
    p.add_argument("--substeps", type=_substeps, default=None, metavar="N",
                   help="plant steps per control period, an integer or auto (the fewest the "
                        "drives need; default: the config's simulation.substeps, auto unless "
                        "it states one)")


def _add_controller(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", default="", metavar="NAME",
                   help="the joint agents' control law: an installed controller (apac, pd, "
                        "a plug-in's entry point in apac.controllers) or module:Class; "
                        "the config's [controller] plugin when set (default: apac)")


def _add_mode(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mode", choices=("auto", *MODES), default=None,
                   help="what the agents command (auto: the mode their drive is built for; "
                        "default: the config's agent.mode, usually auto)")


def _add_progress(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-progress", action="store_true",
                   help="hide the progress bar (by default one shows on stderr when a run "
                        "lasts more than 2 s)")


def _transport_help(names: tuple[str, ...]) -> str:
    return "; ".join(f"{n}: {registry.get(n).help}" for n in names)


def make_parser() -> argparse.ArgumentParser:
    """The argument parser of ``apac``."""
    ap = argparse.ArgumentParser(prog="apac", description=DESCRIPTION, epilog=EPILOG,
                                 formatter_class=_Formatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}",
                    help="print the version of apac-bus and exit")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def command(name: str, text: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=text, formatter_class=_Formatter)

    r = command("run", "run the system and write metrics, telemetry and plots")
    _add_config(r)
    _add_controller(r)
    _add_mode(r)
    r.add_argument("--transport", choices=registry.names(), default="zenoh",
                   help=_transport_help(registry.names()))
    r.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help="lockstep: a cycle is integrated when every command is in "
                        "(reproducible); realtime: cycles start on the wall clock")
    r.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: runs/<robot>-<controller>-<transport>, "
                        "plus the --drive, --mode, --clock, --duration and --control-period "
                        "given, e.g. runs/two_link-apac-zenoh-drive_voltage)")
    r.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    _add_log_time(r)
    _add_progress(r)
    r.add_argument("--external", action="append", default=None, metavar="JOINT",
                   help="start no agent for JOINT and wait for an outside one: over zenoh "
                        "(repeatable) the run prints its connection file "
                        "(docs/INTERFACES.md); over CAN with odrive / moteus drives, a vendor "
                        "client on the real-time clock (default: none)")
    r.add_argument("--live", nargs="?", type=_live_port, const=DEFAULT_LIVE_PORT, default=None,
                   metavar="PORT",
                   help="serve the run live to Foxglove (WebSocket on 127.0.0.1:PORT, "
                        f"PORT {DEFAULT_LIVE_PORT} if omitted, 0 any free port; K and "
                        "Lambda as live parameters; paced to real time; in process or "
                        "over zenoh (served by the plant process); needs the live extra) "
                        "(default: off)")
    r.add_argument("--params-from", default=None, metavar="FILE",
                   help="replay the live gain changes of a run (its metrics.json "
                        "param_changes) at the same cycles, in process or over zenoh "
                        "(default: none)")
    r.add_argument("--no-auth", action="store_true",
                   help="Zenoh: run without per-run credentials and access control (default: "
                        "authenticated; the run says so on stderr and in metrics.json)")
    _add_transport_args(r)
    c = command("compare", "APAC against PD in process, plots on the same axes")
    _add_config(c)
    c.add_argument("--controller", action=_Refused, why="compare runs both APAC and PD")
    _add_mode(c)
    c.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: runs/<robot>-compare, plus the --drive, "
                        "--mode, --duration and --control-period given)")
    _add_progress(c)
    p = command("plant", "start the plant simulator process (by hand, or by apac run)")
    _add_controller(p)
    _add_config(p)
    p.add_argument("--transport", choices=registry.distributed_names(), default="zenoh",
                   help=_transport_help(registry.distributed_names()))
    p.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help="lockstep | realtime (see apac run --help)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: runs/<robot>-plant-<transport>, plus the "
                        "--drive, --clock, --duration and --control-period given)")
    p.add_argument("--no-plots", action="store_true", help="write no PNG plots")
    _add_log_time(p)
    p.add_argument("--no-summary", action="store_true",
                   help="print no run summary at the end (apac run prints its own)")
    p.add_argument("--live", nargs="?", type=_live_port, const=DEFAULT_LIVE_PORT, default=None,
                   metavar="PORT",
                   help="serve the run live to Foxglove (see apac run --help) and forward "
                        "K / Lambda changes to the agents (start them with --live-params) "
                        "(default: off)")
    p.add_argument("--params-from", default=None, metavar="FILE",
                   help="send a run's logged gain changes to the agents (start them with "
                        "--live-params) (default: none)")
    _add_progress(p)
    _add_transport_args(p)
    a = command("agent", "start one joint agent process (by hand, or by apac run)")
    _add_config(a)
    _add_controller(a)
    _add_mode(a)
    a.add_argument("--joint", required=True, help="joint name (URDF)")
    a.add_argument("--transport", choices=registry.distributed_names(), default="zenoh",
                   help=_transport_help(registry.distributed_names()))
    a.add_argument("--resume", action="store_true",
                   help="restore the adaptive state from the joint's checkpoint and re-arm "
                        "its drive (clear-fault)")
    a.add_argument("--live-params", action="store_true",
                   help="apply the live K / Lambda changes the plant forwards (a plant with "
                        "--live or --params-from; apac run passes it) (default: off)")
    a.add_argument("--checkpoint-dir", default="checkpoints", metavar="DIR",
                   help="where <robot>-<joint>.ckpt is written (agent.checkpoint_interval_s)")
    _add_transport_args(a)
    ls = command("ls", "list the runs on a Zenoh network: robots, joints, drive kinds, "
                       "agents alive and their modes")
    ls.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                    help="Zenoh endpoint of a plant or router to ask, repeatable "
                         "(default: tcp/127.0.0.1:7447)")
    ls.add_argument("--zenoh-config", default=None, metavar="FILE",
                    help="Zenoh JSON5 config instead (e.g. configs/zenoh/client.json5; "
                         "default: none)")
    ls.add_argument("--timeout", type=float, default=2.0, metavar="S",
                    help="how long to wait for answers")
    ls.add_argument("--json", action="store_true", help="print JSON instead of a table")
    g = command("campaign", "a grid of in-process runs (robots x controllers x "
                                        "drives x profiles x seeds x perturbations)")
    g.add_argument("campaign", help="campaign file (TOML, see apac/campaign.py)")
    g.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default runs/campaign-<name>): runs.csv, summary.md, "
                        "boxplots.png")
    g.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="local worker processes (default: every CPU)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed cluster, e.g. tcp://HOST:8786 (default: "
                        "none, local processes)")
    g.add_argument("--no-plots", action="store_true", help="write no box plots")
    _add_progress(g)
    _add_check_agent(command("check-agent", "check an outside agent of one joint against "
                                            "the wire specification (docs/INTERFACES.md)"))
    t = command("tune", "design every joint's gains from the robot, its drives and the "
                        "control period, and print the config with them (one comment a value)")
    t.add_argument("config", help="run configuration (TOML): robot, actuators, drives, "
                                  "trajectories; its gains are replaced")
    t.add_argument("--write", default=None, metavar="FILE",
                   help="write the tuned config to FILE instead of printing it (default: "
                        "stdout)")
    t.add_argument("--drive-profile", choices=tuple(PROFILES), default=None,
                   help="design for this drive profile and write it into [drive] (default: "
                        "each joint's drive.profile in the config)")
    rc = command("recover", "rewrite a killed run's telemetry.mcap (no footer) "
                                        "as a complete MCAP file")
    rc.add_argument("mcap", help="the telemetry file")
    rc.add_argument("--out", default=None, metavar="FILE",
                    help="where to write (default: <file>.recovered.mcap)")
    return ap


def _add_check_agent(k: argparse.ArgumentParser) -> None:
    """``apac check-agent CONFIG --joint J -- COMMAND ...`` (apac/check_agent.py)."""
    k.add_argument("config", help="run configuration (TOML)")
    k.add_argument("--joint", required=True, help="the joint the agent drives")
    k.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help="lockstep | realtime (the deadline is checked in real time)")
    k.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated length of the run in s (default: the config's)")
    _add_controller(k)
    k.add_argument("--out", default=None, metavar="DIR",
                   help="the run's folder, with check.json (default: "
                        "runs/check-agent-<robot>-<joint>)")
    k.add_argument("--ready-timeout", type=float, default=20.0, metavar="S",
                   help="the run must start this long after the agent is launched")
    k.epilog = ("-- COMMAND ...: the agent, launched with $APAC_CONNECTION_FILE set to the "
                "joint's connection file; exit 0 only when every requirement is met")


def _add_transport_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to listen on, repeatable (tcp/127.0.0.1:PORT; "
                        "default: none, or a free loopback port for apac run's plant)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="Zenoh endpoint to connect to, repeatable (default: none)")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="Zenoh JSON5 config, router/client mode across hosts, e.g. "
                        "configs/zenoh/client.json5 (default: none, peers on loopback)")
    p.add_argument("--can-interface", default=None, metavar="I",
                   help="CAN: socketcan | virtual | zenoh_can (default: the config's "
                        "transport.can.interface)")
    p.add_argument("--can-channel", default=None, metavar="C",
                   help="CAN channel, e.g. vcan0 (default: the config's transport.can.channel)")
    # CAN: run even if the bus-load check fails (transport.can.allow_overload for one run)
    p.add_argument("--can-allow-overload", action="store_true",
                   help="CAN: run although the bus load exceeds transport.can.utilisation_limit")


def _add_log_time(p: argparse.ArgumentParser) -> None:
    from .telemetry import LOG_TIMES

    p.add_argument("--log-time", choices=LOG_TIMES, default=None,
                   help="the MCAP's log times: wall, the run's start on the wall clock plus "
                        "the simulated time (a viewer shows the run's date); sim, the "
                        "simulated time from 0 (default: [telemetry] log_time, wall)")


def _substeps(text: str) -> int | str:
    """``--substeps N``: ``auto`` or an integer (the loader checks its range)."""
    if text == "auto":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: must be auto or an integer") from None


def _live_port(text: str) -> int:
    """``--live PORT``: an integer in 0 .. 65535, 0 = any free port (printed at start;
    argparse turns the error into one line)."""
    try:
        port = int(text)
    except ValueError:
        port = -1
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a TCP port in 0 .. 65535")
    return port


def options(args: argparse.Namespace) -> Options:
    """The typed options of a parsed command line (the only place that reads ``args``)."""
    get = vars(args).get
    out = get("out")
    return Options(
        config=Path(args.config), controller=get("controller") or "",
        drive=args.drive, mode=get("mode"),
        duration_s=args.duration, control_period_s=args.control_period,
        drive_profile=get("drive_profile"), substeps=get("substeps"),
        transport=get("transport") or "inproc", clock=get("clock") or "lockstep",
        out=Path(out) if out else None, plots=not get("no_plots", False),
        progress=not get("no_progress", False), summary=not get("no_summary", False),
        listen=tuple(get("listen") or ()),
        connect=tuple(get("connect") or ()), zenoh_config=get("zenoh_config"),
        can_interface=get("can_interface"), can_channel=get("can_channel"),
        can_allow_overload=bool(get("can_allow_overload", False)), joint=get("joint"),
        external=tuple(get("external") or ()), live_port=get("live"),
        no_auth=bool(get("no_auth", False)),
        params_from=Path(str(get("params_from"))) if get("params_from") else None,
        resume=bool(get("resume", False)), live_params=bool(get("live_params", False)),
        checkpoint_dir=Path(get("checkpoint_dir") or "checkpoints"), log_time=get("log_time"))


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def cmd_run(opts: Options) -> int:
    result = api.run_with(_load(opts), opts, warn=_warn)
    _print_summary(result.metrics.raw, result.out)
    return _print_verdict(result.metrics.raw)


def _print_verdict(m: dict) -> int:
    """Print the run's outcome and reasons; return the exit code that follows it."""
    from .verdict import exit_code

    verdict = m.get("outcome", "aborted")
    reasons = m.get("reasons") or []
    print(f"outcome: {verdict}", file=sys.stderr if verdict != "ok" else sys.stdout)
    for line in reasons:
        print(f"  {line}", file=sys.stderr if verdict != "ok" else sys.stdout)
    return exit_code(verdict)


def _figure(x: float | None) -> str:
    """A figure of ``metrics.json`` (null: not known, e.g. no cycle ran)."""
    return "n/a" if x is None else f"{x:.4g}"


def _print_summary(m: dict, out: Path) -> None:
    units = m.get("error_unit") or ["deg"] * len(m["joints"])
    if all(u == "deg" for u in units):
        head = "[deg]"
        rms = ", ".join(f"{j} {_figure(e)}" for j, e in zip(m["joints"], m["rms_error_deg"]))
    else:  # a prismatic joint: each error in its joint's unit
        head = "[deg | m]"
        rms = ", ".join(f"{j} {_figure(e)} {u}"
                        for j, e, u in zip(m["joints"], m["rms_error"], units))
    rtf = m.get("real_time_factor")
    print(f"{m['robot']} {m['controller']} [{', '.join(m['modes'])}] over {m['transport']}/"
          f"{m['clock']}: {m['cycles']} cycles, rms error 2nd half {head}: {rms}; "
          f"wall {m['wall_s']:.2f} s" + (f" ({rtf:.2f}x real time)" if rtf else ""))
    print(_wrote_line(out))


def _wrote_line(out: Path) -> str:
    """What the run wrote into ``out``, by name (only what is there: ``--no-plots``, a
    failed plot or a run that left no telemetry say so)."""
    files = [n for n in ("metrics.json", "telemetry.mcap") if (out / n).exists()]
    pngs = sorted(out.glob("*.png"))
    written = files + ([f"plots ({len(pngs)} PNG)"] if pngs else [])
    if not written:
        return f"wrote nothing into {out}"
    return f"wrote {out}/{', '.join(written)}" + ("" if pngs else " (no plots)")


def cmd_compare(opts: Options) -> int:
    cfg = api.Config(opts.config, {}, opts, _load(opts))
    c = api.compare(cfg, warn=_warn, on_run=lambda r: _print_summary(r.metrics.raw, r.out))
    print("PD/APAC rms ratio per joint: " + ", ".join(
        f"{j} {r:.1f}x" for j, r in zip(cfg.joint_names, c.ratio) if r is not None))
    return 0


def cmd_plant(opts: Options) -> int:
    from .runtime.plant_process import plant_main

    cfg = _load(opts)
    opts = opts.replace(controller=opts.controller or "unknown")  # by hand: the agents' law
    out = opts.out or default_out(cfg.robot, opts, "plant", opts.transport)
    rc = plant_main(cfg, opts.replace(out=out))
    if (opts.plots or opts.summary) and (out / "metrics.json").exists() \
            and (out / "telemetry.mcap").exists():
        from .runtime.outcome import RunOutcome
        from .telemetry import RunRecorder

        metrics = json.loads((out / "metrics.json").read_text())
        recorder = RunRecorder.from_mcap(out / "telemetry.mcap",
                                         [j.make_reference() for j in cfg.joints],
                                         cfg.control_period_s)
        if opts.plots and recorder.count > 0:
            api.write_plots(cfg, RunOutcome(metrics, recorder, out), out)
        if opts.summary:
            _print_summary(metrics, out)
    return rc


def cmd_agent(opts: Options) -> int:
    from .runtime.agent_process import agent_main

    cfg = _load(opts)
    return agent_main(cfg, opts.replace(controller=cfg.controller))


def cmd_campaign(args: argparse.Namespace) -> int:
    c = api.campaign(args.campaign, out=args.out, jobs=args.jobs, scheduler=args.scheduler,
                     plots=not args.no_plots, progress=not args.no_progress)
    print(f"campaign {c.name}: {len(c.rows)} runs ({c.not_ok} not ok); wrote {c.out}/runs.csv, "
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


def cmd_ls(args: argparse.Namespace) -> int:
    """``apac ls``: the runs on a Zenoh network, as a table (or JSON)."""
    from bus.errors import BusError
    from bus.zenoh.session import open_session
    from bus.zenoh.survey import survey

    connect = args.connect or ([] if args.zenoh_config else ["tcp/127.0.0.1:7447"])
    try:
        session = open_session(connect=connect or None, config_file=args.zenoh_config)
    except ApacError:
        raise
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError: one line
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise BusError(f"apac ls: cannot open the Zenoh session ({', '.join(connect)}): "
                       f"{first}") from None
    try:
        found = survey(session, args.timeout)
    finally:
        session.close()
    if args.json:
        print(json.dumps([r.as_dict() for r in found], indent=2))
        return 0
    if not found:
        print(f"no run answered within {args.timeout:g} s ({', '.join(connect) or 'config'})")
        return 0
    for r in found:
        i = r.run
        print(f"robot {i.robot}: plant pid {i.pid}, {i.cycles} cycles of "
              f"{1e3 * i.control_period_s:g} ms ({i.duration_s:g} s), {i.clock}")
        print(f"  {'joint':<16} {'drive':<8} {'unit':<5} agent")
        for j in r.joints:
            kind = j.drive.kind if j.drive else "?"
            unit = j.drive.command_unit if j.drive else "?"
            agent = f"alive, mode {j.agent_mode}" if j.agent_mode else "-"
            print(f"  {j.name:<16} {kind:<8} {unit:<5} {agent}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``apac`` console script: the exit code (0 ok, 1 a failed run, 2 bad
    input, 130 interrupted)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    agent = None  # apac check-agent ... -- COMMAND: the agent's command, as given
    if argv[:1] == ["check-agent"] and "--" in argv:
        cut = argv.index("--")
        argv, agent = argv[:cut], argv[cut + 1:]
    args = make_parser().parse_args(argv)
    if args.command == "check-agent":
        args.agent_command = agent or []
    try:
        if args.command == "ls":
            return cmd_ls(args)
        if args.command == "campaign":  # its own arguments, no run Options
            return cmd_campaign(args)
        if args.command == "check-agent":
            from .check_agent import main as check_agent_main

            return check_agent_main(args)
        if args.command == "tune":  # its own arguments, no run Options
            from .tune import run as cmd_tune

            return cmd_tune(args.config, args.write, args.drive_profile)
        if args.command == "recover":
            return cmd_recover(Path(args.mcap), Path(args.out) if args.out else None)
        handler = {"run": cmd_run, "compare": cmd_compare, "plant": cmd_plant,
                   "agent": cmd_agent}[args.command]
        return handler(options(args))
    except ApacError as exc:
        print(f"apac: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("apac: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def exit_now(code: int) -> NoReturn:
    """End this process with ``code`` once its work is done: the ``atexit`` handlers run (the
    output folder's lock, a plant's credentials), the threads that are not daemons are
    joined and stdout / stderr flushed, then the process exits without the interpreter's
    teardown. Every file of a run is closed before (the telemetry, the metrics, the PNGs)
    and every child reaped; the teardown (freeing each module's objects: numba's, Zenoh's,
    Pinocchio's) took 1.5-2.5 s of a plant's exit on 2 busy cores, time the user waited
    for the verdict."""
    try:
        me = threading.current_thread()
        for t in threading.enumerate():
            if t is not me and not t.daemon:
                t.join()
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):  # a closed pipe: nothing more to say
                stream.flush()
        os._exit(code)


FAST_EXIT = ("run", "plant", "agent")
"""The commands that end with :func:`exit_now` (a run's processes); the others (a campaign's
pools, ``ls``, ``tune``) end the usual way."""


def entry() -> NoReturn:
    """The ``apac`` command (its console script, and ``python -m apac.cli``): :func:`main`,
    then :func:`exit_now` for :data:`FAST_EXIT` (an exception that escapes :func:`main`
    ends the usual way). Its ``apac run`` forks the run's children
    (``apac.runtime.forked``)."""
    from .runtime import forked

    forked.enabled = True
    code = main()
    if sys.argv[1:2] and sys.argv[1] in FAST_EXIT:
        exit_now(code)
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    entry()
