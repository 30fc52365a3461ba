"""Loss and delay injection in the bus layer (``[transport.faults]`` of a config).

``FaultInjectingPlantPort`` wraps a plant port: it drops a fraction of the states it publishes
and of the commands it receives, and delays commands by ``delay_s`` plus a uniform jitter in
``[0, jitter_s]``. The plant then holds the last command of a joint whose command is lost and
counts it (``dropped_by_reason["missing"]``); what was injected is reported in
``metrics.json`` as ``injected``.
"""

from __future__ import annotations

import heapq
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from contract.messages import ParamMsg, StateMsg
from contract.ports import CommandHandler, PlantEvent, PlantPort, PlantPortBase


class _DelayLine:
    """Delivers ``fn(*args)`` after a delay, on one worker thread, in due-time order."""

    def __init__(self) -> None:
        self._heap: list = []
        self._cv = threading.Condition()
        self._seq = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, daemon=True, name="delay-line")
        self._thread.start()

    def schedule(self, due: float, fn: Callable[..., Any], *args: Any) -> None:
        with self._cv:
            self._seq += 1
            heapq.heappush(self._heap, (due, self._seq, fn, args))
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._closed and (not self._heap
                                            or self._heap[0][0] > time.perf_counter()):
                    timeout = None if not self._heap else self._heap[0][0] - time.perf_counter()
                    self._cv.wait(timeout)
                if self._closed:
                    return
                _, _, fn, args = heapq.heappop(self._heap)
            fn(*args)

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()


class FaultInjectingPlantPort(PlantPortBase):
    """A plant port that loses and delays messages (see module doc).

    It forwards every part of the plant port protocol to the real port explicitly (the
    states through the losses, the commands through the losses and the delay line), and
    declares the real port's capabilities as its own.

    Parameters
    ----------
    port : plant port
        The real port (Zenoh or CAN).
    drop_state, drop_command : float
        Probability that a state (plant -> agent) or a command (agent -> plant) is lost.
    delay_s, jitter_s : float
        Command delay and its uniform jitter.
    seed : int
        Seed of the loss processes (reproducible runs).
    """

    def __init__(self, port: PlantPort, drop_state: float = 0.0, drop_command: float = 0.0,
                 delay_s: float = 0.0, jitter_s: float = 0.0, seed: int = 1) -> None:
        self._port = port
        self.drop_state = float(drop_state)
        self.drop_command = float(drop_command)
        self.delay_s = float(delay_s)
        self.jitter_s = float(jitter_s)
        self._state_rng = random.Random(seed)
        self._command_rng = random.Random(seed + 1)
        self.injected: Counter = Counter()
        self._delay = _DelayLine() if (delay_s > 0 or jitter_s > 0) else None
        self.forwards_params = port.forwards_params
        self.drives_loop = port.drives_loop
        self.dropped = port.dropped  # the real port's own counts
        self.endpoint = port.endpoint

    def _state_lost(self) -> bool:
        """Draw the loss of one state (counted when lost)."""
        if self.drop_state and self._state_rng.random() < self.drop_state:
            self.injected["states_dropped"] += 1
            return True
        return False

    def publish_state(self, k: int, msg: StateMsg) -> None:
        if not self._state_lost():
            self._port.publish_state(k, msg)

    def publish_state_payload(self, k: int, payload: bytes) -> None:
        if not self._state_lost():
            self._port.publish_state_payload(k, payload)

    def on_command(self, handler: CommandHandler | None) -> None:
        if handler is None:
            self._port.on_command(None)
            return

        def lossy(k: int, payload: bytes) -> None:
            rng = self._command_rng
            if self.drop_command and rng.random() < self.drop_command:
                self.injected["commands_dropped"] += 1
                return
            if self._delay is not None:
                self.injected["commands_delayed"] += 1
                due = time.perf_counter() + self.delay_s + self.jitter_s * rng.random()
                self._delay.schedule(due, handler, k, payload)
            else:
                handler(k, payload)

        self._port.on_command(lossy)

    def send_control(self, kind: str, reason: str = "") -> None:
        self._port.send_control(kind, reason)

    def send_param(self, k: int, msg: ParamMsg) -> None:
        self._port.send_param(k, msg)

    def recv(self, timeout: float) -> PlantEvent | None:
        return self._port.recv(timeout)

    def pump(self, until: Callable[[], bool]) -> None:
        self._port.pump(until)

    def metrics_extra(self) -> dict[str, Any]:
        return {**self._port.metrics_extra(), "injected": dict(self.injected),
                "injection": {"drop_state": self.drop_state, "drop_command": self.drop_command,
                              "delay_s": self.delay_s, "jitter_s": self.jitter_s}}

    def close(self) -> None:
        if self._delay is not None:
            self._delay.close()
        self._port.close()
