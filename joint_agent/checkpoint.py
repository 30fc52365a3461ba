"""Checkpoints of one joint agent's adaptive state: versioned, atomic, exact.

File format (msgpack map, floats as float64 so the restore is exact to the bit)::

    {"format": "apac-checkpoint", "version": 1, "robot": str, "joint": str,
     "cycle": int, "t_s": float, "controller": {... APACJointController.export_state() ...}}

A checkpoint is written to ``<path>.tmp``, flushed and fsync'ed, then renamed over ``<path>``
(atomic on POSIX): a reader sees the old file or the new one, never half of one.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import msgpack

from contract.errors import InputError

FORMAT = "apac-checkpoint"
VERSION = 1


class CheckpointError(InputError):
    """A checkpoint cannot be read or does not fit this agent (one-line message)."""


def checkpoint_path(directory, robot: str, joint: str) -> Path:
    """Where joint ``joint`` of ``robot`` keeps its checkpoint."""
    return Path(directory) / f"{robot}-{joint}.ckpt"


def write_checkpoint(path, robot: str, joint: str, cycle: int, t_s: float,
                     controller_state: dict) -> None:
    """Write a checkpoint atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = msgpack.packb({"format": FORMAT, "version": VERSION, "robot": robot, "joint": joint,
                          "cycle": int(cycle), "t_s": float(t_s),
                          "controller": controller_state}, use_bin_type=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(blob)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_checkpoint(path, robot: str, joint: str) -> dict:
    """Read and check a checkpoint for ``robot`` / ``joint``; returns the whole record."""
    path = Path(path)
    try:
        data = msgpack.unpackb(path.read_bytes(), raw=False, strict_map_key=True)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {str(path)!r}: file not found") from None
    except Exception as exc:  # noqa: BLE001 - msgpack raises several types
        raise CheckpointError(f"checkpoint {str(path)!r}: unreadable ({type(exc).__name__})"
                              ) from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CheckpointError(f"checkpoint {str(path)!r}: not an {FORMAT} file")
    if data.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {str(path)!r}: version {data.get('version')!r}, "
                              f"this agent reads version {VERSION}")
    if data.get("robot") != robot or data.get("joint") != joint:
        raise CheckpointError(f"checkpoint {str(path)!r}: is for {data.get('robot')}/"
                              f"{data.get('joint')}, not {robot}/{joint}")
    cycle = data.get("cycle")
    if type(cycle) is not int or cycle < 0 or not isinstance(data.get("t_s"), float) or \
            not math.isfinite(data["t_s"]) or not isinstance(data.get("controller"), dict):
        raise CheckpointError(f"checkpoint {str(path)!r}: malformed record")
    return data
