"""The one receive shell of every CAN port: a bus, its receive thread, sends, drop counters.

Each port (:mod:`bus.can.apac.port`, :mod:`bus.can.vendor_ports`) subclasses
:class:`CanShell` and implements :meth:`CanShell._on_message`: the frame logic of its
protocol, run on the receive thread for every frame the bus delivers. The shell counts each
frame as received, then accepted (``_on_message`` returned) or dropped by reason (it raised
:class:`bus.can.errors.CanFrameError`; an error frame is dropped before it). A handler bug
is counted as ``handler_error`` (said once on stderr) and never kills the thread.

A port that must not call a handler while it holds its own lock appends ``(call, args)`` to
``_deferred``; the shell makes the queued calls after ``_on_message`` returns.
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import can

from .buses import open_bus, send_counted
from .errors import CanFrameError
from .settings import CanSettings

__all__ = ["CanShell", "RX_POLL_S", "REASON_ERROR_FRAME", "REASON_HANDLER_ERROR"]

RX_POLL_S = 0.1
STOP_GRACE_S = 0.05  # a plant that sent a stop lets it reach the agents before closing
REASON_ERROR_FRAME = "error_frame"
REASON_HANDLER_ERROR = "handler_error"
REASON_RECEIVE_ERROR = "receive_error"


class CanShell:
    """A python-can bus, a receive thread that hands every frame to :meth:`_on_message`,
    sends, events for ``recv`` and the frame counters.

    Parameters
    ----------
    settings : CanSettings
        The bus.
    can_filters : list of dict or None
        python-can acceptance filters.
    name : str
        The receive thread's name.
    """

    def __init__(self, settings: CanSettings, can_filters: list[dict[str, Any]] | None,
                 name: str) -> None:
        self.settings = settings
        self.dropped: Counter = Counter()
        self.frames_sent = 0
        self.frames_received = 0
        self.frames_accepted = 0
        self.events: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._lock = threading.RLock()
        self._closed = threading.Event()
        self._reported_handler_error = False
        self._deferred: list[tuple[Callable[..., Any], tuple[Any, ...]]] = []
        self._stop_sent = False
        self.bus = open_bus(settings, can_filters)
        self.endpoint = (getattr(self.bus, "endpoint", "") if settings.interface == "zenoh_can"
                         else f"{settings.interface}:{settings.channel_name}")
        self._thread = threading.Thread(target=self._rx_loop, daemon=True, name=name)
        self._thread.start()

    # -- send --------------------------------------------------------------------------------
    def _send(self, arbitration_id: int, data: bytes = b"", fd: bool = False,
              extended: bool = False, remote: bool = False) -> None:
        """Send one frame (counted in ``frames_sent``; a failed send in ``dropped``)."""
        if remote:
            msg = can.Message(arbitration_id=arbitration_id, is_extended_id=extended,
                              is_remote_frame=True, dlc=8, check=False)
        else:
            msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended,
                              is_fd=fd, bitrate_switch=fd and self.settings.brs, check=False)
        with self._lock:
            if not self._closed.is_set() and send_counted(self.bus, msg, self.dropped):
                self.frames_sent += 1

    # -- receive (bus thread) ------------------------------------------------------------------
    def _rx_loop(self) -> None:
        bus = self.bus
        while not self._closed.is_set():
            try:
                msg = bus.recv(RX_POLL_S)
            except (can.CanError, OSError, ValueError):
                if self._closed.is_set():
                    return
                self.dropped[REASON_RECEIVE_ERROR] += 1
                time.sleep(RX_POLL_S)
                continue
            if msg is not None:
                self._receive(msg)

    def _receive(self, msg: can.Message) -> None:
        """Count, hand on and (on a drop) count by reason one received frame."""
        self.frames_received += 1
        try:
            if msg.is_error_frame:
                raise CanFrameError(REASON_ERROR_FRAME, "CAN error frame")
            self._on_message(msg)
            calls, self._deferred = self._deferred, []
            for call, args in calls:
                call(*args)
        except CanFrameError as exc:
            self.dropped[exc.reason] += 1
        except Exception as exc:  # noqa: BLE001 - a handler bug must not kill the bus thread
            self.dropped[REASON_HANDLER_ERROR] += 1
            if not self._reported_handler_error:
                self._reported_handler_error = True
                print(f"apac can: frame handler failed: {type(exc).__name__}: {exc}",
                      file=sys.stderr, flush=True)
        else:
            self.frames_accepted += 1

    def _on_message(self, msg: can.Message) -> None:  # pragma: no cover - overridden
        """The port's frame logic; raise :class:`CanFrameError` to drop ``msg``."""
        raise NotImplementedError

    # -- the port ------------------------------------------------------------------------------
    def counters(self) -> dict[str, Any]:
        """Frames sent, received, accepted and dropped by reason."""
        return {"sent": self.frames_sent, "received": self.frames_received,
                "accepted": self.frames_accepted, "dropped": dict(sorted(self.dropped.items()))}

    def recv(self, timeout: float) -> Any:
        """Next event (see the ports), or None after ``timeout`` s."""
        try:
            return self.events.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return None

    def close(self) -> None:
        """Let a stop that was sent reach the agents, stop the receive thread and shut the
        bus down (idempotent)."""
        if self._closed.is_set():
            return
        if self._stop_sent:
            time.sleep(STOP_GRACE_S)
        with self._lock:
            self._closed.set()
        self._thread.join(timeout=2.0)
        with contextlib.suppress(Exception):
            self.bus.shutdown()
