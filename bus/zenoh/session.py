"""Zenoh sessions, configurations and key expressions of APAC-bus (eclipse-zenoh 1.x).

Defaults follow the machine rules of the project: *peer* mode on loopback with explicit
``tcp/127.0.0.1:<port>`` endpoints and **multicast scouting off** in every configuration
this module builds. A JSON5 configuration file switches to router/client mode across
several hosts (see ``configs/zenoh/*.json5`` and ``docs/zenoh.md``); a file that enables
multicast scouting is refused.

Key expressions::

    apac/<robot>/<joint>/state    StateMsg    plant -> agent
    apac/<robot>/<joint>/cmd      CommandMsg  agent -> plant
    apac/<robot>/<joint>/info     DriveCapabilities     queryable of the plant
    apac/<robot>/<joint>/ready    ReadyMsg    agent -> plant
    apac/<robot>/control          ControlMsg  plant -> agents
    apac/<robot>/run              RunInfoMsg  queryable of the plant
    apac/<robot>/<joint>/agent/<mode>         liveliness token of a running agent
"""

from __future__ import annotations

import ipaddress
import json
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from contract.errors import InputError
from contract.settings import setting
from contract.vocabulary import NAME_RULE, is_valid_name

__all__ = [
    "SESSION_KINDS",
    "JOINT_KINDS",
    "ZenohConfigError",
    "ZenohSettings",
    "free_tcp_port",
    "endpoint",
    "zenoh_config",
    "open_session",
    "open_listening",
    "listener_limits",
    "wait_for_peers",
    "wait_for_matching",
    "key",
    "control_key",
    "run_key",
]

SESSION_KINDS = ("peer", "client", "router")
"""Zenoh session modes."""

JOINT_KINDS = ("state", "cmd", "info", "ready", "clear_fault", "agent", "param")
"""Last chunk of the per-joint key expressions."""

_CONNECT_RETRY = {"period_init_ms": 50, "period_max_ms": 250, "period_increase_factor": 2}
_LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "vsock")  # never leave the host


class ZenohConfigError(InputError):
    """An invalid or refused Zenoh configuration (one-line message)."""


@dataclass(frozen=True)
class ZenohSettings:
    """The ``[transport.zenoh]`` table (endpoints come from the command line)."""

    low_latency: bool = setting(False, doc="Zenoh's low-latency unicast transport (no QoS)")


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """Return a TCP port that is currently free on ``host``.

    The port is found by binding to port 0 and closing the socket, so another process
    may take it before it is used: prefer :func:`open_listening`, which retries.

    Parameters
    ----------
    host : str, optional
        Address to probe, loopback by default.

    Returns
    -------
    int
        The port number.
    """
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def endpoint(port: int, host: str = "127.0.0.1", protocol: str = "tcp") -> str:
    """Build a Zenoh endpoint (locator) string such as ``tcp/127.0.0.1:7447``.

    Parameters
    ----------
    port : int
        TCP/UDP port.
    host : str, optional
        IP address or host name; IPv6 addresses are bracketed.
    protocol : str, optional
        Zenoh link protocol.

    Returns
    -------
    str
        The endpoint.
    """
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return f"{protocol}/{host}:{int(port)}"


def _is_loopback_endpoint(ep: str) -> bool:
    proto, sep, rest = ep.partition("/")
    if not sep or not rest:
        return False
    if proto in _LOCAL_PROTOCOLS:
        return True
    address = rest.split("#", 1)[0].split("?", 1)[0]
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit():
        return False
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _get(config: zenoh.Config, path: str) -> Any:
    return json.loads(config.get_json(path))


def _insert(config: zenoh.Config, path: str, value: Any) -> None:
    config.insert_json5(path, json.dumps(value))


def zenoh_config(
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    *,
    loopback_only: bool | None = None,
    low_latency: bool = False,
) -> zenoh.Config:
    """Build a Zenoh configuration with multicast scouting off.

    Without ``config_file``: a *peer* (by default) whose only links are the given
    endpoints, which must be on loopback. Zenoh's own default (listen on
    ``tcp/[::]:0`` on every interface, scout by UDP multicast) is never used: an
    omitted ``listen`` means "listen nowhere" (a peer that only connects).

    With ``config_file``: the JSON5 file is loaded (router/client mode across hosts);
    ``mode``, ``listen`` and ``connect``, when given, override the file. A file that
    enables multicast scouting is refused; one that does not mention it gets it
    disabled (Zenoh's built-in default is *enabled*).

    Parameters
    ----------
    mode : {"peer", "client", "router"}, optional
        Session mode; default "peer", or the file's mode.
    listen : sequence of str, optional
        Endpoints to listen on, e.g. ``["tcp/127.0.0.1:7447"]``.
    connect : sequence of str, optional
        Endpoints to connect to.
    config_file : str or Path, optional
        A Zenoh JSON5 configuration file.
    loopback_only : bool, optional
        Refuse endpoints that are not on loopback. Default True without
        ``config_file`` and False with one.
    low_latency : bool, optional
        Use Zenoh's *lowlatency* unicast transport (``transport/unicast/lowlatency``,
        which requires ``transport/unicast/qos/enabled: false``): about 12 us less per
        round trip on loopback (``benchmarks/zenoh_pingpong.py``), but no priorities,
        and **no fragmentation: a payload larger than a batch (~64 KiB) is silently
        dropped**. It is used only when both ends enable it; otherwise the link falls
        back to the normal transport.

    Returns
    -------
    zenoh.Config
        The configuration, ready for :func:`zenoh.open`.

    Raises
    ------
    ZenohConfigError
        On an unknown mode, a malformed or non-loopback endpoint, an unreadable file,
        or a file that enables multicast scouting.
    """
    if mode is not None and mode not in SESSION_KINDS:
        raise ZenohConfigError(f"zenoh mode: got {mode!r}, allowed {' | '.join(SESSION_KINDS)}")
    if loopback_only is None:
        loopback_only = config_file is None
    _check_endpoints("listen", listen, loopback_only)
    _check_endpoints("connect", connect, loopback_only)
    if config_file is not None:
        config = _load_config_file(Path(config_file))
    else:
        config = zenoh.Config()
        mode = "peer" if mode is None else mode
        listen = [] if listen is None else listen
        connect = [] if connect is None else connect
        # Retry a connect that failed (the listener is not up yet) every 50-250 ms
        # instead of Zenoh's 1-4 s, so that processes started in any order meet fast.
        _insert(config, "connect/retry", _CONNECT_RETRY)
    _insert(config, "scouting/multicast/enabled", False)
    if mode is not None:
        _insert(config, "mode", mode)
    if listen is not None:
        _insert(config, "listen/endpoints", list(listen))
    if connect is not None:
        _insert(config, "connect/endpoints", list(connect))
    if low_latency:
        _insert(config, "transport/unicast/lowlatency", True)
        _insert(config, "transport/unicast/qos/enabled", False)
    return config


def _check_endpoints(what: str, eps: Sequence[str] | None, loopback_only: bool) -> None:
    """The ``listen`` or ``connect`` endpoints (``what``): a list of '<protocol>/<address>',
    on loopback if ``loopback_only``."""
    if eps is None:
        return
    if isinstance(eps, str):
        raise ZenohConfigError(f"zenoh {what}: got the str {eps!r}, expected a list of str")
    for ep in eps:
        if not isinstance(ep, str) or "/" not in ep:
            raise ZenohConfigError(
                f"zenoh {what} endpoint: got {ep!r}, expected '<protocol>/<address>', "
                "e.g. 'tcp/127.0.0.1:7447'"
            )
        if loopback_only and not _is_loopback_endpoint(ep):
            raise ZenohConfigError(
                f"zenoh {what} endpoint: got {ep!r}, allowed loopback endpoints only "
                "(tcp/127.0.0.1:<port>); use a config file for several hosts"
            )


def _load_config_file(path: Path) -> zenoh.Config:
    """A Zenoh JSON5 configuration file, refused if it enables multicast scouting."""
    try:
        config = zenoh.Config.from_file(str(path))
    except Exception as e:  # zenoh.ZError (parse error) or OS error
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ZenohConfigError(f"zenoh config file {path}: cannot be loaded: {first}") from None
    multicast = _get(config, "scouting/multicast/enabled")
    if multicast is not None and multicast is not False:
        raise ZenohConfigError(
            f"zenoh config file {path}: scouting/multicast/enabled is {multicast!r}, "
            "allowed false (no traffic outside loopback on these machines)"
        )
    return config


LISTENER_ACCEPT_TIMEOUT_MS = 2000
"""A link that has not finished Zenoh's open handshake (and its authentication) within this
many milliseconds is closed (Zenoh's default: 10 s; on loopback a handshake takes a few ms,
a few hundred on a loaded machine): a silent connection holds its slot 2 s, not 10."""
LISTENER_ACCEPT_PENDING = 10
"""At most this many links in the handshake at once; Zenoh closes the ones beyond at once
(Zenoh's default: 100). Each handshake a flood holds costs the plant when it times out:
with 100 slots, the flood's first wave of silent links timing out together stalled the run's
own messages for some 0.4 s (both drives latched, with every thread of the plant and agents
at ``SCHED_FIFO`` too); with 10 the flooded run ends ``ok`` (``tests/flood_run_test.py``,
``docs/zenoh-security.md``). The slots are shared by the agents and the flood: an agent gets
one when a silent link times out (every :data:`LISTENER_ACCEPT_TIMEOUT_MS` / 10 on average
under a flood that fills them) and keeps trying for 60 s."""
LISTENER_SPARE_SESSIONS = 8
"""Sessions a plant admits besides one per agent (``apac ls``, a viewer, a restarted agent
whose predecessor's session is still closing)."""
LISTENER_MAX_MESSAGE = 1 << 20
"""The largest message (after defragmentation) a plant accepts: its biggest is a drive's
capabilities, well under a kilobyte (Zenoh's default: 1 GiB per link)."""


def listener_limits(config: zenoh.Config, agents: int) -> zenoh.Config:
    """Zenoh's own transport limits for a listener that anyone on the host can reach (the
    plant's): a bounded accept (``transport/unicast/accept_pending``), a short handshake
    (``accept_timeout``), a bounded number of sessions (``max_sessions``: one per agent plus
    :data:`LISTENER_SPARE_SESSIONS`), one link per session (``max_links``) and a bounded
    defragmentation buffer (``transport/link/rx/max_message_size``). Raw TCP connections that
    never speak Zenoh then hold at most :data:`LISTENER_ACCEPT_PENDING` slots for at most
    :data:`LISTENER_ACCEPT_TIMEOUT_MS` each. The CPU a flood costs (the host's
    more than the plant process's) is not bounded by any of these
    (``tests/flood_run_test.py``, ``docs/zenoh-security.md``). Returns ``config``, changed in
    place."""
    _insert(config, "transport/unicast/accept_timeout", LISTENER_ACCEPT_TIMEOUT_MS)
    _insert(config, "transport/unicast/accept_pending", LISTENER_ACCEPT_PENDING)
    _insert(config, "transport/unicast/max_sessions", agents + LISTENER_SPARE_SESSIONS)
    _insert(config, "transport/unicast/max_links", 1)
    _insert(config, "transport/link/rx/max_message_size", LISTENER_MAX_MESSAGE)
    return config


def open_session(
    mode: str | None = None,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    *,
    loopback_only: bool | None = None,
    low_latency: bool = False,
) -> zenoh.Session:
    """Open a Zenoh session configured by :func:`zenoh_config`.

    Parameters
    ----------
    mode, listen, connect, config_file, loopback_only, low_latency
        See :func:`zenoh_config`.

    Returns
    -------
    zenoh.Session
        The open session; close it with ``session.close()`` or use it as a context
        manager.

    Raises
    ------
    ZenohConfigError
        On an invalid configuration.
    zenoh.ZError
        When Zenoh cannot open the session (e.g. the listen port is taken, or a client
        cannot reach its router).
    """
    return zenoh.open(zenoh_config(mode, listen, connect, config_file,
                                   loopback_only=loopback_only, low_latency=low_latency))


def open_listening(
    mode: str = "peer",
    host: str = "127.0.0.1",
    attempts: int = 5,
    *,
    low_latency: bool = False,
) -> tuple[zenoh.Session, str]:
    """Open a session listening on a free TCP port of ``host``, retrying on collisions.

    Parameters
    ----------
    mode : {"peer", "router"}, optional
        Session mode.
    host : str, optional
        Loopback address to listen on.
    attempts : int, optional
        How many ports to try (another process may take a port between
        :func:`free_tcp_port` and the bind).
    low_latency : bool, optional
        See :func:`zenoh_config`.

    Returns
    -------
    session : zenoh.Session
        The open session.
    endpoint : str
        The endpoint it listens on, e.g. ``tcp/127.0.0.1:40123``, for others to connect.
    """
    last: Exception | None = None
    for _ in range(attempts):
        ep = endpoint(free_tcp_port(host), host)
        try:
            return open_session(mode, listen=[ep], low_latency=low_latency), ep
        except zenoh.ZError as e:
            last = e
    raise ZenohConfigError(f"zenoh: could not listen on {host} after {attempts} attempts: {last}")


def wait_for_peers(session: zenoh.Session, n: int = 1, timeout: float = 5.0) -> bool:
    """Wait until ``session`` is connected to at least ``n`` peers or routers.

    Parameters
    ----------
    session : zenoh.Session
        The session.
    n : int, optional
        Number of remote peers and routers expected.
    timeout : float, optional
        Seconds to wait.

    Returns
    -------
    bool
        True if connected in time.
    """
    deadline = time.monotonic() + timeout
    while True:
        info = session.info
        if len(info.peers_zid()) + len(info.routers_zid()) >= n:
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)


def wait_for_matching(publisher: zenoh.Publisher | zenoh.Querier, timeout: float = 5.0) -> bool:
    """Wait until a matching subscriber (or queryable) is known to ``publisher``.

    A ``put`` before the subscriber's declaration has reached the publisher is silently
    lost, and a ``get`` before the queryable's declaration has arrived gets no reply; a
    lockstep runner waits here (or for a :class:`~contract.messages.ReadyMsg`) first.

    Parameters
    ----------
    publisher : zenoh.Publisher or zenoh.Querier
        The publisher (``declare_publisher``) or querier (``declare_querier``).
    timeout : float, optional
        Seconds to wait.

    Returns
    -------
    bool
        True if a matching subscriber appeared in time.
    """
    deadline = time.monotonic() + timeout
    while not _matching(publisher):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.002)
    return True


def _matching(publisher: zenoh.Publisher | zenoh.Querier) -> bool:
    # zenoh-python 1.10 returns a MatchingStatus object (always truthy!), although its
    # stub says bool: read its ``matching`` attribute.
    status = publisher.matching_status
    return status if isinstance(status, bool) else bool(status.matching)


def _check_name(what: str, x: object, wildcard: bool) -> None:
    if wildcard and x == "*":
        return
    if not is_valid_name(x):
        extra = " (or '*')" if wildcard else ""
        raise ValueError(f"key expression {what}: got {x!r}, allowed {NAME_RULE}{extra}")


def key(robot: str, joint: str, kind: str) -> str:
    """Key expression of a per-joint channel: ``apac/<robot>/<joint>/<kind>``.

    Parameters
    ----------
    robot : str
        Robot name (one key-expression chunk, see :func:`contract.vocabulary.is_valid_name`).
    joint : str
        Joint name, or ``"*"`` for every joint (subscriptions, e.g. the plant's
        ``apac/<robot>/*/cmd``).
    kind : {"state", "cmd", "info", "ready", "clear_fault", "agent", "param"}
        The channel.

    Returns
    -------
    str
        The key expression.

    Raises
    ------
    ValueError
        On an invalid name or kind.
    """
    _check_name("robot", robot, wildcard=False)
    _check_name("joint", joint, wildcard=True)
    if kind not in JOINT_KINDS:
        allowed = " | ".join(repr(k) for k in JOINT_KINDS)
        raise ValueError(f"key expression kind: got {kind!r}, allowed {allowed}")
    return f"apac/{robot}/{joint}/{kind}"


def control_key(robot: str) -> str:
    """Key expression of the run control channel: ``apac/<robot>/control``.

    Parameters
    ----------
    robot : str
        Robot name.

    Returns
    -------
    str
        The key expression.
    """
    _check_name("robot", robot, wildcard=False)
    return f"apac/{robot}/control"


def run_key(robot: str) -> str:
    """Key expression of the plant's run-info queryable: ``apac/<robot>/run``.

    Parameters
    ----------
    robot : str
        Robot name, or ``"*"`` for every robot (``apac ls``).

    Returns
    -------
    str
        The key expression.
    """
    _check_name("robot", robot, wildcard=True)
    return f"apac/{robot}/run"
