"""The verdict of a run: did the robot do what it should?

One pure function, :func:`judge`, used by the in-process run, the plant process and the
supervisor, so that a run reaches the same verdict on every transport. ``metrics.json`` gets
``outcome`` (one of :data:`OUTCOMES`) and ``reasons`` (one line each, naming the joint, the
cycle and the time), and the exit code follows the outcome (:func:`exit_code`).

Rules, first match wins:

1. ``interrupted``: the run was stopped by a signal (SIGINT / SIGTERM), exit 130.
2. ``aborted``: the run could not go on (a process died, a write failed, a lockstep wait timed
   out) or ended before its last cycle, exit 1.
3. ``diverged``: a non-finite value (NaN, inf) anywhere in the recorded states, or the plant
   reported that it diverged, exit 1.
4. ``faulted``: a drive latched a fault and the fault policy is ``stop``, or the policy is
   ``continue`` but some joint's tracking bound no longer holds; or the CAN plant saw a
   ``bus_conflict`` (a second sender on the bus), or a CAN drive's state changed during the
   run (``drive_state``: an Estop, IDLE, another control mode; it ends the run), exit 1.
5. ``tracking_lost``: some joint's error exceeded its bound (``[acceptance]``; an error equal
   to the bound holds it), exit 1.
6. ``ok``: none of the above, exit 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from contract.errors import EXIT_FAILED, EXIT_INTERRUPTED
from contract.settings import check_ranges, setting

from .run_statistics import RunStatistics

OUTCOMES = ("ok", "tracking_lost", "diverged", "faulted", "aborted", "interrupted")
"""Every outcome a run can have."""


@dataclass(frozen=True)
class AcceptanceConfig:
    """``[acceptance]`` (and ``joints.<name>.acceptance``): when a run's tracking is sound.

    The default, 5 deg, is three orders of magnitude above what the shipped configs reach with
    APAC (max errors 0.001-0.6 deg) and above the paper's PD baseline on them (up to about 3.5
    deg on the biped); an unstable or faulted joint leaves it within a fraction of a second.
    """

    max_error_deg: float = setting(5.0, exclusive_minimum=0.0,
                                   doc="a revolute joint's |q - q_d| must not exceed this [deg]")
    max_error_m: float = setting(0.05, exclusive_minimum=0.0,
                                 doc="a prismatic joint's |q - q_d| must not exceed this [m]")

    def __post_init__(self) -> None:
        check_ranges(self, ValueError, "acceptance.")


@dataclass(frozen=True)
class Verdict:
    """The outcome of a run and its reasons (one line each)."""

    outcome: str
    reasons: tuple[str, ...] = field(default_factory=tuple)

    @property
    def exit_code(self) -> int:
        """0 for ``ok``, 130 for ``interrupted``, 1 otherwise."""
        return exit_code(self.outcome)

    def as_metrics(self) -> dict[str, Any]:
        """The ``metrics.json`` entries."""
        return {"outcome": self.outcome, "reasons": list(self.reasons)}


def exit_code(outcome: str) -> int:
    """The exit code of a run with ``outcome``."""
    if outcome == "ok":
        return 0
    if outcome == "interrupted":
        return EXIT_INTERRUPTED
    return EXIT_FAILED


def _at(cycle: int, control_period_s: float) -> str:
    return f"cycle {cycle} (t = {cycle * control_period_s:.4f} s)"


def judge(errors: np.ndarray | RunStatistics, control_period_s: float, joints: Sequence[str],
          bounds: Sequence[float], *, units: Sequence[str] | None = None,
          states: Sequence[np.ndarray] = (), cycles_expected: int | None = None,
          faults: Sequence[dict] = (), fault_policy: str = "continue",
          stopped_by_policy: dict | None = None, diverged: str | None = None,
          aborted: Sequence[str] = (), interrupted_by: int | None = None) -> Verdict:
    """The verdict of a run (see the module's rules).

    Parameters
    ----------
    errors : ndarray, shape (cycles, joints), or RunStatistics
        ``q - q_d`` of every recorded cycle [rad, or m for a prismatic joint], or the
        run's statistics (``apac.run_statistics``; then ``states`` is not used: they are in
        it, taken with ``bounds``).
    control_period_s : float
        Tc, to name the time of each reason.
    joints : list of str
    bounds : list of float
        Each joint's bound on ``|q - q_d|``, in the unit of ``errors``.
    units : list of {"deg", "m"}, optional
        How each joint's errors are reported (``deg``: radians shown in degrees; default all
        ``deg``).
    states : list of ndarray, shape (cycles, joints)
        Other recorded arrays (q', i, commands) that must be finite.
    cycles_expected : int, optional
        The run's length; a run that stopped short (for no other reason) is ``aborted``.
    faults : list of dict
        Latched drive faults (``joint``, ``kind``, ``cycle``, ``t_s``).
    fault_policy : {"continue", "stop"}
    stopped_by_policy : dict, optional
        Set when the policy stopped the run.
    diverged : str, optional
        The plant's own divergence report (one line).
    aborted : list of str
        Why the run could not go on (one line each: a process, a write, a timeout).
    interrupted_by : int, optional
        The signal that stopped the run.

    Returns
    -------
    Verdict
    """
    stats = _statistics(errors, states, bounds)
    Tc = control_period_s
    units = list(units) if units is not None else ["deg"] * len(joints)
    reasons: list[str] = []
    n = stats.count
    if interrupted_by is not None:
        reasons.append(f"interrupted by signal {interrupted_by}"
                       + (f" at {_at(n, Tc)}" if n else ""))
    reasons += list(aborted)
    if not aborted and interrupted_by is None and diverged is None \
            and _ended_short(n, cycles_expected, stopped_by_policy, faults):
        reasons.append(f"the run ended at {_at(n, Tc)}, before its last cycle "
                       f"{cycles_expected}")
        aborted = [reasons[-1]]
    nonfinite = ([diverged] if diverged else []) + _nonfinite(stats, joints, Tc)
    tracking = _tracking(stats, joints, units, Tc) if n else []
    fault_lines = [_fault_line(f) for f in faults]
    if stopped_by_policy is not None:
        fault_lines.append(f"{stopped_by_policy['joint']}: its fault stopped every joint "
                           f"(fault policy 'stop') at t = {stopped_by_policy['t_s']:.4f} s")
    reasons += nonfinite + fault_lines + tracking
    outcome = _outcome(interrupted_by is not None, bool(aborted), bool(nonfinite), faults,
                       fault_policy == "stop" or stopped_by_policy is not None, bool(tracking))
    if outcome == "ok" and fault_lines:  # policy continue, every bound held: said, not failed
        reasons = [f"{line}; policy 'continue' and every bound held" for line in fault_lines]
    return Verdict(outcome, tuple(reasons))


def _ended_short(n: int, cycles_expected: int | None, stopped_by_policy: dict | None,
                 faults: Sequence[dict]) -> bool:
    """The run ran fewer cycles than expected, and neither the fault policy nor a CAN drive's
    state change (``drive_state``) ended it."""
    return (cycles_expected is not None and n < cycles_expected and stopped_by_policy is None
            and not any(f.get("kind") == "drive_state" for f in faults))


def _statistics(errors: np.ndarray | RunStatistics, states: Sequence[np.ndarray],
                bounds: Sequence[float]) -> RunStatistics:
    """The run's statistics: given (a process that kept no rows), or of the arrays."""
    if isinstance(errors, RunStatistics):
        if len(bounds) < errors.n_joints or any(
                float(b) != float(s) for b, s in zip(bounds, errors.bounds)):
            raise ValueError("bounds: not those the run's statistics were taken with")
        return errors
    err = np.asarray(errors, dtype=float)
    if err.ndim != 2:
        err = err.reshape(0, len(bounds))
    return RunStatistics.of_arrays(err, states, list(bounds)[:err.shape[1]])


def _nonfinite(stats: RunStatistics, joints: Sequence[str], Tc: float) -> list[str]:
    """A line for each joint with a non-finite value in its errors or states: its first
    cycle."""
    return [f"{name}: non-finite state (NaN or inf) at {_at(int(first), Tc)}"
            for name, first in zip(joints, stats.first_nonfinite) if first >= 0]


def _tracking(stats: RunStatistics, joints: Sequence[str], units: Sequence[str],
              Tc: float) -> list[str]:
    """A line for each joint whose error exceeds its bound: the first cycle past it, and the
    worst error."""
    out = []
    for k, name in enumerate(joints[:stats.n_joints]):
        first = int(stats.first_over[k])
        if first < 0:
            continue
        worst = int(stats.worst[k])
        scale, unit = (math.degrees(1.0), "deg") if units[k] == "deg" else (1.0, "m")
        out.append(f"{name}: tracking error {stats.error_at_first_over[k] * scale:.4g} {unit} "
                   f"exceeds the bound {stats.bounds[k] * scale:.4g} {unit} from "
                   f"{_at(first, Tc)}; max {stats.worst_error[k] * scale:.4g} {unit} at "
                   f"{_at(worst, Tc)}")
    return out


def _fault_line(f: dict) -> str:
    """One latched fault, or a second sender the CAN plant saw."""
    if f.get("kind") == "bus_conflict":
        return (f"{f['joint']}: bus_conflict at cycle {f['cycle']} (t = {f['t_s']:.4f} s): "
                f"{f.get('what', 'a second sender on the bus')}")
    if f.get("kind") == "drive_state":
        return (f"{f['joint']}: drive state changed at cycle {f['cycle']} (t = "
                f"{f['t_s']:.4f} s): {f.get('what', 'during the run')}; the run was stopped")
    return (f"{f['joint']}: drive fault ({f.get('kind', 'fault')}) latched at "
            f"cycle {f['cycle']} (t = {f['t_s']:.4f} s)")


def _outcome(interrupted: bool, aborted: bool, nonfinite: bool, faults: Sequence[dict],
             policy_stops: bool, tracking: bool) -> str:
    """The module's rules, first match wins."""
    if interrupted:
        return "interrupted"
    if aborted:
        return "aborted"
    if nonfinite:
        return "diverged"
    if faults and (policy_stops or tracking
                   or any(f.get("kind") in ("bus_conflict", "drive_state") for f in faults)):
        return "faulted"
    return "tracking_lost" if tracking else "ok"


def overrule(metrics: dict, aborted: Sequence[str] = (),
             interrupted_by: int | None = None) -> Verdict:
    """The verdict of a distributed run from the plant's ``metrics.json`` and what the
    supervisor saw (a child that died, a signal the supervisor received).

    The plant judged what it recorded; a process death or a signal that the supervisor saw
    comes first (the plant, stopped by the supervisor on its way out, reports that signal
    as its own).
    """
    reasons = list(metrics.get("reasons") or [])
    outcome = metrics.get("outcome") or "aborted"
    if interrupted_by is not None:
        keep = [r for r in reasons if not r.startswith("interrupted by signal")]
        return Verdict("interrupted", (f"interrupted by signal {interrupted_by}", *keep))
    if aborted:
        keep = [r for r in reasons
                if not r.startswith("interrupted by signal") and r not in aborted]
        return Verdict("aborted", (*aborted, *keep))
    return Verdict(outcome, tuple(reasons))
