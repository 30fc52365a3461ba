"""Generate the Zenoh configs of a secured APAC-bus deployment (usrpwd + ACL) for one robot.

Writes, into ``--out``:

    credentials.txt      the router's user/password dictionary (``user:password`` lines)
    router.json5         the router: usrpwd authentication + access control, deny by default
    plant.json5          the plant's client config (user ``plant``)
    agent-<joint>.json5  one client config per joint agent (user ``agent-<joint>``)

Every password is fresh (``secrets.token_urlsafe(24)``, 192 bits) and every file holding a
password is created with mode 0600. See ``docs/zenoh-security.md`` for which file goes on which
host. Usage (from the repository root)::

    python configs/zenoh/secure/make_configs.py configs/two_link.toml --out secrets/zenoh \\
        --router tcp/192.168.1.10:7447

``--example`` writes the shipped example files of this folder instead (fixed, public, *not
secret* passwords, ``.example`` in every name); ``tests/zenoh_access_test.py`` checks that the
shipped files are what this script writes.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

PLANT_USER = "plant"


def agent_user(joint: str) -> str:
    """Username of joint ``joint``'s agent."""
    return f"agent-{joint}"


def _keys(robot: str, joint: str) -> dict:
    p = f"apac/{robot}/{joint}"
    return {kind: f"{p}/{kind}" for kind in ("state", "cmd", "info", "ready")}


def _rule(rid: str, flow: str, messages: list, key_exprs: list) -> dict:
    return {"id": rid, "permission": "allow", "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}


def access_control(robot: str, joints: list) -> dict:
    """The router's ``access_control`` section: per joint k, only agent k may put on k's
    ``cmd`` / ``ready``, subscribe to k's ``state`` and query k's ``info``; only the plant may
    publish states and control and answer ``info``; everything else is denied.

    The router checks each message twice, when it comes in from the sender's link
    (``ingress``) and when it goes out on the receiver's link (``egress``); both must be
    allowed. The ``declare_*`` egress rules let the router tell a client about the matching
    subscriber/queryable: Zenoh 1.x publishers send nothing while no matching subscriber is
    known (writer-side filtering), so without them even allowed puts never leave the client.
    """
    control = f"apac/{robot}/control"
    rules, subjects, policies = [], [], []
    for j in joints:
        k = _keys(robot, j)
        a = agent_user(j)
        ids = [f"{a}/put", f"{a}/subscribe", f"{a}/query", f"to-{a}/put", f"to-{a}/reply",
               f"to-{a}/subscribers", f"to-{a}/queryable"]
        rules += [
            _rule(ids[0], "ingress", ["put"], [k["cmd"], k["ready"]]),
            _rule(ids[1], "ingress", ["declare_subscriber"], [k["state"], control]),
            _rule(ids[2], "ingress", ["query"], [k["info"]]),
            _rule(ids[3], "egress", ["put"], [k["state"], control]),
            _rule(ids[4], "egress", ["reply"], [k["info"]]),
            _rule(ids[5], "egress", ["declare_subscriber"], [k["cmd"], k["ready"]]),
            _rule(ids[6], "egress", ["declare_queryable"], [k["info"]]),
        ]
        subjects.append({"id": a, "usernames": [a]})
        policies.append({"id": a, "rules": ids, "subjects": [a]})
    keys = [_keys(robot, j) for j in joints]
    states = [k["state"] for k in keys]
    infos = [k["info"] for k in keys]
    inputs = [k["cmd"] for k in keys] + [k["ready"] for k in keys]
    p = PLANT_USER
    ids = [f"{p}/put", f"{p}/queryable", f"{p}/subscribe", f"to-{p}/put", f"to-{p}/query",
           f"to-{p}/subscribers"]
    rules += [
        _rule(ids[0], "ingress", ["put"], states + [control]),
        _rule(ids[1], "ingress", ["declare_queryable", "reply"], infos),
        _rule(ids[2], "ingress", ["declare_subscriber"], inputs),
        _rule(ids[3], "egress", ["put"], inputs),
        _rule(ids[4], "egress", ["query"], infos),
        _rule(ids[5], "egress", ["declare_subscriber"], states + [control]),
    ]
    subjects.append({"id": p, "usernames": [p]})
    policies.append({"id": p, "rules": ids, "subjects": [p]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _j(x) -> str:
    return json.dumps(x)


def _acl_text(acl: dict) -> str:
    def block(name, items, fmt):
        lines = [f"    {name}: ["] + [f"      {fmt(x)}," for x in items] + ["    ],"]
        return "\n".join(lines)

    def rule(r):
        return (f"{{ id: {_j(r['id'])}, permission: \"allow\", flows: {_j(r['flows'])}, "
                f"messages: {_j(r['messages'])},\n        key_exprs: {_j(r['key_exprs'])} }}")

    def subject(s):
        return f"{{ id: {_j(s['id'])}, usernames: {_j(s['usernames'])} }}"

    def policy(p):
        return (f"{{ id: {_j(p['id'])}, subjects: {_j(p['subjects'])},\n"
                f"        rules: {_j(p['rules'])} }}")

    return "\n".join([
        "  access_control: {",
        "    enabled: true,",
        "    default_permission: \"deny\",  // anything no rule allows is dropped",
        block("rules", acl["rules"], rule),
        block("subjects", acl["subjects"], subject),
        block("policies", acl["policies"], policy),
        "  },",
    ])


_MULTICAST_OFF = """\
  scouting: {
    // Multicast scouting stays OFF: every link is an explicit endpoint.
    multicast: { enabled: false },
  },"""


def router_json5(robot: str, joints: list, listen: str, dictionary_file: str,
                 header: str) -> str:
    """Text of the router config."""
    return f"""\
// Zenoh router of a secured APAC-bus deployment, robot {robot!r} (docs/zenoh-security.md).
{header}//
//   zenohd -c router.json5        (or any Zenoh 1.10 router, e.g. a Python session opened
//                                  from this file; see the doc)
//
// The plant and every joint agent are *clients* of this router (plant.json5,
// agent-<joint>.json5): a client whose user/password is not in `dictionary_file` cannot
// open a session, and the access_control section below decides what each user may do.
// MULTI-HOST: replace 127.0.0.1 by the address of the interface the other hosts reach.
{{
  mode: "router",

  listen: {{
    endpoints: [{_j(listen)}],
  }},

{_MULTICAST_OFF}

  transport: {{
    auth: {{
      usrpwd: {{
        // `user:password` lines, plain text, no comments (zenoh 1.10 refuses the file).
        // A relative path is relative to the router's working directory.
        dictionary_file: {_j(dictionary_file)},
      }},
    }},
  }},

  // Zenoh 1.x ACL. Each message is checked when it enters the router from its sender
  // (ingress) and when it leaves toward each receiver (egress): per joint k only agent k
  // may put on k's cmd/ready, subscribe to k's state and query k's info; only the plant may
  // publish states and control, answer info and subscribe to commands.
{_acl_text(access_control(robot, joints))}
}}
"""


def client_json5(robot: str, user: str, password: str, connect: str, role: str,
                 header: str) -> str:
    """Text of a client config (the plant or one agent)."""
    return f"""\
// Zenoh client of a secured APAC-bus deployment, robot {robot!r}: {role}.
{header}//
// Connects to the router (router.json5) as user {user!r}; the router's access control
// allows this user only what docs/zenoh-security.md lists. Keep this file readable by the
// process's user only (chmod 600): it holds the password.
// MULTI-HOST: replace 127.0.0.1 by the router host's address.
{{
  mode: "client",

  connect: {{
    endpoints: [{_j(connect)}],
  }},

{_MULTICAST_OFF}

  transport: {{
    auth: {{
      usrpwd: {{
        user: {_j(user)},
        password: {_j(password)},
      }},
    }},
  }},
}}
"""


def _check_name(what: str, name: str) -> None:
    # A ':' would split the dictionary line at the wrong place; whitespace is trimmed there.
    if not name or ":" in name or name != name.strip() or any(c.isspace() for c in name):
        raise SystemExit(f"make_configs: {what} {name!r}: must be non-empty, without ':' or "
                         "whitespace (it becomes a Zenoh username)")


def generate(robot: str, joints: list, out: Path, *, router: str, listen: str | None = None,
             dictionary_file: str | None = None, example: bool = False) -> list:
    """Write every file into ``out``; return their paths."""
    for j in joints:
        _check_name("joint name", j)
    out.mkdir(parents=True, exist_ok=True)
    suffix = ".example" if example else ""
    header = ("// EXAMPLE ONLY: the passwords of these files are public. Generate real ones:\n"
              "//   python configs/zenoh/secure/make_configs.py <robot.toml> --out DIR\n"
              if example else "")
    users = [PLANT_USER] + [agent_user(j) for j in joints]
    if example:
        passwords = {u: f"EXAMPLE-{u}-password-not-secret" for u in users}
    else:
        passwords = {u: secrets.token_urlsafe(24) for u in users}
    cred = out / f"credentials{suffix}.txt"
    if dictionary_file is None:
        dictionary_file = str(cred.resolve())
    files = [
        (cred, "".join(f"{u}:{passwords[u]}\n" for u in users), True),
        (out / f"router{suffix}.json5",
         router_json5(robot, joints, listen or router, dictionary_file, header), False),
        (out / f"plant{suffix}.json5",
         client_json5(robot, PLANT_USER, passwords[PLANT_USER], router, "the plant", header),
         True),
    ]
    for j in joints:
        u = agent_user(j)
        files.append((out / f"{u}{suffix}.json5",
                      client_json5(robot, u, passwords[u], router, f"the agent of joint {j!r}",
                                   header), True))
    for path, text, private in files:
        if private and not example:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.fchmod(fd, 0o600)
            with os.fdopen(fd, "w") as f:
                f.write(text)
        else:
            path.write_text(text)
    return [p for p, _, _ in files]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("config", help="the robot's run config (TOML), for its name and joints")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--router", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                    help="the endpoint the clients connect to (default %(default)s)")
    ap.add_argument("--listen", default=None, metavar="ENDPOINT",
                    help="the router's listen endpoint (default: --router)")
    ap.add_argument("--dictionary-file", default=None, metavar="PATH",
                    help="path of the credentials file as the router host sees it "
                         "(default: the absolute path of OUT/credentials.txt)")
    ap.add_argument("--example", action="store_true",
                    help="write the public example files (fixed passwords)")
    ap.add_argument("--direct", default=None, metavar="ENDPOINT",
                    help="no router: the files of an authenticated plant that listens on "
                         "ENDPOINT and of its agents (what `apac run` makes per run)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from apac.config import load_config

    cfg = load_config(args.config)
    if args.direct is not None:
        from bus.zenoh.secure import write_direct_configs

        out = Path(args.out)
        sec = write_direct_configs(cfg.robot, list(cfg.joint_names), out, args.direct)
        print(f"APAC_SESSION_TOKENS=\"$(cat {out}/tokens.json)\" apac plant {args.config} "
              f"--zenoh-config {sec.plant_config}")
        for j, p in sec.agent_configs.items():
            print(f"APAC_SESSION_TOKEN=\"$(cat {out}/agent-{j}.token)\" apac agent "
                  f"{args.config} --joint {j} --zenoh-config {p}")
        return 0
    for p in generate(cfg.robot, list(cfg.joint_names), Path(args.out), router=args.router,
                      listen=args.listen, dictionary_file=args.dictionary_file,
                      example=args.example):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
