"""python-can interface ``zenoh_can``: raw CAN frames between processes over Zenoh.

A virtual CAN bus for machines without the ``vcan`` kernel module. Every bus instance
with the same ``channel`` sees the frames every other instance sends, across processes,
like a shared physical bus; frames travel as Zenoh samples on ``apac/can/<channel>``.

Topology: all instances are Zenoh peers on loopback, with multicast scouting off. The
first instance listens on the well-known endpoint (``endpoint`` argument, else the
``APAC_CAN_ZENOH_ENDPOINT`` environment variable, else ``tcp/127.0.0.1:7448``); when that
fails because the port is taken, the instance connects to it instead and also listens on
an ephemeral loopback port, so that gossip scouting (over the existing links, no
multicast) meshes all instances directly. Peers keep retrying the well-known endpoint, so
the bus survives the first instance leaving. (Several hosts need a Zenoh router and
reachable listen addresses: out of scope of this loopback plugin.)

A received frame keeps the sender's time stamp (the instant it went "on the bus", the
same for every receiver). An instance never receives its own frames from Zenoh; with
``receive_own_messages=True`` they are echoed locally with ``is_rx=False``. A frame sent
before another instance's subscription is known is lost, as on a bus whose other nodes
are still off: a connecting instance therefore waits (``wait_for_receivers_s``) until it
sees at least one other instance, and :meth:`ZenohCanBus.wait_for_receivers` does the
same on demand.

Registered as a python-can plugin by ``pyproject.toml``::

    [project.entry-points."can.interface"]
    zenoh_can = "bus.can.interfaces.zenoh_can:ZenohCanBus"

so ``can.Bus(interface="zenoh_can", channel="robot")`` and the python-can tools work::

    python -m can.logger -i zenoh_can -c robot -f capture.log \\
        --bus-kwargs endpoint=tcp/127.0.0.1:7448
    python -m can.player -i zenoh_can -c robot capture.log

(``--bus-kwargs key=value ...`` is how python-can 4.6 passes interface arguments; the
environment variable works with every tool.)

Wire format of one sample (little endian): ``version u8 (1) | flags u8 | dlc u8 |
reserved u8 | arbitration_id u32 | timestamp f64 (sender wall clock, s) | sender u64 |
data``; flags bit 0 extended id, 1 remote, 2 error, 3 FD, 4 BRS, 5 ESI.
"""

from __future__ import annotations

import atexit
import json
import os
import queue
import re
import secrets
import struct
import threading
import time
import weakref
from typing import TYPE_CHECKING, Any

import can
import zenoh
from can import CanInitializationError, CanOperationError
from can.bus import CanProtocol

if TYPE_CHECKING:
    from can.typechecking import AutoDetectedConfig

ENV_ENDPOINT = "APAC_CAN_ZENOH_ENDPOINT"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7448"
DEFAULT_CHANNEL = "apac"
KEY_PREFIX = "apac/can/"
WIRE_VERSION = 1

_HEADER = struct.Struct("<BBBBIdQ")
FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
_CHANNEL_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


def encode_wire(msg: can.Message, timestamp: float, sender: int) -> bytes:
    """Pack a :class:`can.Message` into the wire format (pure).

    Parameters
    ----------
    msg : can.Message
        The frame.
    timestamp : float
        Time stamp to carry [s since the epoch].
    sender : int
        64-bit id of the sending bus instance.

    Returns
    -------
    bytes
        Header and data.
    """
    flags = ((FLAG_EXTENDED if msg.is_extended_id else 0) | (FLAG_REMOTE if msg.is_remote_frame
             else 0) | (FLAG_ERROR if msg.is_error_frame else 0) | (FLAG_FD if msg.is_fd else 0)
             | (FLAG_BRS if msg.bitrate_switch else 0)
             | (FLAG_ESI if msg.error_state_indicator else 0))
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return _HEADER.pack(WIRE_VERSION, flags, msg.dlc, 0, msg.arbitration_id, timestamp,
                        sender) + data


def decode_wire(payload: bytes, channel: Any = None) -> tuple[can.Message, int]:
    """Unpack the wire format (pure).

    Parameters
    ----------
    payload : bytes
        One sample payload.
    channel : object
        Value for ``Message.channel``.

    Returns
    -------
    tuple of (can.Message, int)
        The frame (``is_rx=True``) and the sender id.

    Raises
    ------
    ValueError
        Short payload, unknown version, or inconsistent length.
    """
    if len(payload) < _HEADER.size:
        raise ValueError(f"payload of {len(payload)} bytes is shorter than the header")
    version, flags, dlc, _, arb_id, stamp, sender = _HEADER.unpack_from(payload)
    if version != WIRE_VERSION:
        raise ValueError(f"wire version {version}, expected {WIRE_VERSION}")
    data = payload[_HEADER.size:]
    remote = bool(flags & FLAG_REMOTE)
    fd = bool(flags & FLAG_FD)
    if len(data) > (64 if fd else 8) or (not remote and len(data) != dlc):
        raise ValueError(f"data length {len(data)} does not match dlc {dlc}")
    msg = can.Message(
        timestamp=stamp, arbitration_id=arb_id, is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=remote, is_error_frame=bool(flags & FLAG_ERROR), channel=channel,
        dlc=dlc, data=None if remote else data, is_fd=fd,
        bitrate_switch=bool(flags & FLAG_BRS), error_state_indicator=bool(flags & FLAG_ESI),
        is_rx=True, check=False,
    )
    return msg, sender


def resolve_endpoint(endpoint: str | None = None) -> str:
    """The endpoint to use: argument, else ``$APAC_CAN_ZENOH_ENDPOINT``, else the default."""
    return endpoint or os.environ.get(ENV_ENDPOINT) or DEFAULT_ENDPOINT


def peer_config(listen: list[str], connect: list[str], connect_timeout_s: float
                ) -> zenoh.Config:
    """Zenoh peer configuration: explicit endpoints, multicast scouting off.

    Parameters
    ----------
    listen : list of str
        Endpoints to listen on (never empty-address wildcards: loopback only here).
    connect : list of str
        Endpoints to connect to; opening fails if none can be reached in time.
    connect_timeout_s : float
        How long ``zenoh.open`` may try to connect.
    """
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "true")
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    if connect:
        conf.insert_json5("connect/timeout_ms", str(max(1, int(connect_timeout_s * 1000))))
        conf.insert_json5("connect/exit_on_failure", "true")
    return conf


_open_buses: weakref.WeakSet[ZenohCanBus] = weakref.WeakSet()
"""Every bus not yet shut down: :func:`_shutdown_open_buses` closes them at exit."""


def _shutdown_open_buses() -> None:
    """At interpreter exit, shut down every bus the program left open, as python-can's own
    interfaces let such a program end. It has to run before the interpreter joins its
    non-daemon threads: zenoh runs each subscriber's callback on a Python thread of its own
    (not a daemon) that ends only when the subscriber is undeclared, so ``atexit`` (which
    runs after that join) would come too late. ``threading._register_atexit`` is the hook
    that runs before the join (the one ``concurrent.futures`` uses); ``atexit`` stays as the
    fallback."""
    for bus in list(_open_buses):
        try:
            bus.shutdown()
        except Exception:  # exiting: one bus's error must not keep the others open
            pass


_register = getattr(threading, "_register_atexit", None)
if _register is not None:
    _register(_shutdown_open_buses)
atexit.register(_shutdown_open_buses)


class ZenohCanBus(can.BusABC):
    """A python-can bus whose frames travel over Zenoh between processes.

    Parameters
    ----------
    channel : str or int, optional
        Virtual bus name (``[A-Za-z0-9_.-]+``); frames go to ``apac/can/<channel>``.
        Default ``"apac"``.
    endpoint : str, optional
        Zenoh endpoint, e.g. ``"tcp/127.0.0.1:7448"``. Default: ``$APAC_CAN_ZENOH_ENDPOINT``,
        else ``tcp/127.0.0.1:7448``.
    receive_own_messages : bool
        Deliver this instance's own frames back to it (with ``is_rx=False``).
    fd : bool
        Accept CAN-FD frames. A bus opened without it refuses to send FD frames and drops
        received ones (as a classical socketcan socket would).
    preserve_timestamps : bool
        Send the message's own ``timestamp`` instead of the current time.
    connect_timeout_s : float
        How long to try to connect when the endpoint is already taken.
    wait_for_receivers_s : float
        After connecting to an existing bus, wait up to this long until at least one other
        instance's subscription is known, so the first frames sent are not lost.
    can_filters : list of dict, optional
        python-can software filters.
    **kwargs
        Other python-can arguments (``bitrate``, ``data_bitrate``, ``single_handle`` ...)
        are accepted and ignored: the virtual bus has no bit rate.

    Raises
    ------
    can.CanInitializationError
        When the endpoint can neither be listened on nor connected to, or on a bad channel.
    """

    def __init__(self, channel: str | int | None = None, endpoint: str | None = None,
                 receive_own_messages: bool = False, fd: bool = False,
                 preserve_timestamps: bool = False, connect_timeout_s: float = 2.0,
                 wait_for_receivers_s: float = 1.0, can_filters: Any = None,
                 **kwargs: Any) -> None:
        name = DEFAULT_CHANNEL if channel is None or channel == "" else str(channel)
        if not _CHANNEL_RE.match(name):
            raise CanInitializationError(
                f"zenoh_can channel {name!r} must match [A-Za-z0-9_.-]+")
        self.channel = name
        self.endpoint = resolve_endpoint(endpoint)
        self.key_expr = KEY_PREFIX + name
        self.receive_own_messages = bool(receive_own_messages)
        self.preserve_timestamps = bool(preserve_timestamps)
        self._fd = bool(fd)
        self._can_protocol = CanProtocol.CAN_FD if self._fd else CanProtocol.CAN_20
        self._sender = secrets.randbits(64)
        self._queue: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
        self.rx_dropped = {"malformed": 0, "fd_on_classical": 0}
        self._session, self.role = self._open(float(connect_timeout_s))
        try:
            # Other sessions only (in this process or not); own frames are echoed locally.
            self._sub = self._session.declare_subscriber(
                self.key_expr, self._on_sample, allowed_origin=zenoh.Locality.REMOTE)
            self._pub = self._session.declare_publisher(
                self.key_expr, congestion_control=zenoh.CongestionControl.BLOCK,
                express=True, reliability=zenoh.Reliability.RELIABLE,
                allowed_destination=zenoh.Locality.REMOTE)
        except Exception:
            self._session.close()
            raise
        self.channel_info = f"zenoh_can channel {name} ({self.role} {self.endpoint})"
        super().__init__(channel=name, can_filters=can_filters, **kwargs)
        _open_buses.add(self)
        if self.role == "connected" and wait_for_receivers_s > 0:
            self.wait_for_receivers(wait_for_receivers_s)

    # -------------------------------------------------------------------------- session

    def _open(self, connect_timeout_s: float) -> tuple[zenoh.Session, str]:
        try:
            return zenoh.open(peer_config([self.endpoint], [], connect_timeout_s)), "listening"
        except zenoh.ZError as exc:
            listen_error = str(exc).splitlines()[0]
        host = self.endpoint.split("/", 1)[0] + "/127.0.0.1:0"
        try:
            conf = peer_config([host], [self.endpoint], connect_timeout_s)
            return zenoh.open(conf), "connected"
        except zenoh.ZError as exc:
            connect_error = str(exc).splitlines()[0]
        raise CanInitializationError(
            f"zenoh_can: cannot listen on nor connect to {self.endpoint} "
            f"(listen: {listen_error[:160]}; connect: {connect_error[:160]})")

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            msg, sender = decode_wire(sample.payload.to_bytes(), self.channel)
        except ValueError:
            self.rx_dropped["malformed"] += 1
            return
        if sender == self._sender:  # cannot happen with REMOTE origin; never deliver twice
            return
        if msg.is_fd and not self._fd:
            self.rx_dropped["fd_on_classical"] += 1
            return
        self._queue.put(msg)

    def wait_for_receivers(self, timeout: float) -> bool:
        """Wait until another bus instance on this channel is known to this one.

        Frames sent before that are lost (as on a bus whose other nodes are not powered).

        Parameters
        ----------
        timeout : float
            Longest wait [s].

        Returns
        -------
        bool
            True if at least one remote subscriber is known.
        """
        deadline = time.monotonic() + timeout
        while True:
            status = self._pub.matching_status  # a MatchingStatus in zenoh 1.10 (not a bool)
            if getattr(status, "matching", status) is True:
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)

    # -------------------------------------------------------------------------- BusABC

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._is_shutdown:
            raise CanOperationError("zenoh_can bus is shut down")
        try:
            if timeout is not None and timeout <= 0:
                return self._queue.get_nowait(), False
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame to every other instance on the channel.

        Parameters
        ----------
        msg : can.Message
            The frame; FD frames need a bus opened with ``fd=True``.
        timeout : float, optional
            Ignored: Zenoh blocks until the frame is queued.

        Raises
        ------
        can.CanOperationError
            Bus shut down, FD frame on a classical bus, or invalid frame.
        """
        if self._is_shutdown:
            raise CanOperationError("zenoh_can bus is shut down")
        if msg.is_fd and not self._fd:
            raise CanOperationError("CAN-FD frame on a zenoh_can bus opened without fd=True")
        limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
        if not 0 <= msg.arbitration_id <= limit:
            raise CanOperationError(f"arbitration id 0x{msg.arbitration_id:X} out of range")
        n = 0 if msg.is_remote_frame else len(msg.data)
        if n != (0 if msg.is_remote_frame else msg.dlc) or (
                n not in _FD_LENGTHS if msg.is_fd else msg.dlc > 8):
            raise CanOperationError(f"invalid data length {n} (dlc {msg.dlc}, fd={msg.is_fd})")
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        payload = encode_wire(msg, stamp, self._sender)
        try:
            self._pub.put(payload)
        except zenoh.ZError as exc:
            raise CanOperationError(f"zenoh_can send failed: {exc}") from None
        if self.receive_own_messages:
            echo, _ = decode_wire(payload, self.channel)
            echo.is_rx = False
            self._queue.put(echo)

    def shutdown(self) -> None:
        """Stop periodic tasks, undeclare and close the Zenoh session (idempotent)."""
        if self._is_shutdown:
            return
        _open_buses.discard(self)
        super().shutdown()
        for entity in (getattr(self, "_pub", None), getattr(self, "_sub", None)):
            if entity is not None:
                try:
                    entity.undeclare()
                except zenoh.ZError:
                    pass
        self._session.close()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        return [{"interface": "zenoh_can", "channel": DEFAULT_CHANNEL}]
