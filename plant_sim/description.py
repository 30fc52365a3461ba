"""A URDF as its maker publishes it -> the Pinocchio model the plant runs (docs/DESIGN.md,
"The URDF front end").

What a published description holds and how it is taken:

- massless frames (flange, tool centre point, ``world``: ``mass 0`` or no ``<inertial>``, no
  geometry) on fixed joints: merged into their parent, as Pinocchio's parser does;
- a link that moves and has a ``<visual>`` / ``<collision>`` but no ``<inertial>``: refused
  (its mass would vanish silently); a movable joint with no mass behind it: refused;
- masses in ``[0, MASS_MAX_KG]``, inertias finite, positive definite, with principal moments
  that satisfy the triangle inequality (a massless link's zero); axes non-zero;
- ``<mimic>`` joints follow their leader (Pinocchio's mimic joint: no coordinate, no
  actuator); a locked leader locks its mimics;
- locked joints (``[robot.locked_joints]``) become rigid at their position
  (``pinocchio.buildReducedModel``);
- ``package://`` meshes, ``<transmission>``, ``<gazebo>``, ``<ros2_control>``: read past
  (meshes are for viewers; the URDF text goes to them unchanged).

Every refusal is one line (:class:`ModelError`); urdfdom's own prints are captured, never
leaked to stderr before it.
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from contract.errors import InputError

MASS_MAX_KG = 1e5
"""The heaviest link accepted [kg]: above any serial robot's link; a larger mass is a typo."""
INERTIA_MAX = 1e5
"""The largest inertia entry accepted [kg m^2]."""
TRIANGLE_TOLERANCE = 1e-3
"""Principal moments ``a + b >= (1 - tol) c``: rounding in published files is forgiven."""
ORIGIN_MAX = 1e4
"""The largest joint offset [m], angle [rad] or mimic factor accepted."""
RATE_MAX = 1e9
"""The largest effort [N m | N] or velocity [rad/s | m/s] limit accepted."""
CONTINUOUS_LIMIT_RAD = 1e9
"""The position limit a continuous joint gets when it is modelled as a revolute joint."""
VALUE_CHARS = 60
"""An echoed value is cut to this many characters in a message."""
MOVABLE = ("revolute", "prismatic", "continuous")


class ModelError(InputError):
    """The robot description is unusable (one-line message)."""


def cut(value: object) -> str:
    """``repr(value)`` cut to :data:`VALUE_CHARS` characters (a message never echoes a huge
    value)."""
    text = repr(value)
    return text if len(text) <= VALUE_CHARS else text[:VALUE_CHARS - 3] + "..."


@dataclass(frozen=True)
class JointLimits:
    """A movable joint's URDF ``<limit>``: ``lower``/``upper`` (``None`` for a continuous
    joint), ``velocity`` and ``effort`` (``None`` where the file states none or 0)."""

    lower: float | None = None
    upper: float | None = None
    velocity: float | None = None
    effort: float | None = None


@dataclass(frozen=True)
class Mimic:
    """``q = multiplier q_leader + offset``."""

    leader: str
    multiplier: float = 1.0
    offset: float = 0.0


@dataclass
class Checked:
    """A URDF's checked content: the text Pinocchio builds from (continuous joints as
    revolute), every movable joint's type, limits and mimic, and the tree."""

    text: str
    kinds: dict[str, str]
    limits: dict[str, JointLimits]
    mimics: dict[str, Mimic]
    child: dict[str, str] = field(default_factory=dict)       # movable joint -> child link
    children: dict[str, list[str]] = field(default_factory=dict)  # link -> child links
    mass: dict[str, float] = field(default_factory=dict)      # link -> mass (0: none)


def _floats(el: ET.Element, attr: str, n: int, where: str,
            default: str | None = None) -> list[float]:
    text = el.get(attr, default)
    try:
        vals = [float(x) for x in (text or "").split()]
    except ValueError:
        vals = []
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ModelError(f"{where} {attr} = {cut(text)}: must be {n} finite number(s)")
    return vals


def check_urdf(text: str, where: str) -> Checked:
    """Check a URDF's physics before Pinocchio sees it.

    Every ``<inertial>`` needs a mass in ``[0, MASS_MAX_KG]`` and a finite inertia, positive
    definite with principal moments that satisfy the triangle inequality (zero for a massless
    link); every movable joint a non-zero axis, every revolute / prismatic one
    a finite ``lower < upper`` and non-negative finite ``effort`` and ``velocity``; a link
    that moves, with geometry but no ``<inertial>``, is refused. A continuous joint is built
    as a revolute joint with limits ``+-CONTINUOUS_LIMIT_RAD`` (``q`` stays one number).

    Raises
    ------
    ModelError
        One line naming the link or joint and what is allowed.
    """
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ModelError(f"{where}: not valid XML: {exc}") from None
    out = Checked(text, {}, {}, {})
    links = {link.get("name", "?"): link for link in root.findall("link")}
    for name, link in links.items():
        out.mass[name] = _check_inertial(link, name, where)
    parent_joint: dict[str, tuple[str, str, str]] = {}  # child link -> (joint, type, parent)
    changed = False
    for joint in root.findall("joint"):
        changed = _check_joint(joint, links, out, parent_joint, where) or changed
    _check_mimics(out, where)
    for name, link in links.items():
        if link.find("inertial") is None and (link.find("visual") is not None
                                              or link.find("collision") is not None):
            mover = _moving_joint(name, parent_joint)
            if mover is not None:
                raise ModelError(f"{where}: link {name!r} has geometry but no <inertial>, and "
                                 f"it moves (joint {mover!r}): its mass would be lost; give "
                                 f"its <inertial> (mass 0 for a massless link)")
    if changed:
        out.text = ET.tostring(root, encoding="unicode")
    return out


def _check_joint(joint: ET.Element, links: dict, out: Checked,
                 parent_joint: dict[str, tuple[str, str, str]], where: str) -> bool:
    """One ``<joint>`` checked and recorded in ``out`` (and the tree); True when it was made
    revolute (a continuous joint)."""
    name, kind = joint.get("name", "?"), joint.get("type", "")
    p, c = joint.find("parent"), joint.find("child")
    for end in (p, c):
        if end is not None and end.get("link") not in links:
            raise ModelError(f"{where}: joint {name!r} {end.tag} link "
                             f"{cut(end.get('link'))}: no such link in the file")
    if p is not None and c is not None:
        out.children.setdefault(p.get("link", ""), []).append(c.get("link", ""))
        parent_joint[c.get("link", "")] = (name, kind, p.get("link", ""))
    _check_origin(joint, name, where)
    if kind not in MOVABLE:
        return False
    out.kinds[name] = kind
    if c is not None:
        out.child[name] = c.get("link", "")
    _check_axis(joint, name, where)
    out.limits[name] = _limits(joint, name, kind, where)
    mimic = joint.find("mimic")
    if mimic is not None:
        out.mimics[name] = _mimic(mimic, name, where)
    if kind == "continuous":
        _as_revolute(joint)
        return True
    return False


def _moving_joint(link: str, parent_joint: dict[str, tuple[str, str, str]]) -> str | None:
    """The nearest movable joint between ``link`` and the root, or None."""
    seen = set()
    while link in parent_joint and link not in seen:
        seen.add(link)
        joint, kind, parent = parent_joint[link]
        if kind in MOVABLE:
            return joint
        link = parent
    return None


def _check_inertial(link: ET.Element, name: str, where: str) -> float:
    """A link's ``<inertial>`` (if any); returns its mass (0 without one)."""
    inertial = link.find("inertial")
    if inertial is None:
        return 0.0
    mass = inertial.find("mass")
    if mass is None:
        raise ModelError(f"{where}: link {name!r}: <inertial> without <mass>")
    m = _floats(mass, "value", 1, f"{where}: link {name!r} mass")[0]
    if not 0.0 <= m <= MASS_MAX_KG:
        raise ModelError(f"{where}: link {name!r} mass = {m:.6g}: must be in "
                         f"[0, {MASS_MAX_KG:g}] kg")
    ine = inertial.find("inertia")
    if ine is None:
        if m > 0:
            raise ModelError(f"{where}: link {name!r}: <inertial> without <inertia>")
        return m
    v = {k: _floats(ine, k, 1, f"{where}: link {name!r} inertia", "0")[0]
         for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    big = max(abs(x) for x in v.values())
    if big > INERTIA_MAX:
        raise ModelError(f"{where}: link {name!r} inertia entry {big:.6g}: must be at most "
                         f"{INERTIA_MAX:g} kg m^2")
    inertia = np.array([[v["ixx"], v["ixy"], v["ixz"]], [v["ixy"], v["iyy"], v["iyz"]],
                        [v["ixz"], v["iyz"], v["izz"]]])
    if m == 0.0:
        if big > 0.0:
            raise ModelError(f"{where}: link {name!r} mass = 0 with a non-zero inertia: a "
                             f"massless link has none; give a mass > 0 or a zero inertia")
        return m
    a, b, c = np.linalg.eigvalsh(inertia)  # ascending principal moments
    if a <= 0:
        raise ModelError(f"{where}: link {name!r} inertia (principal moments {a:.4g}, {b:.4g},"
                         f" {c:.4g}): must be positive definite")
    if a + b < (1.0 - TRIANGLE_TOLERANCE) * c:
        raise ModelError(f"{where}: link {name!r} inertia (principal moments {a:.4g}, {b:.4g},"
                         f" {c:.4g}): breaks the triangle inequality ({a:.4g} + {b:.4g} < "
                         f"{c:.4g}); no rigid body has it")
    return m


def _check_origin(joint: ET.Element, name: str, where: str) -> None:
    origin = joint.find("origin")
    if origin is None:
        return
    for attr in ("xyz", "rpy"):
        if origin.get(attr) is not None:
            v = _floats(origin, attr, 3, f"{where}: joint {name!r} origin")
            big = max(abs(x) for x in v)
            if big > ORIGIN_MAX:
                raise ModelError(f"{where}: joint {name!r} origin {attr} has {big:.6g}: must "
                                 f"be within +-{ORIGIN_MAX:g} (m or rad)")


def _check_axis(joint: ET.Element, name: str, where: str) -> None:
    axis = joint.find("axis")
    if axis is None:
        return  # URDF default: x
    xyz = _floats(axis, "xyz", 3, f"{where}: joint {name!r} axis", "1 0 0")
    if math.hypot(*xyz) < 1e-9:
        raise ModelError(f"{where}: joint {name!r} axis xyz = {cut(axis.get('xyz'))}: must be "
                         f"a non-zero vector")


def _as_revolute(joint: ET.Element) -> None:
    """A continuous joint made revolute with limits ``+-CONTINUOUS_LIMIT_RAD`` (in place)."""
    limit = joint.find("limit")
    joint.set("type", "revolute")
    if limit is None:
        limit = ET.SubElement(joint, "limit", effort="0", velocity="0")
    limit.set("lower", repr(-CONTINUOUS_LIMIT_RAD))
    limit.set("upper", repr(CONTINUOUS_LIMIT_RAD))


def _limits(joint: ET.Element, name: str, kind: str, where: str) -> JointLimits:
    """A movable joint's ``<limit>``: finite ``lower < upper`` (absent: 0) for revolute and
    prismatic joints, non-negative finite ``effort`` and ``velocity`` (if given)."""
    limit = joint.find("limit")
    if limit is None:
        if kind == "continuous":
            return JointLimits()
        raise ModelError(f"{where}: joint {name!r} ({kind}): needs <limit lower upper "
                         f"effort velocity> (a joint without limits is 'continuous')")
    w = f"{where}: joint {name!r} limit"
    rates = {}
    for attr in ("effort", "velocity"):
        x = _floats(limit, attr, 1, w, "0")[0]
        if not 0 <= x <= RATE_MAX:
            raise ModelError(f"{w} {attr} = {x:.6g}: must be in [0, {RATE_MAX:g}]")
        rates[attr] = x or None
    if kind == "continuous":
        return JointLimits(None, None, rates["velocity"], rates["effort"])
    lo = _floats(limit, "lower", 1, w, "0")[0]
    hi = _floats(limit, "upper", 1, w, "0")[0]
    if not lo < hi:
        raise ModelError(f"{w} lower = {lo:.6g}, upper = {hi:.6g}: must be finite with "
                         f"lower < upper")
    return JointLimits(lo, hi, rates["velocity"], rates["effort"])


def _mimic(el: ET.Element, name: str, where: str) -> Mimic:
    w = f"{where}: joint {name!r} mimic"
    m = Mimic(el.get("joint", ""), _floats(el, "multiplier", 1, w, "1")[0],
              _floats(el, "offset", 1, w, "0")[0])
    if abs(m.multiplier) > ORIGIN_MAX or abs(m.offset) > ORIGIN_MAX:
        raise ModelError(f"{w} multiplier = {m.multiplier:.6g}, offset = {m.offset:.6g}: must "
                         f"be within +-{ORIGIN_MAX:g}")
    return m


def _check_mimics(out: Checked, where: str) -> None:
    for name, m in out.mimics.items():
        if m.leader not in out.kinds:
            raise ModelError(f"{where}: joint {name!r} mimics {cut(m.leader)}: not a movable "
                             f"joint of the file")
        if m.leader in out.mimics:
            raise ModelError(f"{where}: joint {name!r} mimics {m.leader!r}, itself a mimic: "
                             f"name the first leader")
        if out.kinds[name] == "prismatic" != out.kinds[m.leader] == "prismatic":
            raise ModelError(f"{where}: joint {name!r} ({out.kinds[name]}) mimics "
                             f"{m.leader!r} ({out.kinds[m.leader]}): both must be of one kind")


def _subtree_mass(checked: Checked, link: str) -> float:
    total, stack, seen = 0.0, [link], set()
    while stack:
        lk = stack.pop()
        if lk in seen:
            continue
        seen.add(lk)
        total += checked.mass.get(lk, 0.0)
        stack.extend(checked.children.get(lk, []))
    return total


@contextmanager
def captured_stderr() -> Iterator[list[str]]:
    """What C++ code (urdfdom) prints on file descriptor 2 meanwhile, captured instead of
    leaked; the text is in the yielded list afterwards."""
    out: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read().decode(errors="replace"))


def _first_error(printed: str) -> str:
    lines = [ln.strip() for ln in printed.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.lower().startswith("error")] or lines
    return errors[0][:200] if errors else ""


@dataclass
class Description:
    """The model a run simulates, built from a URDF.

    Attributes
    ----------
    model : pinocchio.Model
        Locked joints rigid, mimic joints following their leader (no coordinate).
    kinds : dict
        The actuated joints (Pinocchio order) -> ``revolute | continuous | prismatic``.
    limits : dict
        The actuated joints' URDF limits.
    locked : dict
        Every locked joint -> its position (rad or m), the mimics of locked leaders too.
    mimics : dict
        The mimic joints that follow an actuated leader.
    """

    model: pin.Model
    kinds: dict[str, str]
    limits: dict[str, JointLimits]
    locked: dict[str, float]
    mimics: dict[str, Mimic]


def describe(path: Path, locked: Mapping[str, float] | None = None) -> Description:
    """The :class:`Description` of the URDF at ``path`` with joints ``locked`` (name ->
    position, rad or m).

    Raises
    ------
    ModelError
        One line: the file, the link or joint, what is allowed.
    """
    text = str(path)
    where = f"robot.urdf = {text!r}" if len(text) <= VALUE_CHARS else \
        f"robot.urdf = '...{text[3 - VALUE_CHARS:]}'"  # the file's name kept
    try:
        if not path.is_file():
            raise ModelError(f"{where}: file not found")
        raw = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelError(f"{where}: cannot be read: {type(exc).__name__}") from None
    checked = check_urdf(raw, where)
    locks = _locks(checked, dict(locked or {}))
    for joint, child in checked.child.items():
        if joint not in locks and _subtree_mass(checked, child) <= 0.0:
            raise ModelError(f"{where}: joint {joint!r} moves no mass: link {child!r} and "
                             f"every link behind it are massless (mass 0 or no <inertial>); "
                             f"give them an <inertial>, or lock the joint "
                             f"([robot.locked_joints])")
    full = _parse(checked.text, where)
    model = _reduced(full, locks)
    following = {n: m for n, m in checked.mimics.items() if n not in locks}
    for name, m in following.items():
        model = pin.transformJointIntoMimic(model, model.getJointId(m.leader),
                                            model.getJointId(name), m.multiplier, m.offset)
    actuated = [str(model.names[i]) for i in range(1, model.njoints) if model.nvs[i] > 0]
    return Description(model, {n: checked.kinds[n] for n in actuated},
                       {n: checked.limits[n] for n in actuated}, locks, following)


def _parse(text: str, where: str) -> pin.Model:
    """Pinocchio's model of ``text``; urdfdom's prints captured, its first error the
    message."""
    problem = ""
    with captured_stderr() as printed:
        try:
            return pin.buildModelFromXML(text)
        except Exception as exc:  # pinocchio raises ValueError/RuntimeError with long text
            problem = str(exc).strip().splitlines()[0] if str(exc).strip() \
                else type(exc).__name__
    said = _first_error(printed[0] if printed else "")
    raise ModelError(f"{where}: cannot be parsed: {(said or problem)[:200]}")


def _locks(checked: Checked, locked: dict[str, float]) -> dict[str, float]:
    """The locked joints, checked, and the mimics of locked leaders at their position."""
    where = "robot.locked_joints"
    for name, q in locked.items():
        if name not in checked.kinds:
            raise ModelError(f"{where}.{cut(name)[1:-1]}: no such movable joint in the URDF")
        if name in checked.mimics:
            leader = checked.mimics[name].leader
            if leader in locked:
                continue  # set from its leader below
            raise ModelError(f"{where}.{name}: a mimic of {leader!r}: lock {leader!r} (its "
                             f"mimics follow)")
        lim = checked.limits[name]
        if lim.lower is not None and lim.upper is not None and not lim.lower <= q <= lim.upper:
            raise ModelError(f"{where}.{name} = {q:.6g}: must lie within the URDF's limits "
                             f"[{lim.lower:.6g}, {lim.upper:.6g}] (rad or m)")
    out = dict(locked)
    for name, m in checked.mimics.items():
        if m.leader in locked:
            out[name] = m.multiplier * locked[m.leader] + m.offset
    return out


def _reduced(full: pin.Model, locks: dict[str, float]) -> pin.Model:
    """``full`` with the joints of ``locks`` rigid at their position."""
    if not locks:
        return full
    q_ref = pin.neutral(full)
    ids = []
    for name, q in locks.items():
        jid = full.getJointId(name)
        ids.append(jid)
        q_ref[full.idx_qs[jid]] = q
    return pin.buildReducedModel(full, sorted(ids), q_ref)
