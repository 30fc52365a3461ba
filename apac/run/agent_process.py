"""``apac agent --joint NAME``: one joint agent process of a distributed run.

It opens the joint's port of the chosen transport, asks its drive what it can do, selects its
mode (or refuses one the drive cannot serve, exit 2, before t = 0), optionally restores a
checkpoint and re-arms its drive, and runs the joint's law until the plant says stop.
"""

from __future__ import annotations

import os
import sys

import msgpack

from bus import registry
from bus.errors import BusConfigError
from contract.errors import EXIT_FAILED, EXIT_INTERRUPTED
from joint_agent.agent import AgentRunError, run_agent
from joint_agent.checkpoint import checkpoint_path, read_checkpoint, write_checkpoint

from ..build import build_agent_core
from ..config import ConfigError, RunConfig
from .common import StopFlag
from .options import Options


def _check_run(cfg: RunConfig, port: object) -> None:
    """Refuse to join a plant that runs another number of cycles or another period (the
    Zenoh plant answers its run on ``apac/<robot>/run``; a port without it is not checked)."""
    query = getattr(port, "query_run_info", None)
    info = query() if query is not None else None
    if info is None:
        return
    if info.cycles != cfg.cycles or info.control_period_s != cfg.control_period_s:
        raise ConfigError(
            f"--duration = {cfg.duration_s:g} s, --control-period = "
            f"{1e3 * cfg.control_period_s:g} ms ({cfg.cycles} cycles): the plant of robot "
            f"{cfg.robot!r} (pid {info.pid}) runs {info.duration_s:g} s of "
            f"{1e3 * info.control_period_s:g} ms ({info.cycles} cycles); give the agent the "
            f"plant's --duration and --control-period")


def agent_main(cfg: RunConfig, opts: Options) -> int:
    """Joint ``opts.joint``'s controller until the plant stops; returns the exit code."""
    stop = StopFlag().install()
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
        try:
            stats = run_agent(core, port, core.mode, os.getpid(), timeout,
                              cfg.transport.cycle_timeout_s + 20.0, on_cycle=on_cycle,
                              should_stop=stop,
                              on_started=port.clear_fault if opts.resume else None,
                              last_cycle=cfg.cycles - 1)
        except AgentRunError as exc:
            print(f"apac agent: error: {exc}", file=sys.stderr)
            return EXIT_FAILED
    finally:
        port.close()
    if stats.dropped:
        print(f"apac agent {joint.name}: dropped {dict(stats.dropped)}", file=sys.stderr)
    if core.recoveries:
        print(f"apac agent {joint.name}: re-armed its drive and rejoined {core.recoveries} "
              f"time(s), the last over {core.last_rejoin_s:.3f} s", file=sys.stderr)
    return EXIT_INTERRUPTED if stop.signum else 0
