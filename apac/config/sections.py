"""The sections of a run configuration: the typed sections that only the configuration takes
(``[simulation]``, ``[telemetry]``, ``[agent]``, ``[transport]`` and ``[transport.faults]``)
and the schema of every table, derived from the dataclass that takes its values."""

from __future__ import annotations

from dataclasses import dataclass, field

from apac.telemetry import LOG_TIMES, WRITERS
from apac.verdict import AcceptanceConfig
from bus.can.drive_link import DriveLink
from bus.can.settings import CanSettings
from bus.zenoh.session import ZenohSettings
from contract.settings import check_ranges, setting
from contract.vocabulary import MODES
from joint_agent.law import APACGains, PDGains
from plant_sim.drive import DriveConfig
from plant_sim.model import ActuatorParams
from plant_sim.server import LoopOptions
from plant_sim.simulator import INTEGRATORS

from .schema import ConfigError, Field, _pos, like, schema_of


@dataclass(frozen=True)
class SimulationConfig:
    """``[simulation]``: the run's time and the plant integrator."""

    duration_s: float = setting(4.0, exclusive_minimum=0.0, doc="length of the run [s]")
    control_period_s: float = setting(0.00025, exclusive_minimum=0.0, maximum=1.0,
                                      doc="Tc, the period of every agent and drive [s]")
    substeps: int | str = setting(
        "auto", kind="any",
        doc='plant steps per control period: "auto" (the fewest the drives\' PLL and current '
            'servo and the link step need, apac.sampled.needed_substeps) or an integer 1-1000')
    integrator: str = setting("rk4", choices=INTEGRATORS, doc="link integrator")
    coulomb_velocity: float = setting(1e-3, exclusive_minimum=0.0,
                                      doc="smoothing velocity of the Coulomb friction [rad/s]")
    sampled_data_limit: float = setting(
        0.5, exclusive_minimum=0.0,
        doc="warn when Tc rho(M^-1 K_eff) / 4 exceeds it")

    def __post_init__(self) -> None:
        check_ranges(self, ConfigError, "simulation.")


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
    log_time: str = setting("wall", choices=LOG_TIMES,
                            doc="the MCAP messages' log times: wall, the run's start on the "
                                "wall clock plus the simulated time (a viewer shows the run's "
                                "date); sim, the simulated time from 0 (apac run --log-time). "
                                "The simulated time is in /apac/joints' t either way")

    def __post_init__(self) -> None:
        check_ranges(self, ConfigError, "telemetry.")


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

    def __post_init__(self) -> None:
        check_ranges(self, ConfigError, "agent.")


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

    def __post_init__(self) -> None:
        check_ranges(self, ConfigError, "transport.faults.")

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

    def __post_init__(self) -> None:
        check_ranges(self, ConfigError, "transport.")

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
    "check_limits": Field("bool", True, doc="refuse a reference past the URDF's position, "
                                            "velocity or effort limits"),
    "locked_joints": Field("table", {}, doc="joints held rigid: <joint> = { position_deg = x }"
                                            " (or position_m for a prismatic joint)"),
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
    "plugin": Field("str", None, optional=True,
                    doc="the law: an installed controller name or module:Class (default: "
                        "apac; --controller overrides it)"),
    "params": Field("table", {}, doc="a plug-in's parameters (its Params dataclass)"),
}
PD = schema_of(PDGains, optional=True)
ACTUATOR = {**schema_of(ActuatorParams),
            "preset": Field("str", None, optional=True,
                            doc="a motor + gear of a public datasheet "
                                "(apac/config/actuator_presets.toml); the keys given override it")}
DRIVE = {**schema_of(DriveConfig), **schema_of(DriveLink)}
_LINK_KEYS = tuple(schema_of(DriveLink))
AGENT = schema_of(AgentConfig)
ACCEPTANCE = schema_of(AcceptanceConfig)
TRAJECTORY_KINDS = {
    "cosine": {"kind": Field("str"), "amplitude_deg": Field("float"),
               "frequency_hz": _pos(1.0, maximum=1000.0), "offset_deg": Field("float", 0.0),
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
