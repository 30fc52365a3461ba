"""The electrically driven robot (paper Eq. 8-10; docs/DESIGN.md section 1), on Pinocchio.

Split as in Pinocchio: :class:`RobotModel` is constant (kinematic tree, inertias, actuator
constants); the mutable workspace is a ``pinocchio.Data`` created by
:meth:`RobotModel.create_data`.

Per joint k (gear ratio ``N_k >= 1``, motor turns ``N_k`` times per joint turn)::

    M(q) q'' + C(q, q') q' + g(q) + tau_f(q') = tau        links + reflected rotor inertia
    tau_f = B_c tanh(q' / v_eps) + B_v q'                   joint friction (smoothed Coulomb)
    tau_k = h_k i_k,          h_k = N_k K_t,k               Eq. 9b / 10b
    L_k i_k' + R_k i_k + B_k q_k' = u_k,   B_k = N_k K_b,k   Eq. 9c / 10c

The rotor inertia enters as ``model.armature = N^2 J_m`` (``D = M + G^-2 I_m`` of Eq. 9a with
the paper's G = 1/N). Pinocchio's ``aba`` ignores ``model.damping``/``model.friction``, so
friction is an explicit torque here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from contract.settings import setting

from .description import CONTINUOUS_LIMIT_RAD, ModelError, describe

__all__ = ["CONTINUOUS_LIMIT_RAD", "ActuatorParams", "ModelError", "RobotModel",
           "build_pin_model"]


@dataclass(frozen=True)
class ActuatorParams:
    """Motor, gear and joint friction of one joint (motor-side constants).

    Attributes
    ----------
    gear_ratio : float
        ``N >= 1``: motor turns per joint turn.
    rotor_inertia : float
        ``J_m`` [kg m^2] at the motor; reflected to the joint as ``N^2 J_m``.
    torque_constant : float
        ``K_t`` [N m / A] at the motor; joint-side ``h = N K_t``.
    back_emf_constant : float
        ``K_b`` [V s / rad] at the motor; joint-side ``B = N K_b``.
    resistance : float
        Armature resistance ``R`` [ohm].
    inductance : float
        Armature inductance ``L`` [H].
    coulomb_friction : float
        ``B_c`` [N m] at the joint.
    viscous_friction : float
        ``B_v`` [N m s / rad] at the joint.
    """

    gear_ratio: float = setting(1.0, minimum=1.0, doc="N, motor turns per joint turn")
    rotor_inertia: float = setting(0.0, minimum=0.0, doc="J_m [kg m^2] at the motor")
    torque_constant: float = setting(1.0, exclusive_minimum=0.0, doc="K_t [N m/A] at the motor")
    back_emf_constant: float = setting(1.0, minimum=0.0, doc="K_b [V s/rad] at the motor")
    resistance: float = setting(1.0, exclusive_minimum=0.0, doc="armature R [ohm]")
    inductance: float = setting(0.025, exclusive_minimum=0.0, doc="armature L [H]")
    coulomb_friction: float = setting(0.0, minimum=0.0, doc="B_c [N m] at the joint")
    viscous_friction: float = setting(0.0, minimum=0.0, doc="B_v [N m s/rad] at the joint")

    @property
    def joint_torque_constant(self) -> float:
        """``h_kk = N K_t`` (Eq. 9b)."""
        return self.gear_ratio * self.torque_constant

    @property
    def joint_back_emf_constant(self) -> float:
        """``B_kk = N K_b`` (Eq. 9c)."""
        return self.gear_ratio * self.back_emf_constant

    @property
    def reflected_inertia(self) -> float:
        """``N^2 J_m``, added on the diagonal of M."""
        return self.gear_ratio ** 2 * self.rotor_inertia


def build_pin_model(path: Path, locked: Mapping[str, float] | None = None
                    ) -> tuple[pin.Model, dict[str, str]]:
    """A checked URDF (:func:`plant_sim.description.describe`) as a Pinocchio model, joints
    ``locked`` rigid and mimic joints following their leader, and each actuated joint's
    type."""
    d = describe(Path(path), locked)
    return d.model, d.kinds


def actuated_joints(pm) -> list[str]:
    """The joints of ``pm`` with a coordinate (a mimic joint has none), in Pinocchio order."""
    return [str(pm.names[i]) for i in range(1, pm.njoints) if pm.nvs[i] > 0]


def _mimic_forward_dynamics(pm, data, q, v, tau):
    """``q'' = M(q)^-1 (tau - C q' - g)`` for a model with mimic joints (Pinocchio's ``aba``
    does not take them; ``crba`` and ``nonLinearEffects`` do)."""
    M = pin.crba(pm, data, q)
    M = np.triu(M) + np.triu(M, 1).T
    return np.linalg.solve(M, tau - pin.nonLinearEffects(pm, data, q, v))


class RobotModel:
    """Constant description of a fixed-base robot with one actuator per revolute joint.

    Parameters
    ----------
    pin_model : pinocchio.Model
        Kinematic tree with inertias (armature is overwritten from the actuators).
    actuators : sequence of ActuatorParams
        One per joint, in Pinocchio joint order.
    coulomb_velocity : float
        ``v_eps`` [rad/s] of the smoothed Coulomb friction ``B_c tanh(q'/v_eps)``.
    name : str
        Robot name.
    """

    def __init__(self, pin_model, actuators, coulomb_velocity: float = 1e-3, name: str = "robot"):
        if pin_model.nq != pin_model.nv:
            raise ModelError("urdf: only revolute/prismatic joints (nq == nv) are supported")
        n = pin_model.nv
        if len(actuators) != n:
            raise ModelError(f"actuators: {len(actuators)} given for {n} joints")
        if not coulomb_velocity > 0:
            raise ModelError(f"coulomb_velocity = {coulomb_velocity}: must be > 0")
        self.name = name
        self.pin_model = pin_model
        self.n = n
        self.joint_names = actuated_joints(pin_model)
        self.actuators = tuple(actuators)
        pin_model.armature = np.array([a.reflected_inertia for a in actuators], dtype=float)
        self.h = np.array([a.joint_torque_constant for a in actuators])
        self.B = np.array([a.joint_back_emf_constant for a in actuators])
        self.R = np.array([a.resistance for a in actuators])
        self.L = np.array([a.inductance for a in actuators])
        self.coulomb = np.array([a.coulomb_friction for a in actuators])
        self.viscous = np.array([a.viscous_friction for a in actuators])
        self.coulomb_velocity = float(coulomb_velocity)
        self.inv_coulomb_velocity = 1.0 / self.coulomb_velocity  # multiplied, never divided
        self._inv_v = np.array(self.inv_coulomb_velocity)  # 0-d: a cheaper numpy product
        mimic = len(self.joint_names) < pin_model.njoints - 1
        self.forward_dynamics = _mimic_forward_dynamics if mimic else pin.aba
        """``(model, data, q, q', tau) -> q''``: Pinocchio's ``aba``, or for a model with mimic
        joints the mass matrix solved."""

    @classmethod
    def from_urdf(cls, urdf_path, actuators_by_joint, gravity=(0.0, 0.0, -9.81),
                  coulomb_velocity: float = 1e-3, name: str | None = None,
                  locked: Mapping[str, float] | None = None) -> RobotModel:
        """Build from a URDF file; ``actuators_by_joint`` maps joint name -> ActuatorParams;
        ``locked`` joint name -> position (rad or m) of the joints made rigid."""
        pm, _kinds = build_pin_model(Path(urdf_path), locked)
        g = np.asarray(gravity, dtype=float)
        if g.shape != (3,):
            raise ModelError("robot.gravity: must be 3 numbers")
        pm.gravity = pin.Motion(g, np.zeros(3))
        names = actuated_joints(pm)
        missing = [j for j in names if j not in actuators_by_joint]
        if missing:
            raise ModelError(f"actuators: no actuator for joint(s) {', '.join(missing)}")
        return cls(pm, [actuators_by_joint[j] for j in names], coulomb_velocity,
                   name or pm.name)

    def create_data(self):
        """A fresh Pinocchio workspace for this model."""
        return self.pin_model.createData()

    # -- dynamics helpers (used by the simulator and by tests) ------------------------------
    def friction_torque(self, qdot: np.ndarray) -> np.ndarray:
        """``tau_f = B_c tanh(q'/v_eps) + B_v q'``: the joint friction the simulator applies
        (:class:`plant_sim.simulator.PlantSimulator` calls this, its only copy), with
        ``q'/v_eps`` computed as ``q' * (1/v_eps)``."""
        return self.coulomb * np.tanh(qdot * self._inv_v) + self.viscous * qdot

    def mass_matrix(self, data, q: np.ndarray) -> np.ndarray:
        """``D(q) = M(q) + N^2 J_m`` (symmetric, armature on the diagonal)."""
        M = pin.crba(self.pin_model, data, q)
        return np.triu(M) + np.triu(M, 1).T

    def coriolis_matrix(self, data, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """``C(q, q')`` from the Christoffel symbols (Property 2 holds for it)."""
        return pin.computeCoriolisMatrix(self.pin_model, data, q, qdot).copy()

    def mechanical_energy(self, data, q: np.ndarray, qdot: np.ndarray) -> float:
        """Kinetic energy (links and rotors) plus gravitational potential energy [J]."""
        D = self.mass_matrix(data, q)
        potential = pin.computePotentialEnergy(self.pin_model, data, q)
        return 0.5 * float(qdot @ D @ qdot) + float(potential)

