"""The live parameters' names and the replay schedule (apac.live; no server needed)."""

from __future__ import annotations

import json

import pytest

from apac.live import LiveError, load_param_schedule, parse_param_name

JOINTS = ["joint1", "joint2"]


def test_param_names_are_joint_slash_gain():
    assert parse_param_name("joint2/Lambda", JOINTS) == (1, "Lambda")
    assert parse_param_name("joint1/K", JOINTS) == (0, "K")
    for bad in ("joint3/K", "joint1/rho", "K", "joint1/", "/K"):
        assert parse_param_name(bad, JOINTS) is None


def test_schedule_groups_changes_by_cycle_in_order(tmp_path):
    p = tmp_path / "metrics.json"
    p.write_text(json.dumps({"param_changes": [
        {"cycle": 10, "joint": "joint1", "name": "K", "value": 200.0},
        {"cycle": 10, "joint": "joint2", "name": "Lambda", "value": 50},
        {"cycle": 99, "joint": "joint1", "name": "K", "value": 150.0}]}))
    assert load_param_schedule(p, JOINTS, 100) == {
        10: [(0, "K", 200.0), (1, "Lambda", 50.0)], 99: [(0, "K", 150.0)]}
    assert load_param_schedule(p, JOINTS, 100)[10][1][2].__class__ is float


@pytest.mark.parametrize("entry", [
    {"cycle": 100, "joint": "joint1", "name": "K", "value": 1.0},  # past the run
    {"cycle": -1, "joint": "joint1", "name": "K", "value": 1.0},
    {"cycle": 1, "joint": "joint9", "name": "K", "value": 1.0},
    {"cycle": 1, "joint": "joint1", "name": "rho", "value": 1.0},
    {"cycle": 1, "joint": "joint1", "name": "K", "value": 0.0},
    {"cycle": 1, "joint": "joint1", "name": "K", "value": float("nan")},
    {"cycle": 1.5, "joint": "joint1", "name": "K", "value": 1.0},
    {"cycle": 1, "joint": "joint1", "name": "K"},
])
def test_a_bad_schedule_entry_is_one_line(tmp_path, entry):
    p = tmp_path / "m.json"
    p.write_text(json.dumps([entry]))
    with pytest.raises(LiveError) as e:
        load_param_schedule(p, JOINTS, 100)
    assert "param_changes[0]" in str(e.value) and "\n" not in str(e.value)


def test_an_unreadable_schedule_is_one_line(tmp_path):
    with pytest.raises(LiveError, match="cannot read it as JSON"):
        load_param_schedule(tmp_path / "missing.json", JOINTS, 100)


class _Recorder:
    flush_cycles = 100

    def __init__(self) -> None:
        self.count = 0
        self.param_changes: list[dict] = []
        self.flushed = 0

    def record(self, q, qdot, current, command, fault, autoflush=True, desired=None) -> None:
        self.count += 1

    def pending(self) -> int:
        return 0

    def flush(self, max_cycles=None) -> None:
        self.flushed += 1

    def record_param(self, change: dict) -> None:
        self.param_changes.append(change)


class _Port:
    def __init__(self) -> None:
        self.sent: list = []

    def send_param(self, k, msg) -> None:
        self.sent.append((k, msg))


class _Server:
    """What PlantLive uses of a LiveServer (the server's thread is the test)."""

    every = 4
    rejected: list = []
    rejected_reasons: list = []

    def __init__(self) -> None:
        self._queue: list = []
        self.published: list[int] = []
        self.values_published = 0

    def take_timed(self):
        out, self._queue = self._queue, []
        return out

    def publish(self, c, *data) -> None:
        self.published.append(c)

    def publish_values(self) -> None:
        self.values_published += 1

    def close(self) -> None:
        pass


class _Ref:
    def sample(self, t):
        return (0.0, 0.0, 0.0)


def test_plant_live_tags_a_change_three_cycles_ahead_and_logs_it_on_the_flushing_thread():
    from apac.live import PlantLive

    rec, port, server = _Recorder(), _Port(), _Server()
    live = PlantLive(rec, port, JOINTS, [_Ref(), _Ref()], 20, 0.001, server)
    row = ([0.0, 0.0],) * 4 + ([0, 0],)

    for _ in range(6):
        live.record(*row)
    server._queue.append((0, "K", 200.0, 0.0))  # requested while cycle 6 runs
    live.record(*row)  # cycle 6 closes: the change is tagged for cycle 9
    [(k, msg)] = port.sent
    assert (k, msg.cycle, msg.joint, msg.name, msg.value) == (0, 9, "joint1", "K", 200.0)
    assert rec.param_changes == []  # not from the bus thread: from flush()
    live.record(*row)
    live.record(*row)
    assert server.values_published == 0 and live.delays_s == []
    live.record(*row)  # cycle 9 closes: its commands (the new K) are in
    assert server.values_published == 1 and [d["cycle"] for d in live.delays_s] == [9]
    live.flush()
    assert rec.param_changes == [{"cycle": 9, "joint": "joint1", "name": "K", "value": 200.0}]
    assert server.published == [0, 4, 8]
    for _ in range(7):
        live.record(*row)  # up to cycle 16
    server._queue.append((1, "Lambda", 5.0, 0.0))
    live.record(*row)  # cycle 17 + 3 is past the run: left queued, never sent
    assert len(port.sent) == 1 and server._queue
    m = live.metrics()
    assert m["param_changes"] == rec.param_changes and m["param_lead_cycles"] == 3


def test_plant_live_sends_a_replay_before_the_start():
    from apac.live import PlantLive

    rec, port = _Recorder(), _Port()
    live = PlantLive(rec, port, JOINTS, [_Ref(), _Ref()], 100, 0.001, None,
                     {50: [(1, "Lambda", 3.0)], 0: [(0, "K", 7.0), (1, "K", 8.0)]})
    live.start()
    assert [(k, m.cycle, m.name, m.value) for k, m in port.sent] == [
        (0, 0, "K", 7.0), (1, 0, "K", 8.0), (1, 50, "Lambda", 3.0)]
    live.close()
    assert [c["cycle"] for c in rec.param_changes] == [0, 0, 50]
    assert "live_rejected" not in live.metrics()


# -- LiveServer.request: what a client's "set parameter" queues or refuses ------------------

@pytest.fixture
def live_server():
    """A LiveServer on a free port of 127.0.0.1: joint1 has live gains, joint2 none (PD)."""
    pytest.importorskip("foxglove")
    from types import SimpleNamespace

    from apac.live import LiveServer

    extras = SimpleNamespace(command_units=["N m", "N m"], urdf_text="<robot name='r'/>")
    server = LiveServer(0, "r", JOINTS, [{"K": 100.0, "Lambda": 75.0}, None], 0.00025,
                        extras, pace=False)
    yield server
    server.close()


def test_request_queues_an_accepted_value_with_its_time(live_server):
    import time

    before = time.monotonic()
    assert live_server.request("joint1/K", 150) is True
    assert live_server.request("joint1/Lambda", 1e-9) is True  # any finite value > 0
    after = time.monotonic()
    assert live_server.rejected == []
    queued = live_server.take_timed()
    assert [(k, gain, value) for k, gain, value, _t in queued] == [
        (0, "K", 150.0), (0, "Lambda", 1e-9)]
    assert type(queued[0][2]) is float
    assert all(before <= t <= after for *_x, t in queued)
    assert live_server.gains[0] == {"K": 150.0, "Lambda": 1e-9}  # applied when taken
    assert live_server.take_timed() == []  # taken once


@pytest.mark.parametrize("name,value", [
    ("joint1/K", 0.0), ("joint1/K", -1.0),  # not > 0
    ("joint1/K", float("nan")), ("joint1/K", float("inf")), ("joint1/Lambda", -float("inf")),
    ("joint1/K", True), ("joint1/K", "200"), ("joint1/K", None),  # not a number
    ("joint1/rho", 2.0), ("joint3/K", 2.0), ("K", 2.0), ("", 2.0),  # not a live gain's name
    ("joint2/K", 2.0),  # a joint without live gains (PD)
])
def test_request_refuses_and_counts_what_is_no_live_gain_value(live_server, name, value):
    assert live_server.request(name, value) is False
    assert live_server.rejected == [name]
    assert live_server.take_timed() == []
    assert live_server.gains == [{"K": 100.0, "Lambda": 75.0}, None]


def test_the_listener_has_every_callback_of_the_sdk():
    """The SDK calls each ``ServerListener`` callback it has a message for (a missing one:
    ``Callback failed: AttributeError`` on stderr for every subscribe)."""
    websocket = pytest.importorskip("foxglove.websocket")
    from apac.live import _Listener

    names = [n for n in vars(websocket.ServerListener) if n.startswith("on_")]
    assert "on_subscribe" in names and "on_parameters_unsubscribe" in names
    assert [n for n in names if not callable(getattr(_Listener, n, None))] == []


def test_a_change_past_the_sampled_data_limit_is_refused_with_the_reason():
    pytest.importorskip("foxglove")
    from pathlib import Path
    from types import SimpleNamespace

    from apac.config import load_config
    from apac.live import LiveServer, sampled_data_check

    cfg = load_config(Path(__file__).resolve().parents[1] / "configs" / "two_link.toml")
    check = sampled_data_check(cfg, ["torque", "torque"])
    extras = SimpleNamespace(command_units=["N m", "N m"], urdf_text="<robot name='r'/>")
    server = LiveServer(0, "r", JOINTS, [{"K": 100.0, "Lambda": 75.0}] * 2, 0.00025, extras,
                        pace=False, check=check)
    try:
        assert server.request("joint1/K", 600.0) is True  # Tc rho = 1.73 < 2
        assert server.request("joint2/K", 600.0) is False  # with joint1's queued 600: > 2
        assert server.request("joint1/K", 2000.0) is False  # 3.4 > 2
        assert server.rejected == ["joint2/K", "joint1/K"]
        for r in server.rejected_reasons:
            assert r["reason"].startswith("sampled-data limit: Tc*rho(M^-1 K_eff) = 0.00025*")
            assert "> 2 " in r["reason"]
        assert server.take_changes() == [(0, "K", 600.0)]
    finally:
        server.close()


def test_the_port_check_reuses_an_address_as_the_server_does():
    """A TIME-WAIT socket left by a closed connection does not refuse ``--live``; a listening
    socket does."""
    import socket

    pytest.importorskip("foxglove")
    from apac.live import check_live_port

    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    port = srv.getsockname()[1]
    with pytest.raises(LiveError, match=f"cannot serve on 127.0.0.1:{port}"):
        check_live_port(port)
    cli = socket.create_connection(("127.0.0.1", port))
    conn, _ = srv.accept()
    conn.close()  # the server side closes first: its end stays in TIME-WAIT
    cli.close()
    srv.close()
    check_live_port(port)  # refused without SO_REUSEADDR
