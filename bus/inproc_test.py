"""The in-process transport: direct calls agent -> plant, queued states plant -> agent,
delivered in a flat loop by the plant's pump."""

from __future__ import annotations

import sys

from bus import registry
from bus.inproc import InprocBus
from contract.messages import (
    CommandMsg,
    ParamMsg,
    ReadyMsg,
    StateMsg,
    command_payload,
    state_payload,
)


def test_a_cycle_that_completes_only_queues_the_next_one():
    """Each command publishes the next state from inside the command handler (as the plant's
    lockstep loop does): far more cycles than the recursion limit run in one pump."""
    bus = InprocBus(["a", "b"])
    plant, agents = bus.plant, bus.agents
    cycles = 3 * sys.getrecursionlimit()
    seen: list[list[int]] = [[], []]
    for k, port in enumerate(agents):
        def on_state(payload: bytes, k: int = k, port=port) -> None:
            c = StateMsg.decode(payload).cycle
            seen[k].append(c)
            port.send_command_payload(command_payload(c, "torque", 0.5))
        port.on_state(on_state)
    got: list[tuple[int, int]] = []

    def on_command(k: int, payload: bytes) -> None:
        c = CommandMsg.decode(payload).cycle
        got.append((k, c))
        if k == 1 and c + 1 < cycles:
            for j in range(2):
                plant.publish_state_payload(j, state_payload(c + 1, 0.0, 0.0, 0.0, None, 0, c))

    plant.on_command(on_command)
    for j in range(2):
        plant.publish_state_payload(j, state_payload(0, 0.0, 0.0, 0.0, None, 0, None))
    plant.pump(lambda: False)
    assert seen == [list(range(cycles))] * 2
    assert got == [(k, c) for c in range(cycles) for k in range(2)]


def test_a_cycle_published_at_once_is_delivered_joint_by_joint_in_order():
    """``publish_state_payloads`` queues one cycle as one item; the pump hands joint k its
    k-th payload, after what was queued before it, and a joint without a handler gets its
    state as an event (as with ``publish_state_payload``)."""
    bus = InprocBus(["a", "b", "c"])
    seen: list[tuple[int, bytes]] = []
    for k in (0, 2):
        bus.agents[k].on_state(lambda payload, k=k: seen.append((k, payload)))
    first = state_payload(0, 0.0, 0.0, 0.0, None, 0, None)
    batch = [state_payload(1, 0.0, 0.1 * k, 0.0, None, 0, 0) for k in range(3)]
    bus.plant.publish_state_payload(2, first)
    bus.plant.publish_state_payloads(batch)
    bus.plant.pump(lambda: False)
    assert seen == [(2, first), (0, batch[0]), (2, batch[2])]
    assert bus.agents[1].recv(0.0) == ("state", batch[1])


def test_the_pump_stops_when_asked_and_resumes():
    bus = InprocBus(["a"])
    n = [0]
    bus.agents[0].on_state(lambda payload: n.__setitem__(0, n[0] + 1))
    for c in range(5):
        bus.plant.publish_state_payload(0, state_payload(c, 0.0, 0.0, 0.0, None, 0, None))
    bus.plant.pump(lambda: True)
    assert n[0] == 0
    bus.plant.pump(lambda: False)
    assert n[0] == 5


def test_declared_capabilities_params_and_events():
    t = registry.get("inproc")
    assert not t.distributed and t.local is not None
    bus = InprocBus(["a", "b"])
    assert bus.plant.drives_loop and bus.plant.forwards_params and bus.agents[1].forwards_params
    params: list[ParamMsg] = []
    bus.agents[1].on_param(params.append)
    bus.plant.send_param(1, ParamMsg(7, "b", "K", 2.0))
    assert params == [ParamMsg(7, "b", "K", 2.0)]
    events = bus.plant.event_queue  # what recv returns: the loop asks only when not empty
    assert events is not None and len(events) == 0
    bus.agents[0].announce_ready("torque", 42)
    assert len(events) == 1
    kind, k, payload = bus.plant.recv(0.0)
    assert (kind, k, ReadyMsg.decode(payload)) == ("ready", 0, ReadyMsg("a", "torque", 42))
    assert bus.plant.recv(0.0) is None
    assert bus.agents[0].query_run_info() is None


def test_a_handlers_outbox_reaches_the_plant_in_order_when_the_handler_returns():
    """A state handler's commands put in its port's outbox go to the command handler after
    it returns and before the next state is delivered, in order; without a command handler
    they are dropped (as ``send_command_payload`` drops them)."""
    bus = InprocBus(["a", "b"])
    log: list[tuple[str, int, int]] = []
    for k, port in enumerate(bus.agents):
        def on_state(payload: bytes, k: int = k, port=port) -> None:
            c = StateMsg.decode(payload).cycle
            log.append(("state", k, c))
            port.outbox.append(command_payload(c, "torque", 0.5))
            port.outbox.append(command_payload(c + 100, "torque", 0.5))
            log.append(("returned", k, c))
        port.on_state(on_state)
    bus.plant.on_command(lambda k, p: log.append(("command", k, CommandMsg.decode(p).cycle)))
    bus.plant.publish_state_payloads([state_payload(3, 0.0, 0.0, 0.0, None, 0, 2)] * 2)
    bus.plant.pump(lambda: False)
    assert log == [("state", 0, 3), ("returned", 0, 3), ("command", 0, 3), ("command", 0, 103),
                   ("state", 1, 3), ("returned", 1, 3), ("command", 1, 3), ("command", 1, 103)]
    bus.plant.on_command(None)
    bus.plant.publish_state_payload(0, state_payload(4, 0.0, 0.0, 0.0, None, 0, 3))
    bus.plant.pump(lambda: False)
    assert log[-1] == ("returned", 0, 4) and not bus.agents[0].outbox


def test_a_handlers_returned_command_reaches_the_plant_before_the_next_state():
    """A state handler may answer by returning its command's bytes (StateHandler
    ``reply=True``): the pump hands them to the command handler as it returns, before the
    next joint's state; a handler that returns None has its outbox read instead."""
    bus = InprocBus(["a", "b"])
    log: list[tuple[str, int, int]] = []

    def replying(payload: bytes) -> bytes:
        c = StateMsg.decode(payload).cycle
        log.append(("state", 0, c))
        return command_payload(c, "torque", 0.5)

    def sending(payload: bytes) -> None:
        c = StateMsg.decode(payload).cycle
        log.append(("state", 1, c))
        bus.agents[1].outbox.append(command_payload(c, "torque", 0.25))

    bus.agents[0].on_state(replying)
    bus.agents[1].on_state(sending)
    bus.plant.on_command(lambda k, p: log.append(("command", k, CommandMsg.decode(p).cycle)))
    bus.plant.publish_state_payloads([state_payload(3, 0.0, 0.0, 0.0, None, 0, 2)] * 2)
    bus.plant.publish_state_payload(0, state_payload(4, 0.0, 0.0, 0.0, None, 0, 3))
    bus.plant.pump(lambda: False)
    assert log == [("state", 0, 3), ("command", 0, 3), ("state", 1, 3), ("command", 1, 3),
                   ("state", 0, 4), ("command", 0, 4)]


def test_a_joint_whose_handler_is_removed_gets_its_states_as_events_again():
    """``on_state(None)`` puts the joint back on its events (``("state", payload)``), in a
    cycle's batch and alone; without a command handler a returned command is dropped."""
    bus = InprocBus(["a", "b"])
    seen: list[bytes] = []
    bus.agents[0].on_state(lambda payload: seen.append(payload) or b"reply")
    bus.agents[1].on_state(seen.append)
    bus.agents[1].on_state(None)
    batch = [state_payload(1, 0.0, 0.1 * k, 0.0, None, 0, 0) for k in range(2)]
    bus.plant.publish_state_payloads(batch)
    bus.plant.publish_state_payload(1, batch[0])
    bus.plant.pump(lambda: False)  # no command handler: the reply goes nowhere
    assert seen == [batch[0]]
    assert bus.agents[1].recv(0.0) == ("state", batch[1])
    assert bus.agents[1].recv(0.0) == ("state", batch[0])
    assert bus.agents[1].recv(0.0) is None
