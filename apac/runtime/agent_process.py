"""``apac agent --joint NAME``: one joint agent process of a distributed run.

It opens the joint's port of the chosen transport, asks its drive what it can do, selects its
mode (or refuses one the drive cannot serve, exit 2, before t = 0), optionally restores a
checkpoint and re-arms its drive, and runs the joint's law until the plant says stop.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import sys
import threading
from collections import Counter
from pathlib import Path
from typing import Any, cast

import msgpack

from bus import registry
from bus.errors import BusConfigError
from contract.errors import EXIT_FAILED, EXIT_INTERRUPTED
from contract.ports import AgentPort
from joint_agent.agent import AgentRunError, AgentStats, run_agent
from joint_agent.checkpoint import checkpoint_path, read_checkpoint, write_checkpoint
from joint_agent.core import JointAgentCore
from joint_agent.live import LiveGains

from ..build import build_agent_core
from ..config import ConfigError, RunConfig
from .host import StopFlag, cpu_wake_latency, frozen_heap
from .options import Options
from .output import LOCK_ENV


def _check_run(cfg: RunConfig, port: AgentPort) -> None:
    """Refuse to join a plant that runs another number of cycles or another period (the
    Zenoh plant answers its run on ``apac/<robot>/run``; a port that is not told it, None,
    is not checked)."""
    info = port.query_run_info()
    if info is None:
        return
    if info.cycles != cfg.cycles or info.control_period_s != cfg.control_period_s:
        raise ConfigError(
            f"--duration = {cfg.duration_s:g} s, --control-period = "
            f"{1e3 * cfg.control_period_s:g} ms ({cfg.cycles} cycles): the plant of robot "
            f"{cfg.robot!r} (pid {info.pid}) runs {info.duration_s:g} s of "
            f"{1e3 * info.control_period_s:g} ms ({info.cycles} cycles); give the agent the "
            f"plant's --duration and --control-period")


def _live_gains(core: JointAgentCore, port: AgentPort) -> LiveGains:
    """``--live-params``: the core behind the live gain changes the plant forwards on this
    joint's ``param`` key (``joint_agent.live.LiveGains``; subscribed before the first ready)."""
    if not port.forwards_params:
        raise BusConfigError("--live-params: live gain changes need --transport zenoh")
    live = LiveGains(core, log=lambda line: print(line, file=sys.stderr, flush=True))
    port.on_param(live.push)
    return live  # it stands in for the core (delegates the rest)


def _write_stats(joint: str, stats: AgentStats, port: Any = None) -> None:
    """Under ``apac run`` (the run folder in ``$APAC_OUT_LOCKED``): write
    ``agent-<joint>.json`` there, with the agent's counts (``port_dropped``: what its port
    dropped, e.g. a CAN port's forged SYNCs) and its own work per cycle (us, measured in this
    process: benchmarks/lockstep_latency.py prints it)."""
    folder = os.environ.get(LOCK_ENV)
    if not folder:
        return
    record = {"joint": joint, "commands": stats.commands, "dropped": dict(stats.dropped),
              "port_dropped": dict(getattr(port, "dropped", None) or {}),
              "last_cycle": stats.last_cycle, "reannounced": stats.reannounced,
              "work": stats.work_summary()}
    with contextlib.suppress(OSError):
        (Path(folder) / f"agent-{joint}.json").write_text(json.dumps(record) + "\n")


def _load_kernel_beside(controller: str) -> None:
    """APAC's compiled step (``joint_agent.kernel``: numba's import and the kernel from its
    cache, about 0.8 s) loads in a thread while the port opens and waits for the plant's
    answer; the core, built once the drive has answered, then finds it loaded."""
    def load() -> None:
        with contextlib.suppress(Exception):  # failing here, it fails again where it is used
            importlib.import_module("joint_agent.kernel")

    if controller == "apac":
        threading.Thread(target=load, name="kernel-load", daemon=True).start()


def agent_main(cfg: RunConfig, opts: Options) -> int:
    """Joint ``opts.joint``'s controller until the plant stops; returns the exit code."""
    stop = StopFlag().install()
    _load_kernel_beside(opts.controller)
    joint = next((j for j in cfg.joints if j.name == opts.joint), None)
    if joint is None:
        raise ConfigError(f"--joint = {opts.joint!r}: no such joint; joints: "
                          f"{', '.join(cfg.joint_names)}")
    transport = registry.get(opts.transport)
    if transport.agent_port is None:
        raise BusConfigError(f"--transport = {opts.transport!r}: has no agent process")
    port = transport.agent_port(opts.port_settings(cfg), joint.name)
    timeout = cfg.transport.start_timeout_s
    try:
        caps = port.query_capabilities(timeout)
        if caps is None:
            print(f"apac agent {joint.name}: error: its drive's info was not answered within "
                  f"{timeout:g} s", file=sys.stderr)
            return EXIT_FAILED
        _check_run(cfg, port)  # another --duration / --control-period than the plant: exit 2
        core = build_agent_core(cfg, joint, opts.controller, caps)  # ModeError: exit 2
        ckpt = checkpoint_path(opts.checkpoint_dir, cfg.robot, joint.name)
        if opts.resume:
            record = read_checkpoint(ckpt, cfg.robot, joint.name)  # CheckpointError: exit 2
            core.controller.restore_state(record["controller"])
            core.request_rejoin(joint.rejoin_s)
            restored = core.controller.export_state()
            ckpt.with_name(ckpt.name + ".restored").write_bytes(msgpack.packb(restored))
            print(f"apac agent {joint.name}: resumed from {ckpt} (cycle {record['cycle']})",
                  file=sys.stderr)
        # a paused or restarted agent re-arms its drive and rejoins along a bounded quintic
        core.enable_recovery(joint.rejoin_s, *joint.rejoin_limits)
        on_cycle = None
        every = int(round(joint.checkpoint_interval_s / cfg.control_period_s))
        if every > 0:
            def on_cycle(cycle: int) -> None:
                if cycle % every == 0:
                    write_checkpoint(ckpt, cfg.robot, joint.name, cycle,
                                     cycle * cfg.control_period_s, core.controller.export_state())
        # LiveGains stands in for the core (it delegates the rest)
        stepper = core if not opts.live_params else cast("JointAgentCore",
                                                          _live_gains(core, port))
        try:
            with frozen_heap(), cpu_wake_latency(
                    cfg.transport.cpu_dma_latency_us,
                    lambda line: print(f"apac agent {joint.name}: {line}", file=sys.stderr)):
                stats = run_agent(stepper, port, core.mode, os.getpid(), timeout,
                                  cfg.transport.cycle_timeout_s + 20.0, on_cycle=on_cycle,
                                  should_stop=stop,
                                  on_started=port.clear_fault if opts.resume else None,
                                  last_cycle=cfg.cycles - 1)
        except AgentRunError as exc:
            print(f"apac agent: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
    finally:
        port.close()
    dropped = Counter(stats.dropped)
    if isinstance(stepper, LiveGains):  # the forged / late gain changes too
        dropped.update(port.dropped)
        dropped.update(stepper.dropped)
    if dropped:
        print(f"apac agent {joint.name}: dropped {dict(dropped)}", file=sys.stderr)
    _write_stats(joint.name, stats, port)
    if core.recoveries:
        print(f"apac agent {joint.name}: re-armed its drive and rejoined {core.recoveries} "
              f"time(s), the last over {core.last_rejoin_s:.3f} s", file=sys.stderr)
    return EXIT_INTERRUPTED if stop.signum else 0
