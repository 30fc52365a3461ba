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

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from contract.errors import InputError
from contract.settings import setting


class ModelError(InputError):
    """The robot description is unusable (one-line message)."""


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


CONTINUOUS_LIMIT_RAD = 1e9
"""The position limit a continuous joint gets when it is modelled as a revolute joint."""


def _floats(el: ET.Element, attr: str, n: int, where: str) -> list[float]:
    text = el.get(attr)
    try:
        vals = [float(x) for x in (text or "").split()]
    except ValueError:
        vals = []
    if len(vals) != n:
        raise ModelError(f"{where} {attr} = {text!r}: must be {n} number(s)")
    return vals


def check_urdf(text: str, where: str) -> tuple[str, dict[str, str]]:
    """Check a URDF's physics before Pinocchio sees it; returns the text to build from and
    each movable joint's type.

    Every link with an ``<inertial>`` needs a finite mass > 0 and a finite, positive-definite
    inertia matrix; every revolute / prismatic joint a finite ``lower < upper`` and
    non-negative finite ``effort`` and ``velocity``. A continuous joint needs no limit: it is
    built as a revolute joint with limits ``+-CONTINUOUS_LIMIT_RAD`` (``q`` stays one number;
    Pinocchio's own continuous joint has ``nq = 2``).

    Parameters
    ----------
    text : str
        The URDF.
    where : str
        How to name the file in a message (``robot.urdf = '...'``).

    Returns
    -------
    (str, dict)
        The URDF to build the model from, and ``{joint name: "revolute" | "prismatic" |
        "continuous"}``.

    Raises
    ------
    ModelError
        One line naming the link or joint and what is allowed.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f"{where}: not valid XML: {exc}") from None
    for link in root.iter("link"):
        _check_inertial(link, where)
    kinds: dict[str, str] = {}
    changed = False
    for joint in root.iter("joint"):
        name, kind = joint.get("name", "?"), joint.get("type", "")
        if kind not in ("revolute", "prismatic", "continuous"):
            continue
        kinds[name] = kind
        if kind == "continuous":
            _as_revolute(joint)
            changed = True
        else:
            _check_limit(joint, name, kind, where)
    return (ET.tostring(root, encoding="unicode") if changed else text), kinds


def _check_inertial(link: ET.Element, where: str) -> None:
    """A link's ``<inertial>`` (if any): a finite mass > 0, a finite positive-definite
    inertia."""
    name = link.get("name", "?")
    inertial = link.find("inertial")
    if inertial is None:
        return
    mass = inertial.find("mass")
    m = _floats(mass, "value", 1, f"{where}: link {name!r} mass")[0] \
        if mass is not None else math.nan
    if not (math.isfinite(m) and m > 0):
        raise ModelError(f"{where}: link {name!r} mass = {m:g}: must be a finite number > 0")
    ine = inertial.find("inertia")
    if ine is None:
        raise ModelError(f"{where}: link {name!r}: <inertial> without <inertia>")
    v = {k: _floats(ine, k, 1, f"{where}: link {name!r} inertia")[0]
         for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                        [v["ixz"], v["iyz"], v["izz"]]])
    if not np.all(np.isfinite(inertia)) or np.linalg.eigvalsh(inertia).min() <= 0:
        raise ModelError(f"{where}: link {name!r} inertia (ixx {v['ixx']:g}, iyy "
                         f"{v['iyy']:g}, izz {v['izz']:g}, ...): must be finite and "
                         f"positive definite")


def _as_revolute(joint: ET.Element) -> None:
    """A continuous joint made revolute with limits ``+-CONTINUOUS_LIMIT_RAD`` (in place)."""
    limit = joint.find("limit")
    joint.set("type", "revolute")
    if limit is None:
        limit = ET.SubElement(joint, "limit", effort="0", velocity="0")
    limit.set("lower", repr(-CONTINUOUS_LIMIT_RAD))
    limit.set("upper", repr(CONTINUOUS_LIMIT_RAD))


def _check_limit(joint: ET.Element, name: str, kind: str, where: str) -> None:
    """A revolute / prismatic joint's ``<limit>``: finite ``lower < upper`` (absent: 0),
    non-negative finite ``effort`` and ``velocity`` (if given)."""
    limit = joint.find("limit")
    if limit is None:
        raise ModelError(f"{where}: joint {name!r} ({kind}): needs <limit lower upper "
                         f"effort velocity> (a joint without limits is 'continuous')")
    lo = _floats(limit, "lower", 1, f"{where}: joint {name!r} limit")[0] \
        if limit.get("lower") is not None else 0.0
    hi = _floats(limit, "upper", 1, f"{where}: joint {name!r} limit")[0] \
        if limit.get("upper") is not None else 0.0
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ModelError(f"{where}: joint {name!r} limit lower = {lo:g}, upper = {hi:g}: "
                         f"must be finite with lower < upper")
    for attr in ("effort", "velocity"):
        if limit.get(attr) is not None:
            x = _floats(limit, attr, 1, f"{where}: joint {name!r} limit")[0]
            if not (math.isfinite(x) and x >= 0):
                raise ModelError(f"{where}: joint {name!r} limit {attr} = {x:g}: must be "
                                 f"a finite number >= 0")


def build_pin_model(path: Path) -> tuple[pin.Model, dict[str, str]]:
    """A checked URDF (:func:`check_urdf`) as a Pinocchio model, and each movable joint's
    type."""
    where = f"robot.urdf = {str(path)!r}"
    if not path.is_file():
        raise ModelError(f"{where}: file not found")
    text, kinds = check_urdf(path.read_text(), where)
    try:
        pm = pin.buildModelFromXML(text)
    except Exception as exc:  # pinocchio raises ValueError/RuntimeError with long text
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelError(f"{where}: cannot be parsed: {first}") from None
    return pm, kinds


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
        self.joint_names = [str(nm) for nm in pin_model.names[1:]]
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

    @classmethod
    def from_urdf(cls, urdf_path, actuators_by_joint, gravity=(0.0, 0.0, -9.81),
                  coulomb_velocity: float = 1e-3, name: str | None = None) -> RobotModel:
        """Build from a URDF file; ``actuators_by_joint`` maps joint name -> ActuatorParams."""
        pm, _kinds = build_pin_model(Path(urdf_path))
        g = np.asarray(gravity, dtype=float)
        if g.shape != (3,):
            raise ModelError("robot.gravity: must be 3 numbers")
        pm.gravity = pin.Motion(g, np.zeros(3))
        names = [str(nm) for nm in pm.names[1:]]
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

