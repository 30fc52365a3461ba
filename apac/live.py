"""``apac run --live [PORT]``: the run served live to Foxglove (the ``foxglove-sdk`` extra).

A Foxglove WebSocket server on 127.0.0.1 (never another interface) publishes, decimated to
about ``LIVE_RATE_HZ`` of simulated time, what the MCAP holds (:mod:`apac.telemetry`):

- ``/apac/joints`` (``apac.JointsCycle``): q, q_d, the error, the commands, the fault bits;
- ``/joint_states`` (``foxglove.JointStates``), ``/tf`` (``foxglove.FrameTransforms``: the
  URDF's tree, fixed joints included, Pinocchio forward kinematics) and
  ``/robot_description`` (the URDF, every second), so the 3D panel shows the robot moving.

Each APAC joint's ``K`` and ``Lambda`` are live parameters named ``<joint>/K`` and
``<joint>/Lambda``. A change set from Foxglove's parameter panel is queued by the server's
thread; the run takes the queue between two cycles (:meth:`LiveServer.take_changes`), applies
it to the joint's law (``JointController.set_params``) before that cycle's command, and logs
it with its cycle (``/apac/params`` in the MCAP, ``param_changes`` in metrics.json).

In a distributed run (``--transport zenoh``) the plant process serves: :class:`PlantLive`
stands in for its recorder, tags each change for cycle c + :data:`PARAM_LEAD_CYCLES`, logs it
with that cycle and forwards it to that joint's agent only (``apac/<robot>/<joint>/param``,
``joint_agent.live.LiveGains`` applies it before that cycle's command).

The run is paced to (at most) real time while it is live (a viewer watches it; the lockstep
arithmetic does not depend on wall time, so the numbers are those of the unpaced run until the
first change).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

import orjson

from contract.errors import InputError
from contract.messages import ParamMsg
from contract.vocabulary import LIVE_GAINS

from .telemetry import (
    FRAME_TRANSFORMS_SCHEMA,
    JOINT_STATE_SCHEMA,
    JOINT_STATES_TOPIC,
    SCHEMA_NAME,
    STRING_SCHEMA,
    TF_TOPIC,
    TOPIC,
    URDF_TOPIC,
    McapExtras,
    _schema,
    _stamp,
    joint_states,
)

LIVE_HOST = "127.0.0.1"
LIVE_RATE_HZ = 50.0
"""Messages per second of simulated time on each live channel (the hot loop stays cheap)."""
DEFAULT_LIVE_PORT = 8765



class LiveError(InputError):
    """``--live`` cannot be served (the extra is missing, the port is taken, ...)."""


def check_live_port(port: int) -> None:
    """Refuse, before a distributed run starts anything, a ``--live`` the plant could not serve:
    the extra missing, or ``127.0.0.1:port`` taken (one line, exit 2; 0 = any free port)."""
    import importlib.util
    import socket

    if importlib.util.find_spec("foxglove") is None:
        raise LiveError("--live: needs the foxglove-sdk extra (pip install 'apac-bus[live]')")
    if port == 0:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        # as the server binds (SO_REUSEADDR): a TIME-WAIT socket of a run just ended on
        # this port does not stop the next one; a listening socket still does
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LIVE_HOST, port))
        except OSError as exc:
            raise LiveError(f"--live = {port}: cannot serve on {LIVE_HOST}:{port} "
                            f"({exc.strerror or exc})") from exc


def parse_param_name(name: str, joints: list[str],
                     live: tuple[str, ...] = LIVE_GAINS) -> tuple[int, str] | None:
    """``"<joint>/K"`` -> (joint index, ``"K"``); None for any other name (``live``: the
    law's live parameters)."""
    joint, _, gain = name.rpartition("/")
    if gain not in live or joint not in joints:
        return None
    return joints.index(joint), gain


def load_param_schedule(path: str | Path, joints: list[str], cycles: int,
                        live: tuple[str, ...] = LIVE_GAINS
                        ) -> dict[int, list[tuple[int, str, float]]]:
    """The ``param_changes`` of a run's metrics.json (or a JSON list of them), by cycle:
    ``apac run --params-from`` replays them at the same cycles (a live run, reproduced).

    Raises
    ------
    LiveError
        The file cannot be read, or an entry names another joint or gain, a cycle outside
        the run or a value that is not > 0 (one line).
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise LiveError(f"--params-from = {path}: cannot read it as JSON ({exc})") from exc
    entries = data.get("param_changes", []) if isinstance(data, dict) else data
    out: dict[int, list[tuple[int, str, float]]] = {}
    for i, e in enumerate(entries if isinstance(entries, list) else [None]):
        ok = isinstance(e, dict) and {"cycle", "joint", "name", "value"} <= set(e)
        target = parse_param_name(f"{e['joint']}/{e['name']}", joints, live) if ok else None
        cycle, value = (e.get("cycle"), e.get("value")) if ok else (None, None)
        if (target is None or not isinstance(cycle, int) or not 0 <= cycle < cycles
                or not isinstance(value, (int, float)) or not math.isfinite(value)
                or not value > 0):
            raise LiveError(f"--params-from = {path}: param_changes[{i}] = {e!r}: need "
                            f"cycle in 0 .. {cycles - 1}, joint in {', '.join(joints)}, name "
                            f"in {', '.join(live)} and a value > 0")
        out.setdefault(cycle, []).append((target[0], target[1], float(value)))
    return out


GainCheck = Callable[[list[dict[str, float] | None]], list[str]]
"""The sampled-data check of a set of live gains (per joint, None: no live gains): the
violations they would bring, as the loader words them (empty: the gains are fine)."""


def sampled_data_check(cfg: Any, modes: list[str]) -> GainCheck:
    """The loader's sampled-data check (``apac.build.sampled_data_warnings``) for live gains:
    a change is refused when it brings a violation the config's own gains do not have (the
    robot model is built once, here)."""
    from .build import build_model, sampled_data_warnings

    model = build_model(cfg)

    def kind(line: str) -> str:
        return line.split(" = ", 1)[0]

    own = {kind(w) for w in sampled_data_warnings(cfg, model, modes)}

    def check(gains: list[dict[str, float] | None]) -> list[str]:
        joints = tuple(
            j if g is None else replace(j, apac=replace(j.apac, K=g.get("K", j.apac.K),
                                                        Lambda=g.get("Lambda", j.apac.Lambda)))
            for j, g in zip(cfg.joints, gains, strict=True))
        lines = sampled_data_warnings(replace(cfg, joints=joints), model, modes)
        return [w.removeprefix("warning: ") for w in lines if kind(w) not in own]

    return check


class _Listener:
    """The server's callbacks (run on the server's thread). Every callback of the SDK's
    ``foxglove.websocket.ServerListener`` is here (the SDK calls each one it has a message
    for, and logs ``Callback failed`` for one that is missing): parameters get / set do the
    work, subscriptions are counted per topic, the others do nothing."""

    def __init__(self, live: LiveServer) -> None:
        self.live = live

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.live.subscribed(channel.topic, +1)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.live.subscribed(channel.topic, -1)

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        return None

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        return None

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        return None

    def on_get_parameters(self, client: Any, param_names: list[str],
                          request_id: str | None = None) -> list[Any]:
        return self.live.parameters(param_names)

    def on_set_parameters(self, client: Any, parameters: list[Any],
                          request_id: str | None = None) -> list[Any]:
        for p in parameters:
            self.live.request(p.name, p.get_value())
        return self.live.parameters([])

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        return None

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        return None

    def on_connection_graph_subscribe(self) -> None:
        return None

    def on_connection_graph_unsubscribe(self) -> None:
        return None

    def on_playback_control_request(self, playback_control_request: Any) -> None:
        return None


class LiveServer:
    """The live Foxglove server of one run (one process: the one that holds the data).

    Parameters
    ----------
    port : int
        TCP port on 127.0.0.1 (0: any free port, see :attr:`port`).
    robot : str
    joint_names : list of str
    gains : list of dict or None
        Per joint, its live gains ``{"K": ..., "Lambda": ...}`` (None: no live gains, e.g. PD).
    control_period_s : float
    extras : McapExtras
        Units, torque constants, URDF and kinematics (as for the MCAP).
    pace : bool
        Hold the run to real time (see the module doc).
    check : callable or None
        The sampled-data check of a change (:func:`sampled_data_check`; None: values > 0 only).
    """

    def __init__(self, port: int, robot: str, joint_names: list[str],
                 gains: list[dict[str, float] | None], control_period_s: float,
                 extras: McapExtras, pace: bool = True, check: GainCheck | None = None) -> None:
        try:
            import foxglove
            from foxglove.websocket import Capability
        except ImportError as exc:  # the optional extra
            raise LiveError("--live: needs the foxglove-sdk extra "
                            "(pip install 'apac-bus[live]')") from exc
        self._fx = foxglove
        self.joint_names = list(joint_names)
        self.gains = [None if g is None else dict(g) for g in gains]
        self.live = tuple(dict.fromkeys(n for g in self.gains if g for n in g))
        self.control_period_s = float(control_period_s)
        self.every = max(1, int(round(1.0 / (LIVE_RATE_HZ * self.control_period_s))))
        self.extras = extras
        self.pace = pace
        self._lock = threading.Lock()
        self._queue: list[tuple[int, str, float, float]] = []
        self.check = check
        self.rejected: list[str] = []
        self.rejected_reasons: list[dict[str, Any]] = []
        self.subscribers: dict[str, int] = {}
        self._ctx = foxglove.Context()
        self.server: Any = None
        try:
            self.server = foxglove.start_server(
                name=f"apac {robot}", host=LIVE_HOST, port=int(port),
                capabilities=[Capability.Parameters], server_listener=cast(Any, _Listener(self)),
                context=self._ctx)
        except Exception as exc:  # the SDK raises RuntimeError on a bind failure
            raise LiveError(f"--live = {port}: cannot serve on {LIVE_HOST}:{port} "
                            f"({exc})") from exc
        self.port = int(self.server.port)
        n = len(self.joint_names)

        def channel(topic: str, schema: dict) -> Any:
            return foxglove.Channel(
                topic, message_encoding="json", context=self._ctx,
                schema=foxglove.Schema(name=schema["title"], encoding="jsonschema",
                                       data=json.dumps(schema).encode()))

        joints_schema = json.loads(_schema(n, extras.command_units))
        joints_schema.setdefault("title", SCHEMA_NAME)
        self._joints = channel(TOPIC, joints_schema)
        self._joint_states = channel(JOINT_STATES_TOPIC, JOINT_STATE_SCHEMA)
        self._tf = channel(TF_TOPIC, FRAME_TRANSFORMS_SCHEMA)
        self._urdf = channel(URDF_TOPIC, STRING_SCHEMA)
        self._urdf_msg = orjson.dumps({"data": extras.urdf_text})
        self._urdf_wall = -math.inf
        self._t0: float | None = None

    # -- parameters (server thread) ---------------------------------------------------------
    def parameters(self, names: list[str]) -> list[Any]:
        """The live parameters ``names`` (all when empty) with their current values."""
        Parameter = self._fx.websocket.Parameter
        out = []
        with self._lock:
            for k, g in enumerate(self.gains):
                if g is None:
                    continue
                for gain in g:
                    name = f"{self.joint_names[k]}/{gain}"
                    if not names or name in names:
                        out.append(Parameter(name, value=float(g[gain])))
        return out

    def subscribed(self, topic: str, delta: int) -> None:
        """Count a client's subscribe (+1) or unsubscribe (-1) of ``topic``."""
        with self._lock:
            self.subscribers[topic] = self.subscribers.get(topic, 0) + delta

    def request(self, name: str, value: Any) -> bool:
        """Queue a change of ``name`` to ``value``. Refused, counted and its reason sent to the
        clients (a warning status) unless it names a live gain of an APAC joint, the value is
        a finite number > 0 and the gains with it pass the sampled-data check."""
        reason = self.refusal(name, value)
        if reason is not None:
            with self._lock:
                self.rejected.append(name)
                self.rejected_reasons.append({"name": name, "value": repr(value),
                                              "reason": reason})
            self._status(f"{name} = {value!r} refused: {reason}")
            return False
        target = parse_param_name(name, self.joint_names, self.live)
        assert target is not None
        with self._lock:
            self._queue.append((target[0], target[1], float(value), time.monotonic()))
        return True

    def refusal(self, name: str, value: Any) -> str | None:
        """Why a change of ``name`` to ``value`` is refused (None: it is not)."""
        target = parse_param_name(name, self.joint_names, self.live)
        if target is None or target[1] not in (self.gains[target[0]] or {}):
            live = [f"{self.joint_names[k]}/{gain}" for k, g in enumerate(self.gains)
                    if g is not None for gain in g]
            return f"not a live gain (live: {', '.join(live) or 'none'})"
        if (not isinstance(value, (int, float)) or isinstance(value, bool)
                or not math.isfinite(value) or not value > 0):
            return "need a finite number > 0"
        if self.check is None:
            return None
        with self._lock:  # the gains as they will be once the queue is taken, with this one
            gains = [None if g is None else dict(g) for g in self.gains]
            for k, gain, v, _t in self._queue:
                cast(dict, gains[k])[gain] = v
        cast(dict, gains[target[0]])[target[1]] = float(value)
        problems = self.check(gains)
        return "; ".join(problems) if problems else None

    def _status(self, message: str) -> None:
        server = self.server
        if server is not None:
            server.publish_status(message, self._fx.StatusLevel.Warning)

    # -- the run's thread -------------------------------------------------------------------
    def take_changes(self) -> list[tuple[int, str, float]]:
        """The queued changes (joint index, gain, value), oldest first; empties the queue."""
        return [(k, gain, value) for k, gain, value, _t in self.take_timed()]

    def take_timed(self) -> list[tuple[int, str, float, float]]:
        """As :meth:`take_changes`, each with the ``time.monotonic()`` of its request."""
        if not self._queue:  # unlocked peek: the hot loop pays one list test
            return []
        with self._lock:
            out, self._queue = self._queue, []
            for k, gain, value, _t in out:
                g = self.gains[k]
                assert g is not None
                g[gain] = value
        return out

    def publish_values(self) -> None:
        """Tell the clients the current values (after changes were applied)."""
        self.server.publish_parameter_values(self.parameters([]))

    def publish(self, c: int, q: list[float], qdot: list[float], current: list[float],
                command: list[float], fault: list[int], q_d: list[float]) -> None:
        """Cycle ``c``'s data (every :attr:`every`-th cycle only); paces the run."""
        if c % self.every:
            return
        Tc = self.control_period_s
        t = c * Tc
        ns = int(round(t * 1e9))
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = now - t
        if self.pace:
            ahead = self._t0 + t - now
            if ahead > 0:
                time.sleep(ahead)
        names = self.joint_names
        err = [a - b for a, b in zip(q, q_d, strict=True)]
        self._joints.log(orjson.dumps(
            {"cycle": c, "t": t, "joints": names, "q": q, "qdot": qdot, "current": current,
             "q_d": q_d, "error": err, "command": command, "fault": fault}), log_time=ns)
        h = self.extras.torque_constants
        self._joint_states.log(orjson.dumps(joint_states(
            names, q, qdot, [hk * ik for hk, ik in zip(h, current, strict=True)], _stamp(ns))),
            log_time=ns)
        tf = self.extras.kinematics.transforms(q, ns)
        self._tf.log(orjson.dumps({"transforms": tf}), log_time=ns)
        if now - self._urdf_wall >= 1.0:  # late subscribers get the robot within a second
            self._urdf_wall = now
            self._urdf.log(self._urdf_msg, log_time=ns)

    def close(self) -> None:
        """Stop the server (idempotent)."""
        server, self.server = getattr(self, "server", None), None
        if server is not None:
            server.stop()


PARAM_LEAD_CYCLES = 3
"""Distributed runs: a change taken from the server while the plant closes cycle c takes
effect at cycle c + 3. The plant sends it before the states of c + 1 go out; in lockstep the
states of c + 3 go out only after the commands of c + 1 and c + 2 are in, so the change is at
the agent (one Zenoh session, one link) long before the state it waits for."""

REALTIME_LEAD_S = 0.02
"""Real-time clock: the lead is at least this much wall time (the cycles do not wait)."""


class PlantLive:
    """The plant process's side of ``--live`` and ``--params-from`` (a distributed run).

    It stands in for the plant's recorder in ``plant_sim.server.serve_plant`` (the loop calls
    :meth:`record` once per cycle, with the cycle's sample and its applied commands, after
    the cycle's commands are in), so the loop itself is unchanged:

    - every :attr:`LiveServer.every`-th cycle it publishes the cycle to Foxglove;
    - each change queued by the server is tagged for cycle c + lead (:data:`PARAM_LEAD_CYCLES`
      in lockstep), sent on ``apac/<robot>/<joint>/param`` to that joint's agent only
      (``ParamMsg``; the agent applies it before that cycle's command, as the in-process run
      does) and logged with that cycle (``/apac/params``, ``param_changes``);
    - when cycle c + lead closes (its commands, computed with the new gain, are in), the time
      from the request to that moment is kept (:attr:`delays_s`) and the new values are
      published back to the clients;
    - a replay's changes (``--params-from``) are all sent before the start (:meth:`start`).

    The log entries are written to the MCAP by the thread that flushes the telemetry (the
    loop records on the bus thread and flushes on its own: one writer, one thread).

    Parameters
    ----------
    recorder : RunRecorder
    port : the plant port (needs ``send_param(k, ParamMsg)``)
    joints : list of str
    references : list
        Each joint's desired trajectory (``sample(t)[0]`` is q_d).
    cycles : int
    control_period_s : float
    live : LiveServer or None
    schedule : dict or None
        ``load_param_schedule``'s replay, by cycle.
    lead : int
        Cycles between a change's take and its effect.
    """

    def __init__(self, recorder: Any, port: Any, joints: list[str], references: list[Any],
                 cycles: int, control_period_s: float, live: LiveServer | None = None,
                 schedule: dict[int, list[tuple[int, str, float]]] | None = None,
                 lead: int = PARAM_LEAD_CYCLES) -> None:
        self.recorder = recorder
        self.flush_cycles = recorder.flush_cycles
        self.port = port
        self.joints = list(joints)
        self.references = list(references)
        self.cycles = int(cycles)
        self.control_period_s = float(control_period_s)
        self.live = live
        self.schedule = dict(schedule or {})
        self.lead = int(lead)
        self.delays_s: list[dict[str, Any]] = []
        self._inflight: list[tuple[int, float]] = []  # (cycle, request time), by cycle
        self._unlogged: list[dict[str, Any]] = []
        self._log_lock = threading.Lock()

    # -- the Recorder protocol of plant_sim.server ------------------------------------------
    @property
    def count(self) -> int:
        return int(self.recorder.count)

    @count.setter
    def count(self, value: int) -> None:
        self.recorder.count = value

    def pending(self) -> int:
        return int(self.recorder.pending())

    def flush(self, max_cycles: int | None = None) -> None:
        self.drain()
        self.recorder.flush(max_cycles)

    def record(self, q: Any, qdot: Any, current: Any, command: Any, fault: Any,
               autoflush: bool = True, desired: Any = None) -> None:
        """Record cycle c (= the recorder's count), then the live work of that cycle."""
        c = self.recorder.count
        self.recorder.record(q, qdot, current, command, fault, autoflush, desired)
        live = self.live
        if live is None:
            return
        if c % live.every == 0:
            t = c * self.control_period_s
            live.publish(c, list(q), list(qdot), list(current), list(command), list(fault),
                         [r.sample(t)[0] for r in self.references])
        tag = c + self.lead
        if live._queue and tag < self.cycles:  # unlocked peek, as take_timed's
            for k, gain, value, t_request in live.take_timed():
                self._send(tag, k, gain, value)
                self._inflight.append((tag, t_request))
        if self._inflight and self._inflight[0][0] <= c:
            now = time.monotonic()
            while self._inflight and self._inflight[0][0] <= c:
                cycle, t_request = self._inflight.pop(0)
                self.delays_s.append({"cycle": cycle, "delay_s": now - t_request})
            live.publish_values()

    # -- the plant's thread ------------------------------------------------------------------
    def start(self) -> None:
        """Send every change of the replay schedule (before the start: the agents hold each
        until its cycle)."""
        for cycle in sorted(self.schedule):
            for k, gain, value in self.schedule[cycle]:
                self._send(cycle, k, gain, value)

    def drain(self) -> None:
        """Write the logged changes into the telemetry (the flushing thread)."""
        if not self._unlogged:
            return
        with self._log_lock:
            out, self._unlogged = self._unlogged, []
        for change in out:
            self.recorder.record_param(change)

    def close(self) -> None:
        """Write what is left of the log and stop the server (idempotent)."""
        self.drain()
        if self.live is not None:
            self.live.close()

    def metrics(self) -> dict[str, Any]:
        """For ``metrics.json``: ``param_changes`` (as logged: the replay's input), and with
        ``--live`` the refused requests and each change's delay from its request to the close
        of its cycle (``param_apply_delay_s``)."""
        self.drain()
        out: dict[str, Any] = {"param_changes": list(self.recorder.param_changes),
                               "param_lead_cycles": self.lead}
        if self.live is not None:
            out["live_rejected"] = list(self.live.rejected)
            out["live_rejected_reasons"] = list(self.live.rejected_reasons)
            out["param_apply_delay_s"] = list(self.delays_s)
        return out

    def _send(self, cycle: int, k: int, gain: str, value: float) -> None:
        self.port.send_param(k, ParamMsg(cycle, self.joints[k], gain, value))
        with self._log_lock:
            self._unlogged.append({"cycle": cycle, "joint": self.joints[k], "name": gain,
                                   "value": value})
