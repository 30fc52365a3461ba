"""``apac plant``: the plant simulator process of a distributed run.

It opens the plant's port of the chosen transport, waits for every agent at the start barrier,
serves the plant until the run ends (``plant_sim.server``), and writes ``metrics.json``,
``telemetry.mcap`` and ``cycle_latency_s.npy`` on every way out.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bus import registry
from bus.errors import BusConfigError
from bus.faults import FaultInjectingPlantPort
from bus.zenoh.secure import AUTH_DIR_ENV, remove_auth_dir
from contract.errors import EXIT_FAILED, EXIT_INTERRUPTED
from contract.ports import PlantPort
from plant_sim.cycle_times import CycleTimes
from plant_sim.server import BusStats, PlantRunError, serve_plant, wait_ready

from ..build import (
    build_drives,
    build_model,
    build_plant,
    realtime_bus_warnings,
    sampled_data_warnings,
)
from ..config import RunConfig
from ..live import PARAM_LEAD_CYCLES, REALTIME_LEAD_S, LiveServer, PlantLive, sampled_data_check
from ..metrics import build_metrics, bus_metrics, judge_run, write_metrics
from ..telemetry import RunRecorder, mcap_extras
from ..telemetry.reserve import DiskFull
from ..verdict import exit_code
from .host import StopFlag, cpu_wake_latency, frozen_heap, read_bus_cycle
from .npy_stream import NpyStream
from .options import Options
from .outcome import fault_record
from .output import prepare_out_dir, telemetry_bytes
from .phases import loop_window
from .progress import Progress

SWITCH_INTERVAL_S = 1e-4
"""The plant's GIL switch interval (CPython's default is 5 ms): the bus thread that runs the
cycle waits at most this long for the GIL while the main thread writes telemetry."""

READY_LINE = "APAC-PLANT-READY"
"""The line the plant prints (with its endpoint) once its port is open."""


def _warn(line: str) -> None:
    print(line, file=sys.stderr)


def open_plant_port(cfg: RunConfig, opts: Options, capabilities: list) -> PlantPort:
    """The plant's port of ``opts.transport``, wrapped by the loss / delay injection of
    ``[transport.faults]`` when it is on."""
    transport = registry.get(opts.transport)
    if transport.plant_port is None:
        raise BusConfigError(f"--transport = {opts.transport!r}: has no plant process")
    port = transport.plant_port(opts.port_settings(cfg), capabilities, _warn)
    f = cfg.transport.faults
    if f.injects:
        port = FaultInjectingPlantPort(port, f.drop_state, f.drop_command, f.delay_s,
                                       f.jitter_s, f.seed)
    return port


def _live_check(cfg: RunConfig, opts: Options) -> dict[int, list[tuple[int, str, float]]] | None:
    """``--live`` / ``--params-from``: refused on a transport that cannot forward gain changes
    (one line, exit 2); the replay schedule, checked."""
    if opts.live_port is None and opts.params_from is None:
        return None
    if opts.transport != "zenoh":
        flag = "--live" if opts.live_port is not None else "--params-from"
        raise BusConfigError(f"{flag}: a distributed run forwards gain changes over "
                             f"--transport zenoh only (not {opts.transport}); or use "
                             "--transport inproc")
    if opts.params_from is None:
        return None
    from ..controllers import load_plugin
    from ..live import load_param_schedule

    return load_param_schedule(opts.params_from, cfg.joint_names, cfg.cycles,
                               tuple(load_plugin(cfg.controller).live_params))


def _lead(cfg: RunConfig, opts: Options) -> int:
    if opts.clock == "realtime":
        return max(PARAM_LEAD_CYCLES, math.ceil(REALTIME_LEAD_S / cfg.control_period_s))
    return PARAM_LEAD_CYCLES


def open_live_server(cfg: RunConfig, opts: Options, modes: list[str]) -> LiveServer | None:
    """``--live``: the Foxglove server of this plant (the live parameters of the agents'
    law, ``--controller``, with their configured values)."""
    if opts.live_port is None:
        return None
    from ..controllers import live_values

    server = LiveServer(opts.live_port, cfg.robot, cfg.joint_names,
                        live_values(cfg.controller, cfg.joints),
                        cfg.control_period_s,
                        mcap_extras(cfg, modes, opts.controller, opts.transport, opts.clock),
                        pace=opts.clock == "lockstep", check=sampled_data_check(cfg, modes))
    _warn(f"live: Foxglove WebSocket on ws://127.0.0.1:{server.port} ("
          + ("paced to at most real time; " if opts.clock == "lockstep" else "")
          + f"gain changes take effect {_lead(cfg, opts)} cycles after the plant takes them)")
    return server


def plant_live(cfg: RunConfig, opts: Options, port: PlantPort, recorder: RunRecorder,
               refs: list[Any], server: LiveServer | None,
               schedule: dict[int, list[tuple[int, str, float]]] | None) -> PlantLive:
    """The live side of this plant (``apac.live.PlantLive``), the replay's changes sent."""
    live = PlantLive(recorder, port, cfg.joint_names, refs, cfg.cycles, cfg.control_period_s,
                     server, schedule, _lead(cfg, opts))
    live.start()
    return live


def _remove_credentials_at_exit() -> None:
    """The run's credentials folder (``$APAC_AUTH_DIR``, set by the supervisor) is removed as
    this plant exits: it outlives a supervisor killed by SIGKILL (``PR_SET_PDEATHSIG``)."""
    if AUTH_DIR_ENV in os.environ:  # only an authenticated Zenoh run has credentials
        atexit.register(remove_auth_dir, os.environ[AUTH_DIR_ENV])


def plant_main(cfg: RunConfig, opts: Options) -> int:
    """Serve the plant until the run ends; writes metrics and telemetry. Returns the exit
    code (0 complete, 1 failed, 130 interrupted)."""
    stop = StopFlag().install()
    _remove_credentials_at_exit()
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    out = prepare_out_dir(opts.out or Path("runs") / f"{cfg.robot}-plant-{opts.transport}",
                          telemetry_bytes(cfg.cycles, len(cfg.joints)))
    assert out is not None
    model = build_model(cfg)
    schedule = _live_check(cfg, opts)  # --live / --params-from: before anything opens
    # the port opens before the simulator's kernels load (numba's cache, about 0.8 s): the
    # agents have their drives' answers and build their cores meanwhile
    port = open_plant_port(cfg, opts, [d.capabilities for d in build_drives(cfg)])
    print(f"{READY_LINE} {port.endpoint}", flush=True)
    try:
        plant = build_plant(cfg, model)
    except BaseException:
        port.close()
        raise
    run = _PlantRun(cfg, opts, plant, port, out, stop)
    try:
        if not run.serve(model, schedule):
            return EXIT_INTERRUPTED
    finally:
        run.shut_down()
    if run.recorder is None:
        print(f"apac plant: error: {run.error}", file=sys.stderr)
        return EXIT_FAILED
    return run.write_metrics()


class _PlantRun:
    """One plant process's run: the start barrier, the loop, the shut-down on every way out,
    and ``metrics.json`` (:func:`plant_main`)."""

    def __init__(self, cfg: RunConfig, opts: Options, plant: Any, port: PlantPort, out: Path,
                 stop: StopFlag) -> None:
        self.cfg, self.opts, self.plant, self.port, self.out, self.stop = \
            cfg, opts, plant, port, out, stop
        self.loop = cfg.transport.loop_options(opts.clock)
        self.recorder: RunRecorder | None = None
        self.live: PlantLive | None = None
        self.stats: BusStats | None = None
        self.latency_file: NpyStream | None = None  # cycle_latency_s.npy, as the run goes
        self.modes = [j.drive.kind for j in cfg.joints]
        self.faults: list[dict[str, Any]] = []
        self.qos_held = False
        self.error: str | None = None
        self.diverged: str | None = None
        self.stopped_by_drive: str | None = None  # a CAN drive's state change ended the run
        self.t0 = time.perf_counter()
        self.wall = 0.0
        self.loop_unix: list[float] = []  # the loop's wall-clock start and length (phases_s)

    def serve(self, model: Any, schedule: dict[int, list[tuple[int, str, float]]] | None
              ) -> bool:
        """The start barrier and the loop; False when a signal ended the wait for the agents
        (nothing was run). A failure of the run is kept (:attr:`error`, :attr:`diverged`)."""
        cfg, opts, loop = self.cfg, self.opts, self.loop
        try:
            ready = wait_ready(self.port, cfg.joint_names, loop.start_timeout_s,
                               should_stop=self.stop)
            if ready is None:  # SIGINT / SIGTERM while waiting for the agents
                if opts.summary:  # by hand (under apac run the supervisor says why)
                    print(f"apac plant: interrupted (signal {self.stop.signum}) while waiting "
                          "for the agents; nothing was run", file=sys.stderr)
                return False
            self.modes = ready
            self._warn_before(model)
            self._open_telemetry(schedule)
            self._loop()
        except PlantRunError as exc:
            if exc.outcome == "diverged":
                self.diverged = str(exc)
            elif exc.outcome == "faulted":  # the port's drive_faults name it (_bus_conflicts)
                self.stopped_by_drive = str(exc)
            else:
                self.error = str(exc)
            self.stats = exc.stats
        except OSError as exc:  # the output folder: full, gone, unwritable
            self.error = f"writing {self.out}: {exc.strerror or exc} during the run"
        except DiskFull as exc:  # the telemetry finished in the folder's reserve
            self.error = str(exc)
        return True

    def _warn_before(self, model: Any) -> None:
        for line in sampled_data_warnings(self.cfg, model, self.modes):
            _warn(line)
        if self.loop.clock == "realtime":
            measured = read_bus_cycle() if self.opts.transport == "zenoh" else None
            for line in realtime_bus_warnings(self.cfg, self.opts.transport, measured):
                _warn(line)

    def _open_telemetry(self, schedule: dict[int, list[tuple[int, str, float]]] | None
                        ) -> None:
        cfg, opts = self.cfg, self.opts
        refs = [j.make_reference() for j in cfg.joints]
        server = open_live_server(cfg, opts, self.modes)  # before the telemetry: a port that
        # cannot be served is refused input (exit 2), not a failed run
        # the rows go to the file and into the run's statistics, never kept: the process's
        # memory stays flat however long the run (the supervisor plots from the file)
        self.recorder = RunRecorder(cfg.joint_names, refs, cfg.control_period_s, cfg.cycles,
                                    self.out / "telemetry.mcap", cfg.telemetry.flush_cycles,
                                    mcap_extras(cfg, self.modes, opts.controller,
                                                opts.transport, opts.clock),
                                    bounds=[j.max_error for j in cfg.joints])
        if server is not None or schedule is not None:
            self.live = plant_live(cfg, opts, self.port, self.recorder, refs, server, schedule)

    def _on_fault(self, k: int, p: Any) -> None:
        rec = dict(fault_record(self.cfg.joints[k].name, p), wall_clock=time.time())
        self.faults.append(rec)
        print(f"apac plant: fault: joint {rec['joint']} watchdog latched at t = "
              f"{rec['t_s']:.4f} s (cycle {rec['cycle']}); policy {self.loop.fault_policy}",
              file=sys.stderr, flush=True)

    def _loop(self) -> None:
        cfg, opts = self.cfg, self.opts
        self.loop_unix = [time.time()]
        self.t0 = time.perf_counter()
        recorder = self.live or self.recorder
        assert recorder is not None  # opened by _open_telemetry
        bar = Progress(cfg.cycles, f"{cfg.robot} {opts.transport} {opts.clock}",
                       enabled=opts.progress)
        with contextlib.suppress(OSError):  # the per-cycle latencies go to the file, not kept
            self.latency_file = NpyStream(self.out / "cycle_latency_s.npy")
        stats = BusStats(latencies_s=CycleTimes(
            sink=self.latency_file.write if self.latency_file is not None else None))
        try:
            with frozen_heap(), cpu_wake_latency(cfg.transport.cpu_dma_latency_us,
                                                 _warn) as self.qos_held:
                self.stats = serve_plant(self.plant, self.port, recorder,
                                         cfg.joint_names, self.modes, cfg.cycles, self.loop,
                                         on_fault=self._on_fault, should_stop=self.stop,
                                         progress=bar, stats=stats)
        finally:
            bar.close()

    def shut_down(self) -> None:
        """Stop the agents, close the telemetry and the port (every way out)."""
        self.wall = time.perf_counter() - self.t0
        with contextlib.suppress(Exception):
            self.port.send_control("stop", self.error or self.diverged or "run complete")
        try:
            if self.live is not None:
                self.live.close()
            if self.recorder is not None:
                self.recorder.close()
        except OSError as exc:  # the telemetry could not be finished: the run is aborted
            self.error = self.error or (f"writing {self.out / 'telemetry.mcap'}: "
                                        f"{exc.strerror or exc}")
        finally:
            self.port.close()
            if self.loop_unix:  # the loop's window: its start and its length, the close's
                # included (wall_s stops before the close)
                self.loop_unix.append(time.perf_counter() - self.t0)

    def _bus_extra(self, extra: dict[str, Any]) -> None:
        """What the loop measured on the bus (and its per-cycle arrays beside the metrics)."""
        stats, loop, cfg, out = self.stats, self.loop, self.cfg, self.out
        assert stats is not None
        stats.latencies_s.fold()  # the last block to the file
        if self.latency_file is not None:
            self.latency_file.close()
        with contextlib.suppress(OSError):
            np.savez(out / "cycle_events.npz",  # which cycles were misses, pauses, overruns
                     misses=np.asarray(stats.miss_cycles, dtype=np.int64),
                     pauses=np.asarray([p["cycle"] for p in stats.pauses], dtype=np.int64),
                     overruns=np.asarray([o["cycle"] for o in stats.overruns], dtype=np.int64))
        stats.dropped.update(self.port.dropped)  # what the port itself dropped
        extra.update(bus_metrics(stats, loop, cfg.control_period_s))
        if loop.clock == "realtime" and extra["realtime_saturated"]:
            window = loop.realtime_deadline_fraction * cfg.control_period_s
            _warn(f"warning: realtime: half the cycles or more used their whole deadline "
                  f"window ({1e3 * window:.3g} ms): the bus could not serve Tc = "
                  f"{1e3 * cfg.control_period_s:.3g} ms ({stats.deadline_misses} deadline "
                  f"misses in {len(stats.latencies_s)} cycles)")

    def _bus_conflicts(self, extra: dict[str, Any]) -> None:
        """A second sender on CAN: a fault of the joint whose node it used; a drive's state
        changed during the run (vendor protocols): a fault of its joint."""
        cfg = self.cfg
        can_extra = extra.get("can") or {}
        for kind, key in (("bus_conflict", "bus_conflicts"), ("drive_state", "drive_faults")):
            for c in can_extra.get(key) or ():
                node = c["node"]
                cycle = c["cycle"] if c["cycle"] is not None else 0
                joint = c.get("joint") or (cfg.joint_names[node - 1]
                                           if 1 <= node <= len(cfg.joints) else f"node {node}")
                self.faults.append({"joint": joint, "kind": kind, "cycle": cycle,
                                    "t_s": cycle * cfg.control_period_s, "what": c["what"]})

    def write_metrics(self) -> int:
        """``metrics.json`` with the run's verdict; the exit code."""
        cfg, opts, recorder, stats = self.cfg, self.opts, self.recorder, self.stats
        assert recorder is not None
        extra: dict[str, Any] = {
            "completed": (recorder.count == cfg.cycles and self.error is None
                          and self.diverged is None and self.stopped_by_drive is None
                          and not (stats and stats.stopped_by_policy)),
            "error": self.error or self.diverged, "stopped_by_signal": self.stop.signum}
        if stats is not None:
            self._bus_extra(extra)
        if self.latency_file is not None:  # however the run ended (closed once)
            self.latency_file.close()
        if self.live is not None:
            extra.update(self.live.metrics())
        extra.update(self.port.metrics_extra())  # e.g. CAN bus load
        # the CPU wake-up bound the plant held through its loop (None: not requested/refused)
        extra["cpu_dma_latency_us"] = cfg.transport.cpu_dma_latency_us if self.qos_held \
            else None
        extra["saturation"] = self.plant.saturation_counts()
        if len(self.loop_unix) == 2:
            extra["loop_wall_clock_s"] = loop_window(*self.loop_unix)
        self._bus_conflicts(extra)
        metrics = build_metrics(cfg, recorder, controller=opts.controller, modes=self.modes,
                                transport=opts.transport, clock=opts.clock, wall_s=self.wall,
                                faults=self.faults, extra=extra)
        judge_run(cfg, recorder, metrics, fault_policy=self.loop.fault_policy,
                  diverged=self.diverged, aborted=[self.error] if self.error else (),
                  interrupted_by=self.stop.signum)
        try:
            write_metrics(self.out / "metrics.json", metrics)
        except OSError as exc:
            print(f"apac plant: error: cannot write {self.out / 'metrics.json'}: "
                  f"{exc.strerror or exc}", file=sys.stderr)
            return EXIT_FAILED
        if metrics["outcome"] != "ok":
            print(f"apac plant: {metrics['outcome']}: " + "; ".join(metrics["reasons"][:3]),
                  file=sys.stderr)
        return exit_code(metrics["outcome"])
