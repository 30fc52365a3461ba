"""Zenoh user/password authentication and access control (configs/zenoh/secure/).

Real Zenoh sessions on loopback (multicast scouting off, explicit tcp/127.0.0.1 endpoints):
a router opened from the shipped ``router.example.json5`` (usrpwd dictionary + ACL), the real
two-link ``PlantSimulator`` behind a real ``CommandCollector`` on a ``ZenohPlantPort`` opened
from ``plant.example.json5``, and agents opened from the shipped agent configs. A session
with the wrong password, or one that the ACL does not allow on joint k's command key, cannot
move joint k; agent k's own command does (the positive control).
"""

from __future__ import annotations

import importlib.util
import json
import time

import pytest
import zenoh

from apac.build import build_plant
from apac.config import load_config
from bus.zenoh.ports import ZenohAgentPort, ZenohPlantPort
from bus.zenoh.session import (
    endpoint,
    free_tcp_port,
    key,
    wait_for_matching,
    wait_for_peers,
    zenoh_config,
)
from contract.messages import CommandMsg, StateMsg
from plant_sim.server import BusStats, CommandCollector

from .conftest import CONFIGS, wait_for

SECURE = CONFIGS / "zenoh" / "secure"
CRED = SECURE / "credentials.example.txt"
PLANT_VALUE = 0.0  # a drive's command before any command is applied
SETTLE_S = 0.5  # how long a denied command is given to (not) arrive

pytestmark = pytest.mark.timeout(60)


def agent_file(joint: str) -> str:
    return str(SECURE / f"agent-{joint}.example.json5")


def variant(tmp_path, joint: str, *, password: str | None = None, mode: str | None = None):
    """A copy of agent ``joint``'s shipped config with another password and/or mode."""
    text = (SECURE / f"agent-{joint}.example.json5").read_text()
    if password is not None:
        old = f'password: "EXAMPLE-agent-{joint}-password-not-secret"'
        assert old in text
        text = text.replace(old, f"password: {json.dumps(password)}")
    if mode is not None:
        assert 'mode: "client"' in text
        text = text.replace('mode: "client"', f"mode: {json.dumps(mode)}")
    p = tmp_path / f"agent-{joint}-{password}-{mode}.json5"
    p.write_text(text)
    return str(p)


def open_router(extra_rules=()):
    """The secured router from the shipped file, on a free loopback port."""
    last = None
    for _ in range(5):
        ep = endpoint(free_tcp_port())
        c = zenoh_config(listen=[ep], config_file=SECURE / "router.example.json5")
        c.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(CRED)))
        assert json.loads(c.get_json("scouting/multicast/enabled")) is False
        acl = json.loads(c.get_json("access_control"))
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
        for rule, subject in extra_rules:
            acl["rules"].append(rule)
            next(p for p in acl["policies"] if p["id"] == subject)["rules"].append(rule["id"])
        c.insert_json5("access_control", json.dumps(acl))
        try:
            return zenoh.open(c), ep
        except zenoh.ZError as e:  # port taken meanwhile
            last = e
    raise AssertionError(f"could not open the router: {last}")


class Net:
    """Router + plant (real PlantSimulator and CommandCollector, cycle 0 open)."""

    def __init__(self, extra_rules=()):
        self.closing = []
        try:
            self._setup(extra_rules)
        except BaseException:
            self.close()
            raise

    def _setup(self, extra_rules):
        self.cfg = load_config(CONFIGS / "two_link.toml")
        self.robot = self.cfg.robot
        self.joints = list(self.cfg.joint_names)
        self.router, self.ep = open_router(extra_rules)
        self.closing.append(self.router)
        self.plant = build_plant(self.cfg)
        caps = [d.capabilities for d in self.plant.drives]
        self.port = ZenohPlantPort(self.robot, self.joints, caps, connect=[self.ep],
                                   config_file=SECURE / "plant.example.json5")
        self.closing.append(self.port)
        self.stats = BusStats()
        self.collector = CommandCollector(self.plant, self.stats, len(self.joints))
        self.port.on_command(self.collector)
        self.collector.open(0, [True] * len(self.joints))

    def agent(self, joint: str, config_file: str | None = None) -> ZenohAgentPort:
        a = ZenohAgentPort(self.robot, joint, connect=[self.ep],
                           config_file=config_file or agent_file(joint))
        self.closing.append(a)
        return a

    def command(self, k: int) -> float:
        return self.plant.drives[k].command_value

    def close(self):
        for s in reversed(self.closing):
            s.close()


@pytest.fixture
def net():
    n = Net()
    yield n
    n.close()


def cmd(value: float) -> bytes:
    return CommandMsg(0, "torque", value).encode()


def deliver(agent: ZenohAgentPort, net: Net, k: int, value: float) -> None:
    """Agent k's own command reaches the plant: the positive control."""
    assert wait_for_matching(agent._cmd_pub, 5.0), "the plant's cmd subscriber never matched"
    agent.send_command(CommandMsg(0, "torque", value))
    wait_for(lambda: net.collector.got[k], 5.0, f"joint {k}'s own command")
    assert net.command(k) == value


def test_shipped_configs_are_what_the_generator_writes(tmp_path):
    spec = importlib.util.spec_from_file_location("make_configs", SECURE / "make_configs.py")
    mc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mc)
    cfg = load_config(CONFIGS / "two_link.toml")
    paths = mc.generate(cfg.robot, list(cfg.joint_names), tmp_path, router="tcp/127.0.0.1:7447",
                        dictionary_file="configs/zenoh/secure/credentials.example.txt",
                        example=True)
    assert len(paths) == 5
    for p in paths:
        assert p.read_text() == (SECURE / p.name).read_text(), f"{p.name}: regenerate it"
        if p.suffix == ".json5":  # loadable, multicast scouting off
            c = zenoh_config(config_file=SECURE / p.name)
            assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    # Real credentials: fresh, private.
    real = mc.generate(cfg.robot, list(cfg.joint_names), tmp_path / "real",
                       router="tcp/127.0.0.1:7447")
    text = real[0].read_text()
    assert "EXAMPLE" not in text and len(text.splitlines()) == 3
    assert all(p.stat().st_mode & 0o077 == 0 for p in real if p.name != "router.json5")


def test_wrong_password_cannot_move_joint(net, tmp_path):
    k, joint = 1, net.joints[1]
    # A client with a wrong password, or with none, is refused when it opens its session.
    with pytest.raises(zenoh.ZError):
        net.agent(joint, variant(tmp_path, joint, password="wrong-password"))
    with pytest.raises(zenoh.ZError):
        net.agent(joint, str(CONFIGS / "zenoh" / "client.json5"))  # no credentials
    # A peer does open (it keeps retrying), but the router never lets its link up, so
    # whatever it publishes goes nowhere.
    impostor = net.agent(joint, variant(tmp_path, joint, password="wrong-password",
                                        mode="peer"))
    assert not wait_for_peers(impostor.session, 1, 1.0)
    for _ in range(5):
        impostor.send_command(CommandMsg(0, "torque", 7.0))
        impostor.session.put(key(net.robot, joint, "cmd"), cmd(7.0))
        time.sleep(SETTLE_S / 5)
    assert net.collector.got[k] is False
    assert net.command(k) == PLANT_VALUE
    impostor.close()
    # Positive control: the same agent with the right password moves joint k.
    deliver(net.agent(joint), net, k, -3.25)
    assert net.stats.dropped_messages == 0


@pytest.mark.parametrize("reveal", [False, True], ids=["default-acl", "subscribers-revealed"])
def test_acl_denies_agent_j_on_joint_k(tmp_path, reveal):
    """Agent j (valid password) publishes on joint k's cmd key: the router drops it.

    With the shipped ACL, agent j does not even learn that joint k's cmd subscriber exists,
    so its publisher holds the put back (Zenoh 1.x writer-side filtering). ``reveal`` adds a
    rule that shows agent j every cmd subscriber: the put then does leave agent j (its
    publisher matches) and it is the router's ingress ``put`` check that stops it.
    """
    extra = []
    if reveal:
        extra = [({"id": "test/reveal", "permission": "allow", "flows": ["egress"],
                   "messages": ["declare_subscriber"], "key_exprs": ["apac/two_link/*/cmd"]},
                  "agent-joint1")]
    net = Net(extra)
    try:
        (j, joint_j), (k, joint_k) = enumerate(net.joints)
        agent_j = net.agent(joint_j)
        # Agent j is connected and authenticated: its own command goes through.
        deliver(agent_j, net, j, 1.5)
        forged = agent_j.session.declare_publisher(key(net.robot, joint_k, "cmd"))
        assert wait_for_matching(forged, 2.0 if reveal else 0.5) is reveal
        for _ in range(5):
            forged.put(cmd(9.0))
            agent_j.session.put(key(net.robot, joint_k, "cmd"), cmd(9.0))
            agent_j.session.put(key(net.robot, joint_k, "ready"), b"forged ready")
            time.sleep(SETTLE_S / 5)
        assert net.collector.got[k] is False
        assert net.command(k) == PLANT_VALUE
        assert net.port.recv(0.0) is None  # no ready event for joint k either
        # Positive control: agent k's own command does move joint k.
        agent_k = net.agent(joint_k)
        deliver(agent_k, net, k, -2.0)
        assert net.collector.got == [True, True] and net.stats.dropped_messages == 0
    finally:
        net.close()


def test_acl_state_only_to_its_own_agent(net):
    (j, joint_j), (k, joint_k) = enumerate(net.joints)
    agent_j, agent_k = net.agent(joint_j), net.agent(joint_k)
    spy = []
    agent_j.session.declare_subscriber(key(net.robot, joint_k, "state"),
                                       lambda s: spy.append(s.payload.to_bytes()))
    agent_j.session.declare_subscriber(f"apac/{net.robot}/**",  # a superset is not allowed
                                       lambda s: spy.append(str(s.key_expr)))
    got = []
    agent_k.on_state(got.append)
    assert wait_for_matching(net.port._state_pubs[k], 5.0)
    state = StateMsg(0, 0.0, 0.1, 0.0, None)
    net.port.publish_state(k, state)
    wait_for(lambda: got, 5.0, "agent k's state")
    assert StateMsg.decode(got[0]) == state
    # The info queryable answers agent k only.
    caps = net.plant.drives[k].capabilities
    assert agent_k.query_capabilities(2.0) == caps
    replies = list(agent_j.session.get(key(net.robot, joint_k, "info"), timeout=0.5))
    assert [r for r in replies if r.ok is not None] == []
    time.sleep(0.2)
    assert spy == []
