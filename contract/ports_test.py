"""The defaults of the port bases: what a port that overrides nothing gets."""

from __future__ import annotations

from contract.messages import StateMsg, state_payload
from contract.ports import PlantPortBase


class _Messages(PlantPortBase):
    """A port that takes messages only (a port building frames from the fields)."""

    def __init__(self) -> None:
        self.sent: list[tuple[int, StateMsg]] = []

    def publish_state(self, k: int, msg: StateMsg) -> None:
        self.sent.append((k, msg))


def test_a_cycle_of_payloads_goes_out_joint_by_joint_as_messages() -> None:
    port = _Messages()
    payloads = [state_payload(7, 0.5, 0.1 * k, -0.2, None, 0, 6) for k in range(3)]
    port.publish_state_payloads(payloads)
    assert [k for k, _ in port.sent] == [0, 1, 2]
    assert [m.encode() for _, m in port.sent] == payloads
