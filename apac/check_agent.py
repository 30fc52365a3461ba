"""``apac check-agent CONFIG --joint J -- COMMAND ...``: an outside agent checked against the
wire specification (``docs/INTERFACES.md``).

The I/O shell around :mod:`apac.agent_requirements`: it starts the run with J external
(:func:`apac.start.start`, with the observer's credentials), opens the observer's Zenoh
session (a user that may only listen: J's state, ``control`` and every joint's input keys),
launches COMMAND with ``$APAC_CONNECTION_FILE`` set to J's connection file, records every
message until the run ends (or stalls), waits for the agent to leave, and reports each
requirement met or not; ``check.json`` in the run's folder holds the same. Exit 0 only when
every requirement is met (or does not apply: the deadline in lockstep) and the run's outcome
is ``ok`` (a failed run never exits 0).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bus.zenoh.connection import CONNECTION_ENV
from contract.errors import InputError

from .agent_requirements import (
    LEAVE_GRACE_S,
    AgentExit,
    CheckFacts,
    Event,
    Requirement,
    all_met,
    judge,
    stop_time,
)
from .config import load_config
from .start import DistributedRun, start

__all__ = ["check_agent", "Observer"]


class Observer:
    """The check's own Zenoh session (``observer.json``): records every sample it is allowed
    to see as an :class:`Event` (callbacks only append)."""

    def __init__(self, observer_file: Path) -> None:
        import zenoh

        from bus.zenoh.session import control_key, key

        doc = json.loads(observer_file.read_text())
        self.robot, self.joints = doc["robot"], doc["joints"]
        self.tokens = {j: bytes.fromhex(t) for j, t in doc["tokens"].items()}
        self.events: list[Event] = []
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(doc["zenoh_config"])))
        watched = [(key(self.robot, x, "state"), "state", x) for x in doc["external"]]
        watched.append((control_key(self.robot), "control", ""))
        watched += [(key(self.robot, j, kind), kind, j) for j in self.joints
                    for kind in ("cmd", "ready", "clear_fault")]
        self._subs = [self.session.declare_subscriber(k, self._recorder(kind, j))
                      for k, kind, j in watched]

    def _recorder(self, kind: str, joint: str) -> Any:
        events = self.events

        def record(sample: Any) -> None:
            att = sample.attachment
            events.append(Event(time.monotonic(), kind, joint, sample.payload.to_bytes(),
                                att.to_bytes() if att is not None else None))
        return record

    def new_states(self, since: int) -> tuple[int, bool]:
        """(events seen so far, whether a state of the outside joint is among those after
        index ``since``)."""
        n = len(self.events)
        return n, any(e.kind == "state" for e in self.events[since:n])

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        with contextlib.suppress(Exception):
            self.session.close()


class _Agent:
    """The agent under check: its own process group, its end's time kept by a thread."""

    def __init__(self, command: Sequence[str], connection_file: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{CONNECTION_ENV: str(connection_file)})
        try:
            self.proc = subprocess.Popen(list(command), env=env, start_new_session=True)
        except OSError as exc:
            raise InputError(f"check-agent: cannot start {command[0]!r}: "
                             f"{exc.strerror or exc}") from None
        self.started = time.monotonic()
        self.exit_t: float | None = None
        threading.Thread(target=self._wait, daemon=True).start()

    def _wait(self) -> None:
        self.proc.wait()
        self.exit_t = time.monotonic()

    def leave_or_kill(self, until: float) -> bool:
        """Wait for the agent's end until ``until`` (monotonic); kill its process group
        after. True when it ended by itself."""
        while self.exit_t is None and time.monotonic() < until:
            time.sleep(0.05)
        if self.exit_t is not None:
            return True
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # its group: started by us, by its id
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(10)
        return False


def _watch(run: DistributedRun, obs: Observer, agent: _Agent, ready_timeout_s: float,
           stall_s: float, limit_s: float) -> str | None:
    """Until the run ends; a run that does not start, stalls, or outlasts ``limit_s`` is
    stopped (the reason returned)."""
    seen, last_state = 0, None
    begin = time.monotonic()
    while run.running():
        time.sleep(0.1)
        now = time.monotonic()
        seen, fresh = obs.new_states(seen)
        if fresh:
            last_state = now
        why = None
        if last_state is None and now - agent.started > ready_timeout_s:
            why = f"the run did not start within {ready_timeout_s:g} s of launching the agent"
        elif last_state is not None and now - last_state > stall_s:
            why = f"the run stalled: no state of the joint for {stall_s:g} s"
        elif now - begin > limit_s:
            why = f"the run outlasted the check's limit of {limit_s:g} s"
        if why is not None:
            run.stop()
            return why
    return None


def check_agent(config: str | Path, joint: str, command: Sequence[str], *,
                clock: str = "lockstep", duration: float | None = None,
                controller: str = "apac", out: Path | None = None,
                ready_timeout_s: float = 20.0, stall_s: float = 5.0,
                echo: bool = True) -> tuple[list[Requirement], dict[str, Any]]:
    """Check ``command`` as the outside agent of ``joint``: the requirements, and a summary
    of the run (``outcome``, ``exit_code``, ``out``, ``stopped``: why the check stopped the
    run, if it did)."""
    if not command:
        raise InputError("check-agent: give the agent's command after --")
    cfg = load_config(config, duration_s=duration)
    if joint not in cfg.joint_names:
        raise InputError(f"--joint = {joint!r}: no such joint; joints: "
                         f"{', '.join(cfg.joint_names)}")
    out = out or Path("runs") / f"check-agent-{cfg.robot}-{joint}"
    limit = 60.0 + 5.0 * cfg.duration_s  # wall time for the whole run, generous
    with start(config, external=[joint], clock=clock, out=out, controller=controller,
               duration=duration, observer=True, echo=echo) as run:
        conn = run.connections[joint]
        assert run.observer_file is not None
        obs = Observer(run.observer_file)
        try:
            time.sleep(1.0)  # the observer's subscriptions reach the plant before the agent
            agent = _Agent(command, run.connection_files[joint])
            stopped = _watch(run, obs, agent, ready_timeout_s, stall_s, limit)
            result = run.stop()
            stop_t = stop_time(obs.events)
            left = agent.leave_or_kill((stop_t or time.monotonic()) + LEAVE_GRACE_S + 0.5)
            time.sleep(0.2)  # the last samples
        finally:
            obs.close()
    facts = CheckFacts(joint, bytes.fromhex(conn["session_token"]), obs.tokens,
                       conn["drive"]["kind"], conn["clock"], conn["control_period_s"],
                       conn["deadline_s"])
    reqs = judge(list(obs.events), facts,
                 AgentExit(stop_t, agent.exit_t if left else None, agent.proc.returncode))
    summary = {"outcome": result.outcome, "exit_code": result.exit_code, "out": str(out),
               "stopped": stopped, "agent_returncode": agent.proc.returncode,
               "messages_seen": len(obs.events)}
    with contextlib.suppress(OSError):
        (out / "check.json").write_text(json.dumps(
            {"joint": joint, "command": list(command), "all_met": all_met(reqs), **summary,
             "requirements": [r.__dict__ for r in reqs]}, indent=2) + "\n")
    return reqs, summary


def report(reqs: Sequence[Requirement], summary: dict[str, Any], joint: str) -> str:
    """The lines ``apac check-agent`` prints."""
    mark = {"met": "met", "failed": "FAILED", "not applicable": "n/a", "not judged": "not judged"}
    lines = [f"check-agent: joint {joint}: run outcome {summary['outcome']} (exit "
             f"{summary['exit_code']}), {summary['out']}"
             + (f"; {summary['stopped']}" if summary["stopped"] else "")]
    lines += [f"  [{mark[r.status]:>10}] {r.name}: {r.detail}" for r in reqs]
    failed = [r.name for r in reqs if r.status == "failed"]
    unjudged = [r.name for r in reqs if r.status == "not judged"]
    if not failed and not unjudged:
        lines.append("check-agent: every requirement met" + (
            "" if summary["outcome"] == "ok" else
            f"; but the run's outcome is {summary['outcome']} (the law's tracking: exit 1)"))
    else:
        lines.append(f"check-agent: not met: {', '.join(failed) or '-'}"
                     + (f"; not judged: {', '.join(unjudged)}" if unjudged else ""))
    return "\n".join(lines)


def main(args: Any) -> int:
    """``apac check-agent`` (the parsed arguments of ``apac.cli``): 0 when every requirement
    is met and the run's outcome is ``ok``, 1 otherwise."""
    command = list(args.agent_command)
    if command[:1] == ["--"]:
        command = command[1:]
    reqs, summary = check_agent(args.config, args.joint, command, clock=args.clock,
                                duration=args.duration, controller=args.controller,
                                out=Path(args.out) if args.out else None,
                                ready_timeout_s=args.ready_timeout)
    print(report(reqs, summary, args.joint), flush=True)
    return 0 if all_met(reqs) and summary["outcome"] == "ok" else 1  # a failed run: not 0
