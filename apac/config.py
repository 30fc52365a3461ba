"""Run configuration: TOML (+ URDF) -> validated, immutable objects.

Every field is checked: an unknown key, a wrong type or an out-of-range value raises
:class:`ConfigError` with one line naming the key and what is allowed; the CLI turns it into
exit code 2. Sections::

    [robot]       name, urdf (relative to the TOML file), gravity
    [simulation]  duration_s, control_period_s, substeps, integrator, coulomb_velocity,
                  sampled_data_limit
    [controller]  APAC gains, defaults for every joint   (joint_agent.law.APACGains)
    [pd]          PD baseline gains, defaults for every joint
    [actuator]    motor/gear/friction defaults            (plant_sim.model.ActuatorParams)
    [drive]       emulated drive defaults                 (plant_sim.drive.DriveConfig)
    [agent]       mode = auto | torque | current | voltage
    [joints.<urdf joint name>]   trajectory = {...}, mode, and per-joint [controller],
                  [pd], [actuator], [drive] overrides
    [transport]   transport settings (zenoh / can / realtime), see the transports
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import pinocchio as pin

from joint_agent.law import MODES, APACGains, PDGains
from joint_agent.trajectory import CosineReference, PeriodicSplineReference, QuinticReference
from plant_sim.drive import DRIVE_KINDS, DriveConfig
from plant_sim.model import ActuatorParams
from plant_sim.simulator import INTEGRATORS


class ConfigError(ValueError):
    """A configuration error: one line naming the key and the allowed values."""


@dataclass(frozen=True)
class Field:
    """Schema of one config key."""

    kind: str  # float | int | bool | str | floats | table | any
    default: object = None
    minimum: float | None = None
    exclusive_minimum: float | None = None
    maximum: float | None = None
    choices: tuple = ()
    length: int | None = None
    optional: bool = False

    def describe(self) -> str:
        """What is allowed, in words."""
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        parts = []
        noun = {"float": "a number", "int": "an integer", "bool": "true or false",
                "str": "a string", "floats": f"a list of {self.length or 'N'} numbers",
                "table": "a table"}.get(self.kind, "a value")
        if self.exclusive_minimum is not None:
            parts.append(f"> {self.exclusive_minimum:g}")
        if self.minimum is not None:
            parts.append(f">= {self.minimum:g}")
        if self.maximum is not None:
            parts.append(f"<= {self.maximum:g}")
        return noun + (" " + " and ".join(parts) if parts else "")


def _pos(default=None, **kw):
    return Field("float", default, exclusive_minimum=0.0, **kw)


def _nonneg(default=0.0, **kw):
    return Field("float", default, minimum=0.0, **kw)


ROBOT = {
    "name": Field("str", None, optional=True),
    "urdf": Field("str"),
    "gravity": Field("floats", (0.0, 0.0, -9.81), length=3),
}
SIMULATION = {
    "duration_s": _pos(4.0),
    "control_period_s": Field("float", 0.00025, exclusive_minimum=0.0, maximum=1.0),
    "substeps": Field("int", 1, minimum=1, maximum=1000),
    "integrator": Field("str", "rk4", choices=INTEGRATORS),
    "coulomb_velocity": _pos(1e-3),
    "sampled_data_limit": _pos(0.5),
    "telemetry_flush_cycles": Field("int", 2000, minimum=1),
}
CONTROLLER = {
    "Lambda": _pos(75.0), "K": _pos(100.0), "Q_D": _nonneg(10.0), "Q_C": _nonneg(10.0),
    "Q_Delta": _nonneg(25.0), "rho": _pos(1.0),
    "beta": Field("int", 15, minimum=1, maximum=200),
    "horizon_s": _pos(None, optional=True),
    "basis": Field("str", "time", choices=("time", "periodic", "fourier")),
    "boundary_layer": _nonneg(0.0), "K_v": _pos(50.0), "Q_u": _nonneg(50.0),
    "Q_h": _nonneg(1.0), "h_min": _pos(0.05), "h_max": _pos(100.0),
    "torque_constant_initial": _pos(None, optional=True),
    "sigma": _nonneg(0.0), "weight_bound": _nonneg(0.0),
    "eq32_sign": Field("str", "derived", choices=("derived", "printed")),
}
PD = {"K": _pos(None, optional=True), "Lambda": _pos(None, optional=True),
      "K_v": _pos(None, optional=True), "torque_constant_nominal": _pos(None, optional=True)}
ACTUATOR = {
    "gear_ratio": Field("float", 1.0, minimum=1.0), "rotor_inertia": _nonneg(0.0),
    "torque_constant": _pos(1.0), "back_emf_constant": _nonneg(1.0), "resistance": _pos(1.0),
    "inductance": _pos(0.025), "coulomb_friction": _nonneg(0.0), "viscous_friction": _nonneg(0.0),
}
DRIVE = {
    "kind": Field("str", "torque", choices=DRIVE_KINDS),
    "current_bandwidth_hz": _pos(2000.0), "watchdog_s": _pos(0.05),
    "max_command": _pos(1.0e6), "advertise_torque_constant": Field("bool", False),
}
AGENT = {"mode": Field("str", "auto", choices=("auto",) + MODES),
         "checkpoint_interval_s": _nonneg(0.0), "rejoin_s": _pos(0.3)}
TRAJECTORY_KINDS = {
    "cosine": {"kind": Field("str"), "amplitude_deg": Field("float"),
               "frequency_hz": _pos(1.0), "offset_deg": Field("float", 0.0),
               "phase_deg": Field("float", 0.0)},
    "quintic": {"kind": Field("str"), "start_deg": Field("float", 0.0), "end_deg": Field("float"),
                "duration_s": _pos(None), "start_time_s": _nonneg(0.0)},
    "periodic_spline": {"kind": Field("str"), "points_deg": Field("floats"),
                        "period_s": _pos(None), "start_time_s": _nonneg(0.0)},
}
ZENOH = {"low_latency": Field("bool", False)}
FAULTS = {
    "policy": Field("str", "continue", choices=("continue", "stop")),
    "agent_timeout_s": _pos(0.5),
    "drop_state": Field("float", 0.0, minimum=0.0, maximum=0.5),
    "drop_command": Field("float", 0.0, minimum=0.0, maximum=0.5),
    "delay_s": _nonneg(0.0), "jitter_s": _nonneg(0.0), "seed": Field("int", 1, minimum=0),
}
TRANSPORT = {
    "start_timeout_s": _pos(60.0), "cycle_timeout_s": _pos(10.0),
    "realtime_deadline_fraction": Field("float", 0.8, exclusive_minimum=0.0, maximum=1.0),
    "realtime_pause_s": _pos(0.25e-3),
    "on_missing": Field("str", "abort", choices=("abort", "hold")),
    "pin_cpus": Field("bool", False),
    "zenoh": Field("table", {}), "can": Field("table", {}), "faults": Field("table", {}),
}
# [transport.can] (bus/can_transport.py): validated by _can_table below. The CLI flags
# --can-interface / --can-channel / --can-allow-overload override interface, channel and
# allow_overload for one run.
CAN_INTERFACES = ("socketcan", "virtual", "zenoh_can")
TRANSPORT_CAN = {
    "interface": Field("str", "zenoh_can", choices=CAN_INTERFACES),
    "channel": Field("str", None, optional=True),  # default: vcan0 (socketcan), apac (others)
    "bitrate": Field("float", 1.0e6, exclusive_minimum=0.0, maximum=1.0e6),  # nominal, bit/s
    "fd": Field("bool", False),
    "data_bitrate": Field("float", None, exclusive_minimum=0.0, maximum=8.0e6, optional=True),
    "allow_overload": Field("bool", False),
    "utilisation_limit": Field("float", 0.8, exclusive_minimum=0.0, maximum=1.0),
}
JOINT = {"trajectory": Field("table"), "mode": Field("str", None, optional=True,
                                                      choices=("auto",) + MODES),
         "controller": Field("table", {}), "pd": Field("table", {}),
         "actuator": Field("table", {}), "drive": Field("table", {})}
TOP = {"schema": Field("int", 1, minimum=1, maximum=1), "robot": Field("table"),
       "simulation": Field("table", {}), "controller": Field("table", {}),
       "pd": Field("table", {}), "actuator": Field("table", {}), "drive": Field("table", {}),
       "agent": Field("table", {}), "joints": Field("table", {}),
       "transport": Field("table", {})}


def _check_value(key: str, value, spec: Field):
    if value is None:
        if spec.optional:
            return None
        raise ConfigError(f"{key}: missing; must be {spec.describe()}")
    k = spec.kind
    if k == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()}")
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and spec.default != math.inf):
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()} (finite)")
    elif k == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()}")
    elif k == "bool":
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r}: must be true or false")
    elif k == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()}")
    elif k == "floats":
        if not isinstance(value, (list, tuple)) or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                for x in value):
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()} (finite)")
        if spec.length is not None and len(value) != spec.length:
            raise ConfigError(f"{key}: has {len(value)} numbers, must have {spec.length}")
        return tuple(float(x) for x in value)
    elif k == "table":
        if not isinstance(value, dict):
            raise ConfigError(f"{key} = {value!r}: must be a table")
        return value
    if spec.choices and value not in spec.choices:
        raise ConfigError(f"{key} = {value!r}: must be {spec.describe()}")
    if isinstance(value, (int, float)):
        if spec.minimum is not None and value < spec.minimum:
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()}")
        if spec.exclusive_minimum is not None and not value > spec.exclusive_minimum:
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()}")
        if spec.maximum is not None and value > spec.maximum:
            raise ConfigError(f"{key} = {value!r}: must be {spec.describe()}")
    return value


def check_table(prefix: str, table: dict, schema: dict, fill_defaults: bool = True) -> dict:
    """Validate ``table`` against ``schema``; returns a new dict (defaults filled in)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{prefix}: must be a table")
    unknown = [k for k in table if k not in schema]
    if unknown:
        where = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(f"{where}: unknown key; allowed: {', '.join(sorted(schema))}")
    out = {}
    for name, spec in schema.items():
        key = f"{prefix}.{name}" if prefix else name
        if name in table:
            out[name] = _check_value(key, table[name], spec)
        elif fill_defaults:
            if spec.default is None and not spec.optional:
                raise ConfigError(f"{key}: missing; must be {spec.describe()}")
            out[name] = spec.default
    return out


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
    telemetry_flush_cycles: int
    joints: tuple
    transport: dict = field(default_factory=dict)

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def cycles(self) -> int:
        """Number of control cycles of the run."""
        return int(round(self.duration_s / self.control_period_s))


def make_reference(spec: dict, key: str):
    """Build a reference from a validated trajectory table."""
    d = math.radians
    if spec["kind"] == "cosine":
        return CosineReference(d(spec["amplitude_deg"]), spec["frequency_hz"],
                               d(spec["offset_deg"]), d(spec["phase_deg"]))
    if spec["kind"] == "quintic":
        return QuinticReference(d(spec["start_deg"]), d(spec["end_deg"]), spec["duration_s"],
                                spec["start_time_s"])
    return PeriodicSplineReference([d(p) for p in spec["points_deg"]], spec["period_s"],
                                   spec["start_time_s"])


def _can_table(table) -> dict:
    """Validate ``[transport.can]`` (defaults filled in; data_bitrate needs fd)."""
    can = check_table("transport.can", table, TRANSPORT_CAN)
    if can["channel"] is not None and not can["channel"].strip():
        raise ConfigError("transport.can.channel = '': must be a non-empty string")
    rate = can["data_bitrate"]
    if rate is not None and not can["fd"]:
        raise ConfigError(f"transport.can.data_bitrate = {rate:g}: needs transport.can.fd = true")
    if rate is not None and rate < can["bitrate"]:
        raise ConfigError(f"transport.can.data_bitrate = {rate:g}: must be >= the nominal "
                          f"transport.can.bitrate = {can['bitrate']:g}")
    return can


def _trajectory(key: str, table) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(f"{key}: must be a table with kind = "
                          f"{' | '.join(TRAJECTORY_KINDS)}")
    kind = table.get("kind")
    if kind not in TRAJECTORY_KINDS:
        raise ConfigError(f"{key}.kind = {kind!r}: must be one of "
                          f"{', '.join(repr(k) for k in TRAJECTORY_KINDS)}")
    spec = check_table(key, table, TRAJECTORY_KINDS[kind])
    if kind == "periodic_spline" and len(spec["points_deg"]) < 3:
        raise ConfigError(f"{key}.points_deg: must have at least 3 numbers")
    return spec


def urdf_joint_names(urdf: Path) -> list[str]:
    """Actuated joint names of a URDF, in Pinocchio order."""
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except Exception as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ConfigError(f"robot.urdf = {str(urdf)!r}: cannot be parsed: {first}") from None
    if model.nq != model.nv:
        raise ConfigError(f"robot.urdf = {str(urdf)!r}: only revolute/prismatic joints")
    return [str(n) for n in model.names[1:]]


def load_config(path, *, duration_s: float | None = None, drive_kind: str | None = None,
                mode: str | None = None, control_period_s: float | None = None) -> RunConfig:
    """Read, validate and resolve a run configuration.

    Parameters
    ----------
    path : path-like
        The TOML file.
    duration_s, drive_kind, mode, control_period_s : optional
        Command-line overrides (``--duration``, ``--drive``, ``--mode``, ``--control-period``).

    Returns
    -------
    RunConfig

    Raises
    ------
    ConfigError
        One line naming the key and what is allowed.
    """
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config {str(path)!r}: file not found")
    try:
        raw = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config {str(path)!r}: not valid TOML: {exc}") from None
    top = check_table("", raw, TOP)
    robot = check_table("robot", top["robot"], ROBOT)
    sim = check_table("simulation", top["simulation"], SIMULATION)
    if duration_s is not None:
        sim["duration_s"] = _check_value("--duration", duration_s, SIMULATION["duration_s"])
    if control_period_s is not None:
        sim["control_period_s"] = _check_value("--control-period", control_period_s,
                                               SIMULATION["control_period_s"])
    ctrl_defaults = check_table("controller", top["controller"], CONTROLLER, False)
    pd_defaults = check_table("pd", top["pd"], PD, False)
    act_defaults = check_table("actuator", top["actuator"], ACTUATOR, False)
    drive_defaults = check_table("drive", top["drive"], DRIVE, False)
    agent = check_table("agent", top["agent"], AGENT)
    transport = check_table("transport", top["transport"], TRANSPORT)
    transport["can"] = _can_table(transport["can"])
    transport["faults"] = check_table("transport.faults", transport["faults"], FAULTS)
    transport["zenoh"] = check_table("transport.zenoh", transport["zenoh"], ZENOH)
    lossy = transport["faults"]["drop_state"] > 0 or transport["faults"]["drop_command"] > 0
    if lossy and transport["on_missing"] != "hold":
        raise ConfigError("transport.faults.drop_state/drop_command > 0: needs "
                          "transport.on_missing = 'hold' (a lockstep plant would wait forever)")
    if drive_kind is not None:
        _check_value("--drive", drive_kind, DRIVE["kind"])
    if mode is not None:
        _check_value("--mode", mode, AGENT["mode"])

    urdf = (path.parent / robot["urdf"]).resolve()
    if not urdf.is_file():
        raise ConfigError(f"robot.urdf = {robot['urdf']!r}: file not found next to {path.name}")
    names = urdf_joint_names(urdf)
    joints_raw = top["joints"]
    for jn in joints_raw:
        if jn not in names:
            raise ConfigError(f"joints.{jn}: no such joint in the URDF; joints: {', '.join(names)}")
    Tc = sim["control_period_s"]
    joints = []
    for k, jn in enumerate(names):
        key = f"joints.{jn}"
        jr = joints_raw.get(jn)
        if jr is None:
            raise ConfigError(f"{key}: missing (every joint needs a trajectory)")
        jt = check_table(key, jr, JOINT)
        if "trajectory" not in jr:
            raise ConfigError(f"{key}.trajectory: missing; must be a table with kind = "
                              f"{' | '.join(TRAJECTORY_KINDS)}")
        traj = _trajectory(f"{key}.trajectory", jt["trajectory"])
        c = {**check_table("controller", {}, CONTROLLER), **ctrl_defaults,
             **check_table(f"{key}.controller", jt["controller"], CONTROLLER, False)}
        a = {**check_table("actuator", {}, ACTUATOR), **act_defaults,
             **check_table(f"{key}.actuator", jt["actuator"], ACTUATOR, False)}
        dr = {**check_table("drive", {}, DRIVE), **drive_defaults,
              **check_table(f"{key}.drive", jt["drive"], DRIVE, False)}
        p = {**pd_defaults, **check_table(f"{key}.pd", jt["pd"], PD, False)}
        if drive_kind is not None:
            dr["kind"] = drive_kind
        jmode = mode if mode is not None else (jt["mode"] or agent["mode"])
        actuator = ActuatorParams(**a)
        h_true = actuator.joint_torque_constant
        basis_period = None
        if c["basis"] in ("periodic", "fourier"):
            ref = make_reference(traj, f"{key}.trajectory")
            if ref.period_s is None:
                raise ConfigError(f"{key}.controller.basis = {c['basis']!r}: the "
                                  f"{traj['kind']} trajectory is not periodic")
            basis_period = ref.period_s
        h0 = c["torque_constant_initial"]
        if h0 is None:
            h0 = 0.5 * h_true  # documented default: half the true value
        try:
            gains = APACGains(
                Lambda=c["Lambda"], K=c["K"], Q_D=c["Q_D"], Q_C=c["Q_C"], Q_Delta=c["Q_Delta"],
                rho=c["rho"], beta=c["beta"],
                horizon_s=c["horizon_s"] or sim["duration_s"], basis_period_s=basis_period,
                basis_kind="fourier" if c["basis"] == "fourier" else "chebyshev",
                boundary_layer=c["boundary_layer"], K_v=c["K_v"], Q_u=c["Q_u"], Q_h=c["Q_h"],
                h_min=c["h_min"], h_max=c["h_max"], sigma=c["sigma"],
                weight_bound=c["weight_bound"], eq32_sign=c["eq32_sign"])
            pd = PDGains(K=p.get("K") or c["K"], Lambda=p.get("Lambda") or c["Lambda"],
                         K_v=p.get("K_v") or c["K_v"])
            drive = DriveConfig(**dr)
        except ValueError as exc:
            raise ConfigError(f"{key}: {exc}") from None
        if not gains.h_min <= h0 <= gains.h_max:
            raise ConfigError(f"{key}.controller.torque_constant_initial = {h0:g}: must lie in "
                              f"[h_min, h_max] = [{gains.h_min:g}, {gains.h_max:g}]")
        joints.append(JointConfig(
            name=jn, index=k, apac=gains, pd=pd,
            pd_torque_constant_nominal=p.get("torque_constant_nominal") or h0,
            torque_constant_initial=h0, actuator=actuator, drive=drive, mode=jmode,
            trajectory=traj, checkpoint_interval_s=agent["checkpoint_interval_s"],
            rejoin_s=agent["rejoin_s"]))
    cfg = RunConfig(
        path=path, robot=robot["name"] or path.stem, urdf=urdf, gravity=robot["gravity"],
        duration_s=sim["duration_s"], control_period_s=Tc, substeps=sim["substeps"],
        integrator=sim["integrator"], coulomb_velocity=sim["coulomb_velocity"],
        sampled_data_limit=sim["sampled_data_limit"],
        telemetry_flush_cycles=sim["telemetry_flush_cycles"], joints=tuple(joints),
        transport=transport)
    return cfg
