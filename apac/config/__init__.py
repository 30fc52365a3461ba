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

The package, one job a module: :mod:`.schema` (the schema engine: a key's schema, a table's
derived from a settings dataclass, the checks), :mod:`.sections` (the typed sections and the
schema of every table), :mod:`.urdf` (the joints of the URDF), :mod:`.loader`
(:func:`load_config`, :class:`RunConfig`) and :mod:`.docs` (``docs/config.md``).
"""

from .docs import schema_markdown
from .loader import JointConfig, RunConfig, drive_table, load_config, make_reference, read_toml
from .schema import ConfigError, Field, check_table, like, schema_of
from .sections import (
    ACCEPTANCE,
    ACTUATOR,
    AGENT,
    CONTROLLER,
    DRIVE,
    FAULTS,
    JOINT,
    PD,
    POSITION_KEYS,
    ROBOT,
    SIMULATION,
    TELEMETRY,
    TOP,
    TRAJECTORY_KINDS,
    TRANSPORT,
    TRANSPORT_CAN,
    ZENOH,
    AgentConfig,
    FaultsConfig,
    SimulationConfig,
    TelemetryConfig,
    TransportConfig,
)
from .urdf import urdf_joints

__all__ = [
    "ACCEPTANCE", "ACTUATOR", "AGENT", "CONTROLLER", "DRIVE", "FAULTS", "JOINT", "PD",
    "POSITION_KEYS", "ROBOT", "SIMULATION", "TELEMETRY", "TOP", "TRAJECTORY_KINDS", "TRANSPORT",
    "TRANSPORT_CAN", "ZENOH", "AgentConfig", "ConfigError", "FaultsConfig", "Field",
    "JointConfig", "RunConfig", "SimulationConfig", "TelemetryConfig", "TransportConfig",
    "check_table", "drive_table", "like", "load_config", "make_reference", "read_toml",
    "schema_markdown", "schema_of", "urdf_joints",
]
