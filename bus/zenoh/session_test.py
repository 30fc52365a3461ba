"""Tests of :mod:`bus.zenoh.session`: configs, key expressions, and two OS processes
talking over ``tcp/127.0.0.1:<free port>`` with multicast scouting off."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from bus.zenoh.session import (
    ZenohConfigError,
    control_key,
    endpoint,
    free_tcp_port,
    key,
    open_listening,
    open_session,
    wait_for_matching,
    wait_for_peers,
    zenoh_config,
)
from contract.messages import CommandMsg, ControlMsg, DriveCapabilities, StateMsg

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs" / "zenoh"
ROBOT = "testbot"
N_STATES = 20
CHILD_DEADLINE_S = 15.0  # a child exits by itself after this, whatever happens
INFO = DriveCapabilities(
    joint="j0",
    kind="current",
    has_current_servo=True,
    torque_constant_known=True,
    torque_constant=2.5,
    command_unit="A",
    max_command=10.0,
    watchdog_s=0.05,
    current_bandwidth_hz=800.0,
)


def get(config: zenoh.Config, path: str):
    return json.loads(config.get_json(path))


# ----------------------------------------------------------------------- configs


def test_default_config_is_loopback_peer_without_multicast():
    ep = endpoint(free_tcp_port())
    c = zenoh_config(listen=[ep])
    assert get(c, "mode") == "peer"
    assert get(c, "scouting/multicast/enabled") is False
    assert get(c, "listen/endpoints") == [ep]
    assert get(c, "connect/endpoints") == []
    bare = zenoh_config()  # never Zenoh's default "tcp/[::]:0" on every interface
    assert get(bare, "listen/endpoints") == [] and get(bare, "connect/endpoints") == []
    assert get(bare, "scouting/multicast/enabled") is False


def test_low_latency_option():
    c = zenoh_config(listen=[endpoint(free_tcp_port())], low_latency=True)
    assert get(c, "transport/unicast/lowlatency") is True
    assert get(c, "transport/unicast/qos/enabled") is False
    assert get(zenoh_config(), "transport/unicast/lowlatency") is False


@pytest.mark.parametrize(
    "ep", ["tcp/127.0.0.1:7447", "tcp/127.3.4.5:1", "tcp/[::1]:7447", "tcp/localhost:9"]
)
def test_loopback_endpoints_accepted(ep):
    assert get(zenoh_config(connect=[ep]), "connect/endpoints") == [ep]


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"listen": ["tcp/0.0.0.0:7447"]}, r"listen endpoint: got 'tcp/0\.0\.0\.0:7447'.*loopback"),
        ({"connect": ["tcp/192.168.1.10:7447"]}, r"connect endpoint: .*loopback endpoints only"),
        ({"connect": ["tcp/[::]:7447"]}, r"loopback endpoints only"),
        ({"connect": ["127.0.0.1:7447"]}, r"expected '<protocol>/<address>'"),
        ({"connect": "tcp/127.0.0.1:7447"}, r"got the str"),
        ({"mode": "broker"}, r"zenoh mode: got 'broker', allowed peer \| client \| router"),
    ],
)
def test_invalid_configs_refused(kwargs, pattern):
    with pytest.raises(ZenohConfigError, match=pattern) as exc:
        zenoh_config(**kwargs)
    assert "\n" not in str(exc.value)


def test_config_file_enabling_multicast_is_refused(tmp_path):
    f = tmp_path / "bad.json5"
    on = "tr" + "ue"  # written in two pieces: no file of the project turns multicast on
    f.write_text('{ mode: "client", scouting: { multicast: { enabled: ' + on + " } } }")
    with pytest.raises(ZenohConfigError, match=r"scouting/multicast/enabled is True.*false"):
        zenoh_config(config_file=f)


def test_config_file_silent_on_multicast_gets_it_disabled(tmp_path):
    f = tmp_path / "quiet.json5"
    f.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7447"] } }')
    c = zenoh_config(config_file=f)
    assert get(c, "scouting/multicast/enabled") is False
    assert get(c, "mode") == "client"


def test_unreadable_config_file(tmp_path):
    f = tmp_path / "broken.json5"
    f.write_text("{ mode: ")
    with pytest.raises(ZenohConfigError, match=r"broken\.json5: cannot be loaded") as exc:
        zenoh_config(config_file=f)
    assert "\n" not in str(exc.value)
    with pytest.raises(ZenohConfigError, match="cannot be loaded"):
        zenoh_config(config_file=tmp_path / "missing.json5")


@pytest.mark.parametrize(("name", "mode"), [("router.json5", "router"), ("client.json5", "client")])
def test_example_configs(name, mode):
    c = zenoh_config(config_file=CONFIGS / name)
    assert get(c, "mode") == mode
    assert get(c, "scouting/multicast/enabled") is False
    text = (CONFIGS / name).read_text()
    assert "enabled: false" in text  # explicit in the file, not only forced by us


@pytest.mark.timeout(20)
def test_router_and_clients_from_example_configs():
    """Two clients exchange a sample through a router, all from the shipped files
    (endpoints overridden with a free loopback port)."""
    ep = endpoint(free_tcp_port())
    router = open_session(config_file=CONFIGS / "router.json5", listen=[ep], loopback_only=True)
    a = b = None
    try:
        a = open_session(config_file=CONFIGS / "client.json5", connect=[ep], loopback_only=True)
        b = open_session(config_file=CONFIGS / "client.json5", connect=[ep], loopback_only=True)
        assert wait_for_peers(a) and wait_for_peers(b)
        assert a.info.routers_zid() and b.info.routers_zid()
        sub = b.declare_subscriber(key(ROBOT, "j0", "cmd"))
        pub = a.declare_publisher(key(ROBOT, "j0", "cmd"))
        assert wait_for_matching(pub)
        msg = CommandMsg(cycle=3, mode="torque", value=0.25)
        pub.put(msg.encode())
        sample = sub.handler.recv()
        assert CommandMsg.decode(sample.payload) == msg
    finally:
        for s in (b, a, router):
            if s is not None:
                s.close()


def test_open_listening_retries_a_taken_port(monkeypatch):
    s1, ep1 = open_listening()
    try:
        port1 = int(ep1.rsplit(":", 1)[1])
        ports = iter([port1, free_tcp_port()])
        monkeypatch.setattr("bus.zenoh.session.free_tcp_port", lambda host="": next(ports))
        s2, ep2 = open_listening()
        s2.close()
        assert ep2 != ep1
    finally:
        s1.close()


# ----------------------------------------------------------------------- key expressions


def test_keys():
    assert key("ur5", "shoulder_pan", "state") == "apac/ur5/shoulder_pan/state"
    assert key("ur5", "j1", "cmd") == "apac/ur5/j1/cmd"
    assert key("ur5", "j1", "info") == "apac/ur5/j1/info"
    assert key("ur5", "j1", "ready") == "apac/ur5/j1/ready"
    assert key("ur5", "*", "cmd") == "apac/ur5/*/cmd"
    assert control_key("ur5") == "apac/ur5/control"
    assert zenoh.KeyExpr(key("ur5", "*", "cmd")).intersects(key("ur5", "j1", "cmd"))
    assert not zenoh.KeyExpr(key("ur5", "*", "cmd")).intersects(control_key("ur5"))


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (("ur/5", "j1", "state"), r"robot: got 'ur/5'"),
        (("*", "j1", "state"), r"robot: got '\*'"),
        (("ur5", "", "state"), r"joint: got ''"),
        (("ur5", "j 1", "state"), r"joint: got 'j 1'"),
        (("ur5", "j**", "state"), r"joint: got 'j\*\*'"),
        (("ur5", "j1", "control"), r"kind: got 'control', allowed 'state' \| 'cmd'"),
    ],
)
def test_invalid_keys(args, pattern):
    with pytest.raises(ValueError, match=pattern):
        key(*args)


# ----------------------------------------------------------------------- two processes


def _child_main() -> None:
    """Entry point of the child process: ``python -c ... <role> <endpoint>``.

    Connects to the parent's endpoint (peer mode, loopback, no multicast), serves its
    role, and exits 0 on a ControlMsg "stop", 3 on its own deadline or if the parent
    disappears.
    """
    role, ep = sys.argv[1], sys.argv[2]
    parent = os.getppid()
    deadline = time.monotonic() + CHILD_DEADLINE_S
    config = zenoh_config(connect=[ep])
    assert get(config, "scouting/multicast/enabled") is False
    stop = []
    with zenoh.open(config) as session:
        session.declare_subscriber(
            control_key(ROBOT),
            lambda s: stop.append(ControlMsg.decode(s.payload)),
        )
        if role == "publisher":
            pub = session.declare_publisher(key(ROBOT, "j0", "state"))
            if not wait_for_matching(pub, timeout=CHILD_DEADLINE_S):
                sys.exit(4)
            for cycle in range(N_STATES):
                state = StateMsg(cycle=cycle, t=cycle * 1e-3, q=0.1 * cycle, qdot=-0.5, current=1.0)
                pub.put(state.encode())
        elif role == "queryable":

            def answer(query: zenoh.Query) -> None:
                query.reply(key(ROBOT, "j0", "info"), INFO.encode())

            session.declare_queryable(key(ROBOT, "j0", "info"), answer)
        else:
            sys.exit(2)
        while not stop:
            if time.monotonic() > deadline or os.getppid() != parent:
                sys.exit(3)
            time.sleep(0.005)
    sys.exit(0 if stop[0].kind == "stop" else 5)


@contextlib.contextmanager
def child(role: str, ep: str):
    """Start the child process, yield it, and always reap it (kill by PID if needed)."""
    env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen(
        [sys.executable, "-c", "from bus.zenoh.session_test import _child_main; _child_main()"]
        + [role, ep],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        proc.stdout.close()
        proc.stderr.close()


def stderr_of(proc: subprocess.Popen) -> str:
    """The child's stderr (killing it first, so that reading cannot block)."""
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
    return proc.stderr.read().decode(errors="replace")[-2000:]


def stop_child(session: zenoh.Session, proc: subprocess.Popen) -> None:
    """Publish ControlMsg "stop" until the child is subscribed, then expect exit 0."""
    pub = session.declare_publisher(control_key(ROBOT))
    assert wait_for_matching(pub, timeout=10.0)
    pub.put(ControlMsg(kind="stop", reason="test done").encode())
    rc = proc.wait(timeout=10)
    assert rc == 0, stderr_of(proc)


@pytest.mark.timeout(30)
@pytest.mark.system
def test_put_subscribe_between_processes():
    session, ep = open_listening()
    with session:
        sub = session.declare_subscriber(key(ROBOT, "*", "state"))  # FIFO channel handler
        with child("publisher", ep) as proc:
            got = []
            deadline = time.monotonic() + 15.0
            while len(got) < N_STATES and time.monotonic() < deadline:
                sample = sub.try_recv()
                if sample is None:
                    assert proc.poll() is None, stderr_of(proc)
                    time.sleep(0.002)
                    continue
                assert str(sample.key_expr) == key(ROBOT, "j0", "state")
                got.append(StateMsg.decode(sample.payload))
            assert [s.cycle for s in got] == list(range(N_STATES))  # reliable and in order
            assert got[7] == StateMsg(cycle=7, t=7e-3, q=0.1 * 7, qdot=-0.5, current=1.0)
            stop_child(session, proc)


@pytest.mark.timeout(30)
@pytest.mark.system
def test_queryable_get_between_processes():
    session, ep = open_listening()
    with session:
        with child("queryable", ep) as proc:
            querier = session.declare_querier(key(ROBOT, "j0", "info"), timeout=5.0)
            assert wait_for_matching(querier, timeout=15.0), stderr_of(proc)
            replies = list(querier.get())
            assert len(replies) == 1
            assert replies[0].ok is not None, replies[0].err
            assert DriveCapabilities.decode(replies[0].ok.payload) == INFO
            # the same through Session.get with a selector and a timeout
            replies = list(session.get(key(ROBOT, "*", "info"), timeout=5.0))
            assert [DriveCapabilities.decode(r.ok.payload).joint for r in replies] == ["j0"]
            stop_child(session, proc)
