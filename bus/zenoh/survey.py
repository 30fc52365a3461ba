"""What runs on a Zenoh network (``apac ls``): robots, joints, drive kinds, agents alive.

A plant answers ``apac/<robot>/run`` (:class:`contract.messages.RunInfoMsg`) and one ``info``
queryable per joint (:class:`contract.messages.DriveCapabilities`, each under its joint's own
key); a running agent holds the liveliness token ``apac/<robot>/<joint>/agent/<mode>``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import zenoh

from contract.messages import DriveCapabilities, MessageError, RunInfoMsg

from .ports import query_run_info
from .session import key, wait_for_peers

__all__ = ["JointSeen", "RobotSeen", "survey"]


@dataclass
class JointSeen:
    """One joint of a run: its drive, and its agent if one is alive."""

    name: str
    drive: DriveCapabilities | None = None
    agent_mode: str | None = None  # the mode of the live agent's token, None: no agent

    def as_dict(self) -> dict:
        return {"joint": self.name, "drive_kind": self.drive.kind if self.drive else None,
                "command_unit": self.drive.command_unit if self.drive else None,
                "agent_alive": self.agent_mode is not None, "agent_mode": self.agent_mode}


@dataclass
class RobotSeen:
    """One run (a plant) found on the network."""

    run: RunInfoMsg
    joints: list[JointSeen] = field(default_factory=list)

    def as_dict(self) -> dict:
        r = self.run
        return {"robot": r.robot, "plant_pid": r.pid, "duration_s": r.duration_s,
                "cycles": r.cycles, "control_period_s": r.control_period_s, "clock": r.clock,
                "joints": [j.as_dict() for j in self.joints]}


def _joints(session: zenoh.Session, robot: str, timeout: float) -> list[JointSeen]:
    seen: dict[str, JointSeen] = {}
    for reply in session.get(key(robot, "*", "info"), timeout=timeout):
        if reply.ok is None:
            continue
        try:
            caps = DriveCapabilities.decode(reply.ok.payload.to_bytes())
        except MessageError:
            continue
        seen[caps.joint] = JointSeen(caps.joint, caps)
    for reply in session.liveliness().get(f"{key(robot, '*', 'agent')}/*", timeout=timeout):
        if reply.ok is None:
            continue
        parts = str(reply.ok.key_expr).split("/")  # apac/<robot>/<joint>/agent/<mode>
        if len(parts) == 5:
            seen.setdefault(parts[2], JointSeen(parts[2])).agent_mode = parts[4]
    return sorted(seen.values(), key=lambda j: j.name)


def survey(session: zenoh.Session, timeout: float = 2.0) -> list[RobotSeen]:
    """Every run reachable from ``session``, asked until one answers or ``timeout`` s pass
    (a fresh session learns the remote queryables a moment after it connects).

    Returns
    -------
    list of RobotSeen
        By robot name; each joint with its drive and its live agent (mode), if any.
    """
    deadline = time.monotonic() + timeout
    wait_for_peers(session, 1, timeout)
    runs: list[RunInfoMsg] = []
    while True:
        left = deadline - time.monotonic()
        runs = query_run_info(session, "*", timeout=max(0.1, min(1.0, left)))
        if runs or time.monotonic() >= deadline:
            break
        time.sleep(0.1)
    step = max(0.2, min(1.0, deadline - time.monotonic()))
    found = [RobotSeen(r, _joints(session, r.robot, step))
             for r in sorted(runs, key=lambda r: (r.robot, r.pid))]
    return found
