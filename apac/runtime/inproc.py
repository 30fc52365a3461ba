"""The in-process run: the plant and every joint agent in this process, over the in-process
transport (``bus.inproc``).

The loop is the distributed run's: the plant's lockstep loop (``plant_sim.server.serve_plant``)
and each joint's per-cycle step (``joint_agent.agent.StateHandler``, with its compiled usual
cycle), the same msgpack payloads between them; only the delivery is a direct call. This is
the reference every distributed run is compared against, and the fast path.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bus import registry
from bus.inproc import InprocBus
from bus.registry import PortSettings
from contract.errors import RunError
from joint_agent.agent import AgentStats, StateHandler
from joint_agent.core import JointAgentCore
from joint_agent.live import LiveGains
from plant_sim.server import BusStats, PlantRunError, serve_plant
from plant_sim.simulator import PlantSimulator

from ..build import build_agent_core, build_model, build_plant, resolve_modes, sampled_data_warnings
from ..config import RunConfig
from ..metrics import build_metrics, judge_run, write_metrics
from ..telemetry import RunRecorder, mcap_extras
from ..telemetry.reserve import DiskFull
from .host import InterruptLatch, frozen_heap
from .outcome import RunOutcome, fault_record
from .output import prepare_out_dir, telemetry_bytes
from .phases import loop_window, phases, process_start_unix
from .progress import Progress

LIVE_LEAD_CYCLES = 1
"""In process, a gain change taken when cycle c closes is applied from cycle c + 1 (the next
state is delivered after the change: no lead is needed for it to arrive)."""


@dataclass
class _Wiring:
    """The ports, the agents' handlers and the plant side's recorder of one in-process run."""

    bus: InprocBus
    handlers: list[StateHandler]
    recorder: RunRecorder
    live: Any = None  # the apac.live.PlantLive of --live / a param_schedule replay, in front
    # of the recorder
    window: dict[str, float] | None = None  # the loop's wall-clock start and end (phases_s)
    q_d: list[float] = field(default_factory=list)  # each joint's q_d, as its agent stepped

    @property
    def plant_recorder(self) -> Any:
        """What the plant's loop records into."""
        return self.recorder if self.live is None else self.live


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
    controller : str
        The law: an installed controller name or ``module:Class`` (``apac.controllers``).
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
        to real time; K and Lambda live parameters). None (default): no server.
    param_schedule : dict, optional
        Gain changes to apply, by cycle: (joint index, ``"K"`` or ``"Lambda"``, value), e.g.
        a live run's ``param_changes`` (``apac.live.load_param_schedule``): the replay equals
        that run to the bit.

    Returns
    -------
    RunOutcome
    """
    with InterruptLatch() as interrupted:  # a Ctrl-C that a library swallows still counts
        return _run(cfg, controller, out_dir, progress, warn, plant, live_port,
                    param_schedule, interrupted)


def _run(cfg: RunConfig, controller: str, out_dir: str | os.PathLike[str] | None,
         progress: bool, warn: Callable[[str], Any], plant: PlantSimulator | None,
         live_port: int | None, param_schedule: dict[int, list[tuple[int, str, float]]] | None,
         interrupted: InterruptLatch) -> RunOutcome:
    out = prepare_out_dir(out_dir, telemetry_bytes(cfg.cycles, len(cfg.joints)))
    if plant is None:
        plant = build_plant(cfg, build_model(cfg))
    caps = [d.capabilities for d in plant.drives]
    modes = resolve_modes(cfg, caps)
    for line in sampled_data_warnings(cfg, plant.model, modes):
        warn(line)
    cores = [build_agent_core(cfg, j, controller, caps[k]) for k, j in enumerate(cfg.joints)]
    recorder = RunRecorder(cfg.joint_names, [a.reference for a in cores], cfg.control_period_s,
                           cfg.cycles, None if out is None else out / "telemetry.mcap",
                           cfg.telemetry.flush_cycles,
                           None if out is None else mcap_extras(cfg, modes, controller,
                                                                "inproc", "lockstep"),
                           writer=cfg.telemetry.writer)
    wiring = _wire(cfg, controller, caps, modes, cores, recorder, live_port, param_schedule,
                   warn)
    faults: list[dict[str, Any]] = []
    aborted: list[str] = []  # the telemetry's failure (a full disk): the run ends there
    interrupted.check()  # one that came while the kernels compiled
    stats, diverged, wall = _serve(cfg, controller, plant, modes, cores, wiring, faults,
                                  progress, out, aborted, interrupted)
    interrupted.check()  # the loop stopped on it
    metrics = build_metrics(cfg, recorder, controller=controller, modes=modes,
                            transport="inproc", clock="lockstep", wall_s=wall, faults=faults,
                            extra={"saturation": plant.saturation_counts(),
                                   "loop_wall_clock_s": wiring.window})
    metrics["completed"] = recorder.count == cfg.cycles
    if wiring.live is not None:
        metrics.update(wiring.live.metrics())
    judge_run(cfg, recorder, metrics, fault_policy=cfg.transport.faults.policy,
              diverged=diverged, aborted=aborted)
    metrics["phases_s"] = phases(metrics, process_start_unix())
    if out is not None:
        try:
            write_metrics(out / "metrics.json", metrics)
        except OSError as exc:  # no room even in the reserve: the exit line says so
            raise RunError(f"{out / 'metrics.json'} not written: {exc.strerror or exc}"
                           + (f" ({aborted[0]})" if aborted else "")) from None
    return RunOutcome(metrics, recorder, out)


def _wire(cfg: RunConfig, controller: str, caps: list, modes: list[str],
          cores: list[JointAgentCore], recorder: RunRecorder, live_port: int | None,
          param_schedule: dict[int, list[tuple[int, str, float]]] | None,
          warn: Callable[[str], Any]) -> _Wiring:
    """The in-process transport's ports, each agent's state handler on its port, and (live or
    a replay) each core behind the gain changes the plant forwards (``LiveGains``)."""
    transport = registry.get("inproc")
    assert transport.local is not None
    bus: InprocBus = transport.local(PortSettings(cfg.robot, tuple(cfg.joint_names),
                                                  cfg.control_period_s), caps)
    steppers: list[Any] = list(cores)
    live = None
    if live_port is not None or param_schedule is not None:
        from ..live import PlantLive

        steppers = [LiveGains(core) for core in cores]
        for port, stepper in zip(bus.agents, steppers):
            port.on_param(stepper.push)
        live = PlantLive(recorder, bus.plant, cfg.joint_names, [c.reference for c in cores],
                         cfg.cycles, cfg.control_period_s,
                         _live_server(cfg, controller, modes, cores, live_port, warn),
                         param_schedule, LIVE_LEAD_CYCLES)
    # one thread: the plant's loop delivers every state (the port drives the loop), and hands
    # the command the handler returns (the usual cycle), or puts in its port's outbox (any
    # other), to the plant when the handler returns
    # each cycle's q_d of every joint, as each handler steps its core (the recorder's copy)
    q_d = [core.reference_position for core in cores]
    handlers = [StateHandler(stepper, port, mode, AgentStats(), timed=False, one_thread=True,
                             send=port.outbox.append, reply=True, q_d=q_d, index=k)
                for k, (stepper, port, mode) in enumerate(zip(steppers, bus.agents, modes))]
    for port, handler in zip(bus.agents, handlers):
        port.on_state(handler.handler)
    if live is not None:
        live.start()  # the replay's changes, each held by its agent until its cycle
    return _Wiring(bus, handlers, recorder, live, q_d=q_d)


def _live_server(cfg: RunConfig, controller: str, modes: list[str],
                 cores: list[JointAgentCore], live_port: int | None,
                 warn: Callable[[str], Any]) -> Any:
    """``--live``: the Foxglove server (paced to real time), None without it."""
    if live_port is None:
        return None
    from ..controllers import live_values
    from ..live import LiveServer, sampled_data_check

    server = LiveServer(live_port, cfg.robot, cfg.joint_names,
                        live_values(controller, cfg.joints),
                        cfg.control_period_s,
                        mcap_extras(cfg, modes, controller, "inproc", "lockstep"),
                        check=sampled_data_check(cfg, modes))
    warn(f"live: Foxglove WebSocket on ws://127.0.0.1:{server.port} (paced to real time)")
    return server


def _serve(cfg: RunConfig, controller: str, plant: PlantSimulator, modes: list[str],
           cores: list[JointAgentCore], wiring: _Wiring, faults: list[dict[str, Any]],
           progress: bool, out: Any, aborted: list[str], interrupted: InterruptLatch
           ) -> tuple[BusStats | None, str | None, float]:
    """The run's loop (``serve_plant`` over the in-process ports) and the telemetry's close:
    the stats, the divergence (None: none) and the wall time of both; a telemetry that could
    not be written (a full disk) ends the run, its one line in ``aborted``."""
    def on_fault(k: int, p: PlantSimulator) -> None:
        faults.append(fault_record(cfg.joints[k].name, p))

    def agent_failed() -> bool:  # a law that raised: the run stops, its error is raised;
        # or an interrupt that a library swallowed
        return interrupted() or any(h.error is not None for h in wiring.handlers)

    bar = Progress(cfg.cycles, f"{cfg.robot} {controller} inproc", progress)
    stats: BusStats | None = None
    diverged: str | None = None
    # wall_s: the loop and the MCAP telemetry up to its close (not the build before, nor the
    # metrics and plots after the clock stops)
    start_unix = time.time()
    t0 = time.perf_counter()
    try:
        try:
            with frozen_heap():
                stats = serve_plant(plant, wiring.bus.plant, wiring.plant_recorder,
                                    cfg.joint_names,
                                    modes, cfg.cycles, cfg.transport.loop_options("lockstep"),
                                    on_fault=on_fault, should_stop=agent_failed, progress=bar,
                                    desired=wiring.q_d.copy)
        except PlantRunError as exc:
            if exc.outcome != "diverged":
                raise RunError(str(exc)) from None
            diverged, stats = str(exc), exc.stats
        finally:
            bar.close()
            try:
                if wiring.live is not None:
                    wiring.live.close()
                wiring.recorder.close()
            finally:
                wall = time.perf_counter() - t0
                wiring.window = loop_window(start_unix, wall)
                wiring.bus.plant.close()
    except OSError as exc:  # the inline MCAP writer: the disk filled, the folder went
        aborted.append(f"writing {out}: {exc.strerror or exc} during the run")
    except DiskFull as exc:  # the file finished in the reserve's room
        aborted.append(str(exc))
    if aborted:
        wall = time.perf_counter() - t0
    for h in wiring.handlers:
        if h.error is not None:
            raise h.error
    return stats, diverged, wall
