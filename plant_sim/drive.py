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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from contract.errors import InputError
from contract.messages import DriveCapabilities
from contract.settings import setting
from contract.vocabulary import COMMAND_UNITS, DRIVE_KINDS, FAULT_WATCHDOG, SERVABLE_MODES

from .model import ActuatorParams


class DriveError(InputError):
    """Invalid drive parameters (one-line message)."""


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

    def __post_init__(self):
        if self.kind not in DRIVE_KINDS:
            raise DriveError(f"drive.kind = {self.kind!r}: must be one of {', '.join(DRIVE_KINDS)}")
        if not self.current_bandwidth_hz > 0:
            raise DriveError(f"drive.current_bandwidth_hz = {self.current_bandwidth_hz}: "
                             "must be > 0")
        if not self.watchdog_s > 0:
            raise DriveError(f"drive.watchdog_s = {self.watchdog_s}: must be > 0")
        if not self.max_command > 0:
            raise DriveError(f"drive.max_command = {self.max_command}: must be > 0")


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
        self.has_current_servo = config.kind in ("torque", "current")
        self._h_true = actuator.joint_torque_constant
        self.omega_c = 2.0 * math.pi * config.current_bandwidth_hz
        self.fault = 0
        self.fault_time_s: float | None = None
        self.last_valid_time_s = 0.0
        self.command_mode: str | None = None
        self.command_value = 0.0
        self.command_cycle: int | None = None  # control cycle of the command in force
        self.rejected = 0
        self.saturated = 0
        self.ignored_while_faulted = 0

    @property
    def capabilities(self) -> DriveCapabilities:
        """The advertised capabilities."""
        known = self.kind == "torque" or (self.kind == "voltage"
                                          and self.config.advertise_torque_constant)
        return DriveCapabilities(
            joint=self.joint, kind=self.kind, has_current_servo=self.has_current_servo,
            torque_constant_known=known, torque_constant=self._h_true if known else None,
            command_unit=COMMAND_UNITS[self.kind], max_command=self.config.max_command,
            watchdog_s=self.config.watchdog_s,
            current_bandwidth_hz=self.config.current_bandwidth_hz if self.has_current_servo
            else None)

    def accept(self, mode: str, value: float, t: float, cycle: int | None = None) -> bool:
        """Take the command of control cycle ``cycle`` at simulator time ``t``; False
        (counted, not applied) if invalid or if the drive is latched (a faulted drive ignores
        commands until cleared). The drive reports ``command_cycle``, the cycle of the command
        in force, with its measurements: an agent sees from it that a command was held."""
        if self.fault:
            self.ignored_while_faulted += 1
            return False
        if mode not in SERVABLE_MODES[self.kind] or not math.isfinite(value):
            self.rejected += 1
            return False
        limit = self.config.max_command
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
        if self.command_mode == "torque":
            return self.command_value / self._h_true
        return self.command_value

    def voltage(self) -> float:
        """Voltage drive: the armature voltage held over the period [V]."""
        if self.fault or self.command_mode is None:
            return 0.0
        return self.command_value
