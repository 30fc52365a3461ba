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
    [telemetry]   flush_cycles, writer = auto | process | inline
    [transport]   timing of distributed runs; [transport.zenoh], [transport.can],
                  [transport.faults]

The schema of every table is derived from the dataclass that takes its values (the gains, the
actuator, the drive, the plant loop, the bus settings, and the sections below), whose fields
state their default and allowed values (:func:`contract.settings.setting`): one source of
defaults.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

from apac.telemetry import WRITERS
from apac.verdict import AcceptanceConfig
from bus.can.protocols import DriveLink, check_link
from bus.can.settings import CanSettings
from bus.errors import BusConfigError
from bus.zenoh.session import ZenohSettings
from contract.errors import InputError
from contract.settings import setting, spec_of
from contract.vocabulary import MODES, NAME_RULE, is_valid_name
from joint_agent.law import APACGains, PDGains, noise_boundary_layer
from joint_agent.trajectory import CosineReference, PeriodicSplineReference, QuinticReference
from plant_sim.drive import PROFILES, DriveConfig
from plant_sim.model import ActuatorParams, ModelError, build_pin_model
from plant_sim.server import LoopOptions
from plant_sim.simulator import INTEGRATORS


class ConfigError(InputError):
    """A configuration error: one line naming the key and the allowed values (exit 2)."""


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
    doc: str = ""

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


def schema_of(cls, exclude: tuple[str, ...] = (), optional: bool = False) -> dict[str, Field]:
    """The TOML schema of a settings dataclass: one :class:`Field` per field declared with
    :func:`contract.settings.setting`, its default and allowed values taken from there (the
    one source of defaults).

    Parameters
    ----------
    cls : dataclass type
    exclude : tuple of str
        Fields that are not config keys.
    optional : bool
        Every key optional with default ``None`` (override tables such as ``[pd]``).
    """
    out = {}
    for f in fields(cls):
        sp = spec_of(f)
        if sp is None or f.name in exclude:
            continue
        default = None if optional or f.default is MISSING else f.default
        out[f.name] = Field(sp.kind, default, minimum=sp.minimum,
                            exclusive_minimum=sp.exclusive_minimum, maximum=sp.maximum,
                            choices=tuple(sp.choices), length=sp.length,
                            optional=optional or sp.optional, doc=sp.doc)
    return out


def like(cls, name: str, **kw):
    """A :func:`setting` with the default and the allowed values of ``cls.name`` (a value
    that appears in two places is declared once)."""
    f = next(f for f in fields(cls) if f.name == name)
    sp = spec_of(f)
    return setting(f.default, **{**{k: getattr(sp, k) for k in (
        "kind", "minimum", "exclusive_minimum", "maximum", "choices", "optional", "doc")}, **kw})


# -- the typed sections of a run configuration ---------------------------------------------
@dataclass(frozen=True)
class SimulationConfig:
    """``[simulation]``: the run's time and the plant integrator."""

    duration_s: float = setting(4.0, exclusive_minimum=0.0, doc="length of the run [s]")
    control_period_s: float = setting(0.00025, exclusive_minimum=0.0, maximum=1.0,
                                      doc="Tc, the period of every agent and drive [s]")
    substeps: int = setting(1, minimum=1, maximum=1000, doc="plant steps per control period")
    integrator: str = setting("rk4", choices=INTEGRATORS, doc="link integrator")
    coulomb_velocity: float = setting(1e-3, exclusive_minimum=0.0,
                                      doc="smoothing velocity of the Coulomb friction [rad/s]")
    sampled_data_limit: float = setting(
        0.5, exclusive_minimum=0.0,
        doc="warn when K_v Tc / L, or Tc rho(M^-1 K_eff) / 4, exceed it")


@dataclass(frozen=True)
class TelemetryConfig:
    """``[telemetry]``: the MCAP recorder."""

    flush_cycles: int = setting(2000, minimum=1,
                                doc="cycles buffered between MCAP writes (a writer process "
                                    "is handed them every 256 cycles at most)")
    writer: str = setting("auto", choices=WRITERS,
                          doc="the in-process run's MCAP encoding: process, a forked writer "
                              "process handed the rows through shared memory (the loop only "
                              "stores them; the other core encodes); inline, the loop's "
                              "thread; auto: process if this process may run on >= 2 CPUs, "
                              "else inline. The same file, byte for "
                              "byte. The distributed plant writes inline")


@dataclass(frozen=True)
class AgentConfig:
    """``[agent]``: every joint agent's mode selection, checkpoints and rejoin."""

    mode: str = setting("auto", choices=("auto",) + MODES,
                        doc="auto: the mode of the drive's kind")
    checkpoint_interval_s: float = setting(0.0, minimum=0.0,
                                           doc="write the adaptive state every so often [s]")
    rejoin_s: float = setting(0.3, exclusive_minimum=0.0,
                              doc="a resumed agent rejoins the reference by a quintic [s]")
    rejoin_max_rate: float = setting(
        10.0, exclusive_minimum=0.0,
        doc="a rejoin after a latch lasts long enough that its offset moves no faster [rad/s "
            "or m/s]")
    rejoin_max_acceleration: float = setting(
        100.0, exclusive_minimum=0.0,
        doc="... and accelerates no more [rad/s^2 or m/s^2]")


@dataclass(frozen=True)
class FaultsConfig:
    """``[transport.faults]``: the fault policy, and loss / delay injection on the bus."""

    policy: str = like(LoopOptions, "fault_policy")
    agent_timeout_s: float = like(LoopOptions, "agent_timeout_s")
    rejoin_grace_s: float = like(LoopOptions, "rejoin_grace_s")
    drop_state: float = setting(0.0, minimum=0.0, maximum=0.5,
                                doc="fraction of states lost")
    drop_command: float = setting(0.0, minimum=0.0, maximum=0.5,
                                  doc="fraction of commands lost")
    delay_s: float = setting(0.0, minimum=0.0, doc="delay of every command [s]")
    jitter_s: float = setting(0.0, minimum=0.0, doc="uniform extra delay in [0, jitter_s]")
    seed: int = setting(1, minimum=0, doc="seed of the injection")

    @property
    def injects(self) -> bool:
        """Whether any loss or delay is injected."""
        return bool(self.drop_state or self.drop_command or self.delay_s or self.jitter_s)


@dataclass(frozen=True)
class TransportConfig:
    """``[transport]``: timing of distributed runs, and the bus sub-tables."""

    start_timeout_s: float = like(LoopOptions, "start_timeout_s")
    cycle_timeout_s: float = like(LoopOptions, "cycle_timeout_s")
    realtime_deadline_fraction: float = like(LoopOptions, "realtime_deadline_fraction")
    realtime_pause_s: float = like(LoopOptions, "realtime_pause_s")
    on_missing: str = like(LoopOptions, "on_missing")
    pin_cpus: bool = setting(False, doc="plant on CPU 0, agent k on CPU (k+1) mod ncpu")
    cpu_dma_latency_us: int | None = setting(
        None, kind="int", optional=True, minimum=0, maximum=1_000_000,
        doc="hold this CPU wake-up latency [us] (Linux PM QoS, /dev/cpu_dma_latency) in the "
            "plant and agent processes: 0 keeps idle CPUs polling (default: no request)")
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    can: CanSettings = field(default_factory=CanSettings)
    faults: FaultsConfig = field(default_factory=FaultsConfig)

    def loop_options(self, clock: str) -> LoopOptions:
        """The plant loop's options for ``clock``."""
        return LoopOptions(clock=clock, start_timeout_s=self.start_timeout_s,
                           cycle_timeout_s=self.cycle_timeout_s,
                           realtime_deadline_fraction=self.realtime_deadline_fraction,
                           realtime_pause_s=self.realtime_pause_s, on_missing=self.on_missing,
                           agent_timeout_s=self.faults.agent_timeout_s,
                           rejoin_grace_s=self.faults.rejoin_grace_s,
                           fault_policy=self.faults.policy)


ROBOT = {
    "name": Field("str", None, optional=True, doc="robot name (default: the file's stem)"),
    "urdf": Field("str", doc="the URDF, relative to the TOML file"),
    "gravity": Field("floats", (0.0, 0.0, -9.81), length=3, doc="gravity vector [m/s^2]"),
}
SIMULATION = schema_of(SimulationConfig)
TELEMETRY = schema_of(TelemetryConfig)
CONTROLLER = {
    **schema_of(APACGains, exclude=("horizon_s", "basis_period_s", "basis_kind")),
    "horizon_s": _pos(None, optional=True, doc="T_h of the time basis [s] (default: the run's "
                                               "duration)"),
    "basis": Field("str", "time", choices=("time", "periodic", "fourier"),
                   doc="basis argument: time over T_h, or the reference's phase"),
    "torque_constant_initial": _pos(None, optional=True,
                                    doc="h^(0) (default: half the true h)"),
    "boundary_layer_from_noise": Field(
        "bool", False, doc="b = max(boundary_layer, (2 w_v + Lambda/2) 2 pi/(cpr N)) from the "
                           "joint's drive (joint_agent.law.noise_boundary_layer)"),
}
PD = {**schema_of(PDGains, optional=True),
      "torque_constant_nominal": _pos(None, optional=True,
                                      doc="h used by PD in current mode (default: h^(0))")}
ACTUATOR = schema_of(ActuatorParams)
DRIVE = {**schema_of(DriveConfig), **schema_of(DriveLink)}
_LINK_KEYS = tuple(schema_of(DriveLink))
AGENT = schema_of(AgentConfig)
ACCEPTANCE = schema_of(AcceptanceConfig)
TRAJECTORY_KINDS = {
    "cosine": {"kind": Field("str"), "amplitude_deg": Field("float"),
               "frequency_hz": _pos(1.0), "offset_deg": Field("float", 0.0),
               "phase_deg": Field("float", 0.0)},
    "quintic": {"kind": Field("str"), "start_deg": Field("float", 0.0), "end_deg": Field("float"),
                "duration_s": _pos(None), "start_time_s": Field("float", 0.0, minimum=0.0)},
    "periodic_spline": {"kind": Field("str"), "points_deg": Field("floats"),
                        "period_s": _pos(None), "start_time_s": Field("float", 0.0, minimum=0.0)},
}
POSITION_KEYS = {"cosine": ("amplitude", "offset"), "quintic": ("start", "end"),
                 "periodic_spline": ("points",)}
"""The keys of each trajectory kind that are joint positions: ``<name>_deg`` for a revolute or
continuous joint, ``<name>_m`` (metres) for a prismatic one."""


def _in_metres(kind: str) -> dict:
    """The schema of trajectory ``kind`` with its position keys in metres (``*_m``)."""
    pos = POSITION_KEYS[kind]
    return {(f"{k[:-4]}_m" if k.endswith("_deg") and k[:-4] in pos else k): f
            for k, f in TRAJECTORY_KINDS[kind].items()}


TRAJECTORY_KINDS_M = {kind: _in_metres(kind) for kind in TRAJECTORY_KINDS}
ZENOH = schema_of(ZenohSettings)
FAULTS = schema_of(FaultsConfig)
TRANSPORT = {**schema_of(TransportConfig),
             "zenoh": Field("table", {}), "can": Field("table", {}), "faults": Field("table", {})}
TRANSPORT_CAN = schema_of(CanSettings)
JOINT = {"trajectory": Field("table"), "mode": Field("str", None, optional=True,
                                                      choices=("auto",) + MODES),
         "controller": Field("table", {}), "pd": Field("table", {}),
         "actuator": Field("table", {}), "drive": Field("table", {}),
         "acceptance": Field("table", {})}
TOP = {"schema": Field("int", 1, minimum=1, maximum=1), "robot": Field("table"),
       "simulation": Field("table", {}), "telemetry": Field("table", {}),
       "controller": Field("table", {}),
       "pd": Field("table", {}), "actuator": Field("table", {}), "drive": Field("table", {}),
       "agent": Field("table", {}), "joints": Field("table", {}),
       "transport": Field("table", {}), "acceptance": Field("table", {})}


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
    rejoin_limits: tuple[float, float] = (10.0, 100.0)  # [agent] rejoin_max_rate, _acceleration
    acceptance: AcceptanceConfig = field(default_factory=AcceptanceConfig)
    kind: str = "revolute"  # the URDF joint type: revolute | continuous | prismatic
    link: DriveLink = field(default_factory=DriveLink)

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
        raise ConfigError(f"{key}.kind = {kind!r}: must be one of "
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


def urdf_joints(urdf: Path) -> dict[str, str]:
    """Actuated joints of a URDF, in Pinocchio order, with their type (revolute, continuous,
    prismatic); the URDF's physics checked (``plant_sim.model.check_urdf``)."""
    try:
        model, kinds = build_pin_model(urdf)
    except ModelError as exc:
        raise ConfigError(str(exc)) from None
    if model.nq != model.nv:
        raise ConfigError(f"robot.urdf = {str(urdf)!r}: only revolute, continuous and "
                          f"prismatic joints")
    return {str(n): kinds.get(str(n), "revolute") for n in model.names[1:]}


def urdf_joint_names(urdf: Path) -> list[str]:
    """Actuated joint names of a URDF, in Pinocchio order."""
    return list(urdf_joints(urdf))


def drive_table(defaults: dict, explicit: dict, profile: str | None = None) -> dict:
    """One joint's drive keys: the schema defaults, then the values of its profile
    (``plant_sim.drive.PROFILES``), then the keys the config states (``[drive]``, then
    ``[joints.<j>.drive]``). ``profile`` (``--drive-profile``) replaces the configured one."""
    name = profile or explicit.get("profile") or defaults["profile"]
    return {**defaults, **PROFILES[name], **explicit, "profile": name}


def read_toml(path: Path, what: str) -> dict:
    """The TOML table of ``path``; one-line :class:`ConfigError` when the file is missing or
    not valid TOML (``what`` names the file's role: config, campaign)."""
    if not path.is_file():
        raise ConfigError(f"{what} {str(path)!r}: file not found")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} {str(path)!r}: not valid TOML: {exc}") from None


def load_config(path, *, duration_s: float | None = None, drive_kind: str | None = None,
                mode: str | None = None, control_period_s: float | None = None,
                drive_profile: str | None = None) -> RunConfig:
    """Read, validate and resolve a run configuration.

    Parameters
    ----------
    path : path-like
        The TOML file.
    duration_s, drive_kind, mode, control_period_s, drive_profile : optional
        Command-line overrides (``--duration``, ``--drive``, ``--mode``, ``--control-period``,
        ``--drive-profile``).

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
    agent = _table(AgentConfig, "agent", top["agent"])
    acc_defaults = check_table("acceptance", top["acceptance"], ACCEPTANCE)
    transport = _transport(top["transport"])
    telemetry = _table(TelemetryConfig, "telemetry", top["telemetry"])
    if drive_kind is not None:
        _check_value("--drive", drive_kind, DRIVE["kind"])
    if mode is not None:
        _check_value("--mode", mode, AGENT["mode"])
    if drive_profile is not None:
        _check_value("--drive-profile", drive_profile, DRIVE["profile"])

    urdf = (path.parent / robot["urdf"]).resolve()
    if not urdf.is_file():
        raise ConfigError(f"robot.urdf = {robot['urdf']!r}: file not found next to {path.name}")
    kinds = urdf_joints(urdf)
    names = list(kinds)
    robot_name = robot["name"] or path.stem
    if not is_valid_name(robot_name):  # each name is one chunk of a Zenoh key expression
        what = "robot.name" if robot["name"] else f"robot.name (the file's stem of {path.name})"
        raise ConfigError(f"{what} = {robot_name!r}: must be {NAME_RULE}")
    for jn in names:
        if not is_valid_name(jn):
            raise ConfigError(f"joint {jn!r} of {urdf.name}: a joint name must be {NAME_RULE} "
                              "(it is a key-expression chunk, apac/<robot>/<joint>/state)")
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
        traj = _trajectory(f"{key}.trajectory", jt["trajectory"], kinds[jn])
        c = {**check_table("controller", {}, CONTROLLER), **ctrl_defaults,
             **check_table(f"{key}.controller", jt["controller"], CONTROLLER, False)}
        a = {**check_table("actuator", {}, ACTUATOR), **act_defaults,
             **check_table(f"{key}.actuator", jt["actuator"], ACTUATOR, False)}
        dr = drive_table(check_table("drive", {}, DRIVE),
                         {**drive_defaults,
                          **check_table(f"{key}.drive", jt["drive"], DRIVE, False)},
                         drive_profile)
        p = {**pd_defaults, **check_table(f"{key}.pd", jt["pd"], PD, False)}
        acceptance = AcceptanceConfig(**{**acc_defaults, **check_table(
            f"{key}.acceptance", jt["acceptance"], ACCEPTANCE, False)})
        if drive_kind is not None:
            dr["kind"] = drive_kind
        jmode = mode if mode is not None else (jt["mode"] or agent.mode)
        actuator = ActuatorParams(**a)
        h_true = actuator.joint_torque_constant
        basis_period = None
        if c["basis"] in ("periodic", "fourier"):
            ref = make_reference(traj, f"{key}.trajectory")
            if ref.period_s is None:
                raise ConfigError(f"{key}.controller.basis = {c['basis']!r}: the "
                                  f"{traj['kind']} trajectory is not periodic")
            basis_period = ref.period_s
        drive_cfg = (DriveConfig(**{k: v for k, v in dr.items() if k not in _LINK_KEYS})
                     if c["boundary_layer_from_noise"] else None)
        if drive_cfg is not None and drive_cfg.encoder_cpr:
            c["boundary_layer"] = max(c["boundary_layer"], noise_boundary_layer(
                c["Lambda"], 2.0 * math.pi / (drive_cfg.encoder_cpr * actuator.gear_ratio),
                drive_cfg.velocity_bandwidth_rad_s))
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
                weight_bound=c["weight_bound"], eq32_sign=c["eq32_sign"],
                d_hat_min=c["d_hat_min"], d_hat_max=c["d_hat_max"], h_leak=c["h_leak"],
                freeze_on_saturation=c["freeze_on_saturation"])
            pd = PDGains(K=p.get("K") or c["K"], Lambda=p.get("Lambda") or c["Lambda"],
                         K_v=p.get("K_v") or c["K_v"])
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
        joints.append(JointConfig(
            name=jn, index=k, apac=gains, pd=pd,
            pd_torque_constant_nominal=p.get("torque_constant_nominal") or h0,
            torque_constant_initial=h0, actuator=actuator, drive=drive, mode=jmode,
            trajectory=traj, checkpoint_interval_s=agent.checkpoint_interval_s,
            rejoin_s=agent.rejoin_s,
            rejoin_limits=(agent.rejoin_max_rate, agent.rejoin_max_acceleration),
            acceptance=acceptance, kind=kinds[jn], link=link))
    _check_links(joints)
    cfg = RunConfig(
        path=path, robot=robot_name, urdf=urdf, gravity=robot["gravity"],
        duration_s=sim["duration_s"], control_period_s=Tc, substeps=sim["substeps"],
        integrator=sim["integrator"], coulomb_velocity=sim["coulomb_velocity"],
        sampled_data_limit=sim["sampled_data_limit"],
        joints=tuple(joints), transport=transport, telemetry=telemetry)
    return cfg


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


# -- the reference of the configuration keys (docs/config.md), generated from the schema ---
SECTIONS = (
    ("robot", ROBOT, "The robot."),
    ("simulation", SIMULATION, "Time and the plant integrator."),
    ("controller", CONTROLLER, "APAC gains: defaults for every joint (`joints.<name>.controller`"
                               " overrides them per joint)."),
    ("pd", PD, "The PD baseline: each gain defaults to the `[controller]` value."),
    ("actuator", ACTUATOR, "Motor, gear and friction: defaults for every joint."),
    ("drive", DRIVE, "The emulated drive: defaults for every joint."),
    ("agent", AGENT, "Every joint agent."),
    ("telemetry", TELEMETRY, "The MCAP recorder."),
    ("acceptance", ACCEPTANCE, "The verdict of a run: every joint's error bound "
                               "(`joints.<name>.acceptance` overrides it per joint)."),
    ("transport", {k: v for k, v in TRANSPORT.items() if v.kind != "table"},
     "Timing of distributed runs."),
    ("transport.zenoh", ZENOH, "Zenoh (endpoints come from the command line)."),
    ("transport.can", TRANSPORT_CAN, "CAN (`--can-interface`, `--can-channel` and "
                                     "`--can-allow-overload` override it for one run)."),
    ("transport.faults", FAULTS, "Fault policy, and loss / delay injection."),
)


def _default_text(f: Field) -> str:
    if f.default is None:
        return "(none)" if f.optional else "(required)"
    if isinstance(f.default, bool):
        return "true" if f.default else "false"
    if isinstance(f.default, str):
        return f'"{f.default}"'
    if isinstance(f.default, tuple):
        return "[" + ", ".join(f"{x:g}" for x in f.default) + "]"
    return f"{f.default:g}" if isinstance(f.default, float) else str(f.default)


def schema_markdown() -> str:
    """``docs/config.md``: every key of a run configuration with its default, its allowed
    values and one line, generated from the schema (``python -m apac.config`` rewrites it;
    a test fails when the committed file is stale)."""
    lines = ["# Configuration keys", "",
             "Generated from the schema by `python -m apac.config` (do not edit by hand). A "
             "key outside this list, a wrong type or a value outside its range ends the "
             "program with one line naming the key and what is allowed (exit code 2).", "",
             "Per joint, `[joints.<URDF joint name>]` takes `trajectory = {kind = ...}` "
             "(cosine: amplitude_deg, frequency_hz, offset_deg, phase_deg; quintic: start_deg, "
             "end_deg, duration_s, start_time_s; periodic_spline: points_deg, period_s, "
             "start_time_s; a prismatic joint takes its positions in metres instead: "
             "amplitude_m, offset_m, start_m, end_m, points_m, and a `*_deg` position key "
             "on it, or a `*_m` one on a revolute joint, is an error), `mode`, and "
             "`controller`, `pd`, `actuator`, `drive`, "
             "`acceptance` tables that override the sections below for that joint.", ""]
    for name, schema, text in SECTIONS:
        lines += [f"## [{name}]", "", text, "", "| key | default | allowed | meaning |",
                  "|---|---|---|---|"]
        for key, f in schema.items():
            lines.append(f"| `{key}` | {_default_text(f)} | {f.describe()} | {f.doc} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":  # pragma: no cover
    out = Path(__file__).resolve().parents[1] / "docs" / "config.md"
    out.write_text(schema_markdown())
    print(f"wrote {out}")
