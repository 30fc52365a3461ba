"""A run configuration loaded: TOML (+ URDF) -> validated, immutable :class:`RunConfig`."""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from apac.verdict import AcceptanceConfig
from bus.can.drive_link import DriveLink, check_link
from bus.can.settings import CanSettings
from bus.errors import BusConfigError
from bus.zenoh.session import ZenohSettings
from contract.settings import cut, shown
from contract.vocabulary import NAME_RULE, is_valid_name
from joint_agent.law import APACGains, PDGains, noise_boundary_layer
from joint_agent.trajectory import CosineReference, PeriodicSplineReference, QuinticReference
from plant_sim.drive import PROFILES, DriveConfig
from plant_sim.model import ActuatorParams

from .presets import with_presets
from .schema import ConfigError, _check_value, check_table, schema_of
from .sections import (
    _LINK_KEYS,
    ACCEPTANCE,
    ACTUATOR,
    AGENT,
    CONTROLLER,
    DRIVE,
    JOINT,
    PD,
    POSITION_KEYS,
    ROBOT,
    SIMULATION,
    TOP,
    TRAJECTORY_KINDS,
    TRAJECTORY_KINDS_M,
    TRANSPORT,
    AgentConfig,
    FaultsConfig,
    TelemetryConfig,
    TransportConfig,
)
from .urdf import RobotJoints, check_joint_tables, check_model, effort_limited, urdf_joints


@dataclass(frozen=True)
class JointConfig:
    """Everything about one joint, validated."""

    name: str
    index: int
    apac: APACGains
    pd: PDGains
    pd_torque_constant_nominal: float
    torque_constant_initial: float
    actuator: ActuatorParams
    drive: DriveConfig
    mode: str
    trajectory: dict
    checkpoint_interval_s: float = 0.0
    rejoin_s: float = 0.3
    rejoin_limits: tuple[float, float] = (10.0, 100.0)  # [agent] rejoin_max_rate, _acceleration
    acceptance: AcceptanceConfig = field(default_factory=AcceptanceConfig)
    kind: str = "revolute"  # the URDF joint type: revolute | continuous | prismatic
    link: DriveLink = field(default_factory=DriveLink)
    controller_params: dict = field(default_factory=dict)  # [controller.params], this joint's

    @property
    def error_unit(self) -> str:
        """How this joint's errors are reported: ``deg`` (revolute) or ``m`` (prismatic)."""
        return "m" if self.kind == "prismatic" else "deg"

    @property
    def max_error(self) -> float:
        """The acceptance bound on ``|q - q_d|`` [rad, or m for a prismatic joint]."""
        a = self.acceptance
        return a.max_error_m if self.kind == "prismatic" else math.radians(a.max_error_deg)

    def make_reference(self):
        """The joint's desired trajectory object."""
        return make_reference(self.trajectory, f"joints.{self.name}.trajectory")


@dataclass(frozen=True)
class RunConfig:
    """A validated run configuration."""

    path: Path
    robot: str
    urdf: Path
    gravity: tuple
    duration_s: float
    control_period_s: float
    substeps: int
    integrator: str
    coulomb_velocity: float
    sampled_data_limit: float
    joints: tuple
    transport: TransportConfig = field(default_factory=TransportConfig)
    telemetry: TelemetryConfig = field(default_factory=TelemetryConfig)
    locked_joints: dict = field(default_factory=dict)  # joint -> position (rad | m), rigid
    check_limits: bool = True  # [robot] check_limits: the reference within the URDF's limits
    controller: str = "apac"  # the law: --controller, else [controller] plugin, else apac

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def cycles(self) -> int:
        """Number of control cycles of the run."""
        return int(round(self.duration_s / self.control_period_s))


def make_reference(spec: dict, key: str):
    """Build a reference from a validated trajectory table (positions in degrees, or in metres
    for a prismatic joint: ``*_m`` keys, taken as they are)."""
    metres = any(f"{k}_m" in spec for k in POSITION_KEYS[spec["kind"]])

    def d(v: float) -> float:
        return v if metres else math.radians(v)

    def pos(name: str):
        return spec[f"{name}_m"] if metres else spec[f"{name}_deg"]

    if spec["kind"] == "cosine":
        return CosineReference(d(pos("amplitude")), spec["frequency_hz"], d(pos("offset")),
                               math.radians(spec["phase_deg"]))
    if spec["kind"] == "quintic":
        return QuinticReference(d(pos("start")), d(pos("end")), spec["duration_s"],
                                spec["start_time_s"])
    return PeriodicSplineReference([d(p) for p in pos("points")], spec["period_s"],
                                   spec["start_time_s"])


_T = TypeVar("_T")


def _table(cls: type[_T], prefix: str, table: Any) -> _T:
    """Validate a table against ``cls``'s schema and build ``cls`` from it."""
    values = check_table(prefix, table, schema_of(cls))
    try:
        return cls(**values)
    except (ValueError, BusConfigError) as exc:  # cross-field checks of the dataclass
        raise ConfigError(str(exc)) from None


def _transport(table) -> TransportConfig:
    """``[transport]`` and its sub-tables, typed."""
    top = check_table("transport", table, TRANSPORT)
    sub: dict[str, Any]
    sub = {"zenoh": _table(ZenohSettings, "transport.zenoh", top.pop("zenoh")),
           "can": _table(CanSettings, "transport.can", top.pop("can")),
           "faults": _table(FaultsConfig, "transport.faults", top.pop("faults"))}
    t = TransportConfig(**top, **sub)
    if (t.faults.drop_state > 0 or t.faults.drop_command > 0) and t.on_missing != "hold":
        raise ConfigError("transport.faults.drop_state/drop_command > 0: needs "
                          "transport.on_missing = 'hold' (a lockstep plant would wait forever)")
    return t


def _trajectory(key: str, table, joint_kind: str = "revolute") -> dict:
    if not isinstance(table, dict):
        raise ConfigError(f"{key}: must be a table with kind = "
                          f"{' | '.join(TRAJECTORY_KINDS)}")
    kind = table.get("kind")
    if kind not in TRAJECTORY_KINDS:
        raise ConfigError(f"{key}.kind = {shown(kind)}: must be one of "
                          f"{', '.join(repr(k) for k in TRAJECTORY_KINDS)}")
    prismatic = joint_kind == "prismatic"
    for name in POSITION_KEYS[kind]:  # positions in the joint's own unit, never converted
        wrong, right = (f"{name}_deg", f"{name}_m") if prismatic else (f"{name}_m", f"{name}_deg")
        if wrong in table:
            raise ConfigError(f"{key}.{wrong}: the joint is {joint_kind}: its positions are "
                              f"in {'metres' if prismatic else 'degrees'}; give {right}")
    spec = check_table(key, table, (TRAJECTORY_KINDS_M if prismatic else TRAJECTORY_KINDS)[kind])
    points = "points_m" if prismatic else "points_deg"
    if kind == "periodic_spline" and len(spec[points]) < 3:
        raise ConfigError(f"{key}.{points}: must have at least 3 numbers")
    return spec


def drive_table(defaults: dict, explicit: dict, profile: str | None = None) -> dict:
    """One joint's drive keys: the schema defaults, then the values of its profile
    (``plant_sim.drive.PROFILES``), then the keys the config states (``[drive]``, then
    ``[joints.<j>.drive]``). ``profile`` (``--drive-profile``) replaces the configured one."""
    name = profile or explicit.get("profile") or defaults["profile"]
    return {**defaults, **PROFILES[name], **explicit, "profile": name}


def read_toml(path: Path, what: str) -> dict:
    """The TOML table of ``path``; one-line :class:`ConfigError` when the file is missing or
    not valid TOML (``what`` names the file's role: config, campaign)."""
    try:
        found = path.is_file()
    except (OSError, ValueError) as exc:  # a name too long for the file system
        raise ConfigError(f"{what} {shown(str(path))}: not a usable file name: "
                          f"{getattr(exc, 'strerror', None) or type(exc).__name__}") from None
    if not found:
        raise ConfigError(f"{what} {shown(str(path))}: file not found")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} {shown(str(path))}: not valid TOML: "
                          f"{cut(str(exc), 200)}") from None


def load_config(path, *, duration_s: float | None = None, drive_kind: str | None = None,
                mode: str | None = None, control_period_s: float | None = None,
                drive_profile: str | None = None, substeps: int | str | None = None,
                raise_substeps: bool = False, controller: str | None = None) -> RunConfig:
    """Read, validate and resolve a run configuration.

    Parameters
    ----------
    path : path-like
        The TOML file.
    duration_s, drive_kind, mode, control_period_s, drive_profile, substeps, controller : optional
        Command-line overrides (``--duration``, ``--drive``, ``--mode``, ``--control-period``,
        ``--drive-profile``, ``--substeps``, ``--controller``: a plug-in name or
        ``module:Class``, checked with its parameters here).
    raise_substeps : bool
        An explicit substep count below the one the drives need is raised to it (the
        campaign's grid points) instead of refused.

    Returns
    -------
    RunConfig

    Raises
    ------
    ConfigError
        One line naming the key and what is allowed.
    """
    path = Path(path)
    top = check_table("", read_toml(path, "config"), TOP)
    robot = check_table("robot", top["robot"], ROBOT)
    sim = _simulation(top["simulation"], duration_s, control_period_s)
    requested = _requested_substeps(sim["substeps"] if substeps is None else substeps,
                                    "simulation.substeps" if substeps is None else "--substeps")
    defaults = _Defaults(
        sim=sim,
        controller=check_table("controller", top["controller"], CONTROLLER, False),
        pd=check_table("pd", top["pd"], PD, False),
        actuator=check_table("actuator", top["actuator"], ACTUATOR, False),
        drive=check_table("drive", top["drive"], DRIVE, False),
        agent=_table(AgentConfig, "agent", top["agent"]),
        acceptance=check_table("acceptance", top["acceptance"], ACCEPTANCE),
        drive_kind=drive_kind, mode=mode, drive_profile=drive_profile)
    transport = _transport(top["transport"])
    telemetry = _table(TelemetryConfig, "telemetry", top["telemetry"])
    for flag, value, spec in (("--drive", drive_kind, DRIVE["kind"]),
                              ("--mode", mode, AGENT["mode"]),
                              ("--drive-profile", drive_profile, DRIVE["profile"])):
        if value is not None:
            _check_value(flag, value, spec)
    urdf, robot_name, rj = _robot(path, robot)
    joints_raw = top["joints"]
    check_joint_tables(joints_raw, rj)
    joints = [effort_limited(_joint(k, jn, kind, joints_raw.get(jn), defaults), rj.limits[jn])
              for k, (jn, kind) in enumerate(rj.kinds.items())]
    _check_links(joints)
    law = controller or defaults.controller.get("plugin") or "apac"
    check_controller(law, joints)
    cfg = RunConfig(controller=law,
        path=path, robot=robot_name, urdf=urdf, gravity=robot["gravity"],
        duration_s=sim["duration_s"], control_period_s=sim["control_period_s"],
        substeps=1, integrator=sim["integrator"],
        coulomb_velocity=sim["coulomb_velocity"], sampled_data_limit=sim["sampled_data_limit"],
        joints=tuple(joints), transport=transport, telemetry=telemetry,
        locked_joints=rj.locked, check_limits=robot["check_limits"])
    check_model(cfg, rj.limits)
    return _with_substeps(cfg, requested, raise_substeps)


def _requested_substeps(value: Any, key: str) -> int | None:
    """``"auto"`` (None) or an integer count 1-1000."""
    if value == "auto":
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 1000:
        raise ConfigError(f"{key} = {value!r}: must be 'auto' or an integer >= 1 and <= 1000")
    return value


def _with_substeps(cfg: RunConfig, requested: int | None, raise_to_needed: bool) -> RunConfig:
    """``cfg`` with its plant substeps: the fewest the drives and the link step need
    (``apac.sampled.needed_substeps``) for ``"auto"``; an explicit count below that is
    refused with the reason when the plant cannot run at it (the PLL), and raised to the
    need with ``raise_to_needed``."""
    from dataclasses import replace

    from ..build import build_model
    from ..sampled import needed_substeps

    need, why, hard = needed_substeps(cfg, build_model(cfg))
    if requested is None or (raise_to_needed and requested < need):
        return replace(cfg, substeps=need)
    if requested < hard:
        raise ConfigError(f"simulation.substeps = {requested}: the drives' PLL needs >= {hard} "
                          f"a period (2 w_v h <= 1 at h = Tc / substeps); use substeps = "
                          f"\"auto\" ({need}) or --substeps {need}")
    return replace(cfg, substeps=requested)


@dataclass(frozen=True)
class _Defaults:
    """What every joint's tables start from: the run's ``[simulation]``, the run-wide
    ``[controller]``, ``[pd]``, ``[actuator]``, ``[drive]``, ``[acceptance]`` keys the config
    states, ``[agent]``, and the command-line overrides."""

    sim: dict
    controller: dict
    pd: dict
    actuator: dict
    drive: dict
    agent: AgentConfig
    acceptance: dict
    drive_kind: str | None = None
    mode: str | None = None
    drive_profile: str | None = None


def _simulation(table: Any, duration_s: float | None,
                control_period_s: float | None) -> dict:
    """``[simulation]``, with the ``--duration`` and ``--control-period`` overrides."""
    sim = check_table("simulation", table, SIMULATION)
    if duration_s is not None:
        sim["duration_s"] = _check_value("--duration", duration_s, SIMULATION["duration_s"])
    if control_period_s is not None:
        sim["control_period_s"] = _check_value("--control-period", control_period_s,
                                               SIMULATION["control_period_s"])
    return sim


def _robot(path: Path, robot: dict) -> tuple[Path, str, RobotJoints]:
    """The URDF (next to the TOML file), the robot's name and the URDF's joints
    (``apac.config.urdf``); every name usable as one chunk of a Zenoh key expression."""
    urdf = _urdf_path(path, robot["urdf"])
    rj = urdf_joints(urdf, robot["locked_joints"])
    kinds = rj.kinds
    robot_name = robot["name"] or path.stem
    if not is_valid_name(robot_name):
        what = "robot.name" if robot["name"] else f"robot.name (the file's stem of {path.name})"
        raise ConfigError(f"{what} = {shown(robot_name)}: must be {NAME_RULE}")
    for jn in kinds:
        if not is_valid_name(jn):
            raise ConfigError(f"joint {shown(jn)} of {urdf.name}: a joint name must be {NAME_RULE} "
                              "(it is a key-expression chunk, apac/<robot>/<joint>/state)")
    return urdf, robot_name, rj


def _urdf_path(path: Path, name: str) -> Path:
    """``robot.urdf`` next to the TOML file; one line when it is not a readable file."""
    shown = name if len(name) <= 60 else name[:57] + "..."
    try:
        urdf = (path.parent / name).resolve()
        found = urdf.is_file()
    except (OSError, ValueError):
        found = False
    if not found:
        raise ConfigError(f"robot.urdf = {shown!r}: file not found next to {path.name}")
    return urdf


def _joint(k: int, jn: str, kind: str, jr: Any, d: _Defaults) -> JointConfig:
    """Joint ``k`` (``jn``, of URDF type ``kind``) from its ``[joints.<jn>]`` table ``jr``
    over the run's defaults."""
    key = f"joints.{jn}"
    if jr is None:
        raise ConfigError(f"{key}: missing (every joint needs a trajectory)")
    jt = check_table(key, jr, JOINT)
    if "trajectory" not in jr:
        raise ConfigError(f"{key}.trajectory: missing; must be a table with kind = "
                          f"{' | '.join(TRAJECTORY_KINDS)}")
    traj = _trajectory(f"{key}.trajectory", jt["trajectory"], kind)
    own = check_table(f"{key}.controller", jt["controller"], CONTROLLER, False)
    if "plugin" in own:
        raise ConfigError(f"{key}.controller.plugin: the law is run-wide ([controller] plugin)")
    c = {**check_table("controller", {}, CONTROLLER), **d.controller, **own}
    c["params"] = {**d.controller.get("params", {}), **own.get("params", {})}
    a = with_presets(f"{key}.actuator", check_table("actuator", {}, ACTUATOR), d.actuator,
                     check_table(f"{key}.actuator", jt["actuator"], ACTUATOR, False))
    dr = drive_table(check_table("drive", {}, DRIVE),
                     {**d.drive, **check_table(f"{key}.drive", jt["drive"], DRIVE, False)},
                     d.drive_profile)
    p = {**d.pd, **check_table(f"{key}.pd", jt["pd"], PD, False)}
    acceptance = AcceptanceConfig(**{**d.acceptance, **check_table(
        f"{key}.acceptance", jt["acceptance"], ACCEPTANCE, False)})
    if d.drive_kind is not None:
        dr["kind"] = d.drive_kind
    jmode = d.mode if d.mode is not None else (jt["mode"] or d.agent.mode)
    actuator = ActuatorParams(**a)
    basis_period = _basis_period(key, c["basis"], traj)
    c["boundary_layer"] = _boundary_layer(c, dr, actuator)
    h0 = c["torque_constant_initial"]
    if h0 is None:
        h0 = 0.5 * actuator.joint_torque_constant  # documented default: half the true value
    try:
        gains = _apac_gains(c, c["horizon_s"] or d.sim["duration_s"], basis_period)
        pd = PDGains(K=p.get("K") or c["K"], Lambda=p.get("Lambda") or c["Lambda"],
                     K_v=p.get("K_v") or c["K_v"],
                     torque_constant_nominal=p.get("torque_constant_nominal") or h0)
        link = DriveLink(**{k: dr.pop(k) for k in _LINK_KEYS})
        drive = DriveConfig(**dr)
    except ValueError as exc:
        raise ConfigError(f"{key}: {exc}") from None
    if not gains.h_min <= h0 <= gains.h_max:
        raise ConfigError(f"{key}.controller.torque_constant_initial = {h0:g}: must lie in "
                          f"[h_min, h_max] = [{gains.h_min:g}, {gains.h_max:g}]")
    refused = check_link(key, link, k, drive.kind, jmode)
    if refused:
        raise ConfigError(refused)
    agent = d.agent
    return JointConfig(
        name=jn, index=k, apac=gains, pd=pd,
        pd_torque_constant_nominal=p.get("torque_constant_nominal") or h0,
        torque_constant_initial=h0, actuator=actuator, drive=drive, mode=jmode,
        trajectory=traj, checkpoint_interval_s=agent.checkpoint_interval_s,
        rejoin_s=agent.rejoin_s,
        rejoin_limits=(agent.rejoin_max_rate, agent.rejoin_max_acceleration),
        acceptance=acceptance, kind=kind, link=link, controller_params=c["params"])


def check_controller(law: str, joints: list[JointConfig]) -> None:
    """The law ``law`` loads and takes every joint's parameters (one line, exit 2)."""
    from ..controllers import check_controller as check

    check(law, joints)


def _basis_period(key: str, basis: str, traj: dict) -> float | None:
    """The period of the basis argument: the reference's, for a periodic or Fourier basis."""
    if basis not in ("periodic", "fourier"):
        return None
    ref = make_reference(traj, f"{key}.trajectory")
    if ref.period_s is None:
        raise ConfigError(f"{key}.controller.basis = {basis!r}: the "
                          f"{traj['kind']} trajectory is not periodic")
    return ref.period_s


def _boundary_layer(c: dict, dr: dict, actuator: ActuatorParams) -> float:
    """``b``: the configured one, or with ``boundary_layer_from_noise`` at least the one an
    encoder count of the joint's drive cannot cross (``noise_boundary_layer``)."""
    if not c["boundary_layer_from_noise"]:
        return c["boundary_layer"]
    drive_cfg = DriveConfig(**{k: v for k, v in dr.items() if k not in _LINK_KEYS})
    if not drive_cfg.encoder_cpr:
        return c["boundary_layer"]
    return max(c["boundary_layer"], noise_boundary_layer(
        c["Lambda"], 2.0 * math.pi / (drive_cfg.encoder_cpr * actuator.gear_ratio),
        drive_cfg.velocity_bandwidth_rad_s))


def _apac_gains(c: dict, horizon_s: float, basis_period: float | None) -> APACGains:
    """The joint's APAC gains from its resolved ``[controller]`` keys."""
    return APACGains(
        Lambda=c["Lambda"], K=c["K"], Q_D=c["Q_D"], Q_C=c["Q_C"], Q_Delta=c["Q_Delta"],
        rho=c["rho"], beta=c["beta"], horizon_s=horizon_s, basis_period_s=basis_period,
        basis_kind="fourier" if c["basis"] == "fourier" else "chebyshev",
        boundary_layer=c["boundary_layer"], K_v=c["K_v"], Q_u=c["Q_u"], Q_h=c["Q_h"],
        h_min=c["h_min"], h_max=c["h_max"], sigma=c["sigma"],
        weight_bound=c["weight_bound"], eq32_sign=c["eq32_sign"],
        d_hat_min=c["d_hat_min"], d_hat_max=c["d_hat_max"], h_leak=c["h_leak"],
        freeze_on_saturation=c["freeze_on_saturation"])


def _check_links(joints: list[JointConfig]) -> None:
    """One protocol family per bus, distinct node ids."""
    protocols = {j.link.protocol for j in joints}
    if len(protocols) > 1:
        raise ConfigError(f"joints.*.drive.protocol: {', '.join(sorted(protocols))} mixed; the "
                          "joints of one CAN bus must speak one protocol")
    seen: dict[int, str] = {}
    for j in joints:
        n = j.link.node(j.index)
        if n in seen:
            raise ConfigError(f"joints.{j.name}.drive.node_id = {n}: already the node id of "
                              f"joint {seen[n]}")
        seen[n] = j.name

