"""Loss and delay injection of the bus layer, on a stand-in port (no I/O)."""

import time
from collections import Counter

from bus.faults import FaultInjectingPlantPort
from contract.ports import PlantPortBase


class _Port(PlantPortBase):
    endpoint = "stand-in"

    def __init__(self):
        self.states, self.handler, self.dropped = [], None, Counter()

    def publish_state(self, k, msg):
        self.states.append((k, msg))

    def on_command(self, handler):
        self.handler = handler

    def close(self):
        pass


def test_drop_fractions_are_reproducible_and_counted():
    inner = _Port()
    port = FaultInjectingPlantPort(inner, drop_state=0.2, drop_command=0.1, seed=3)
    got = []
    port.on_command(lambda k, p: got.append(p))
    for i in range(5000):
        port.publish_state(0, i)
        inner.handler(0, i)
    assert port.injected["states_dropped"] + len(inner.states) == 5000
    assert 900 < port.injected["states_dropped"] < 1100
    assert 400 < port.injected["commands_dropped"] < 600
    assert len(got) == 5000 - port.injected["commands_dropped"]
    again = FaultInjectingPlantPort(_Port(), drop_state=0.2, seed=3)
    for i in range(5000):
        again.publish_state(0, i)
    assert again.injected["states_dropped"] == port.injected["states_dropped"]


def test_commands_are_delayed_by_delay_plus_jitter_in_order_of_due_time():
    inner = _Port()
    port = FaultInjectingPlantPort(inner, delay_s=0.02, jitter_s=0.01, seed=1)
    arrived = []
    port.on_command(lambda k, p: arrived.append((time.perf_counter(), p)))
    t0 = time.perf_counter()
    for i in range(20):
        inner.handler(0, (t0, i))
    deadline = time.monotonic() + 5
    while len(arrived) < 20 and time.monotonic() < deadline:
        time.sleep(0.005)
    port.close()
    assert len(arrived) == 20 and port.injected["commands_delayed"] == 20
    lags = [t - p[0] for t, p in arrived]
    assert min(lags) >= 0.02 and max(lags) < 0.02 + 0.01 + 0.05
    assert [t for t, _ in arrived] == sorted(t for t, _ in arrived)
    assert port.metrics_extra()["injection"]["delay_s"] == 0.02


def test_states_sent_as_bytes_are_dropped_too():
    """The plant sends a state's bytes (``publish_state_payload``): the wrapper applies its
    losses to them and hands the rest to the real port's own ``publish_state_payload``; a
    port that sends messages gets them decoded (``PlantPortBase``)."""
    from contract.messages import StateMsg, state_payload

    class _BytesPort(_Port):
        def __init__(self):
            super().__init__()
            self.payloads = []

        def publish_state_payload(self, k, payload):
            self.payloads.append((k, payload))

    inner = _BytesPort()
    port = FaultInjectingPlantPort(inner, drop_state=0.5, seed=3)
    for c in range(400):
        port.publish_state_payload(1, state_payload(c, c * 1e-3, 0.1, 0.0, None, 0, None))
    assert port.injected["states_dropped"] + len(inner.payloads) == 400
    assert 150 < port.injected["states_dropped"] < 250
    assert inner.states == []
    k, payload = inner.payloads[0]
    msg = StateMsg.decode(payload)
    assert k == 1 and msg.q == 0.1 and msg.current is None
    messages = _Port()
    FaultInjectingPlantPort(messages).publish_state_payload(
        0, state_payload(3, 0.0, 0.5, 0.0, None, 0, None))
    assert messages.states == [(0, StateMsg(3, 0.0, 0.5, 0.0, None, 0, None))]


def test_the_wrapper_declares_the_real_ports_capabilities():
    class _Forwarding(_Port):
        forwards_params = True

    assert FaultInjectingPlantPort(_Forwarding()).forwards_params
    assert not FaultInjectingPlantPort(_Port()).forwards_params
    assert FaultInjectingPlantPort(_Port()).endpoint == "stand-in"
