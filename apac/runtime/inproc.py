"""The in-process run: the plant and every joint-agent core wired by direct calls.

This is the reference every distributed run is compared against, and the fast path.
"""

from __future__ import annotations

import gc
import math
import os
import time
from collections.abc import Callable
from typing import Any

from contract.errors import RunError
from plant_sim.simulator import PlantSimulator

from ..build import build_agent_core, build_model, build_plant, resolve_modes, sampled_data_warnings
from ..config import RunConfig
from ..metrics import build_metrics, judge_run, write_metrics
from ..telemetry import RunRecorder, mcap_extras
from .common import (
    Progress,
    RunOutcome,
    diverged_text,
    fault_record,
    prepare_out_dir,
    telemetry_bytes,
)


def run_inproc(cfg: RunConfig, controller: str = "apac",
               out_dir: str | os.PathLike[str] | None = None, progress: bool = True,
               warn: Callable[[str], Any] = print,
               plant: PlantSimulator | None = None,
               live_port: int | None = None,
               param_schedule: dict[int, list[tuple[int, str, float]]] | None = None,
               ) -> RunOutcome:
    """Run the whole system in this process.

    Parameters
    ----------
    cfg : RunConfig
    controller : {"apac", "pd"}
    out_dir : path-like or None
        Where ``metrics.json`` and ``telemetry.mcap`` go (plots are made by the CLI).
    progress : bool
        Show a progress bar on long runs.
    warn : callable
        Receives warning lines (sampled-data check).
    plant : PlantSimulator, optional
        A plant built by the caller (the campaign's perturbed plants: the model differs from
        the one the controllers are configured for); default: the config's.
    live_port : int, optional
        Serve the run live to Foxglove on 127.0.0.1:``live_port`` (:mod:`apac.live`, paced
        to real time; K and Lambda live parameters). None (default): no server, and the loop
        is the plain one.
    param_schedule : dict, optional
        Gain changes to apply, by cycle: (joint index, ``"K"`` or ``"Lambda"``, value), e.g.
        a live run's ``param_changes`` (``apac.live.load_param_schedule``): the replay equals
        that run to the bit.

    Returns
    -------
    RunOutcome
    """
    out = prepare_out_dir(out_dir, telemetry_bytes(cfg.cycles, len(cfg.joints)))
    if plant is None:
        model = build_model(cfg)
        plant = build_plant(cfg, model)
    else:
        model = plant.model
    caps = [d.capabilities for d in plant.drives]
    modes = resolve_modes(cfg, caps)
    for line in sampled_data_warnings(cfg, model, modes):
        warn(line)
    agents = [build_agent_core(cfg, j, controller, caps[k]) for k, j in enumerate(cfg.joints)]
    cycles = cfg.cycles
    recorder = RunRecorder(cfg.joint_names, [a.reference for a in agents], cfg.control_period_s,
                           cycles, None if out is None else out / "telemetry.mcap",
                           cfg.telemetry.flush_cycles,
                           None if out is None else mcap_extras(cfg, modes, controller,
                                                                "inproc", "lockstep"),
                           writer=cfg.telemetry.writer)
    scheduled = dict(param_schedule or {})
    gain_log = live_port is not None or param_schedule is not None
    live = None
    if live_port is not None:
        from ..live import LiveServer

        live = LiveServer(live_port, cfg.robot, cfg.joint_names,
                          [{"K": a.controller.gains.K, "Lambda": a.controller.gains.Lambda}
                           if controller == "apac" else None for a in agents],
                          cfg.control_period_s,
                          mcap_extras(cfg, modes, controller, "inproc", "lockstep"))
        warn(f"live: Foxglove WebSocket on ws://127.0.0.1:{live.port} (paced to real time)")
    bar = Progress(cycles, f"{cfg.robot} {controller} inproc", progress)
    every = bar.every
    faults = []
    drives = plant.drives
    measure = plant.measure
    exact = plant.measures_state
    advance = plant.advance
    isfinite = math.isfinite
    cycle = _cycle_function(len(agents), plant, recorder.record, modes,
                            [a.step for a in agents], drives, agents)
    diverged: str | None = None
    # wall_s: the loop and the MCAP telemetry up to its close (not the build before, nor the
    # metrics and plots after the clock stops)
    t0 = time.perf_counter()
    gc.freeze()  # the heap built so far out of the collector's sight (common.frozen_heap)
    try:
        try:
            for c in range(cycles):
                q = plant.q.tolist()
                qdot = plant.qdot.tolist()
                cur = plant.current.tolist()
                if not isfinite(sum(q) + sum(qdot) + sum(cur)):  # as the plant process does
                    diverged = diverged_text(c, cfg.control_period_s, cfg.joint_names, q, qdot, cur)
                    break
                # what the drives report (the state itself if they are ideal)
                mq, mqdot, mcur = (q, qdot, cur) if exact else measure()
                if live is not None or scheduled:
                    _apply_changes(live, scheduled.pop(c, []), c, agents, recorder)
                fault_bits = cycle(c, q, qdot, cur, mq, mqdot, mcur)
                if live is not None and c % live.every == 0:
                    t = c * cfg.control_period_s
                    live.publish(c, q, qdot, cur, [d.command_value for d in drives], fault_bits,
                                 [a.reference.sample(t)[0] for a in agents])
                for k in advance():
                    faults.append(fault_record(cfg.joints[k].name, plant))
                if c % every == 0:
                    bar.update(every if c else 1)
        finally:
            bar.close()
            try:
                recorder.close()
            finally:
                wall = time.perf_counter() - t0
                gc.unfreeze()
                if live is not None:
                    live.close()
    except OSError as exc:  # the inline MCAP writer: the disk filled, the folder went
        raise RunError(f"writing {out}: {exc.strerror or exc} during the run") from None
    metrics = build_metrics(cfg, recorder, controller=controller, modes=modes,
                            transport="inproc", clock="lockstep", wall_s=wall, faults=faults,
                            extra={"saturation": plant.saturation_counts()})
    metrics["completed"] = recorder.count == cycles
    if gain_log:
        metrics["param_changes"] = list(recorder.param_changes)
    if live is not None:
        metrics["live_rejected"] = list(live.rejected)
    judge_run(cfg, recorder, metrics, fault_policy=cfg.transport.faults.policy,
              diverged=diverged)
    if out is not None:
        write_metrics(out / "metrics.json", metrics)
    return RunOutcome(metrics, recorder, out)


def _apply_changes(live: Any, changes: list[tuple[int, str, float]], c: int,
                   agents: list[Any], recorder: RunRecorder) -> None:
    """Apply the scheduled gain changes of cycle ``c`` and the live ones queued since the
    last cycle, before cycle ``c``'s command, and log each with its cycle."""
    if live is not None:
        changes = changes + live.take_changes()
    if not changes:
        return
    for k, gain, value in changes:
        agents[k].controller.set_gains(**{gain: value})
        recorder.record_param({"cycle": c, "joint": agents[k].name, "name": gain,
                               "value": value})
    if live is not None:
        live.publish_values()


def _cycle_function(n: int, plant: Any, record: Callable, modes: list[str],
                    steps: list[Callable], drives: list[Any], agents: list[Any]) -> Callable:
    """One cycle of the ``n`` joints' agents, unrolled over the joints (no list building or
    indexing loop a cycle): ``cycle(c, q, qdot, current, mq, mqdot, mcurrent)`` reads every
    drive's fault bits, steps each joint's core on what its drive reports and gives the drive
    its command (in joint order), records the cycle, and returns the fault bits.

    The calls and their order are those of the loop written with lists (the same numbers);
    ``plant.apply_command(k, mode, value)`` is its drive's ``accept(mode, value, plant.t,
    plant.cycle)``, called directly::

        fault = [d.fault for d in drives]
        for k in range(n):
            plant.apply_command(k, modes[k], steps[k](c, mq[k], mqdot[k], mcur[k], fault[k],
                                                      drives[k].command_cycle))
        record(q, qdot, cur, [d.command_value for d in drives], fault, True,
               [a.reference_position for a in agents])
    """
    js = range(n)
    fault = "[" + ", ".join(f"d{k}.fault" for k in js) + "]"
    lines = ["def cycle(c, q, qdot, cur, mq, mqdot, mcur):", f"    fault = {fault}",
             "    t, cy = plant.t, plant.cycle"]
    lines += [f"    accept{k}(m{k}, s{k}(c, mq[{k}], mqdot[{k}], mcur[{k}], fault[{k}], "
              f"d{k}.command_cycle), t, cy)" for k in js]
    lines += ["    record(q, qdot, cur, [" + ", ".join(f"d{k}.command_value" for k in js)
              + "], fault, True, [" + ", ".join(f"a{k}.reference_position" for k in js) + "])",
              "    return fault"]
    scope: dict[str, Any] = {"plant": plant, "record": record}
    for k in js:
        scope.update({f"m{k}": modes[k], f"s{k}": steps[k], f"d{k}": drives[k],
                      f"a{k}": agents[k], f"accept{k}": drives[k].accept})
    exec(compile("\n".join(lines), f"<apac.runtime.inproc cycle of {n} joints>", "exec"), scope)
    return scope["cycle"]
