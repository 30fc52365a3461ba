"""An outside agent for one joint of an APAC-bus run, written from docs/INTERFACES.md alone.

It uses the ``zenoh`` and ``msgpack`` packages and the standard library, nothing of APAC-bus:
a PD law ``tau = -K ((q' - q_d') + Lambda (q - q_d))`` on the joint's own state, in the mode
its drive is built for (torque, or current through the advertised torque constant).

    apac run configs/two_link.toml --external joint2 &      # prints the connection file
    python docs/examples/zenoh_agent.py /tmp/apac-auth-.../connection-joint2.json \
        --K 100 --Lambda 75

The connection file comes as the first argument or in ``$APAC_CONNECTION_FILE`` (as ``apac
check-agent`` gives it). ``--K`` and ``--Lambda`` set the gains (default 4 and 5: stable at a
100 Hz control rate; ``configs/two_link.toml`` at 4 kHz: its PD gains, 100 and 75). Exit 0
after the run's stop, 1 if the plant went silent, 2 on a drive it cannot command.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import sys
import time

import msgpack
import zenoh


def reference(ref: dict, t: float, hold: float) -> tuple[float, float]:
    """The joint's desired position and velocity at ``t`` (``hold``: the first position, for
    a kind this example does not implement)."""
    if ref.get("kind") == "cosine":  # q_d = offset + A (1 - cos(w t + phase))
        w = 2.0 * math.pi * ref["frequency_hz"]
        a = w * t + ref["phase_rad"]
        return (ref["offset_rad"] + ref["amplitude_rad"] * (1.0 - math.cos(a)),
                ref["amplitude_rad"] * w * math.sin(a))
    return hold, 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("connection", nargs="?", default=os.environ.get("APAC_CONNECTION_FILE"))
    ap.add_argument("--K", type=float, default=4.0)
    ap.add_argument("--Lambda", type=float, default=5.0)
    args = ap.parse_args()
    if not args.connection:
        print("zenoh_agent: give the connection file (argument or $APAC_CONNECTION_FILE)",
              file=sys.stderr)
        return 2
    with open(args.connection) as f:
        conn = json.load(f)
    keys, joint = conn["keys"], conn["joint"]
    TOKEN = bytes.fromhex(conn["session_token"])  # the attachment of every put
    drive = conn["drive"]
    mode = drive["kind"]
    if mode == "torque":
        scale = 1.0
    elif mode == "current" and drive["torque_constant_known"]:
        scale = 1.0 / drive["torque_constant"]
    else:
        print(f"zenoh_agent: a {mode!r} drive: this example commands torque or current "
              "only", file=sys.stderr)
        return 2

    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conn["zenoh_config"])))
    inbox: queue.SimpleQueue = queue.SimpleQueue()  # (kind, payload) from Zenoh's threads
    subs = [session.declare_subscriber(keys["state"],
                                       lambda s: inbox.put(("state", s.payload.to_bytes()))),
            session.declare_subscriber(keys["control"],
                                       lambda s: inbox.put(("control", s.payload.to_bytes())))]
    # express (not batched) and BLOCK: a command is never dropped by a full send queue
    cmd_pub = session.declare_publisher(keys["cmd"], express=True,
                                        congestion_control=zenoh.CongestionControl.BLOCK)
    ready_pub = session.declare_publisher(keys["ready"])
    token = session.liveliness().declare_token(keys["liveliness"].replace("<mode>", mode))
    ready = msgpack.packb({"v": 1, "joint": joint, "mode": mode, "pid": os.getpid()})

    last, hold, started, commands, answer = -1, None, False, 0, b""
    next_ready = 0.0
    heard = time.monotonic()
    code = 1
    while True:
        now = time.monotonic()
        if not started and now >= next_ready:  # the ready handshake: until the start
            ready_pub.put(ready, attachment=TOKEN)
            next_ready = now + 0.1
        try:
            kind, payload = inbox.get(timeout=0.1)
        except queue.Empty:
            if now - heard > 10.0 + (conn["start_timeout_s"] if not started else 0.0):
                print("zenoh_agent: the plant went silent", file=sys.stderr)
                break
            continue
        msg = msgpack.unpackb(payload)
        if not isinstance(msg, dict) or msg.get("v") != 1:
            continue  # another schema: not for this agent
        heard = time.monotonic()
        if kind == "control":
            if msg.get("kind") == "stop":  # leave at the stop
                code = 0
                break
            started = True
            continue
        started = True
        c = msg["cycle"]
        if c == last:  # the open cycle's state again (the plant re-sends it to a joint
            cmd_pub.put(answer, attachment=TOKEN)  # it has not heard): the same answer
            continue
        if c < last:  # an old state
            continue
        last = c
        q, qdot = msg["q"], msg["qdot"]
        hold = q if hold is None else hold
        q_d, qdot_d = reference(conn["reference"], msg["t"], hold)
        tau = -args.K * ((qdot - qdot_d) + args.Lambda * (q - q_d))
        answer = msgpack.packb({"v": 1, "cycle": c, "mode": mode, "value": float(tau * scale)})
        cmd_pub.put(answer, attachment=TOKEN)
        commands += 1
    token.undeclare()
    for s in subs:
        s.undeclare()
    session.close()
    print(f"zenoh_agent: {joint}: {commands} commands, last cycle {last}", flush=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
