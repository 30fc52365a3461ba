"""Distributed runs: the plant process, the joint-agent processes and their supervisor.

``apac run --transport zenoh|can`` is the supervisor: it spawns ``apac plant`` and one
``apac agent --joint NAME`` per joint, and stops every child it started (by PID) on Ctrl-C,
SIGTERM, or when any child dies; children also get ``PR_SET_PDEATHSIG`` so that a killed
supervisor leaves no orphans. The plant writes ``metrics.json`` and ``telemetry.mcap`` as the
run goes and closes them on every way out.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from joint_agent.agent import AgentRunError, run_agent
from joint_agent.checkpoint import checkpoint_path, read_checkpoint, write_checkpoint
from plant_sim.server import LoopOptions, PlantRunError, serve_plant, wait_ready

from .build import (
    build_agent_core,
    build_model,
    build_plant,
    realtime_bus_warnings,
    sampled_data_warnings,
)
from .config import ConfigError, RunConfig
from .metrics import build_metrics, latency_summary, write_metrics
from .runner import Progress, RunOutcome, fault_record, prepare_out_dir
from .telemetry import RunRecorder

READY_LINE = "APAC-PLANT-READY"


class ChildFailed(Exception):  # noqa: N818 - reads as what happened
    """A child process of the run failed: the message names it; ``code`` is the exit code."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


class _StopFlag:
    """Set by SIGINT / SIGTERM; polled by the loops."""

    def __init__(self):
        self.signum = None

    def __call__(self) -> bool:
        return self.signum is not None

    def install(self):
        def handler(signum, _frame):
            self.signum = signum

        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, handler)
        return self


def _loop_options(cfg: RunConfig, clock: str) -> LoopOptions:
    t = cfg.transport
    return LoopOptions(clock=clock, start_timeout_s=t["start_timeout_s"],
                       cycle_timeout_s=t["cycle_timeout_s"],
                       realtime_deadline_fraction=t["realtime_deadline_fraction"],
                       realtime_pause_s=t["realtime_pause_s"],
                       on_missing=t["on_missing"],
                       agent_timeout_s=t["faults"]["agent_timeout_s"],
                       fault_policy=t["faults"]["policy"])


def _zenoh_kwargs(cfg: RunConfig, args) -> dict:
    return {"listen": args.listen, "connect": args.connect, "config_file": args.zenoh_config,
            "low_latency": cfg.transport["zenoh"]["low_latency"]}


class PortError(RuntimeError):
    """The bus port could not be opened (one line)."""


def _open_port(what: str, factory):
    try:
        return factory()
    except ConfigError:  # CAN: overloaded bus, bad interface/channel: a user error (exit 2)
        raise
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError, can.CanError, OSError ...
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise PortError(f"{what}: cannot open the bus: {first} (endpoint unreachable, "
                        "wrong credentials, or the ACL refuses this user?)") from None


def make_plant_port(cfg: RunConfig, args, capabilities):
    """The plant's bus port for ``args.transport`` (wrapped by the loss/delay injection of
    ``[transport.faults]`` when it is on)."""
    if args.transport == "can":
        from bus.can_transport import CanPlantPort

        port = _open_port("plant", lambda: CanPlantPort(cfg, args, capabilities))
    else:
        from bus.zenoh_transport import ZenohPlantPort

        port = _open_port("plant", lambda: ZenohPlantPort(cfg.robot, cfg.joint_names,
                                                          capabilities, **_zenoh_kwargs(cfg, args)))
    f = cfg.transport["faults"]
    if f["drop_state"] or f["drop_command"] or f["delay_s"] or f["jitter_s"]:
        from bus.fault_injection import FaultInjectingPlantPort

        port = FaultInjectingPlantPort(port, f["drop_state"], f["drop_command"], f["delay_s"],
                                       f["jitter_s"], f["seed"])
    return port


def make_agent_port(cfg: RunConfig, args, joint):
    """Joint ``joint``'s bus port for ``args.transport``."""
    if args.transport == "can":
        from bus.can_transport import CanAgentPort

        return _open_port(f"agent {joint.name}", lambda: CanAgentPort(cfg, args, joint))
    from bus.zenoh_transport import ZenohAgentPort

    return _open_port(f"agent {joint.name}", lambda: ZenohAgentPort(
        cfg.robot, joint.name, **_zenoh_kwargs(cfg, args)))


# -- the plant process ---------------------------------------------------------------------
def plant_main(cfg: RunConfig, args) -> int:
    """``apac plant``: serve the plant until the run ends; writes metrics and telemetry."""
    stop = _StopFlag().install()
    out = prepare_out_dir(args.out or Path("runs") / f"{cfg.robot}-plant-{args.transport}")
    model = build_model(cfg)
    plant = build_plant(cfg, model)
    caps = [d.capabilities.to_dict() for d in plant.drives]
    port = make_plant_port(cfg, args, caps)
    print(f"{READY_LINE} {getattr(port, 'endpoint', '')}", flush=True)
    opts = _loop_options(cfg, args.clock)
    recorder = None
    stats = None
    modes = [j.drive.kind for j in cfg.joints]
    faults: list = []
    error = None
    t0 = time.perf_counter()
    try:
        modes = wait_ready(port, cfg.joint_names, opts.start_timeout_s)
        for line in sampled_data_warnings(cfg, model, modes):
            print(line, file=sys.stderr)
        if opts.clock == "realtime":
            for line in realtime_bus_warnings(cfg, args.transport):
                print(line, file=sys.stderr)
        refs = [j.make_reference() for j in cfg.joints]
        recorder = RunRecorder(cfg.joint_names, refs, cfg.control_period_s, cfg.cycles,
                               out / "telemetry.mcap", cfg.telemetry_flush_cycles)
        t0 = time.perf_counter()
        def on_fault(k, p):
            rec = dict(fault_record(cfg.joints[k].name, p), wall_clock=time.time())
            faults.append(rec)
            print(f"apac plant: fault: joint {rec['joint']} watchdog latched at t = "
                  f"{rec['t_s']:.4f} s (cycle {rec['cycle']}); policy {opts.fault_policy}",
                  file=sys.stderr, flush=True)

        bar = Progress(cfg.cycles, f"{cfg.robot} {args.controller} {args.transport}",
                       enabled=not args.no_progress)
        try:
            stats = serve_plant(plant, port, recorder, cfg.joint_names, modes, cfg.cycles,
                                opts, on_fault=on_fault, should_stop=stop, progress=bar)
        finally:
            bar.close()
    except PlantRunError as exc:
        error = str(exc)
        stats = getattr(exc, "stats", None)
    finally:
        wall = time.perf_counter() - t0
        with contextlib.suppress(Exception):
            port.send_control("stop", error or "run complete")
        if recorder is not None:
            recorder.close()
        port.close()
    if recorder is None:
        print(f"apac plant: error: {error}", file=sys.stderr)
        return 1
    extra = {"completed": (recorder.count == cfg.cycles and error is None
                           and not (stats and stats.stopped_by_policy)),
             "error": error, "stopped_by_signal": stop.signum}
    if stats is not None:
        np.save(out / "cycle_latency_s.npy", np.asarray(stats.latencies_s))  # per cycle
        stats.dropped.update(getattr(port, "dropped", {}))  # what the port itself dropped
        extra.update({"cycle_latency_us": latency_summary(stats.latencies_s),
                      "deadline_misses": stats.deadline_misses,
                      "overruns": len(stats.overruns),
                      "worst_overrun_s": max((o["late_s"] for o in stats.overruns),
                                             default=0.0),
                      "realtime_deadline_us": (1e6 * opts.realtime_deadline_fraction
                                               * cfg.control_period_s
                                               if opts.clock == "realtime" else None),
                      "paused_cycles": len(stats.pauses),
                      "worst_pause_s": max((p["held_up_s"] for p in stats.pauses),
                                           default=0.0),
                      "late_commands": stats.late_commands,
                      "dropped_messages": stats.dropped_messages,
                      "dropped_by_reason": dict(stats.dropped),
                      "absences": stats.absences, "readmissions": stats.readmissions,
                      "fault_clears": stats.fault_clears,
                      "stopped_by_policy": stats.stopped_by_policy,
                      "fault_policy": opts.fault_policy})
        window = opts.realtime_deadline_fraction * cfg.control_period_s
        if opts.clock == "realtime" and (extra["cycle_latency_us"]["p50"] or 0.0) >= \
                0.999e6 * window:
            print(f"warning: realtime: half the cycles or more used their whole deadline "
                  f"window ({1e3 * window:.3g} ms): the bus could not serve Tc = "
                  f"{1e3 * cfg.control_period_s:.3g} ms ({stats.deadline_misses} deadline "
                  f"misses in {len(stats.latencies_s)} cycles)", file=sys.stderr)
    extra.update(getattr(port, "metrics_extra", lambda: {})())  # e.g. CAN bus load
    metrics = build_metrics(cfg, recorder, controller=args.controller, modes=modes,
                            transport=args.transport, clock=args.clock, wall_s=wall,
                            faults=faults, extra=extra)
    write_metrics(out / "metrics.json", metrics)
    if error:
        print(f"apac plant: error: {error}", file=sys.stderr)
        return 1
    return 130 if stop.signum else 0


# -- the agent process ---------------------------------------------------------------------
def agent_main(cfg: RunConfig, args) -> int:
    """``apac agent --joint NAME``: joint NAME's controller, until the plant stops."""
    stop = _StopFlag().install()
    joint = next((j for j in cfg.joints if j.name == args.joint), None)
    if joint is None:
        raise ConfigError(f"--joint = {args.joint!r}: no such joint; joints: "
                          f"{', '.join(cfg.joint_names)}")
    port = make_agent_port(cfg, args, joint)
    try:
        caps = port.query_capabilities(cfg.transport["start_timeout_s"])
        if caps is None:
            print(f"apac agent {joint.name}: error: its drive's info was not answered within "
                  f"{cfg.transport['start_timeout_s']:g} s", file=sys.stderr)
            return 1
        core = build_agent_core(cfg, joint, args.controller, caps)  # ModeError: exit 2
        ckpt = checkpoint_path(args.checkpoint_dir, cfg.robot, joint.name)
        if args.resume:
            record = read_checkpoint(ckpt, cfg.robot, joint.name)  # CheckpointError: exit 2
            core.controller.restore_state(record["controller"])
            core.request_rejoin(joint.rejoin_s)
            restored = core.controller.export_state()
            ckpt.with_name(ckpt.name + ".restored").write_bytes(msgpack.packb(restored))
            print(f"apac agent {joint.name}: resumed from {ckpt} (cycle {record['cycle']})",
                  file=sys.stderr)
        on_cycle = None
        every = int(round(joint.checkpoint_interval_s / cfg.control_period_s))
        if every > 0:
            def on_cycle(cycle, core=core):
                if cycle % every == 0:
                    write_checkpoint(ckpt, cfg.robot, joint.name, cycle,
                                     cycle * cfg.control_period_s, core.controller.export_state())
        try:
            stats = run_agent(core, port, core.mode, os.getpid(),
                              cfg.transport["start_timeout_s"], cfg.transport["cycle_timeout_s"]
                              + 20.0, on_cycle=on_cycle, should_stop=stop,
                              on_started=port.clear_fault if args.resume else None)
        except AgentRunError as exc:
            print(f"apac agent: error: {exc}", file=sys.stderr)
            return 1
    finally:
        port.close()
    if stats.dropped:
        print(f"apac agent {joint.name}: dropped {dict(stats.dropped)}", file=sys.stderr)
    return 130 if stop.signum else 0


# -- the supervisor ------------------------------------------------------------------------
def _die_with_parent():  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _common_argv(args) -> list[str]:
    argv = ["--controller", args.controller]
    for flag, value in (("--drive", args.drive), ("--mode", args.mode),
                        ("--duration", args.duration), ("--control-period", args.control_period),
                        ("--zenoh-config", args.zenoh_config),
                        ("--can-interface", getattr(args, "can_interface", None)),
                        ("--can-channel", getattr(args, "can_channel", None))):
        if value is not None:
            argv += [flag, str(value)]
    if getattr(args, "can_allow_overload", False):  # CAN: the bus-load override, to the plant
        argv.append("--can-allow-overload")
    return argv


class Supervisor:
    """Starts, watches and stops the children of one distributed run (by PID)."""

    def __init__(self):
        self.children: dict[str, subprocess.Popen] = {}

    def spawn(self, name: str, argv, cpus=None, **kw) -> subprocess.Popen:
        def pre():
            _die_with_parent()
            if cpus:
                os.sched_setaffinity(0, cpus)

        p = subprocess.Popen(argv, preexec_fn=pre, **kw)  # noqa: PLW1509
        self.children[name] = p
        return p

    def stop_all(self, grace_s: float = 5.0) -> None:
        """SIGINT the plant (it closes its files), SIGTERM the agents, SIGKILL what is left."""
        for name, p in self.children.items():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGINT if name == "plant" else signal.SIGTERM)
        deadline = time.monotonic() + grace_s
        for p in self.children.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(max(0.0, deadline - time.monotonic()))
        for p in self.children.values():
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
                p.wait()

    def pids(self) -> dict:
        return {n: p.pid for n, p in self.children.items()}


def _cpu_split(pin: bool, n_agents: int):
    """``transport.pin_cpus``: the plant on the first CPU, agent k on CPU ``k mod ncpu`` (so
    the first agent shares the plant's CPU). Measured on this 2-vCPU machine, 1 kHz real time,
    five 10 s runs each: 0.53-0.94 % deadline misses, against 0.78-1.85 % with every agent on
    the second CPU and the plant alone on the first, and 1.5 % unpinned (a wake-up across
    vCPUs costs more than sharing one). Returns the plant's CPU set and one per agent."""
    cpus = sorted(os.sched_getaffinity(0))
    if not pin or len(cpus) < 2:
        return None, [None] * n_agents
    return {cpus[0]}, [{cpus[k % len(cpus)]} for k in range(n_agents)]


def _read_ready_line(proc: subprocess.Popen, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    buf = b""
    fd = proc.stdout.fileno()
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.1)
        if r:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
            if b"\n" in buf:
                line, _, rest = buf.partition(b"\n")
                if line.startswith(READY_LINE.encode()):
                    if rest:
                        sys.stdout.write(rest.decode(errors="replace"))
                    return line.decode()
                sys.stdout.write(line.decode(errors="replace") + "\n")
                buf = rest
        elif proc.poll() is not None:
            break
    raise ChildFailed(f"plant (pid {proc.pid}) did not come up within {timeout_s:g} s"
                      + (f" (exit code {proc.returncode})" if proc.poll() is not None else ""))


def _pump(stream, sink):
    for line in iter(stream.readline, b""):
        sink.write(line.decode(errors="replace"))
        sink.flush()


def run_distributed(cfg: RunConfig, args, out, warn=print) -> RunOutcome:
    """``apac run --transport zenoh|can``: spawn and supervise the plant and the agents."""
    from bus.zenoh_session import endpoint, free_tcp_port

    # CAN: refuse a bad interface or an overloaded bus (ConfigError, exit 2) before anything
    # starts, and pick the zenoh_can endpoint every child gets (APAC_CAN_ZENOH_ENDPOINT)
    can_env = {}
    if args.transport == "can":
        from bus.can_transport import supervisor_env

        can_env = supervisor_env(cfg, args, warn)
    out = prepare_out_dir(out)
    (out / "metrics.json").unlink(missing_ok=True)
    listen = args.listen[0] if args.listen else endpoint(free_tcp_port())
    base = [sys.executable, "-m", "apac.cli"]
    common = _common_argv(args)
    sup = Supervisor()
    stop = _StopFlag().install()
    plant_cpus, agent_cpus = _cpu_split(cfg.transport["pin_cpus"], len(cfg.joints))
    env = dict(os.environ, PYTHONUNBUFFERED="1", **can_env)  # CAN: APAC_CAN_ZENOH_ENDPOINT
    t0 = time.perf_counter()
    failure: ChildFailed | None = None
    try:
        plant = sup.spawn("plant", base + ["plant", str(cfg.path), "--transport", args.transport,
                                           "--clock", args.clock, "--out", str(out),
                                           "--listen", listen] + common
                          + (["--no-progress"] if args.no_progress else []), cpus=plant_cpus,
                          stdout=subprocess.PIPE, env=env)
        _read_ready_line(plant, cfg.transport["start_timeout_s"])
        threading.Thread(target=_pump, args=(plant.stdout, sys.stdout), daemon=True).start()
        for j, cpus in zip(cfg.joints, agent_cpus):
            sup.spawn(f"agent {j.name}", base + ["agent", str(cfg.path), "--joint", j.name,
                                                 "--transport", args.transport,
                                                 "--connect", listen, "--checkpoint-dir",
                                                 str(out / "checkpoints")] + common, env=env,
                      cpus=cpus)
        (out / "processes.json").write_text(json.dumps(sup.pids()) + "\n")
        while True:
            if stop():
                raise KeyboardInterrupt
            rc_plant = plant.poll()
            for name, p in sup.children.items():
                if name != "plant" and p.poll() not in (None, 0) and rc_plant is None:
                    raise ChildFailed(f"{name} (pid {p.pid}) exited with code {p.returncode}; "
                                      "run stopped", 2 if p.returncode == 2 else 1)
            if rc_plant is not None:
                if rc_plant != 0:
                    raise ChildFailed(f"plant (pid {plant.pid}) exited with code {rc_plant}; "
                                      "run stopped", 2 if rc_plant == 2 else 1)
                deadline = time.monotonic() + 10.0
                for p in sup.children.values():
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        p.wait(max(0.0, deadline - time.monotonic()))
                break
            time.sleep(0.05)
    except ChildFailed as exc:
        failure = exc
    finally:
        sup.stop_all()
    wall = time.perf_counter() - t0
    if failure is not None:
        raise failure
    metrics = json.loads((out / "metrics.json").read_text())
    metrics["supervisor_wall_s"] = wall
    write_metrics(out / "metrics.json", metrics)
    recorder = RunRecorder.from_mcap(out / "telemetry.mcap", [j.make_reference()
                                                              for j in cfg.joints],
                                     cfg.control_period_s)
    return RunOutcome(metrics, recorder, out)
