"""``apac run`` over a distributed transport: the supervisor of the plant and agent processes.

It spawns ``apac plant`` and one ``apac agent --joint NAME`` per joint, and stops every child it
started (by PID) on Ctrl-C, SIGTERM, or when any child dies; children also get
``PR_SET_PDEATHSIG`` so that a killed supervisor leaves no orphans. The plant writes
``metrics.json`` and ``telemetry.mcap`` as the run goes and closes them on every way out.
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib
import json
import os
import secrets
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, TypeAlias

from bus import registry
from bus.zenoh.secure import (
    AUTH_DIR_ENV,
    TOKEN_ENV,
    TOKENS_ENV,
    make_auth_dir,
    remove_auth_dir,
    write_direct_configs,
)
from bus.zenoh.session import endpoint, free_tcp_port
from contract.errors import InputError, RunError

from ..config import RunConfig
from ..metrics import write_metrics
from ..telemetry import RunRecorder
from ..telemetry.reader import TelemetryTail
from ..verdict import overrule
from .forked import (
    Forked,
    can_fork,
    collector_off_to_exit,
    collector_paused,
    fork_command,
    keep_to_exit,
    preload,
)
from .host import StopFlag
from .options import Options
from .outcome import RunOutcome
from .output import LOCK_ENV, prepare_out_dir, telemetry_bytes
from .phases import phases, process_start_unix
from .plant_process import READY_LINE


class UsageError(InputError):
    """A command line that cannot run (one line, exit 2)."""


class ChildFailed(RunError):  # noqa: N818 - reads as what happened
    """A child process of the run failed: the message names it; the exit code follows the
    child's (2 when the child refused its input, else 1)."""


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


Child: TypeAlias = subprocess.Popen | Forked
"""A child of the run: started afresh, or forked from this supervisor (``forked.py``)."""


class Supervisor:
    """Starts, watches and stops the children of one distributed run (by PID)."""

    def __init__(self) -> None:
        self.children: dict[str, Child] = {}
        self.pumps: list[threading.Thread] = []  # the threads that copy a child's output

    def spawn(self, name: str, argv: list[str], cpus: set[int] | None = None,
              **kw: Any) -> subprocess.Popen:
        """Start a child called ``name`` (pinned to ``cpus`` if given)."""
        def pre() -> None:
            _die_with_parent()
            if cpus:
                os.sched_setaffinity(0, cpus)

        p = subprocess.Popen(argv, preexec_fn=pre, **kw)  # noqa: PLW1509
        self.children[name] = p
        return p

    def start(self, name: str, args: list[str], env: dict[str, str],
              cpus: set[int] | None = None, pipe_stdout: bool = False) -> Child:
        """Start child ``name`` running ``apac <args>``: forked from this process when it
        may (:func:`forked.can_fork`), else a fresh ``python -m apac.cli``."""
        if not can_fork():
            return self.spawn(name, _BASE + args, cpus=cpus, env=env,
                              stdout=subprocess.PIPE if pipe_stdout else None)
        pipes = [p.stdout.fileno() for p in self.children.values() if p.stdout is not None]
        child = fork_command(args, env, cpus, pipe_stdout=pipe_stdout, close=pipes)
        self.children[name] = child
        return child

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
        for t in self.pumps:  # the children's last lines, copied before the verdict's
            t.join(1.0)

    def pids(self) -> dict[str, int]:
        """Each child's PID, by name."""
        return {n: p.pid for n, p in self.children.items()}


def cpu_split(pin: bool, n_agents: int) -> tuple[set[int] | None, list[set[int] | None]]:
    """``transport.pin_cpus``: the plant on the first CPU, agent k on CPU ``(k + 1) mod
    ncpu``. The plant publishes the states in joint order, so the first agents woken run on
    the other CPUs while it is still publishing, and the agent of the last state shares the
    plant's CPU, free by then (a wake-up across CPUs costs more than sharing one:
    ``docs/zenoh.md`` has the measurements). Returns the plant's CPU set and one per agent."""
    cpus = sorted(os.sched_getaffinity(0))
    if not pin or len(cpus) < 2:
        return None, [None] * n_agents
    return {cpus[0]}, [{cpus[(k + 1) % len(cpus)]} for k in range(n_agents)]


def _read_ready_line(proc: Child, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    buf = b""
    assert proc.stdout is not None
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


def _pump(stream: IO[bytes], sink: IO[str]) -> None:
    for line in iter(stream.readline, b""):
        sink.write(line.decode(errors="replace"))
        sink.flush()


def _child_failed(what: str, code: int) -> ChildFailed:
    return ChildFailed(f"{what} exited with code {code}; run stopped", 2 if code == 2 else 1)


def death_text(name: str, proc: Child) -> str:
    """One line: how child ``name`` ended (its exit code, or the signal that killed it)."""
    code = proc.returncode
    text = f"{name} (pid {proc.pid}) exited with code {code}"
    if code is not None and code < 0:
        with contextlib.suppress(ValueError):
            text += f" (killed by {signal.Signals(-code).name})"
    return text + "; run stopped"


def metrics_without_plant(cfg: RunConfig, opts: Options, out_dir: Path, wall_s: float,
                          aborted: list[str]) -> dict[str, Any]:
    """``metrics.json`` written by the supervisor when the plant died without writing it:
    what the telemetry on disk holds (read without its footer), ``outcome: aborted`` and
    which process died how."""
    from ..metrics import build_metrics, judge_run

    refs = [j.make_reference() for j in cfg.joints]
    try:
        recorder = RunRecorder.from_mcap(out_dir / "telemetry.mcap", refs,
                                         cfg.control_period_s)
    except Exception:  # noqa: BLE001 - nothing readable: an empty record
        recorder = RunRecorder(cfg.joint_names, refs, cfg.control_period_s, 0)
    if recorder.count == 0 or len(recorder.joint_names) != len(cfg.joints):
        recorder = RunRecorder(cfg.joint_names, refs, cfg.control_period_s, 0)
    m = build_metrics(cfg, recorder, controller=opts.controller,
                      modes=[j.drive.kind for j in cfg.joints], transport=opts.transport,
                      clock=opts.clock, wall_s=wall_s,
                      extra={"completed": False, "written_by": "supervisor"})
    return judge_run(cfg, recorder, m, fault_policy=cfg.transport.faults.policy,
                     aborted=aborted)


def check_external(cfg: RunConfig, opts: Options) -> Options:
    """``--external JOINT``: over Zenoh, an authenticated run on either clock (each outside
    agent gets a connection file); over CAN, one joint whose drive speaks a vendor protocol,
    on the real-time clock (one line, exit 2, otherwise)."""
    for x in opts.external:
        if x not in cfg.joint_names:
            raise UsageError(f"--external = {x!r}: no such joint; joints: "
                             f"{', '.join(cfg.joint_names)}")
    if len(set(opts.external)) != len(opts.external):
        raise UsageError(f"--external: a joint given twice ({', '.join(opts.external)})")
    if opts.transport == "zenoh":
        if opts.no_auth or opts.zenoh_config is not None or opts.listen:
            raise UsageError("--external over zenoh: the run makes the outside agent's "
                             "credentials itself; not with --no-auth, --zenoh-config or "
                             "--listen")
        return opts
    if opts.transport != "can" or cfg.joints[0].link.protocol == "apac":
        raise UsageError("--external: needs --transport zenoh, or --transport can and drives "
                         "that speak a vendor protocol ([drive] protocol = 'odrive' | "
                         "'moteus')")
    if len(opts.external) > 1:
        raise UsageError("--external over CAN: one joint (over zenoh: any number)")
    return opts.replace(clock="realtime")


OBSERVER_ENV = "APAC_EXTERNAL_OBSERVER"
"""Set to 1 (by ``apac check-agent``): an ``--external`` Zenoh run also writes the observer's
file (``observer.json`` beside the connection file: a user that may only listen)."""

CONNECTION_LINE = "connection file "
"""What precedes the connection file's path in the line an ``--external`` Zenoh run prints."""


def reference_info(ref: Any) -> dict[str, Any]:
    """A joint's reference as plain data: its ``kind`` and its numeric parameters."""
    return {"kind": ref.kind, **{k: v for k, v in vars(ref).items()
                                 if not k.startswith("_") and isinstance(v, (int, float))}}


def write_external_files(cfg: RunConfig, opts: Options, folder: Path, endpoint_: str,
                         sec: Any) -> dict[str, Path]:
    """Each outside joint's connection file (0600, in the run's private folder), and with
    :data:`OBSERVER_ENV` the observer's; returns the connection files' paths by joint."""
    from bus.zenoh.connection import connection_info, write_connection_file
    from bus.zenoh.secure import OBSERVER_USER, agent_user

    caps = opts.port_settings(cfg).capabilities
    loop = cfg.transport.loop_options(opts.clock)
    paths = {}
    for j in (j for j in cfg.joints if j.name in opts.external):
        info = connection_info(cfg.robot, j.name, j.index, endpoint_,
                               sec.clients[agent_user(j.name)], sec.tokens[j.name],
                               clock=opts.clock, control_period_s=cfg.control_period_s,
                               cycles=cfg.cycles,
                               deadline_fraction=loop.realtime_deadline_fraction,
                               start_timeout_s=loop.start_timeout_s,
                               drive=caps[j.index].as_dict(),
                               reference=reference_info(j.make_reference()))
        paths[j.name] = write_connection_file(folder / f"connection-{j.name}.json", info)
    if OBSERVER_USER in sec.clients:
        write_connection_file(folder / "observer.json", {
            "robot": cfg.robot, "joints": list(cfg.joint_names),
            "external": list(opts.external), "zenoh_config": sec.clients[OBSERVER_USER],
            "tokens": sec.tokens})
    return paths


def external_message(cfg: RunConfig, joint: str, env: dict[str, str], channel: str,
                     interface: str) -> str:
    """The line that tells the user where to connect their controller."""
    j = next(j for j in cfg.joints if j.name == joint)
    node = j.link.node(j.index)
    what = (f"moteus id {node} (moteus.PythonCan(interface={interface!r}, channel={channel!r}"
            f", fd=True); moteus.Controller(id={node}, transport=...))"
            if j.link.protocol == "moteus" else
            f"ODrive node {node} (python-can interface {interface!r}, channel {channel!r}; "
            f"Set_Axis_State CLOSED_LOOP_CONTROL, then Set_Input_Torque)")
    where = "".join(f" {k}={v}" for k, v in env.items())
    return (f"apac: waiting for an outside controller on joint {joint}: {what};{where} "
            f"(real-time clock, start within {cfg.transport.start_timeout_s:g} s)")


def live_argv(opts: Options) -> list[str]:
    """The plant's ``--live`` / ``--params-from`` (the agents then get ``--live-params``)."""
    argv = [] if opts.live_port is None else ["--live", str(opts.live_port)]
    if opts.params_from is not None:
        argv += ["--params-from", str(opts.params_from.resolve())]
    return argv


def run_distributed(cfg: RunConfig, opts: Options, out: Path,
                    warn: Callable[[str], Any] = print) -> RunOutcome:
    """Spawn and supervise the plant and the agents of ``opts.transport``; the run's verdict
    (``apac.verdict``) goes into ``metrics.json`` on every way out."""
    transport = registry.get(opts.transport)
    ports = opts.port_settings(cfg)
    # refuse what cannot work (a bad interface, an overloaded bus: exit 2) before anything
    # starts, and the environment every child gets (CAN: the zenoh_can endpoint)
    env_extra = transport.environment(ports, warn) if transport.environment else {}
    out_dir = prepare_out_dir(out, telemetry_bytes(cfg.cycles, len(cfg.joints)))
    assert out_dir is not None
    link = _Links(cfg, opts, warn)
    sup = Supervisor()
    stop = StopFlag().install()
    env = dict(os.environ, PYTHONUNBUFFERED="1", **env_extra)
    env[LOCK_ENV] = str(out_dir.resolve())  # this supervisor holds the folder's lock
    t0 = time.perf_counter()
    # on the real-time clock the loop keeps every CPU cycle: matplotlib waits for its end
    plots = _plots_import() if opts.plots and opts.clock == "lockstep" else None
    # and the telemetry is read as the plant writes it (the plots' series ready at the end)
    tail = TailedRecorder(cfg, out_dir / "telemetry.mcap") if plots is not None else None
    failure: ChildFailed | None = None
    aborted: list[str] = []  # the children that died, and how
    try:
        # over Zenoh the agents start beside the plant (their links retry until it listens):
        # their imports and kernel loads overlap the plant's. On CAN the plant starts first:
        # the first process to open a zenoh_can channel listens on its endpoint, and the
        # plant must be that one (frames are not routed between the others)
        with collector_paused() if can_fork() else contextlib.nullcontext():
            if can_fork():  # the children's modules and kernels, loaded once for all
                preload(opts.controller, cfg)
            plant = _spawn_plant(sup, cfg, opts, out_dir, link, env)
            beside = opts.transport == "zenoh"
            if beside:
                _spawn_agents(sup, cfg, opts, out_dir, link, env)
                write_processes(out_dir, sup.pids())
        _plant_ready(plant, cfg)
        if not beside:
            _spawn_agents(sup, cfg, opts, out_dir, link, env)
            write_processes(out_dir, sup.pids())
        _pump_plant(sup, plant)
        for joint, path in link.connection_files.items():
            warn(f"apac: waiting for an outside agent on joint {joint} over Zenoh: "
                 f"{CONNECTION_LINE}{path} (mode 0600, removed when the run ends; "
                 f"{opts.clock} clock, ready within {cfg.transport.start_timeout_s:g} s; "
                 "docs/INTERFACES.md)")
        if opts.external and not link.connection_files:
            warn(external_message(cfg, opts.external[0], env_extra, ports.can.channel_name,
                                  ports.can.interface))
        _watch(sup, plant, out_dir, stop, aborted, plots.start if plots else None, tail)
    except ChildFailed as exc:
        failure = exc
    finally:
        sup.stop_all()
        link.remove()
        collector_off_to_exit()
    wall = time.perf_counter() - t0
    if failure is not None:
        if failure.exit_code == 2 or not (out_dir / "telemetry.mcap").exists():
            raise failure
        aborted.append(str(failure))
    metrics = _final_metrics(cfg, opts, out_dir, sup, stop, wall, aborted, link.authenticated,
                             warn)
    if plots is not None and plots.ident is not None:
        plots.join()  # done long ago, unless the loop was short
    return RunOutcome(metrics, lambda: read_telemetry(cfg, out_dir, tail), out_dir)


class TailedRecorder:
    """The plots' series recorded as the plant writes its telemetry: :meth:`poll` (every
    half second of the loop) reads the records completed since the last one
    (``TelemetryTail``), records their messages and samples their cycles' ``q_d``, so that
    after the loop only the last records are left to read (the whole record and sampling
    was 0.05-0.1 s of CPU before the first figure)."""

    def __init__(self, cfg: RunConfig, path: Path) -> None:
        self.tail = TelemetryTail(path)
        self._refs = [j.make_reference() for j in cfg.joints]
        self._period_s = cfg.control_period_s
        self._cycles = cfg.cycles
        self._recorder: RunRecorder | None = None
        self._taken = 0  # messages recorded

    def poll(self) -> None:
        """Read and record what the plant has written since the last call."""
        self.tail.poll()
        self._take(self.tail.messages)

    def _take(self, msgs: list[dict]) -> None:
        if self._taken == len(msgs) or len(msgs) > self._cycles:
            return
        if self._recorder is None:
            self._recorder = RunRecorder(msgs[0]["joints"], self._refs, self._period_s,
                                         self._cycles)
        record = self._recorder.record
        for m in msgs[self._taken:]:
            record(m["q"], m["qdot"], m["current"], m["command"], m["fault"])
        self._taken = len(msgs)
        self._recorder.desired()  # the new cycles' q_d, sampled now

    def recorder(self) -> RunRecorder | None:
        """The recorder of the whole file, once the plant has closed it; None when the tail
        did not read it to its end (read it whole instead)."""
        msgs = self.tail.cycles()
        if msgs is None:
            return None
        self._take(msgs)
        if self._recorder is None or self._recorder.count != len(msgs) \
                or len(msgs) != self._cycles:  # a short run: its arrays of its length
            return RunRecorder.from_cycles(msgs, self._refs, self._period_s)
        return self._recorder


def read_telemetry(cfg: RunConfig, out_dir: Path, tail: TailedRecorder | None = None
                   ) -> RunRecorder:
    """The run's telemetry, read back from ``telemetry.mcap`` (for the plots: read when they
    are drawn, not at all with ``--no-plots``; what ``tail`` read during the loop, when it
    read the whole file); a recorder of nothing when it is unreadable."""
    refs = [j.make_reference() for j in cfg.joints]
    recorder = tail.recorder() if tail is not None else None
    keep_to_exit(tail)  # its messages, freed by the process's exit
    if recorder is not None:
        return recorder
    try:
        return RunRecorder.from_mcap(out_dir / "telemetry.mcap", refs, cfg.control_period_s)
    except Exception:  # noqa: BLE001 - no telemetry: plots of nothing
        return RunRecorder(cfg.joint_names, refs, cfg.control_period_s, 0)


class _Links:
    """How the children reach each other: the Zenoh endpoint the plant listens on, and the
    per-run credentials (authentication by default, ``bus/zenoh/secure.py``: fresh ones in a
    private temporary folder, 0700, files 0600, removed at the end; one config per role)."""

    def __init__(self, cfg: RunConfig, opts: Options, warn: Callable[[str], Any]) -> None:
        # a Zenoh config file (the router recipe, configs/zenoh/client.json5) brings its own
        # endpoints: the children keep them (a client cannot listen, and must reach the router)
        by_file = opts.zenoh_config is not None and not opts.listen
        listen = opts.listen[0] if opts.listen else endpoint(free_tcp_port())
        self.plant: list[str] = [] if by_file else ["--listen", listen]
        self.agent: list[str] = [] if by_file else ["--connect", listen]
        self.authenticated = (opts.transport == "zenoh" and not opts.no_auth
                              and opts.zenoh_config is None)
        # the folder is removed by the supervisor at the end, by the plant as it exits (it
        # outlives a killed supervisor), or else by the next run's start
        self.secret_dir = make_auth_dir() if self.authenticated else None
        self.agent_files: dict[str, list[str]] = {}
        self.tokens: dict[str, str] = {}
        self.connection_files: dict[str, Path] = {}  # --external over zenoh, by joint
        if self.secret_dir is not None:
            observer = os.environ.get(OBSERVER_ENV) == "1"
            sec = write_direct_configs(cfg.robot, list(cfg.joint_names), Path(self.secret_dir),
                                       listen, cfg.transport.start_timeout_s,
                                       external=opts.external, observer=observer)
            if opts.external:
                self.connection_files = write_external_files(cfg, opts, Path(self.secret_dir),
                                                             listen, sec)
            self.plant += ["--zenoh-config", str(sec.plant_config)]
            self.agent_files = {j: ["--zenoh-config", str(p)]
                                for j, p in sec.agent_configs.items()}
            self.tokens = sec.tokens
        elif opts.transport == "zenoh":
            # no credentials, but the binding stays: the plant binds each joint to the token
            # this supervisor hands that joint's agent, never to a first comer's ready
            self.tokens = {j: secrets.token_hex(16) for j in cfg.joint_names}
            if opts.no_auth:
                warn("apac: warning: --no-auth: this Zenoh run is NOT authenticated (any "
                     "process on the host can publish on its keys)")

    def plant_env(self, env: dict[str, str]) -> dict[str, str]:
        env = dict(env, **{TOKENS_ENV: json.dumps(self.tokens)}) if self.tokens else env
        return dict(env, **{AUTH_DIR_ENV: str(self.secret_dir)}) if self.secret_dir else env

    def agent_env(self, env: dict[str, str], joint: str) -> dict[str, str]:
        return dict(env, **{TOKEN_ENV: self.tokens[joint]}) if self.tokens else env

    def remove(self) -> None:
        remove_auth_dir(self.secret_dir)


_BASE = [sys.executable, "-m", "apac.cli"]


def _spawn_plant(sup: Supervisor, cfg: RunConfig, opts: Options, out_dir: Path, link: _Links,
                 env: dict[str, str]) -> Child:
    """Start the plant (:func:`_plant_ready` waits for its ready line)."""
    plant_cpus, _ = cpu_split(cfg.transport.pin_cpus, len(cfg.joints))
    return sup.start("plant", ["plant", str(cfg.path), "--transport", opts.transport,
                               "--clock", opts.clock, "--out", str(out_dir),
                               "--no-plots", "--no-summary", *link.plant]
                     + opts.child_argv("plant")
                     + ([] if opts.progress else ["--no-progress"]) + live_argv(opts),
                     link.plant_env(env), cpus=plant_cpus, pipe_stdout=True)


def _plant_ready(plant: Child, cfg: RunConfig) -> None:
    """Wait for the plant's ready line (:func:`_pump_plant` copies its output after)."""
    _read_ready_line(plant, cfg.transport.start_timeout_s)


def _pump_plant(sup: Supervisor, plant: Child) -> None:
    """Copy the plant's output to ours, in a thread (started once every child is: a
    thread alive would keep the supervisor from forking them)."""
    assert plant.stdout is not None
    pump = threading.Thread(target=_pump, args=(plant.stdout, sys.stdout), daemon=True)
    pump.start()
    sup.pumps.append(pump)


def _spawn_agents(sup: Supervisor, cfg: RunConfig, opts: Options, out_dir: Path,
                  link: _Links, env: dict[str, str]) -> None:
    """Start one agent per joint (not the ``--external`` ones)."""
    _, agent_cpus = cpu_split(cfg.transport.pin_cpus, len(cfg.joints))
    common = opts.child_argv()
    live = ["--live-params"] if live_argv(opts) else []
    for j, cpus in zip(cfg.joints, agent_cpus):
        if j.name in (opts.external or ()):
            continue
        sup.start(f"agent {j.name}", ["agent", str(cfg.path), "--joint", j.name,
                                      "--transport", opts.transport, *link.agent,
                                      *link.agent_files.get(j.name, []),
                                      "--checkpoint-dir", str(out_dir / "checkpoints")]
                  + common + live, link.agent_env(env, j.name), cpus=cpus)


def _plots_import() -> threading.Thread:
    """A thread that imports the plots' module (matplotlib: 0.3-0.8 s) while a lockstep loop
    runs: this process only waits for the plant then, and the plots are drawn as soon as the
    verdict is written (started by :func:`_watch` once the plant has opened its telemetry,
    not before: the children's start-up has every CPU's work already)."""
    def load() -> None:
        with contextlib.suppress(Exception):  # failing here, it fails again where it is used
            importlib.import_module("apac.plots")

    return threading.Thread(target=load, name="plots-import", daemon=True)


def _watch(sup: Supervisor, plant: Child, out_dir: Path, stop: StopFlag,
           aborted: list[str], on_loop: Callable[[], Any] | None = None,
           tail: TailedRecorder | None = None) -> None:
    """Until the run ends: a signal, an agent that died (``aborted`` says how), or the plant's
    exit (the agents are given 10 s to follow it). ``on_loop`` is called once the plant has
    opened its telemetry (its loop starts); ``tail`` reads it every half second."""
    polls = 0
    with _ChildExits(sup.children.values()) as exits:
        while not stop():
            if on_loop is not None and (out_dir / "telemetry.mcap").exists():
                on_loop()
                on_loop = None
            polls += 1
            if _watched(sup, plant, out_dir, aborted, tail if polls % 10 == 0 else None):
                return
            exits.wait(0.05)


def _watched(sup: Supervisor, plant: Child, out_dir: Path, aborted: list[str],
             tail: TailedRecorder | None) -> bool:
    """One look at the run (:func:`_watch`; ``tail`` read if given): True once it has
    ended."""
    if tail is not None:
        tail.poll()
    rc_plant = plant.poll()
    dead = [(name, p) for name, p in sup.children.items()
            if name != "plant" and p.poll() not in (None, 0)]
    if dead and rc_plant is None:
        name, p = dead[0]
        if p.returncode == 2 and not (out_dir / "telemetry.mcap").exists():
            raise _child_failed(f"{name} (pid {p.pid})", 2)  # refused its input
        aborted.append(death_text(name, p))
        return True
    if rc_plant is not None:
        _plant_ended(sup, plant, out_dir, aborted)
        return True
    return False


class _ChildExits:
    """Waits that end as soon as a child exits (Linux's pidfds, readable from the child's
    end on): the supervisor sees the plant's end at once, not up to a poll period later.
    Where there are no pidfds, a plain sleep."""

    def __init__(self, children: Any) -> None:
        self.fds: list[int] = []
        for p in children:
            try:
                self.fds.append(os.pidfd_open(p.pid))
            except (AttributeError, OSError):  # no pidfds here, or the child is gone
                continue

    def __enter__(self) -> _ChildExits:
        return self

    def __exit__(self, *exc: object) -> None:
        for fd in self.fds:
            os.close(fd)
        self.fds = []

    def wait(self, timeout_s: float) -> None:
        """Until a child not seen to exit yet exits, or ``timeout_s``."""
        if not self.fds:
            time.sleep(timeout_s)
            return
        ended, _, _ = select.select(self.fds, [], [], timeout_s)
        for fd in ended:  # readable for ever from now on: not waited on again
            self.fds.remove(fd)
            os.close(fd)


def _plant_ended(sup: Supervisor, plant: Child, out_dir: Path,
                 aborted: list[str]) -> None:
    rc = plant.poll()  # ended: its code is known
    assert rc is not None
    if rc == 2 and not (out_dir / "telemetry.mcap").exists():
        raise _child_failed(f"plant (pid {plant.pid})", 2)  # refused its input
    if rc < 0 or not (out_dir / "metrics.json").exists():
        aborted.append(death_text("plant", plant))
        return  # the agents will hear no stop: stopped now
    deadline = time.monotonic() + 10.0
    for p in sup.children.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(max(0.0, deadline - time.monotonic()))


def _final_metrics(cfg: RunConfig, opts: Options, out_dir: Path, sup: Supervisor,
                   stop: StopFlag, wall: float, aborted: list[str], authenticated: bool,
                   warn: Callable[[str], Any]) -> dict[str, Any]:
    """The plant's ``metrics.json`` (or the supervisor's, when the plant died without it)
    overruled by what the supervisor saw, written back."""
    metrics_path = out_dir / "metrics.json"
    if metrics_path.exists():
        metrics = json.loads(metrics_path.read_text())
    else:  # the plant died without writing it
        if not aborted:
            aborted.append(death_text("plant", sup.children["plant"]))
        metrics = metrics_without_plant(cfg, opts, out_dir, wall, aborted)
    verdict = overrule(metrics, aborted, stop.signum)
    metrics.update(verdict.as_metrics())
    metrics["stopped_by_signal"] = stop.signum  # the signal the run received (the plant's
    # own SIGINT came from this supervisor on its way out)
    metrics["completed"] = bool(metrics.get("completed")) and verdict.outcome == "ok"
    metrics["supervisor_wall_s"] = wall
    metrics["controller"] = opts.controller  # the plant does not know the agents' law
    metrics["authenticated"] = authenticated
    metrics["external"] = list(opts.external or ())  # the joints outside agents drove
    metrics["phases_s"] = phases(metrics, process_start_unix())
    try:
        write_metrics(metrics_path, metrics)
    except OSError as exc:
        warn(f"apac: error: cannot write {metrics_path}: {exc.strerror or exc}")
    return metrics


def write_processes(out_dir: Path, pids: dict[str, int]) -> None:
    """``<out>/processes.json``, the PIDs of the run's processes, written whole or not at all
    (a temporary file renamed over it): a reader polling for it (a test's harness, ``apac
    start``) never reads half of it."""
    tmp = out_dir / "processes.json.tmp"
    tmp.write_text(json.dumps(pids) + "\n")
    os.replace(tmp, out_dir / "processes.json")

