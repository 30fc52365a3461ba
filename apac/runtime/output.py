"""The output folder of a run: checked, locked and cleared before any process starts."""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path
from typing import Any

from contract.errors import InputError

from ..metrics import RESERVE_BYTES, RESERVE_NAME


class OutputFolderError(InputError):
    """The output folder cannot take the run (unwritable, full, in use): exit 2, before any
    process starts."""


LOCK_NAME = ".apac.lock"
"""The lock file of an output folder (``fcntl.flock``, held for the whole run)."""
LOCK_ENV = "APAC_OUT_LOCKED"
"""Set by the supervisor for its plant: the folder whose lock the supervisor holds."""
RUN_FILES = ("metrics.json", "metrics.json.tmp", "telemetry.mcap", "cycle_latency_s.npy",
             "processes.json", "comparison.json")
"""What a run writes into its folder (and plots, ``*.png``, and each agent's
``agent-<joint>.json``): cleared before the next run."""
_held_locks: dict[Path, Any] = {}  # open lock files: each lock lasts as long as the process


def telemetry_bytes(cycles: int, joints: int) -> int:
    """About what a run's ``telemetry.mcap`` takes (JSON messages: ~150 bytes a cycle plus
    ~150 a joint, measured on the shipped configs), plus 1 MB for plots and metrics."""
    return cycles * (150 + 150 * joints) + 1_000_000


def prepare_out_dir(out_dir: str | os.PathLike[str] | None, needed_bytes: int = 0,
                    lock: bool = True) -> Path | None:
    """Make the output folder ready for one run (None: write nothing).

    Creates it, checks that it is writable and has ``needed_bytes`` free, takes its lock (a
    second run into the same folder is refused), and clears the files another run left
    there (``RUN_FILES`` and plots; checkpoints stay).

    Raises
    ------
    OutputFolderError
        One line naming the folder (exit 2).
    """
    if out_dir is None:
        return None
    p = Path(out_dir)
    where = f"--out = {str(p)!r}"
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".apac-write-test-{os.getpid()}"
        probe.write_bytes(b"x")
        probe.unlink()
    except OSError as exc:
        raise OutputFolderError(f"{where}: not writable: {exc.strerror or exc}") from None
    free = shutil.disk_usage(p).free
    if free < needed_bytes:
        raise OutputFolderError(f"{where}: {free / 1e6:.1f} MB free; the run needs about "
                                f"{needed_bytes / 1e6:.1f} MB (telemetry of every cycle)")
    held_by_parent = os.environ.get(LOCK_ENV) == str(p.resolve())
    if lock and not held_by_parent and p.resolve() not in _held_locks:
        f = open(p / LOCK_NAME, "a+")  # noqa: SIM115 - held until the process ends
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            other = f.read().strip() or "?"
            f.close()
            raise OutputFolderError(f"{where}: another run (pid {other}) is writing into it; "
                                    f"choose another folder") from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        _held_locks[p.resolve()] = f
    if not held_by_parent:
        try:  # room for metrics.json should the disk fill during the run
            (p / RESERVE_NAME).write_bytes(b"\0" * RESERVE_BYTES)
        except OSError as exc:
            raise OutputFolderError(f"{where}: cannot reserve room for metrics.json: "
                                    f"{exc.strerror or exc}") from None
        for name in RUN_FILES:
            (p / name).unlink(missing_ok=True)
        for old in (*p.glob("*.png"), *p.glob("agent-*.json")):
            old.unlink()
    return p
