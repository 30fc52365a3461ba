"""Zenoh ports of the plant and of one joint agent (the I/O shell around the codecs).

Key expressions (``bus.zenoh.session.key``): ``apac/<robot>/<joint>/{state,cmd,info,ready}``,
``apac/<robot>/control`` and ``apac/<robot>/run`` (the plant's run info), and with ``--live``
``apac/<robot>/<joint>/param`` (plant -> that joint's agent: a live gain change); every
agent holds a liveliness token ``apac/<robot>/<joint>/agent/<mode>`` while it runs (``apac
ls`` lists them). Agent k declares subscribers on *its own* joint's keys only.

Zenoh delivers samples on its own threads; the callbacks here only put the raw payload on a
``queue.SimpleQueue``. Decoding, validation and every decision happen on the owner's thread, so
the ports are the only code that knows about Zenoh.
"""

from __future__ import annotations

import json
import os
import queue
import secrets
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from contract.messages import (
    ClearFaultMsg,
    CommandMsg,
    ControlMsg,
    DriveCapabilities,
    MessageError,
    ParamMsg,
    ReadyMsg,
    RunInfoMsg,
    StateMsg,
)
from contract.ports import (
    AgentEvent,
    AgentPortBase,
    CommandHandler,
    PlantEvent,
    PlantPortBase,
    StateHandler,
)

from ..errors import BusConfigError
from .secure import TOKEN_ENV, TOKENS_ENV
from .session import control_key, key, listener_limits, open_session, run_key, zenoh_config

RUN_QUERY_TIMEOUT_S = 1.0
"""How long a plant asks whether another plant of its robot is on the network, and an agent
asks for the run its plant serves."""


def query_run_info(session: zenoh.Session, robot: str,
                   timeout: float = RUN_QUERY_TIMEOUT_S) -> list[RunInfoMsg]:
    """The run info of every plant of ``robot`` (``"*"``: of every robot) reachable from
    ``session`` (malformed replies are skipped)."""
    found = []
    for reply in session.get(run_key(robot), timeout=timeout):
        if reply.ok is not None:
            try:
                found.append(RunInfoMsg.decode(reply.ok.payload.to_bytes()))
            except MessageError:
                continue
    return found


REBIND_SILENCE_S = 0.5
"""By hand (no ``$APAC_SESSION_TOKENS``): a ready or a command from a new session re-binds a
joint only when the bound session has sent nothing for this long (a restarted agent replaces a
dead one; a second session beside a live agent is refused)."""


class RobotInUseError(BusConfigError):
    """Another plant of the same robot is on this Zenoh network (one line, exit 2)."""


def _publisher(session: zenoh.Session, k: str) -> zenoh.Publisher:
    return session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                     express=True)


class _ZenohPort:
    """What both ports share: the event queue filled by the subscriber callbacks, and the
    session."""

    events: queue.SimpleQueue
    session: zenoh.Session
    dropped: Counter  # the Zenoh ports pass payloads on undecoded: the handlers count drops
    endpoint: str = ""

    def metrics_extra(self) -> dict[str, Any]:
        """Nothing Zenoh-specific goes to ``metrics.json``."""
        return {}

    def recv(self, timeout: float) -> Any:
        """Next queued event (plant: ``("ready" | "clear_fault", joint_index, payload)``;
        agent: ``("control" | "state", payload)``), or None after ``timeout`` s."""
        if timeout <= 0.0 and self.events.empty():  # the plant polls every cycle: no
            return None  # exception raised and caught when nothing is queued (the usual case)
        try:
            return self.events.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    def close(self) -> None:
        """Close the Zenoh session."""
        try:
            self.session.close()
        except Exception:  # noqa: BLE001 - closing at exit must not raise
            pass


class ZenohPlantPort(_ZenohPort, PlantPortBase):
    """The plant's side: serves ``info``, publishes states, collects commands and readiness.

    Parameters
    ----------
    robot : str
        Robot name (key prefix).
    joints : list of str
        Joint names, in model order.
    capabilities : list of DriveCapabilities
        Each drive's capabilities, answered by the ``info`` queryables.
    listen, connect : list of str, optional
        Zenoh endpoints; ``config_file`` switches to a JSON5 Zenoh config (router/client).
    run_info : RunInfoMsg, optional
        The run this plant serves, answered by ``apac/<robot>/run``; before declaring it the
        plant asks the network and refuses to start (:class:`RobotInUseError`) when another
        plant of the same robot answers.
    """

    forwards_params = True  # send_param: apac/<robot>/<joint>/param

    def __init__(self, robot: str, joints: Sequence[str],
                 capabilities: Sequence[DriveCapabilities], listen: list[str] | None = None,
                 connect: list[str] | None = None, config_file: str | None = None,
                 low_latency: bool = False, run_info: RunInfoMsg | None = None) -> None:
        self.robot = robot
        self.joints = list(joints)
        self.index = {j: k for k, j in enumerate(self.joints)}
        # the listener faces whoever reaches the port: Zenoh's accept limits (a raw TCP
        # flood holds a few handshake slots for a second, never the agents' sessions)
        self.session = zenoh.open(listener_limits(
            zenoh_config(listen=listen, connect=connect, config_file=config_file,
                         low_latency=low_latency), len(self.joints)))
        self.endpoint = (listen or [""])[0]
        self.dropped = Counter()
        self.unbound_by_joint: Counter = Counter()  # unbound_sender, by the joint's key
        self.events: queue.SimpleQueue[PlantEvent] = queue.SimpleQueue()
        s = self.session
        self._run_queryable: zenoh.Queryable[None] | None = None
        if run_info is not None:
            other = query_run_info(s, robot)
            if other:
                o = other[0]
                self.close()
                raise RobotInUseError(
                    f"robot {robot!r}: another plant of this robot is on the Zenoh network "
                    f"(pid {o.pid}, {o.cycles} cycles, {o.clock}); stop it, or give this run "
                    f"another robot.name or network")
            run_payload = run_info.encode()
            self._run_queryable = s.declare_queryable(
                run_key(robot), lambda q: q.reply(run_key(robot), run_payload))
        self._info = [c.encode() for c in capabilities]
        self._queryables = [s.declare_queryable(key(robot, j, "info"), self._answer(k))
                            for k, j in enumerate(self.joints)]
        self._state_pubs = [_publisher(s, key(robot, j, "state")) for j in self.joints]
        self._control_pub = _publisher(s, control_key(robot))
        # joint k's param publisher, declared on first use (a run without --live declares none)
        self._param_pubs: dict[int, zenoh.Publisher] = {}
        self._command_handler: CommandHandler | None = None
        # joint k is bound to the session token of the first ready message it got (the agent
        # that passed the start barrier); commands, readies and clears without it are
        # counted as ``unbound_sender`` and dropped
        # (a supervised run pre-binds every joint: $APAC_SESSION_TOKENS, {joint: hex})
        self.bound: list[bytes | None] = [None] * len(self.joints)
        self._fixed = [False] * len(self.joints)
        self._heard = [0.0] * len(self.joints)  # monotonic time of the bound sender's last
        for j, hex_token in json.loads(os.environ.get(TOKENS_ENV) or "{}").items():
            if j in self.index:
                self.bound[self.index[j]] = bytes.fromhex(hex_token)
                self._fixed[self.index[j]] = True
        self._subs: list[zenoh.Subscriber[None]] = []
        # (mypy cannot infer a lambda with default arguments against the overloads of
        # declare_subscriber: the two ignores below)
        for k, j in enumerate(self.joints):
            self._subs.append(s.declare_subscriber(
                key(robot, j, "cmd"), lambda smp, k=k: self._on_cmd(k, smp)))  # type: ignore[misc]
            for kind in ("ready", "clear_fault"):
                self._subs.append(s.declare_subscriber(
                    key(robot, j, kind),
                    lambda smp, k=k, kind=kind:  # type: ignore[misc]
                    self._on_input(kind, k, smp)))

    @property
    def prebound(self) -> bool:
        """Every joint bound before any ready, to the token its supervisor handed its agent
        ($APAC_SESSION_TOKENS); False for a plant started by hand, whose first readies bind."""
        return all(self._fixed)

    def _sender_ok(self, k: int, sample: zenoh.Sample, bind: bool = False) -> bool:
        att = sample.attachment
        token = att.to_bytes() if att is not None else None
        bound = self.bound[k]
        now = time.monotonic()
        if token is not None and token == bound:  # the usual message: from the bound
            self._heard[k] = now  # session (re-binding it to itself would change nothing)
            return True
        if bind and token and (bound is None or (
                not self._fixed[k] and now - self._heard[k] > REBIND_SILENCE_S)):
            # unbound, or (by hand, no pre-bound token) a restarted agent whose predecessor
            # has been silent for REBIND_SILENCE_S: bind to the new session
            self.bound[k] = bound = token
        if bound is None and not bind:  # no ready yet: nothing to check against (no cycle
            return True  # is open before the start barrier, which binds every joint)
        if token is not None and token == bound:
            self._heard[k] = now
            return True
        self.dropped["unbound_sender"] += 1
        self.unbound_by_joint[self.joints[k]] += 1
        return False

    def metrics_extra(self) -> dict[str, Any]:
        """``unbound_sender_by_joint``: the messages without the joint's bound session token
        (another session's, e.g. an outside agent's put on a joint not its own), by joint."""
        return {"unbound_sender_by_joint": dict(self.unbound_by_joint)}

    def _on_input(self, kind: str, k: int, sample: zenoh.Sample) -> None:
        if self._sender_ok(k, sample, bind=kind == "ready"):
            self.events.put((kind, k, sample.payload.to_bytes()))

    def _on_cmd(self, k: int, sample: zenoh.Sample) -> None:
        handler = self._command_handler
        # a command re-binds like a ready (by hand, after REBIND_SILENCE_S): a restarted
        # agent's ready may have come too soon after its predecessor's last message
        if handler is not None and self._sender_ok(k, sample, bind=self.bound[k] is not None):
            handler(k, sample.payload.to_bytes())

    def on_command(self, handler: CommandHandler | None) -> None:
        """Register ``handler(joint_index, payload)``, called on the bus thread for every
        command sample (no thread hand-off on the hot path)."""
        self._command_handler = handler

    def _answer(self, k: int) -> Callable[[zenoh.Query], None]:
        payload = self._info[k]
        own = key(self.robot, self.joints[k], "info")  # a query `apac/<r>/*/info` gets
        # one reply per joint, each under its joint's own key

        def reply(query: zenoh.Query) -> None:
            query.reply(own, payload)

        return reply

    def publish_state(self, k: int, msg: StateMsg) -> None:
        """Send joint k's state."""
        self._state_pubs[k].put(msg.encode())

    def publish_state_payload(self, k: int, payload: bytes) -> None:
        """Send joint k's state already encoded (the plant's hot path: the bytes of
        ``StateMsg(...).encode()``, ``contract.messages.state_payload``)."""
        self._state_pubs[k].put(payload)

    def send_control(self, kind: str, reason: str = "") -> None:
        """Broadcast start / stop to every agent."""
        self._control_pub.put(ControlMsg(kind, reason).encode())

    def send_param(self, k: int, msg: ParamMsg) -> None:
        """Send joint k's live gain change on ``apac/<robot>/<k>/param`` (``apac run
        --live``), with joint k's session token as its attachment: only k's agent may
        subscribe to that key (ACL), and it drops a change without its own token."""
        pub = self._param_pubs.get(k)
        if pub is None:  # declared on first use
            pub = self._param_pubs[k] = _publisher(self.session,
                                                   key(self.robot, self.joints[k], "param"))
        token = self.bound[k]
        pub.put(msg.encode(), attachment=token)



class ZenohAgentPort(_ZenohPort, AgentPortBase):
    """Joint k's side: asks its drive's ``info``, receives its states, sends its commands.

    Only joint k's keys are subscribed (decentralized for real). Every ready, clear and
    command carries this agent's session token as a Zenoh attachment (``token``, default the
    hex of ``$APAC_SESSION_TOKEN`` given by the supervisor, else a fresh random one): the plant
    binds the joint to the token of the ready that passed the start barrier. The token goes
    only on this joint's own input keys, which only the plant may subscribe to.
    """

    forwards_params = True  # on_param: apac/<robot>/<joint>/param

    def __init__(self, robot: str, joint: str, listen: list[str] | None = None,
                 connect: list[str] | None = None, config_file: str | None = None,
                 low_latency: bool = False, token: bytes | None = None) -> None:
        self.robot = robot
        self.joint = joint
        if token is None:
            env = os.environ.get(TOKEN_ENV, "")
            token = bytes.fromhex(env) if env else secrets.token_bytes(16)
        self.token = token
        self._attachment = zenoh.ZBytes(token)  # built once: every command carries it
        self.session = open_session(listen=listen, connect=connect, config_file=config_file,
                                    low_latency=low_latency)
        self.dropped = Counter()
        self.events: queue.SimpleQueue[AgentEvent] = queue.SimpleQueue()
        put = self.events.put
        s = self.session
        self.subscribed_keys = [key(robot, joint, "state"), control_key(robot)]
        self._state_handler: StateHandler | None = None
        self._subs = [
            s.declare_subscriber(self.subscribed_keys[0], self._on_state),
            s.declare_subscriber(self.subscribed_keys[1],
                                 lambda smp: put(("control", smp.payload.to_bytes()))),
        ]
        self._cmd_pub = _publisher(s, key(robot, joint, "cmd"))
        self._token: zenoh.LivelinessToken | None = None
        self._ready_pub = _publisher(s, key(robot, joint, "ready"))
        self._clear_pub = _publisher(s, key(robot, joint, "clear_fault"))

    def _on_state(self, sample: zenoh.Sample) -> None:
        handler = self._state_handler
        payload = sample.payload.to_bytes()
        if handler is not None:
            handler(payload)
        else:
            self.events.put(("state", payload))

    def on_state(self, handler: StateHandler | None) -> None:
        """Register ``handler(payload)``, called on the bus thread for every state sample of
        this joint (the agent computes and sends its command right there)."""
        self._state_handler = handler

    def query_capabilities(self, timeout: float) -> DriveCapabilities | None:
        """Ask the drive's ``info`` queryable until it answers or ``timeout`` s pass."""
        deadline = time.monotonic() + timeout
        k = key(self.robot, self.joint, "info")
        while time.monotonic() < deadline:
            replies = self.session.get(k, timeout=min(1.0, max(0.05, deadline -
                                                               time.monotonic())))
            for reply in replies:
                if reply.ok is not None:
                    try:
                        return DriveCapabilities.decode(reply.ok.payload.to_bytes())
                    except MessageError:
                        continue
            time.sleep(0.05)
        return None

    def query_run_info(self, timeout: float = RUN_QUERY_TIMEOUT_S) -> RunInfoMsg | None:
        """The run the plant of this robot serves (None: no plant answered)."""
        found = query_run_info(self.session, self.robot, timeout)
        return found[0] if found else None

    def announce_ready(self, mode: str, pid: int) -> None:
        """Tell the plant this agent is set up, with its selected mode (and hold the liveliness
        token ``apac/<robot>/<joint>/agent/<mode>`` from now on)."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(
                f"{key(self.robot, self.joint, 'agent')}/{mode}")
        self._ready_pub.put(ReadyMsg(self.joint, mode, pid).encode(), attachment=self.token)

    def clear_fault(self) -> None:
        """Ask this joint's drive to clear its latched fault (explicit re-arm)."""
        self._clear_pub.put(ClearFaultMsg(self.joint).encode(), attachment=self.token)

    def send_command(self, msg: CommandMsg) -> None:
        """Send this joint's command."""
        self._cmd_pub.put(msg.encode(), attachment=self._attachment)

    def send_command_payload(self, payload: bytes) -> None:
        """Send a command payload already encoded: the bytes of ``CommandMsg(...).encode()``
        (``contract.messages.command_payload``, or the agent's compiled usual cycle,
        ``joint_agent.hot``)."""
        self._cmd_pub.put(payload, attachment=self._attachment)

    def on_param(self, handler: Callable[[ParamMsg], Any]) -> None:
        """Subscribe to this joint's live gain changes (``apac/<robot>/<joint>/param``,
        ``apac agent --live-params``; call it before the first ready so that no change of the
        run is missed). ``handler(msg)`` runs on the bus thread for each valid change that
        carries this agent's session token (the plant sends the joint's bound token); one
        without it is counted ``forged_param``, a malformed one ``malformed_param``, one for
        another joint ``wrong_joint_param``, and dropped."""
        k = key(self.robot, self.joint, "param")
        dropped = self.dropped

        def on_sample(sample: zenoh.Sample) -> None:
            att = sample.attachment
            if att is None or att.to_bytes() != self.token:
                dropped["forged_param"] += 1
                return
            try:
                msg = ParamMsg.decode(sample.payload.to_bytes())
            except MessageError:
                dropped["malformed_param"] += 1
                return
            if msg.joint != self.joint:
                dropped["wrong_joint_param"] += 1
                return
            handler(msg)

        self.subscribed_keys.append(k)
        self._subs.append(self.session.declare_subscriber(k, on_sample))

