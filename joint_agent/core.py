"""The I/O-free core of one joint agent: its controller, its reference and its clock rule.

The same object runs in-process (``apac run --transport inproc``) and inside an agent process
(Zenoh, CAN), which is why a lockstep distributed run reproduces the in-process run exactly:
time is always ``cycle * control_period_s``, never a wall clock.
"""

from __future__ import annotations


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
    controller : APACJointController or PDJointController
        The control law (holds the adaptive state).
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
        self._rejoin_request: float | None = None
        self.rejoin: Rejoin | None = None
        self.held_steps = 0  # steps without adaptation: the drive held an older command
        self.reference_position = 0.0  # q_d of the last step, nominal (before any rejoin)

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
        if self._rejoin_request is not None and not fault:
            self.rejoin = Rejoin(t, q - q_d, qdot - qdot_d, self._rejoin_request)
            self._rejoin_request = None
        if self.rejoin is not None:
            h = self.rejoin.sample(t)
            if h is None:
                self.rejoin = None
            else:
                q_d, qdot_d, qddot_d = q_d + h[0], qdot_d + h[1], qddot_d + h[2]
        held = applied_cycle is not None and applied_cycle != cycle - 1
        if held:
            self.held_steps += 1
        return self.controller.command(t, q, qdot, q_d, qdot_d, qddot_d, current,
                                       adapt=not (fault or held))
