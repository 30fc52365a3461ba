"""The contract every package of APAC-bus shares: vocabulary, messages, ports, errors.

It sits below every other package and imports none of them (``docs/DESIGN.md`` section 6).
"""

from .errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERRUPTED, ApacError, InputError, RunError
from .messages import (
    CONTROL_KINDS,
    SCHEMA_VERSION,
    ClearFaultMsg,
    CommandMsg,
    ControlMsg,
    DriveCapabilities,
    MessageError,
    ReadyMsg,
    StateMsg,
)
from .vocabulary import (
    CLOCKS,
    COMMAND_UNITS,
    DRIVE_KINDS,
    FAULT_INVALID_COMMAND,
    FAULT_MASK,
    FAULT_STOPPED,
    FAULT_WATCHDOG,
    MODES,
    NAME_RULE,
    SERVABLE_MODES,
    Fault,
    Mode,
    is_valid_name,
)

__all__ = [
    "EXIT_BAD_INPUT", "EXIT_FAILED", "EXIT_INTERRUPTED", "ApacError", "InputError", "RunError",
    "CONTROL_KINDS", "SCHEMA_VERSION", "ClearFaultMsg", "CommandMsg", "ControlMsg",
    "DriveCapabilities", "MessageError", "ReadyMsg", "StateMsg",
    "CLOCKS", "COMMAND_UNITS", "DRIVE_KINDS", "FAULT_INVALID_COMMAND", "FAULT_MASK",
    "FAULT_STOPPED",
    "FAULT_WATCHDOG", "MODES", "NAME_RULE", "SERVABLE_MODES", "Fault", "Mode", "is_valid_name",
]
