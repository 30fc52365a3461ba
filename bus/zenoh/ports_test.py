"""The plant port binds each joint to its agent's session token (real sessions, loopback)."""

from __future__ import annotations

import json
import time

import pytest

from contract.messages import CommandMsg, DriveCapabilities

from . import ports
from .ports import ZenohAgentPort, ZenohPlantPort
from .secure import TOKENS_ENV
from .session import endpoint, free_tcp_port, wait_for_matching

pytestmark = pytest.mark.timeout(60)

CAPS = [DriveCapabilities(joint="j1", kind="current", has_current_servo=True,
                          torque_constant_known=True, torque_constant=2.5, command_unit="A",
                          max_command=10.0, watchdog_s=0.05, current_bandwidth_hz=800.0)]


def _caps() -> list[DriveCapabilities]:
    return CAPS


class Plant:
    def __init__(self) -> None:
        self.ep = endpoint(free_tcp_port())
        self.port = ZenohPlantPort("r", ["j1"], _caps(), listen=[self.ep])
        self.got: list[bytes] = []
        self.port.on_command(lambda k, p: self.got.append(p))
        self.agents: list[ZenohAgentPort] = []

    def agent(self, token: bytes) -> ZenohAgentPort:
        a = ZenohAgentPort("r", "j1", connect=[self.ep], token=token)
        self.agents.append(a)
        assert wait_for_matching(a._cmd_pub, 5.0) and wait_for_matching(a._ready_pub, 5.0)
        return a

    def ready(self, a: ZenohAgentPort) -> bool:
        a.announce_ready("torque", 1)
        ev = self.port.recv(1.0)
        return ev is not None and ev[0] == "ready"

    def command(self, a: ZenohAgentPort, value: float) -> bool:
        n = len(self.got)
        a.send_command(CommandMsg(0, "torque", value))
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline and len(self.got) == n:
            time.sleep(0.005)
        return len(self.got) > n

    def close(self) -> None:
        for a in self.agents:
            a.close()
        self.port.close()


@pytest.fixture
def plant(monkeypatch):
    monkeypatch.setattr(ports, "REBIND_SILENCE_S", 0.3)
    p = Plant()
    yield p
    p.close()


def test_first_ready_binds_and_a_second_session_is_dropped(plant):
    a, b = plant.agent(b"a" * 16), plant.agent(b"b" * 16)
    assert plant.ready(a) and plant.command(a, 1.0)
    # b (same credentials, another session) beside a live a: refused, counted (a live agent
    # commands every cycle: its command between keeps it live, since a command re-binds too)
    assert not plant.ready(b) and plant.command(a, 1.5) and not plant.command(b, 9.0)
    assert plant.port.dropped["unbound_sender"] == 2
    # a falls silent (dead): b's ready re-binds the joint, then a is the stranger
    time.sleep(0.4)
    assert plant.ready(b) and plant.command(b, 2.0)
    assert not plant.command(a, 9.0)
    assert plant.port.dropped["unbound_sender"] == 3


def test_pre_bound_tokens_never_rebind(monkeypatch):
    monkeypatch.setattr(ports, "REBIND_SILENCE_S", 0.1)
    monkeypatch.setenv(TOKENS_ENV, json.dumps({"j1": (b"a" * 16).hex()}))
    p = Plant()
    try:
        b = p.agent(b"b" * 16)
        assert not p.ready(b)  # even first, even after a silence
        time.sleep(0.2)
        assert not p.ready(b) and not p.command(b, 9.0)
        a = p.agent(b"a" * 16)
        assert p.ready(a) and p.command(a, 1.0)
        assert p.port.dropped["unbound_sender"] == 3
        assert p.port.metrics_extra() == {"unbound_sender_by_joint": {"j1": 3}}
    finally:
        p.close()


def test_a_command_after_the_bound_session_fell_silent_rebinds(plant):
    """A restarted agent's ready may come too soon after its predecessor's last message (it
    is refused); its command, later, re-binds the joint as a ready would."""
    a, b = plant.agent(b"a" * 16), plant.agent(b"b" * 16)
    assert plant.ready(a) and plant.command(a, 1.0)
    time.sleep(0.4)  # a is dead
    assert plant.command(b, 2.0) and not plant.command(a, 9.0)
    assert plant.port.dropped["unbound_sender"] == 1
