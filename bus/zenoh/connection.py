"""The connection file of an outside agent (``apac run --external JOINT --transport zenoh``).

One JSON document per outside joint, written with mode 0600 into the run's private folder
(the per-run credentials' folder, removed when the run ends): everything a program that is
not APAC-bus needs to join the run as that joint's agent, and nothing of another joint. Its
fields are the wire specification's (``docs/INTERFACES.md``, "Connection file"):
:func:`connection_info` builds the document (pure), :func:`write_connection_file` writes it,
:func:`read_connection_file` reads and checks one.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from contract.errors import InputError
from contract.wire import SCHEMA_VERSION

from .secure import agent_user
from .session import control_key, key, run_key

__all__ = ["CONNECTION_VERSION", "CONNECTION_ENV", "ConnectionFileError", "connection_info",
           "write_connection_file", "read_connection_file"]

CONNECTION_VERSION = 1
"""Value of the file's ``"apac_connection"`` key (the layout of this document)."""

CONNECTION_ENV = "APAC_CONNECTION_FILE"
"""The environment variable ``apac check-agent`` gives the agent it launches: the path of
the connection file."""

_REQUIRED = ("apac_connection", "schema_version", "robot", "joint", "endpoint", "user",
             "password", "session_token", "zenoh_config", "keys", "clock",
             "control_period_s", "cycles")


class ConnectionFileError(InputError):
    """A connection file that cannot be used (one line naming the field)."""


def connection_info(robot: str, joint: str, joint_index: int, endpoint: str,
                    client_config: Mapping[str, Any], token_hex: str, *, clock: str,
                    control_period_s: float, cycles: int, deadline_fraction: float,
                    start_timeout_s: float, drive: Mapping[str, Any],
                    reference: Mapping[str, Any]) -> dict[str, Any]:
    """The connection document of joint ``joint`` (pure: no I/O).

    Parameters
    ----------
    robot, joint : str
        The run's robot and the outside joint (key prefix ``apac/<robot>/<joint>``).
    joint_index : int
        The joint's index in URDF order (0-based).
    endpoint : str
        Where the plant listens (``tcp/127.0.0.1:<port>``).
    client_config : mapping
        The Zenoh client configuration of the joint's user (mode, connect, scouting off,
        ``transport/auth/usrpwd``), as written for the run.
    token_hex : str
        The joint's session token (32 hex digits): the attachment of every put.
    clock, control_period_s, cycles, deadline_fraction, start_timeout_s
        The run's clock and timing; ``deadline_s`` is ``deadline_fraction *
        control_period_s`` on the real-time clock, None in lockstep.
    drive : mapping
        The joint's drive capabilities (``DriveCapabilities.as_dict()``), as its ``info``
        queryable answers them.
    reference : mapping
        The joint's reference (``kind`` and its parameters in rad, s, Hz).

    Returns
    -------
    dict
        The document (JSON-serialisable).
    """
    auth = client_config["transport"]["auth"]["usrpwd"]
    if auth["user"] != agent_user(joint):
        raise ConnectionFileError(f"connection file of {joint!r}: client config of user "
                                  f"{auth['user']!r}, expected {agent_user(joint)!r}")
    if len(token_hex) != 32 or any(c not in "0123456789abcdef" for c in token_hex):
        raise ConnectionFileError("connection file: session_token must be 32 lowercase hex "
                                  "digits")
    keys = {kind: key(robot, joint, kind) for kind in ("state", "cmd", "ready", "clear_fault",
                                                        "info")}
    keys.update(control=control_key(robot), run=run_key(robot),
                liveliness=key(robot, joint, "agent") + "/<mode>")
    realtime = clock == "realtime"
    return {
        "apac_connection": CONNECTION_VERSION,
        "schema_version": SCHEMA_VERSION,
        "robot": robot,
        "joint": joint,
        "joint_index": joint_index,
        "endpoint": endpoint,
        "user": auth["user"],
        "password": auth["password"],
        "session_token": token_hex,
        "zenoh_config": dict(client_config),
        "keys": keys,
        "clock": clock,
        "control_period_s": control_period_s,
        "cycles": cycles,
        "deadline_s": deadline_fraction * control_period_s if realtime else None,
        "start_timeout_s": start_timeout_s,
        "drive": dict(drive),
        "reference": dict(reference),
    }


def write_connection_file(path: Path, info: Mapping[str, Any]) -> Path:
    """Write ``info`` as JSON into ``path``, created with mode 0600 (it holds a password and
    a session token); returns ``path``."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(info, indent=2) + "\n")
    return path


def read_connection_file(path: Path) -> dict[str, Any]:
    """A connection file, checked: JSON, this layout's version, every field present.

    Raises
    ------
    ConnectionFileError
        Missing, unreadable or of another layout (one line).
    """
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ConnectionFileError(f"connection file {path}: cannot be read ({exc})") from None
    if not isinstance(doc, dict):
        raise ConnectionFileError(f"connection file {path}: not a JSON object")
    missing = [k for k in _REQUIRED if k not in doc]
    if missing:
        raise ConnectionFileError(f"connection file {path}: missing {', '.join(missing)}")
    if doc["apac_connection"] != CONNECTION_VERSION:
        raise ConnectionFileError(f"connection file {path}: apac_connection = "
                                  f"{doc['apac_connection']!r}, allowed {CONNECTION_VERSION}")
    return doc
