"""Emulated motor drives, one per joint (``docs/DESIGN.md`` section 1, "Drives").

A drive is a plain object: it accepts (or refuses) commands, holds the latest valid one (zero-
order hold), runs a command watchdog on the simulator's clock, and tells the plant what to
apply to the armature over the next period:

- ``torque`` drive: current servo + known torque constant; a torque command ``tau`` becomes the
  current reference ``tau / h``; it also accepts a current command.
- ``current`` drive: current servo; accepts a current command; the torque constant is not
  advertised (the controller must estimate it, Eq. 24-25).
- ``voltage`` drive: a bare H-bridge; accepts an armature voltage.

The emulated current servo is a PI loop with pole-zero cancellation and back-EMF rejection,
i.e. a first-order closed loop ``i' = omega_c (i_ref - i)`` of bandwidth
``current_bandwidth_hz``. On a fault (watchdog) the drive latches and applies zero torque
(current reference 0) or zero voltage until :meth:`Drive.clear_fault`.

Non-idealities (all off by default, i.e. the ideal drive of the paper; ``PROFILES`` bundles
them): an incremental encoder of ``encoder_cpr`` counts per *motor* revolution (the joint sees
steps of ``2 pi / (cpr N)``), a velocity estimated by a tracking loop (PLL) of stated
bandwidth, as ODrive and moteus do, never the true velocity; a current sensor with Gaussian
noise and ADC quantisation on which the current servo acts; a supply voltage ``V_bus`` that
bounds the H-bridge; current and torque limits, each saturation counted; and a measurement
latency (the state sent at cycle c was sampled up to one period earlier). The noise comes
from one seeded generator per drive (seed and joint name), so every run of the same config
draws the same noise, in process or distributed. The sensor objects are plain: the simulator
calls them at every substep (``plant_sim.simulator``).
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from contract.errors import InputError
from contract.messages import DriveCapabilities
from contract.settings import check_ranges, setting
from contract.vocabulary import COMMAND_UNITS, DRIVE_KINDS, FAULT_WATCHDOG, SERVABLE_MODES

from .model import ActuatorParams


class DriveError(InputError):
    """Invalid drive parameters (one-line message)."""


# Drive profiles: bundles of the non-idealities of DriveConfig. The values are ASSUMPTIONS
# taken from the vendors' published documentation as recalled here (not measured on hardware;
# check them against the datasheet of the drive you own):
# - odrive_like: ODrive v3.6 with a CUI AMT102 encoder at 8192 CPR (the encoder the ODrive
#   getting-started guide uses), encoder.config.bandwidth 1000 rad/s (its default PLL
#   bandwidth), motor.config.current_control_bandwidth 1000 rad/s (its default, 159 Hz),
#   the 24 V board, a 40 A current limit (hardware up to about 60 A; the firmware default is
#   a conservative 10 A), a 12-bit current ADC over about +-80 A (0.5 mOhm shunt, gain 40:
#   about 0.04 A a count) with 0.05 A rms noise (assumed), and one 8 kHz loop of latency.
# - moteus_like: mjbots moteus r4.11 with its on-board 14-bit AS5047P magnetic encoder
#   (16384 counts a revolution), motor_position.sources.0.pll_filter_hz 400 Hz (2513 rad/s),
#   a current loop of about 2 kHz (assumed), 24 V supply (10-44 V board), 100 A peak phase
#   current (servo.max_current_A), 12-bit ADC (about 0.05 A a count, assumed) with 0.03 A rms
#   noise (assumed), one 40 kHz control cycle of latency (25 us).
# - noisy: a stress case, worse than either: 2048 CPR, 500 rad/s PLL, 0.3 A rms, 12 V, 20 A,
#   a full 0.25 ms of latency.
PROFILES: dict[str, dict[str, float | int]] = {
    "ideal": {},
    "odrive_like": {"encoder_cpr": 8192, "velocity_bandwidth_rad_s": 1000.0,
                    "current_bandwidth_hz": 1000.0 / (2.0 * math.pi),
                    "current_noise_a": 0.05, "current_adc_step_a": 0.04,
                    "bus_voltage_v": 24.0, "current_limit_a": 40.0, "latency_s": 125e-6},
    "moteus_like": {"encoder_cpr": 16384, "velocity_bandwidth_rad_s": 2.0 * math.pi * 400.0,
                    "current_bandwidth_hz": 2000.0,
                    "current_noise_a": 0.03, "current_adc_step_a": 0.05,
                    "bus_voltage_v": 24.0, "current_limit_a": 100.0, "latency_s": 25e-6},
    "noisy": {"encoder_cpr": 2048, "velocity_bandwidth_rad_s": 500.0,
              "current_bandwidth_hz": 500.0, "current_noise_a": 0.3, "current_adc_step_a": 0.1,
              "bus_voltage_v": 12.0, "current_limit_a": 20.0, "latency_s": 250e-6},
}
"""The drive profiles by name (``[drive] profile``); explicit keys override a profile's."""


@dataclass(frozen=True)
class DriveConfig:
    """Parameters of one emulated drive.

    Attributes
    ----------
    kind : {"torque", "current", "voltage"}
    current_bandwidth_hz : float
        Closed-loop bandwidth of the emulated current servo (torque and current drives).
    watchdog_s : float
        A drive that receives no valid command for this long latches a watchdog fault.
    max_command : float
        Saturation of the command magnitude (default 1e6: none in practice, as in the paper).
    advertise_torque_constant : bool
        Voltage drive only: whether its ``h = N K_t`` is known to the controller.
    profile : str
        The name of the bundle of non-idealities the loader filled in (``PROFILES``).
    encoder_cpr : int
        Counts per motor revolution; the joint position is quantised to ``2 pi / (cpr N)``
        (rounded to the nearest count). 0: exact position.
    velocity_bandwidth_rad_s : float
        Bandwidth ``w`` of the PLL that estimates the velocity from the (quantised) position,
        ``kp = 2 w``, ``ki = w^2`` (ODrive's encoder PLL), run at every plant substep; the
        drive reports its estimate, never the true velocity. 0: exact velocity.
    current_noise_a, current_adc_step_a : float
        Gaussian noise [A rms] and ADC step [A] of the current sensor; the servo acts on the
        measured current and the drive reports it. 0: exact.
    bus_voltage_v : float
        Supply: the H-bridge output is bounded by ``|V| <= V_bus`` (the current servo saturates
        when it needs more; a voltage command is clipped); 0: unlimited.
    current_limit_a, torque_limit_nm : float
        Bounds of the current reference and of the motor torque ``h i``; 0: none.
    latency_s : float
        The state sent at cycle c was sampled this long before (``<= Tc``, rounded to the
        plant substep ``Tc / substeps``). 0: none.
    noise_seed : int
        Seed of the drive's noise generator (with the joint's name).
    """

    kind: str = setting("torque", choices=DRIVE_KINDS, doc="what the drive is built for")
    current_bandwidth_hz: float = setting(2000.0, exclusive_minimum=0.0,
                                          doc="closed-loop bandwidth of the current servo [Hz]")
    watchdog_s: float = setting(0.05, exclusive_minimum=0.0,
                                doc="no valid command for this long latches the drive [s]")
    max_command: float = setting(1.0e6, exclusive_minimum=0.0,
                                 doc="saturation of the command (N m | A | V)")
    advertise_torque_constant: bool = setting(
        False, doc="voltage drive: whether h = N K_t is known to the controller")
    profile: str = setting("ideal", choices=tuple(PROFILES),
                           doc="bundle of the non-idealities below (plant_sim.drive.PROFILES); "
                               "explicit keys override it")
    encoder_cpr: int = setting(0, minimum=0, doc="encoder counts per motor revolution "
                               "(joint step 2 pi / (cpr N)); 0: exact position")
    velocity_bandwidth_rad_s: float = setting(
        0.0, minimum=0.0, doc="bandwidth of the PLL velocity estimator [rad/s]; 0: exact")
    current_noise_a: float = setting(0.0, minimum=0.0,
                                     doc="current-sensor Gaussian noise [A rms]")
    current_adc_step_a: float = setting(0.0, minimum=0.0,
                                        doc="current ADC quantisation step [A]; 0: none")
    bus_voltage_v: float = setting(0.0, minimum=0.0,
                                   doc="supply: |V| <= V_bus on the H-bridge [V]; 0: unlimited")
    current_limit_a: float = setting(0.0, minimum=0.0,
                                     doc="bound of the current reference [A]; 0: none")
    torque_limit_nm: float = setting(0.0, minimum=0.0,
                                     doc="bound of the motor torque h i [N m]; 0: none")
    latency_s: float = setting(0.0, minimum=0.0, maximum=1.0,
                               doc="state sampled this long before it is sent (<= Tc) [s]")
    noise_seed: int = setting(0, minimum=0, doc="seed of the drive's noise generator")

    def __post_init__(self):
        check_ranges(self, DriveError, "drive.")  # each field's declared range

    @property
    def senses(self) -> bool:
        """Whether any sensor or supply non-ideality is on (the simulator's real path)."""
        return bool(self.encoder_cpr or self.velocity_bandwidth_rad_s or self.current_noise_a
                    or self.current_adc_step_a or self.bus_voltage_v or self.latency_s)


class Drive:
    """One emulated drive.

    Parameters
    ----------
    joint : str
        Joint name.
    config : DriveConfig
        Kind, bandwidth, watchdog, saturation.
    actuator : ActuatorParams
        The motor it drives (its true torque constant converts torque commands).
    """

    def __init__(self, joint: str, config: DriveConfig, actuator: ActuatorParams):
        self.joint = joint
        self.config = config
        self.kind = config.kind
        self._served = SERVABLE_MODES[config.kind]  # the command modes it takes
        self._max_command = config.max_command
        self.has_current_servo = config.kind in ("torque", "current")
        self._h_true = actuator.joint_torque_constant
        self.omega_c = 2.0 * math.pi * config.current_bandwidth_hz
        self.watchdog_s = config.watchdog_s
        self.fault = 0
        self.fault_time_s: float | None = None
        self.last_valid_time_s = 0.0
        self.command_mode: str | None = None
        self.command_value = 0.0
        self.command_cycle: int | None = None  # control cycle of the command in force
        self.rejected = 0
        self.saturated = 0
        self.ignored_while_faulted = 0
        self.current_limited = 0  # cycles whose current reference hit the current/torque limit
        self.voltage_limited = 0  # substeps (servo) or cycles (H-bridge) at |V| = V_bus
        c = config
        # the bound of the current reference: current limit and torque limit / h
        bounds = [b for b in (c.current_limit_a,
                              c.torque_limit_nm / self._h_true if c.torque_limit_nm else 0.0)
                  if b > 0]
        self._i_limit = min(bounds) if bounds else 0.0
        self.position_step = (2.0 * math.pi / (c.encoder_cpr * actuator.gear_ratio)
                              if c.encoder_cpr else 0.0)
        self.rng = np.random.default_rng([c.noise_seed, zlib.crc32(joint.encode())])
        w = c.velocity_bandwidth_rad_s
        self.pll_kp, self.pll_ki = 2.0 * w, w * w  # critically damped at w (ODrive's PLL)
        self.pll_position = 0.0
        self.pll_velocity = 0.0

    # -- sensors (the simulator calls them at every substep when config.senses) -------------
    def encoder(self, q: float) -> float:
        """The joint position the encoder reports: ``q`` rounded to the joint step."""
        step = self.position_step
        if not step:
            return q
        return step * math.floor(q / step + 0.5)

    def reset_estimator(self, q: float, qdot: float) -> None:
        """Start the PLL on the true initial state (the drive was tracking before t = 0)."""
        self.pll_position = self.encoder(q)
        self.pll_velocity = qdot

    def track(self, q_measured: float, dt: float) -> float:
        """One PLL step of ``dt`` on the measured position; returns the velocity estimate::

            x^ += dt v^;  r = q_m - x^;  x^ += dt kp r;  v^ += dt ki r
        """
        self.pll_position += dt * self.pll_velocity
        r = q_measured - self.pll_position
        self.pll_position += dt * self.pll_kp * r
        self.pll_velocity += dt * self.pll_ki * r
        return self.pll_velocity

    def sense_current(self, i: float) -> float:
        """The current the sensor reports: ``i`` plus Gaussian noise, ADC-quantised (one draw
        from the drive's generator when noise is on)."""
        c = self.config
        if c.current_noise_a:
            i = i + c.current_noise_a * float(self.rng.standard_normal())
        step = c.current_adc_step_a
        if step:
            i = step * math.floor(i / step + 0.5)
        return i

    @property
    def capabilities(self) -> DriveCapabilities:
        """The advertised capabilities."""
        known = self.kind == "torque" or (self.kind == "voltage"
                                          and self.config.advertise_torque_constant)
        return DriveCapabilities(
            joint=self.joint, kind=self.kind, has_current_servo=self.has_current_servo,
            torque_constant_known=known, torque_constant=self._h_true if known else None,
            command_unit=COMMAND_UNITS[self.kind], max_command=self.command_limit,
            watchdog_s=self.config.watchdog_s,
            current_bandwidth_hz=self.config.current_bandwidth_hz if self.has_current_servo
            else None)

    @property
    def command_limit(self) -> float:
        """The largest command magnitude the drive applies: ``max_command``, and the current,
        torque or supply limit in the command's unit when one is set (advertised)."""
        lim = self.config.max_command
        if self.kind == "torque" and self._i_limit:
            lim = min(lim, self._i_limit * self._h_true)
        elif self.kind == "current" and self._i_limit:
            lim = min(lim, self._i_limit)
        elif self.kind == "voltage" and self.config.bus_voltage_v:
            lim = min(lim, self.config.bus_voltage_v)
        return lim

    def accept(self, mode: str, value: float, t: float, cycle: int | None = None) -> bool:
        """Take the command of control cycle ``cycle`` at simulator time ``t``; False
        (counted, not applied) if invalid or if the drive is latched (a faulted drive ignores
        commands until cleared). The drive reports ``command_cycle``, the cycle of the command
        in force, with its measurements: an agent sees from it that a command was held."""
        if self.fault:
            self.ignored_while_faulted += 1
            return False
        if mode not in self._served or value - value != 0.0:  # (inf - inf, nan - nan: nan)
            self.rejected += 1
            return False
        limit = self._max_command
        if value > limit or value < -limit:
            self.saturated += 1
            value = limit if value > 0 else -limit
        self.command_mode = mode
        self.command_value = float(value)
        self.command_cycle = cycle
        self.last_valid_time_s = t
        return True

    def check_watchdog(self, t: float) -> bool:
        """Latch a watchdog fault if no valid command came for ``watchdog_s``; True if it did
        now."""
        if not self.fault & FAULT_WATCHDOG and t - self.last_valid_time_s > self.config.watchdog_s:
            self.latch(FAULT_WATCHDOG, t)
            return True
        return False

    def latch(self, bits: int, t: float) -> None:
        """Latch fault ``bits`` at time ``t``: zero torque / zero voltage until cleared."""
        if not self.fault:
            self.fault_time_s = t
        self.fault |= bits
        self.command_mode = None
        self.command_value = 0.0

    def clear_fault(self, t: float) -> None:
        """Re-arm (an explicit clear-fault command)."""
        self.fault = 0
        self.fault_time_s = None
        self.last_valid_time_s = t

    def current_reference(self) -> float:
        """Servo drives: the current reference held over the period [A]."""
        if self.fault or self.command_mode is None:
            return 0.0
        i = self.command_value / self._h_true if self.command_mode == "torque" else \
            self.command_value
        lim = self._i_limit
        if lim and (i > lim or i < -lim):
            self.current_limited += 1
            i = lim if i > 0 else -lim
        return i

    def voltage(self) -> float:
        """Voltage drive: the armature voltage held over the period [V]."""
        if self.fault or self.command_mode is None:
            return 0.0
        v = self.config.bus_voltage_v
        if v and (self.command_value > v or self.command_value < -v):
            self.voltage_limited += 1
            return v if self.command_value > 0 else -v
        return self.command_value

    def saturation_counts(self) -> dict[str, int]:
        """What saturated: commands beyond ``max_command`` (cycles), current references at the
        current / torque limit (cycles), the H-bridge at ``V_bus`` (servo: substeps; voltage
        drive: cycles)."""
        return {"command": self.saturated, "current_limit": self.current_limited,
                "bus_voltage": self.voltage_limited}


def watchdog_latches(drives: Sequence[Drive], t: float) -> list[int]:
    """:meth:`Drive.check_watchdog` of every drive at ``t``: the indices of those that latched
    a watchdog fault now. A drive's method is called only once its ``watchdog_s`` has run
    out (the test it starts with), so a drive commanded within it costs one subtraction and
    one comparison: the plant calls this at the end of every period."""
    latched = []
    for k, d in enumerate(drives):  # (a loop, not a comprehension: no function made a call)
        if t - d.last_valid_time_s > d.watchdog_s and d.check_watchdog(t):
            latched.append(k)
    return latched

