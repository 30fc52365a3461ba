"""A sliding-mode joint law as an APAC-bus controller plug-in (an example of a user's own law).

Law (per joint, from its own state and reference only)::

    s   = (qdot - qdot_d) + Lambda (q - q_d)
    tau = -K s - eta sat(s / phi)

``-K s`` is a PD on the sliding variable; ``-eta sat(s / phi)`` is the switching term that
rejects any bounded disturbance below ``eta`` (gravity, the other links' coupling, friction)
once ``s`` is inside the boundary layer ``phi``, where it turns into a high-gain linear term
instead of chattering. In current mode the torque is divided by the torque constant (the
drive's when it knows it, else ``torque_constant``, else the config's ``h^(0)``); in voltage
mode a proportional current loop ``u = -K_v (i - i_d)`` goes around it.
"""

from __future__ import annotations

from dataclasses import dataclass

from contract.controller import ControllerContext, ControllerError, JointControllerBase
from contract.settings import check_ranges, setting


@dataclass(frozen=True)
class SlidingModeParams:
    """``[controller.params]`` of the sliding-mode law (each key checked by its range)."""

    K: float = setting(100.0, exclusive_minimum=0.0, doc="linear gain on s [N m s/rad]")
    Lambda: float = setting(75.0, exclusive_minimum=0.0, doc="slope of s = e' + Lambda e")
    eta: float = setting(5.0, minimum=0.0, doc="switching gain: the disturbance bound [N m]")
    phi: float = setting(0.05, exclusive_minimum=0.0, doc="boundary layer of sat(s/phi)")
    K_v: float = setting(50.0, exclusive_minimum=0.0, doc="current-loop gain (voltage mode)")
    torque_constant: float | None = setting(None, exclusive_minimum=0.0, optional=True,
                                            doc="h for current mode (default: the drive's)")

    def __post_init__(self) -> None:
        check_ranges(self, ControllerError)


class SlidingModeController(JointControllerBase):
    """One joint's sliding-mode law (``contract.controller.JointController``)."""

    name = "sliding_mode"
    Params = SlidingModeParams
    modes = ("torque", "current", "voltage")
    live_params = ("K", "Lambda", "eta")

    @classmethod
    def create(cls, ctx: ControllerContext) -> SlidingModeController:
        return cls(ctx)

    def __init__(self, ctx: ControllerContext) -> None:
        self.mode = ctx.mode
        self.params = ctx.params
        p = ctx.params
        self.h = ctx.torque_constant or p.torque_constant or ctx.torque_constant_initial

    def command(self, t, q, qdot, q_d, qdot_d, qddot_d, current=None, adapt=True) -> float:
        p = self.params
        s = (qdot - qdot_d) + p.Lambda * (q - q_d)
        sat = max(-1.0, min(1.0, s / p.phi))
        tau = -p.K * s - p.eta * sat
        if self.mode == "torque":
            return float(tau)
        i_d = tau / self.h
        if self.mode == "current":
            return float(i_d)
        if current is None:
            raise ControllerError("current: voltage mode needs the measured current")
        return float(-p.K_v * (current - i_d))
