"""The I/O-free core of one joint agent: its controller, its reference and its clock rule.

The same object runs in-process (``apac run --transport inproc``) and inside an agent process
(Zenoh, CAN), which is why a lockstep distributed run reproduces the in-process run exactly:
time is always ``cycle * control_period_s``, never a wall clock.
"""

from __future__ import annotations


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

    def step(self, cycle: int, q: float, qdot: float, current: float | None) -> float:
        """Command for control cycle ``cycle`` from that cycle's measurements."""
        t = cycle * self.control_period_s
        q_d, qdot_d, qddot_d = self.reference.sample(t)
        return self.controller.command(t, q, qdot, q_d, qdot_d, qddot_d, current)
