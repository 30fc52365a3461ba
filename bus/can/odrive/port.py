"""The ODrive CANSimple logic of the vendor ports: the emulated axes and our client (no I/O).

:class:`OdriveDrives` is the plant's side (one :class:`~bus.can.odrive.codec.OdriveAxis` per
joint), :class:`OdriveClient` one agent's side; :mod:`bus.can.vendor_ports` runs them on a
python-can bus. Frames in, actions and frames out: a frame out is the argument tuple of
:meth:`bus.can.shell.CanShell._send` (``arbitration_id, data[, fd, extended, remote]``).

Every cycle: ``[Heartbeat every 0.1 s or on a change,] Get_Iq, Get_Encoder_Estimates`` from
each axis, ``Set_Input_Torque`` from its client. Start: the client arms its axis
(``Set_Controller_Mode`` torque / passthrough, ``Set_Axis_State`` CLOSED_LOOP_CONTROL).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import can

from contract.messages import StateMsg

from ..errors import CanFrameError
from ..vendor_run import RUN_FRAME_ID, Action, Reading
from . import codec as od

__all__ = ["OdriveDrives", "OdriveClient"]

class OdriveDrives:
    """Every joint's emulated ODrive axis.

    Parameters
    ----------
    nodes : sequence of int
        Each joint's node id.
    torque_constants : sequence of float or None
        Each drive's torque constant (for the Iq it reports).
    control_period_s : float
        The control period (heartbeat spacing).
    """

    fd = False
    protocol = "odrive"

    def __init__(self, nodes: Sequence[int], torque_constants: Sequence[float | None],
                 control_period_s: float) -> None:
        self.nodes = list(nodes)
        self.by_node = {n: k for k, n in enumerate(self.nodes)}
        self.axes = [od.OdriveAxis(n, torque_constants[k]) for k, n in enumerate(self.nodes)]
        self.hb_every = od.heartbeat_every(control_period_s)
        self._hb_sent: list[tuple[int, int] | None] = [None] * len(self.nodes)

    def _index(self, node: int) -> int:
        k = self.by_node.get(node)
        if k is None:
            raise CanFrameError("wrong_node", f"frame for node {node}; the drives are nodes "
                                              f"{sorted(self.by_node)}")
        return k

    def on_message(self, msg: can.Message, started: bool) -> list[Action]:
        """The actions of one received frame (``started``: the first tick was sent)."""
        if msg.is_extended_id or msg.is_fd:
            raise CanFrameError("unknown_id", f"0x{msg.arbitration_id:X}: CANSimple uses "
                                              "classical 11-bit frames")
        f = od.decode(msg.arbitration_id, bytes(msg.data), msg.is_remote_frame)
        k = self._index(f.node)
        return [("answer" if kind == "send" else kind, k, value)
                for kind, value in self.axes[k].on_frame(f, started)]

    def state(self, k: int, msg: StateMsg, current: float) -> list[tuple[Any, ...]]:
        """Joint k's frames of this cycle: a heartbeat on a change (or every 0.1 s), Get_Iq,
        Get_Encoder_Estimates."""
        ax = self.axes[k]
        ax.update(od.AxisSample(msg.q, msg.qdot, current, msg.fault))
        status = (ax.axis_error, ax.state)
        out: list[tuple[Any, ...]] = []
        if status != self._hb_sent[k] or msg.cycle % self.hb_every == 0:
            self._hb_sent[k] = status
            out.append(ax.heartbeat())
        out.append(ax.iq())
        out.append(ax.encoder_estimates())
        return out


class OdriveClient:
    """Our client of one ODrive axis (node ``node``).

    Parameters
    ----------
    node : int
        The axis's node id.
    """

    fd = False
    protocol = "odrive"

    def __init__(self, node: int) -> None:
        self.node = node
        self.iq: float | None = None
        self.fault = 0
        self.requeries = 0  # (a moteus client's count; an ODrive client never polls)

    def filters(self) -> list[dict[str, Any]]:
        """Acceptance filters: this node's ids and the run frame."""
        return [{"can_id": self.node << od.NODE_SHIFT, "can_mask": 0x7E0, "extended": False},
                {"can_id": RUN_FRAME_ID, "can_mask": 0x1FFFFFFF, "extended": True}]

    def on_tick(self, cycle: int, first: bool = False) -> list[tuple[Any, ...]]:
        """A new cycle: this cycle's Get_Iq is still to come (nothing to send)."""
        self.iq = None
        return []

    def on_message(self, msg: can.Message) -> Reading:
        """What one of the axis's frames says."""
        if msg.is_extended_id or msg.is_remote_frame:
            raise CanFrameError("wrong_kind", "not a frame an axis sends")
        f = od.decode(msg.arbitration_id, bytes(msg.data))
        if f.node != self.node:
            raise CanFrameError("wrong_node", f"frame of node {f.node}")
        if f.cmd == od.GET_VERSION:
            return Reading(alive=True)
        if f.cmd == od.HEARTBEAT:
            self.fault = od.fault_of(f.values["Axis_Error"])
            return Reading(alive=True)
        if f.cmd == od.GET_IQ:
            self.iq = f.values["Iq_Measured"]
        elif f.cmd == od.GET_ENCODER_ESTIMATES:
            return Reading(state=(od.turns_to_rad(f.values["Pos_Estimate"]),
                                  od.turns_to_rad(f.values["Vel_Estimate"]), self.iq, self.fault))
        elif od.BY_CMD[f.cmd].sender != "ODrive":
            raise CanFrameError("wrong_kind", f"{f.name}: an axis never sends it")
        return Reading()

    def capabilities_request(self) -> tuple[Any, ...]:
        """Get_Version by remote frame (the axis answers: it is there)."""
        return (od.arbitration_id(self.node, od.GET_VERSION), b"", False, False, True)

    def ready(self, cycle: int | None) -> list[tuple[Any, ...]]:
        """Arm the axis: torque control, passthrough, closed loop."""
        return [od.encode_set_controller_mode(self.node),
                od.encode_set_axis_state(self.node, od.CLOSED_LOOP_CONTROL)]

    def clear(self) -> list[tuple[Any, ...]]:
        """Clear_Errors and re-arm."""
        return [od.encode_clear_errors(self.node),
                od.encode_set_axis_state(self.node, od.CLOSED_LOOP_CONTROL)]

    def command(self, mode: str, value: float, cycle: int | None) -> list[tuple[Any, ...]]:
        """Set_Input_Torque.

        Raises
        ------
        CanFrameError
            ``wrong_mode``: CANSimple carries torque commands only.
        ValueError
            A torque beyond float32.
        """
        if mode != "torque":
            raise CanFrameError("wrong_mode", f"{mode} command for ODrive node {self.node}")
        return [od.encode_set_input_torque(self.node, value)]
