"""The output folder of a run: checked, locked and cleared before any process starts, and
released (its lock file and its reserve removed) when the process that locked it ends,
however the run ended (:func:`release_out_dir`, also at exit)."""

from __future__ import annotations

import atexit
import contextlib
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
_held_locks: dict[Path, tuple[Any, bool]] = {}  # folder -> (its open lock file, reserved)


CYCLE_BYTES = (80, 100)
"""What a cycle of a run takes on disk, ``a + b n`` bytes for ``n`` joints: the zstd-compressed
``telemetry.mcap`` measured at 40 + 75 n (two_link 196 bytes a cycle, arm3 273, biped6 491;
a real-time run adds 8 bytes a cycle of ``cycle_latency_s.npy``), with a margin of about 1.4x
(noisier measurements compress less)."""


def telemetry_bytes(cycles: int, joints: int) -> int:
    """About what a run's files take: :data:`CYCLE_BYTES` a cycle, plus 1 MB for plots and
    metrics and the folder's reserve (``RESERVE_BYTES``, written before the check)."""
    a, b = CYCLE_BYTES
    return cycles * (a + b * joints) + 1_000_000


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
    held_by_parent = os.environ.get(LOCK_ENV) == str(p.resolve())
    free = shutil.disk_usage(p).free
    if free < needed_bytes and not held_by_parent:  # one check: the supervisor's (its reserve
        # is already on the disk when its plant comes here)
        raise OutputFolderError(f"{where}: {free / 1e6:.1f} MB free; the run needs about "
                                f"{needed_bytes / 1e6:.1f} MB (telemetry of every cycle)")
    if lock and not held_by_parent and p.resolve() not in _held_locks:
        f = _lock(p, where)
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        _held_locks[p.resolve()] = (f, not held_by_parent)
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


def _lock(p: Path, where: str) -> Any:
    """The folder's lock file, open and locked (``flock``): refused while another run holds
    it. A lock file the holder removed as it released (between this open and this lock) is
    opened again: the lock is always on the file the folder has."""
    while True:
        f = open(p / LOCK_NAME, "a+")  # noqa: SIM115 - held until the run is released
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            other = f.read().strip() or "?"
            f.close()
            raise OutputFolderError(f"{where}: another run (pid {other}) is writing into it; "
                                    f"choose another folder") from None
        try:
            same = os.fstat(f.fileno()).st_ino == os.stat(p / LOCK_NAME).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return f
        f.close()


def release_out_dir(out_dir: str | os.PathLike[str] | None) -> None:
    """The run into ``out_dir`` is over: remove its reserve and its lock file, then unlock
    (idempotent; a folder this process did not lock is left alone)."""
    if out_dir is None:
        return
    held = _held_locks.pop(Path(out_dir).resolve(), None)
    if held is None:
        return
    f, reserved = held
    p = Path(out_dir)
    with contextlib.suppress(OSError):
        if reserved:
            (p / RESERVE_NAME).unlink(missing_ok=True)
        (p / LOCK_NAME).unlink(missing_ok=True)  # while locked: no run can take it meanwhile
    f.close()


def forget_inherited_locks() -> None:
    """In a forked child: the folders its parent locked are not this process's. Their lock
    files' copies are closed (that does not release the parent's lock) and forgotten, and the
    release at exit registered again (a forked child's exit handlers start empty)."""
    for held, _reserved in _held_locks.values():
        with contextlib.suppress(OSError):
            held.close()
    _held_locks.clear()
    atexit.register(_release_all)


@atexit.register
def _release_all() -> None:
    """At exit (a normal end, an error, Ctrl-C, a handled SIGTERM): every folder released.
    Only SIGKILL leaves a lock file behind; the next run takes it over (the lock died with
    the process)."""
    for folder in list(_held_locks):
        release_out_dir(folder)
