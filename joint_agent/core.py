"""The I/O-free core of one joint agent: its controller, its reference and its clock rule.

The same object runs in-process (``apac run --transport inproc``) and inside an agent process
(Zenoh, CAN), which is why a lockstep distributed run reproduces the in-process run exactly:
time is always ``cycle * control_period_s``, never a wall clock.
"""

from __future__ import annotations

import math
from typing import Any

from contract.vocabulary import FAULT_STOPPED


class Rejoin:
    """A quintic offset that brings the reference from a measured state back onto the nominal
    trajectory: ``h(0) = q - q_d``, ``h'(0) = q' - q_d'``, ``h''(0) = 0`` and
    ``h = h' = h'' = 0`` at ``T`` (a restarted agent must not see a step in ``s``)."""

    def __init__(self, t0: float, offset: float, offset_rate: float, duration_s: float):
        self.t0 = t0
        self.T = duration_s
        T = duration_s
        a0, a1 = offset, offset_rate
        # h(tau) = a0 + a1 tau + a3 tau^3 + a4 tau^4 + a5 tau^5 (a2 = 0), zero state at T
        self.c = (a0, a1,
                  (-10.0 * a0 - 6.0 * a1 * T) / T ** 3,
                  (15.0 * a0 + 8.0 * a1 * T) / T ** 4,
                  (-6.0 * a0 - 3.0 * a1 * T) / T ** 5)

    @classmethod
    def bounded(cls, t0: float, offset: float, offset_rate: float, duration_s: float,
                max_rate: float, max_acceleration: float) -> Rejoin:
        """The shortest rejoin of at least ``duration_s`` whose offset moves no faster than
        ``max_rate`` and accelerates no more than ``max_acceleration`` (checked on 33 points;
        after a first guess, the duration grows by 1.25x until both hold): after a long limp
        the joint may be far from its reference, and a fixed short rejoin would demand a
        violent motion."""
        a0, a1 = abs(offset), abs(offset_rate)
        # a first guess from the quintic's own peaks (1.875 a0 / T, 5.77 a0 / T^2), then check
        T = max(duration_s, 1.875 * a0 / max_rate, math.sqrt(5.77 * a0 / max_acceleration),
                2.0 * a1 / max_acceleration)
        for _ in range(40):
            r = cls(t0, offset, offset_rate, T)
            peak_rate = peak_acc = 0.0
            for i in range(33):
                h = r.sample(t0 + T * i / 33)
                assert h is not None
                peak_rate = max(peak_rate, abs(h[1]))
                peak_acc = max(peak_acc, abs(h[2]))
            # the initial rate is the joint's own: only what the rejoin adds is limited
            if peak_rate <= max(max_rate, abs(offset_rate)) and peak_acc <= max_acceleration:
                return r
            T *= 1.25
        return r

    def sample(self, t: float) -> tuple[float, float, float] | None:
        tau = t - self.t0
        if tau >= self.T:
            return None
        a0, a1, a3, a4, a5 = self.c
        return (a0 + tau * (a1 + tau * tau * (a3 + tau * (a4 + tau * a5))),
                a1 + tau * tau * (3.0 * a3 + tau * (4.0 * a4 + 5.0 * a5 * tau)),
                tau * (6.0 * a3 + tau * (12.0 * a4 + 20.0 * a5 * tau)))


class JointAgentCore:
    """Joint k's controller and desired trajectory.

    Parameters
    ----------
    name : str
        Joint name (URDF).
    controller : contract.controller.JointController
        The control law, any plug-in (holds its state).
    reference : object with ``sample(t) -> (q_d, q_d', q_d'')``
        The joint's desired trajectory.
    control_period_s : float
        Control period ``Tc``.
    """

    def __init__(self, name: str, controller, reference, control_period_s: float):
        self.name = name
        self.controller = controller
        self.reference = reference
        self.control_period_s = float(control_period_s)
        self.mode = controller.mode
        # a rejoin requested or under way: the cycle is not the usual one (a plain flag the
        # per-cycle path reads, kept by the two properties below)
        self.rejoin_pending = False
        self._request: float | None = None
        self._rejoin: Rejoin | None = None
        self.held_steps = 0  # steps without adaptation: the drive held an older command
        self.reference_position = 0.0  # q_d of the last step, nominal (before any rejoin)
        self.recover_s: float | None = None  # set by enable_recovery()
        self.recover_limits = (math.inf, math.inf)  # rate, acceleration of a recovery rejoin
        self.rearm_wanted = False  # the drive reports a latch the shell should clear
        self.recoveries = 0  # rejoins started after a latch (recovery)
        self.last_rejoin_s = 0.0  # the duration of the last of them [s]
        self._engaged = True  # a recovery rejoin's commands reach the drive

    def enable_recovery(self, duration_s: float, max_rate: float = math.inf,
                        max_acceleration: float = math.inf) -> None:
        """Re-arm and rejoin after a latch (an agent process, which may be paused or restarted).

        A state that reports a drive fault other than a stop by policy (``FAULT_STOPPED``)
        sets ``rearm_wanted`` (the shell sends a clear-fault and a ready) and requests a
        rejoin over ``duration_s``: at the first step with the drive armed again, the
        reference starts from the measured state (a quintic, :class:`Rejoin`), so the command
        after a limp of any length is that of a zero error, not of the fall. The adaptation is
        frozen while faulted (as always) and during the rejoin: the weights learned before the
        latch are kept, not wound up by the re-arm transient. The rejoin lasts longer than
        ``duration_s`` when needed to keep its offset's rate and acceleration within
        ``max_rate`` and ``max_acceleration`` (:meth:`Rejoin.bounded`). Off by default (in
        process a drive never latches; the arithmetic of a run without faults is unchanged)."""
        self.recover_s = float(duration_s)
        self.recover_limits = (float(max_rate), float(max_acceleration))

    def _on_fault(self, fault: int) -> None:
        """A state reported ``fault``: ask for a re-arm and a rejoin (recovery enabled)."""
        if self.recover_s is not None and not fault & FAULT_STOPPED:
            self.rearm_wanted = True
            self._rejoin_request = self.recover_s
            self.rejoin = None

    @property
    def _rejoin_request(self) -> float | None:
        """The duration of a requested rejoin [s], None if none is."""
        return self._request

    @_rejoin_request.setter
    def _rejoin_request(self, value: float | None) -> None:
        self._request = value
        self.rejoin_pending = value is not None or self._rejoin is not None

    @property
    def rejoin(self) -> Rejoin | None:
        """The rejoin under way, None if none is."""
        return self._rejoin

    @rejoin.setter
    def rejoin(self, value: Rejoin | None) -> None:
        self._rejoin = value
        self.rejoin_pending = value is not None or self._request is not None

    def compiled_step(self) -> Any:
        """This core's usual cycle in one compiled call, as its law offers it
        (``JointController.compiled_cycle``; APAC's is ``joint_agent.hot.HotCycle``: the
        same reference, basis and law, state bytes in, command bytes out), or None where the
        law has none. A stand-in with its own ``step`` returns None."""
        return self.controller.compiled_cycle(self)

    def request_rejoin(self, duration_s: float) -> None:
        """After a restart: at the first step with the drive armed, rejoin the trajectory
        from the measured state over ``duration_s`` (quintic), instead of a step in ``e``."""
        self._rejoin_request = float(duration_s)

    def step(self, cycle: int, q: float, qdot: float, current: float | None,
             fault: int = 0, applied_cycle: int | None = None) -> float:
        """Command for control cycle ``cycle`` from that cycle's measurements.

        While the drive reports a fault (``fault != 0``) its output is zero whatever is sent:
        the adaptive state is frozen (no wind-up) until the drive is re-armed. When the drive
        reports that the command in force over the last period was not the previous cycle's
        (``applied_cycle != cycle - 1``: it was late and the drive held an older one), the
        measurements do not answer this law's last output, so the adaptation skips this step
        too (``held_steps`` counts them); ``applied_cycle = None`` (not reported) adapts.
        """
        t = cycle * self.control_period_s
        q_d, qdot_d, qddot_d = self.reference.sample(t)
        self.reference_position = q_d  # what a recorder logs as q_d (no second sample)
        if not fault and not self.rejoin_pending \
                and (applied_cycle is None or applied_cycle == cycle - 1):
            # the usual cycle (no fault, no rejoin, the last command applied): adapt
            return self.controller.command(t, q, qdot, q_d, qdot_d, qddot_d, current)
        return self._unusual_step(cycle, t, q, qdot, current, fault, applied_cycle,
                                  (q_d, qdot_d, qddot_d))

    def _unusual_step(self, cycle: int, t: float, q: float, qdot: float,
                      current: float | None, fault: int, applied_cycle: int | None,
                      desired: tuple[float, float, float]) -> float:
        """:meth:`step` of a cycle with a fault, a held command or a rejoin (``desired``: the
        nominal reference at ``t``)."""
        q_d, qdot_d, qddot_d = desired
        if fault and self.recover_s is not None:
            self._on_fault(fault)
        if self._rejoin_request is not None and not fault:
            self._start_rejoin(t, q - q_d, qdot - qdot_d)
        elif self.rejoin is not None and self.recover_s is not None and not self._engaged \
                and applied_cycle is not None:
            self._engage(t, q - q_d, qdot - qdot_d, applied_cycle == cycle - 1)
        if self.rejoin is not None:
            h = self.rejoin.sample(t)
            if h is None:
                self.rejoin = None
            else:
                q_d, qdot_d, qddot_d = q_d + h[0], qdot_d + h[1], qddot_d + h[2]
        held = applied_cycle is not None and applied_cycle != cycle - 1
        if held:
            self.held_steps += 1
        if self.rejoin is not None and self.recover_s is not None:
            held = True  # recovery: the adaptation is frozen along the rejoin
        return self.controller.command(t, q, qdot, q_d, qdot_d, qddot_d, current,
                                       adapt=not (fault or held))

    def _start_rejoin(self, t: float, offset: float, offset_rate: float) -> None:
        """The requested rejoin starts at ``t`` from the measured offset (the drive armed)."""
        assert self._rejoin_request is not None
        if self.recover_s is None:
            self.rejoin = Rejoin(t, offset, offset_rate, self._rejoin_request)
        else:
            self.rejoin = Rejoin.bounded(t, offset, offset_rate, self._rejoin_request,
                                         *self.recover_limits)
        self._rejoin_request = None
        if self.rearm_wanted:
            self.rearm_wanted = False
            self.recoveries += 1
            self.last_rejoin_s = self.rejoin.T
        self._engaged = False

    def _engage(self, t: float, offset: float, offset_rate: float, applied: bool) -> None:
        """Recovery, along a rejoin: the drive applies this agent's commands again
        (``applied``), or it has applied none since the re-arm (a paused agent catching up
        sends late ones): the joint moved on its own, so the rejoin starts again from where it
        is now."""
        if applied:
            self._engaged = True
            return
        assert self.recover_s is not None
        self.rejoin = Rejoin.bounded(t, offset, offset_rate, self.recover_s,
                                     *self.recover_limits)
        self.last_rejoin_s = self.rejoin.T
