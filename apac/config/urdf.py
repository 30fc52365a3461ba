"""What a run configuration takes from its URDF (the front end: ``plant_sim.description``):
the actuated joints, the locked ones (``[robot.locked_joints]``), the URDF's limits checked
against the reference, and the drives' torque bound from the URDF's effort limit."""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.description import Description, JointLimits, ModelError, cut, describe
from plant_sim.model import RobotModel

from .schema import ConfigError

LIMIT_SAMPLES = 1000
"""At most this many instants of the reference are checked against the limits (every
control cycle of a run up to this many cycles)."""
MASS_MATRIX_SAMPLES = 41
"""The mass matrix is checked positive definite at this many instants (the start pose first)."""


@dataclass(frozen=True)
class RobotJoints:
    """The URDF's joints as the run sees them: actuated (Pinocchio order, with their type and
    limits), locked (name -> position, rad or m) and mimic (name -> leader)."""

    kinds: dict[str, str]
    limits: dict[str, JointLimits]
    locked: dict[str, float]
    mimics: dict[str, str]


def urdf_joints(urdf: Path, locked_table: Any = None) -> RobotJoints:
    """The joints of ``urdf`` with the joints of ``[robot.locked_joints]`` locked.

    Raises
    ------
    ConfigError
        One line: the URDF (link, joint, value) or the locked joint's entry.
    """
    try:
        desc: Description = describe(urdf, _locked_positions(urdf, locked_table or {}))
    except ModelError as exc:
        raise ConfigError(str(exc)) from None
    model = desc.model
    if model.nq != model.nv:
        raise ConfigError(f"robot.urdf = {cut(str(urdf))}: only revolute, continuous and "
                          f"prismatic joints")
    return RobotJoints(desc.kinds, desc.limits, desc.locked,
                       {n: m.leader for n, m in desc.mimics.items()})


def _joint_types(urdf: Path) -> dict[str, str]:
    try:
        root = ET.fromstring(urdf.read_text())
    except (ET.ParseError, OSError, UnicodeDecodeError):
        return {}  # describe() names the problem
    return {j.get("name", ""): j.get("type", "") for j in root.findall("joint")}


def _locked_positions(urdf: Path, table: dict) -> dict[str, float]:
    """``[robot.locked_joints]``: ``<joint> = { position_deg = x }`` (revolute, continuous)
    or ``{ position_m = x }`` (prismatic) -> joint name -> rad or m."""
    types = _joint_types(urdf)
    out = {}
    for name, entry in table.items():
        key = f"robot.locked_joints.{cut(name)[1:-1]}"
        kind = types.get(name)
        if kind is None:
            raise ConfigError(f"{key}: no such joint in the URDF")
        unit = "position_m" if kind == "prismatic" else "position_deg"
        if not isinstance(entry, dict) or set(entry) != {unit}:
            raise ConfigError(f"{key}: must be {{ {unit} = <number> }} (a {kind} joint)")
        value = entry[unit]
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or abs(value) > 1e6:
            raise ConfigError(f"{key}.{unit} = {cut(value)}: must be a finite number "
                              f"within +-1e6")
        out[name] = float(value) if kind == "prismatic" else math.radians(value)
    return out


def check_joint_tables(joints_raw: dict, rj: RobotJoints) -> None:
    """Every ``[joints.<name>]`` names an actuated joint; every actuated joint has one (else
    the message suggests locking it)."""
    for jn in joints_raw:
        if jn in rj.locked:
            raise ConfigError(f"joints.{jn}: the joint is locked ([robot.locked_joints]"
                              f"{' through its leader' if jn in rj.mimics else ''}); it has "
                              f"no trajectory")
        if jn in rj.mimics:
            raise ConfigError(f"joints.{jn}: a mimic of {rj.mimics[jn]!r}: it follows its "
                              f"leader and has no trajectory")
        if jn not in rj.kinds:
            raise ConfigError(f"joints.{cut(jn)[1:-1]}: no such joint in the URDF; joints: "
                              f"{', '.join(rj.kinds)}")
    for jn, kind in rj.kinds.items():
        if jn not in joints_raw:
            unit = "position_m" if kind == "prismatic" else "position_deg"
            raise ConfigError(f"joints.{jn}: missing (every movable joint needs a trajectory); "
                              f"or lock it: [robot.locked_joints] {jn} = {{ {unit} = ... }}")


def effort_limited(joint: Any, limits: JointLimits) -> Any:
    """``joint`` (a ``JointConfig``) with its drive's torque bound at the URDF's effort limit
    (a lower configured ``torque_limit_nm`` stays): the drive saturates there and counts it
    as ``current_limit``."""
    effort = limits.effort
    drive = joint.drive
    if effort is None or (drive.torque_limit_nm and drive.torque_limit_nm <= effort):
        return joint
    return dataclasses.replace(joint, drive=dataclasses.replace(drive, torque_limit_nm=effort))


def check_model(cfg: Any, limits: dict[str, JointLimits]) -> None:
    """The robot of ``cfg`` (a ``RunConfig``) well posed along its reference: the mass matrix
    positive definite at the start pose and along the reference; with
    ``robot.check_limits``, the reference within each joint's URDF position and velocity
    limits and the torque inverse dynamics (RNEA, rotors and friction in) asks for within its
    effort limit, at every control cycle (at most :data:`LIMIT_SAMPLES` instants).

    Raises
    ------
    ConfigError
        One line: the joint, the time, the value and the limit.
    """
    import pinocchio as pin

    model = RobotModel.from_urdf(cfg.urdf, {j.name: j.actuator for j in cfg.joints},
                                 gravity=cfg.gravity, coulomb_velocity=cfg.coulomb_velocity,
                                 name=cfg.robot, locked=cfg.locked_joints)
    refs = [j.make_reference() for j in cfg.joints]
    ts = np.linspace(0.0, cfg.duration_s, min(cfg.cycles, LIMIT_SAMPLES) + 1)
    S = np.array([[r.sample(float(t)) for r in refs] for t in ts])  # (instant, joint, 3)
    data = model.create_data()
    stride = max(1, (len(ts) - 1) // (MASS_MATRIX_SAMPLES - 1))
    for i in range(0, len(ts), stride):
        _check_mass_matrix(cfg, model, data, S[i, :, 0], float(ts[i]))
    if not cfg.check_limits:
        return
    for k, j in enumerate(cfg.joints):
        _check_kinematic(j, limits[j.name], ts, S[:, k, 0], S[:, k, 1])
    effort = np.array([limits[j.name].effort or np.inf for j in cfg.joints])
    if not np.isfinite(effort).any():
        return
    for t, s in zip(ts, S):
        tau = pin.rnea(model.pin_model, data, s[:, 0], s[:, 1], s[:, 2]) + \
            model.friction_torque(s[:, 1])
        over = np.flatnonzero(np.abs(tau) > effort * (1 + 1e-9))
        if over.size:
            k = int(over[0])
            j = cfg.joints[k]
            u = "N" if j.kind == "prismatic" else "N m"
            raise ConfigError(
                f"joints.{j.name}.trajectory: needs {tau[k]:.4g} {u} at t = {t:.4g} s "
                f"(inverse dynamics along the reference), past the URDF's effort limit "
                f"{effort[k]:.4g} {u} (robot.check_limits = false runs it anyway)")


def _first(mask: np.ndarray) -> int | None:
    hit = np.flatnonzero(mask)
    return int(hit[0]) if hit.size else None


def _check_kinematic(j: Any, lim: JointLimits, ts: np.ndarray, q: np.ndarray,
                     qd: np.ndarray) -> None:
    """One joint's reference samples against its URDF position and velocity limits: the
    first violation in time."""
    prismatic = j.kind == "prismatic"
    u, show = ("m", 1.0) if prismatic else ("deg", math.degrees(1.0))
    key = f"joints.{j.name}.trajectory"
    tail = "(robot.check_limits = false runs it anyway)"
    found = []  # (index, message)
    if lim.lower is not None and lim.upper is not None:
        tol = 1e-9 * max(1.0, abs(lim.lower), abs(lim.upper))
        for side, bound, mask in (("lower", lim.lower, q < lim.lower - tol),
                                  ("upper", lim.upper, q > lim.upper + tol)):
            i = _first(mask)
            if i is not None:
                found.append((i, f"{key}: q_d = {q[i] * show:.4g} {u} at t = {ts[i]:.4g} s is "
                                 f"past the URDF's {side} limit {bound * show:.4g} {u} {tail}"))
    v = lim.velocity
    i = _first(np.abs(qd) > v * (1 + 1e-9)) if v else None
    if v and i is not None:
        found.append((i, f"{key}: q_d' = {qd[i] * show:.4g} {u}/s at t = {ts[i]:.4g} s is past "
                         f"the URDF's velocity limit {v * show:.4g} {u}/s {tail}"))
    if found:
        raise ConfigError(min(found)[1])


def _check_mass_matrix(cfg: Any, model: RobotModel, data: Any, q: np.ndarray,
                       t: float) -> None:
    """``D(q)`` positive definite; else one line naming the joint with no inertia."""
    D = model.mass_matrix(data, q)
    w = np.linalg.eigvalsh(D)
    if np.all(np.isfinite(w)) and w[0] > 1e-12 * max(w[-1], 1e-300):
        return
    where = "the start pose (t = 0)" if t == 0.0 else f"t = {t:.4g} s of the reference"
    diag = np.diag(D)
    k = int(np.argmin(diag))
    name = cfg.joints[k].name
    if not diag[k] > 1e-12 * max(float(diag.max()), 1e-300):
        raise ConfigError(f"robot: the mass matrix is singular at {where}: joint {name!r} has "
                          f"no inertia about its axis (D_kk = {diag[k]:.3g}); give the links "
                          f"behind it inertia off the axis, or joints.{name}.actuator."
                          f"rotor_inertia > 0")
    v = np.linalg.eigh(D)[1][:, 0]
    names = [cfg.joints[i].name for i in np.argsort(-np.abs(v))[:2]]
    raise ConfigError(f"robot: the mass matrix is singular at {where}: joints {names[0]!r} and "
                      f"{names[1]!r} move the same inertia the same way (nothing with mass "
                      f"between coinciding axes); give joints.{names[0]}.actuator."
                      f"rotor_inertia > 0")
