"""Per-run Zenoh credentials and access control for a direct plant <-> agents run.

The plant is a Zenoh *peer* that listens (``tcp/127.0.0.1:<port>``) with ``usrpwd``
authentication (a dictionary of one user per process role) and an access-control list, deny
by default; every agent is a *client* of the plant with its own user and password. The ACL
lets agent k (user ``agent-<k>``):

- put on ``apac/<robot>/<k>/{cmd,ready,clear_fault}`` only;
- subscribe to its own ``state``, its own ``param`` (``--live`` gain changes, put by the plant
  only) and to ``apac/<robot>/control``;
- query its own ``info`` and the run info ``apac/<robot>/run``;
- hold its liveliness token ``apac/<robot>/<k>/agent/<mode>``.

Nobody but the plant (whose own traffic never crosses an ACL'd link) puts states or control.
A session without valid credentials cannot open a link to the plant at all.

Every file is written with mode 0600 (passwords, session tokens).
``configs/zenoh/secure/make_configs.py CONFIG --direct ENDPOINT --out DIR`` writes the same
files for a run by hand (``docs/zenoh-security.md``).
"""

from __future__ import annotations

import contextlib
import json
import os
import secrets
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .session import control_key, key, run_key

__all__ = ["AUTH_DIR_ENV", "AUTH_DIR_PREFIX", "PLANT_USER", "OBSERVER_USER", "SecureRun",
           "agent_user", "direct_acl", "external_rules", "make_auth_dir", "remove_auth_dir",
           "sweep_stale_auth_dirs", "write_direct_configs"]

PLANT_USER = "plant"
OBSERVER_USER = "observer"
"""``apac check-agent``'s own session: it may only listen (the outside joint's keys and every
joint's input keys), never put."""
TOKEN_ENV = "APAC_SESSION_TOKEN"
"""Environment variable holding an agent's session token (hex): the plant binds each joint to
the token of the ready message that passed the start barrier and drops commands without it."""

TOKENS_ENV = "APAC_SESSION_TOKENS"
"""The plant's environment variable: every joint's expected session token (JSON
``{joint: hex}``), given by the supervisor so that no one binds a joint before its agent."""

AUTH_DIR_ENV = "APAC_AUTH_DIR"
"""The plant's environment variable: the private folder of the run's credentials, which the
plant removes as it exits (it outlives a supervisor killed by SIGKILL: ``PR_SET_PDEATHSIG``
stops it with SIGTERM, and it exits through its usual end)."""

AUTH_DIR_PREFIX = "apac-auth-"
"""A run's credentials folder in the temporary directory: ``apac-auth-<supervisor pid>-*``."""

_RETRY = {"period_init_ms": 50, "period_max_ms": 250, "period_increase_factor": 2}


def agent_user(joint: str) -> str:
    """Zenoh username of joint ``joint``'s agent."""
    return f"agent-{joint}"


def _rule(rid: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}


def direct_acl(robot: str, joints: list[str]) -> dict[str, Any]:
    """The plant's ``access_control`` section (its subjects are the agents only)."""
    rules: list[dict[str, Any]] = []
    subjects, policies = [], []
    control, run = control_key(robot), run_key(robot)
    for j in joints:
        a = agent_user(j)
        k = {kind: key(robot, j, kind)
             for kind in ("state", "cmd", "info", "ready", "clear_fault", "agent", "param")}
        inputs = [k["cmd"], k["ready"], k["clear_fault"]]
        outputs = [k["state"], control, k["param"]]  # param: --live gain changes
        mine = [
            _rule(f"{a}/put", "ingress", ["put"], inputs),
            _rule(f"{a}/subscribe", "ingress", ["declare_subscriber"], outputs),
            _rule(f"{a}/query", "ingress", ["query"], [k["info"], run]),
            _rule(f"{a}/token", "ingress", ["liveliness_token"], [f"{k['agent']}/*"]),
            _rule(f"to-{a}/put", "egress", ["put"], outputs),
            _rule(f"to-{a}/reply", "egress", ["reply"], [k["info"], run]),
            _rule(f"to-{a}/subscribers", "egress", ["declare_subscriber"], inputs),
            _rule(f"to-{a}/queryables", "egress", ["declare_queryable"], [k["info"], run]),
        ]
        rules += mine
        subjects.append({"id": a, "usernames": [a]})
        policies.append({"id": a, "subjects": [a], "rules": [r["id"] for r in mine]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


_INPUTS = ("cmd", "ready", "clear_fault")


def external_rules(acl: dict[str, Any], robot: str, joints: list[str],
                   external: Sequence[str], observer: bool = False) -> dict[str, Any]:
    """``apac run --external JOINT`` over Zenoh: ``acl`` (from :func:`direct_acl`) with what
    each outside agent's user and the check's observer add (``docs/INTERFACES.md``).

    An outside agent keeps its joint's rules, and its puts on another joint's input keys
    (``cmd``, ``ready``, ``clear_fault``) are let through to the plant (with those keys'
    subscriber declarations, without which its publisher would send nothing): there the
    session-token binding drops each one and counts it for that joint
    (``unbound_sender_by_joint`` in ``metrics.json``), so an attempt is seen, never applied.
    Everything else of another joint (its state, info, gain changes) stays denied.
    ``observer``: the user :data:`OBSERVER_USER` may subscribe to the outside joints' states
    and to every joint's input keys and to ``control`` (``apac check-agent`` records them)."""
    rules: list[dict[str, Any]] = []
    for x in external:
        a = agent_user(x)
        others = [key(robot, j, kind) for j in joints if j != x for kind in _INPUTS]
        mine = [_rule(f"{a}/put-foreign", "ingress", ["put"], others),
                _rule(f"to-{a}/subscribers-foreign", "egress", ["declare_subscriber"], others)]
        policy = next(p for p in acl["policies"] if p["id"] == a)
        policy["rules"] += [r["id"] for r in mine]
        rules += mine
    if observer:
        o = OBSERVER_USER
        seen = [key(robot, x, "state") for x in external] + [control_key(robot)] + [
            key(robot, j, kind) for j in joints for kind in _INPUTS]
        mine = [_rule(f"{o}/subscribe", "ingress", ["declare_subscriber"], seen),
                _rule(f"to-{o}/put", "egress", ["put"], seen)]
        rules += mine
        acl["subjects"].append({"id": o, "usernames": [o]})
        acl["policies"].append({"id": o, "subjects": [o], "rules": [r["id"] for r in mine]})
    acl["rules"] += rules
    return acl


def _private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


@dataclass(frozen=True)
class SecureRun:
    """The files of one authenticated run."""

    dictionary: Path
    plant_config: Path
    agent_configs: dict[str, Path]
    tokens: dict[str, str]  # joint -> hex session token
    # user (agent-<joint>, and OBSERVER_USER with an observer) -> its client config, as written
    clients: dict[str, dict[str, Any]] = field(default_factory=dict)


def write_direct_configs(robot: str, joints: list[str], out: Path, endpoint: str,
                         connect_timeout_s: float = 60.0, external: Sequence[str] = (),
                         observer: bool = False) -> SecureRun:
    """Write fresh credentials and the JSON5 configs of a direct authenticated run.

    Parameters
    ----------
    robot : str
        Robot name.
    joints : list of str
        Joint names.
    out : Path
        A private folder (created with mode 0700 if missing).
    endpoint : str
        Where the plant listens and the agents connect, e.g. ``tcp/127.0.0.1:7447``.
    connect_timeout_s : float, optional
        How long an agent's session open waits for the plant's listener.
    external : sequence of str
        The joints outside agents drive (:func:`external_rules`).
    observer : bool
        With ``external``: a user for ``apac check-agent``'s observer too.

    Returns
    -------
    SecureRun
        The paths, and one session token per joint.
    """
    out.mkdir(parents=True, exist_ok=True, mode=0o700)
    users = [PLANT_USER] + [agent_user(j) for j in joints]
    observer = observer and bool(external)
    if observer:
        users.append(OBSERVER_USER)
    passwords = {u: secrets.token_urlsafe(24) for u in users}
    dictionary = out / "credentials.txt"
    _private(dictionary, "".join(f"{u}:{passwords[u]}\n" for u in users))
    acl = direct_acl(robot, joints)
    if external:
        external_rules(acl, robot, joints, external, observer)
    plant = {"mode": "peer", "listen": {"endpoints": [endpoint]},
             "scouting": {"multicast": {"enabled": False}},
             "transport": {"auth": {"usrpwd": {
                 "user": PLANT_USER, "password": passwords[PLANT_USER],
                 "dictionary_file": str(dictionary.resolve())}}},
             "access_control": acl}
    plant_path = out / "plant.json5"
    head = f"// APAC-bus authenticated run of robot {robot!r} (bus/zenoh/secure.py)\n"
    _private(plant_path, head + json.dumps(plant, indent=2) + "\n")
    agents, clients = {}, {}
    for j in [*joints, *([None] if observer else [])]:
        u = agent_user(j) if j is not None else OBSERVER_USER
        # an agent may start before the plant listens, or while a flood of raw connections
        # holds the plant's accept queue: its open waits for the link (a client's own
        # default is to fail at once)
        c = {"mode": "client", "connect": {"endpoints": [endpoint], "retry": _RETRY,
                                           "timeout_ms": round(1e3 * connect_timeout_s)},
             "scouting": {"multicast": {"enabled": False}},
             "transport": {"auth": {"usrpwd": {"user": u, "password": passwords[u]}}}}
        p = out / f"{u}.json5"
        _private(p, head + json.dumps(c, indent=2) + "\n")
        clients[u] = c
        if j is not None:
            agents[j] = p
    tokens = {j: secrets.token_hex(16) for j in joints}
    # for a run by hand: the plant's $APAC_SESSION_TOKENS, each agent's $APAC_SESSION_TOKEN
    _private(out / "tokens.json", json.dumps(tokens) + "\n")
    for j, t in tokens.items():
        _private(out / f"{agent_user(j)}.token", t + "\n")
    return SecureRun(dictionary, plant_path, agents, tokens, clients)


def make_auth_dir(parent: str | None = None) -> Path:
    """A fresh private folder (0700) for one run's credentials, named after this process:
    ``<tmp>/apac-auth-<pid>-XXXX``. Folders left by runs whose supervisor and plant were
    both killed (SIGKILL) are removed first (:func:`sweep_stale_auth_dirs`)."""
    sweep_stale_auth_dirs(parent)
    return Path(tempfile.mkdtemp(prefix=f"{AUTH_DIR_PREFIX}{os.getpid()}-", dir=parent))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def sweep_stale_auth_dirs(parent: str | None = None) -> list[Path]:
    """Remove every ``apac-auth-<pid>-*`` folder of this user in the temporary directory
    whose process is gone (the next run's start cleans what a killed run left). Returns the
    folders removed."""
    removed = []
    root = Path(parent or tempfile.gettempdir())
    with contextlib.suppress(OSError):
        for d in root.glob(f"{AUTH_DIR_PREFIX}*"):
            pid_text = d.name[len(AUTH_DIR_PREFIX):].split("-", 1)[0]
            try:
                mine = d.is_dir() and d.stat().st_uid == os.getuid()
            except OSError:
                continue
            if mine and pid_text.isdigit() and not _alive(int(pid_text)):
                shutil.rmtree(d, ignore_errors=True)
                removed.append(d)
    return removed


def remove_auth_dir(path: str | os.PathLike[str] | None) -> None:
    """Remove a run's credentials folder (idempotent; only an ``apac-auth-*`` folder)."""
    if path and Path(path).name.startswith(AUTH_DIR_PREFIX):
        shutil.rmtree(path, ignore_errors=True)
