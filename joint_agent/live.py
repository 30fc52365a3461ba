"""Live gain changes in a joint agent process (``apac agent --live-params``).

The plant (the only process that knows the cycle) tags each change it forwards with the cycle
it takes effect at (``ParamMsg.cycle``, a few cycles ahead, see ``apac.live.PlantLive``). The
agent holds it until that cycle's state arrives and applies it before computing that cycle's
command, exactly where the in-process run applies it: in lockstep the distributed run and the
in-process replay of its log are the same arithmetic.
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import TYPE_CHECKING, Any

from contract.controller import ControllerError

if TYPE_CHECKING:
    from contract.messages import ParamMsg

    from .core import JointAgentCore


class LiveGains:
    """Joint ``core.name``'s core with the pending gain changes in front of its ``step``.

    It stands in for the core in ``run_agent`` (it delegates everything else to it), so the
    agent's loop is unchanged; without ``--live-params`` the agent uses the core itself.

    Parameters
    ----------
    core : JointAgentCore
    log : callable(str), optional
        Receives one line per applied change (the agent's stderr).

    Attributes
    ----------
    applied : list of (cycle, name, value)
        The changes applied, at the cycle they were applied at.
    dropped : Counter
        ``late_param``: a change applied after its cycle (it arrived after that cycle's
        state; the run then differs from its log, which this counter says).
    """

    def __init__(self, core: JointAgentCore, log: Any = None) -> None:
        self.core = core
        self.name = core.name
        self.control_period_s = core.control_period_s
        self._log = log
        self._lock = threading.Lock()
        self._pending: list[ParamMsg] = []
        self.applied: list[tuple[int, str, float]] = []
        self.dropped: Counter = Counter()

    def __getattr__(self, name: str) -> Any:  # controller, mode, reference, ...
        return getattr(self.core, name)

    def compiled_step(self) -> None:
        """None: its step applies the changes due first (the agent takes the full path)."""
        return None

    def push(self, msg: ParamMsg) -> None:
        """Queue ``msg`` (any thread: the port's param subscriber)."""
        with self._lock:
            self._pending.append(msg)
            self._pending.sort(key=lambda m: m.cycle)  # stable: same-cycle order kept

    def due(self, cycle: int) -> list[ParamMsg]:
        """The queued changes whose cycle is ``cycle`` or earlier (removed from the queue);
        ``cycle`` is the cycle about to be stepped."""
        with self._lock:
            if not self._pending or self._pending[0].cycle > cycle:
                return []
            n = next((i for i, m in enumerate(self._pending) if m.cycle > cycle),
                     len(self._pending))
            out, self._pending = self._pending[:n], self._pending[n:]
        return out

    def step(self, cycle: int, q: float, qdot: float, current: float | None,
             fault: int = 0, applied_cycle: int | None = None) -> float:
        """Apply the changes due at ``cycle`` (``set_params``), then the core's step."""
        if self._pending:  # unlocked peek: one list test per cycle when nothing is queued
            for m in self.due(cycle):
                try:
                    self.core.controller.set_params(**{m.name: m.value})
                except ControllerError:  # not one of the law's live parameters, or its range
                    self.dropped["refused_param"] += 1
                    continue
                self.applied.append((cycle, m.name, m.value))
                if m.cycle < cycle:  # it came after the state of its cycle
                    self.dropped["late_param"] += 1
                if self._log is not None:
                    self._log(f"apac agent {self.name}: {m.name} = {m.value:g} from cycle "
                              f"{cycle} (tagged {m.cycle})")
        return self.core.step(cycle, q, qdot, current, fault, applied_cycle)
