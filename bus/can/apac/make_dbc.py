"""Generate ``bus/can/apac/apac_can.dbc``, the CAN database of the APAC drive protocol.

The protocol is modelled on ODrive CANSimple: an 11-bit identifier
``node_id << 5 | cmd_id``, little-endian signals, IEEE-754 float32 for physical
values. A DBC frame id is fixed, so every per-node message is declared once per
node id ``1..nodes`` (default 8) under the name ``Node<n>_<Message>``; node 0 is
the broadcast address and only carries ``SYNC``.

The generated file is committed; regenerate it after editing the table below::

    python bus/can/apac/make_dbc.py            # rewrite bus/can/apac/apac_can.dbc
    python bus/can/apac/make_dbc.py --check    # exit 1 if the committed file is stale

``bus/can/apac/codec.py`` loads the generated DBC (not this table), so the DBC stays
the single source of truth for the frame layout.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

DBC_PATH = Path(__file__).with_name("apac_can.dbc")
DEFAULT_NODES = 8
MAX_NODE_ID = 31  # 6-bit field in ODrive, 31 keeps the 11-bit id below 0x400 | 0x1F

# Enumerations shared by several messages (value -> DBC name).
DRIVE_KIND = {0: "TORQUE", 1: "CURRENT", 2: "VOLTAGE"}
CONTROL_MODE = DRIVE_KIND  # the command kind matches the drive kind one to one
DRIVE_STATE = {0: "UNDEFINED", 1: "IDLE", 8: "CLOSED_LOOP_CONTROL"}  # ODrive AxisState values
RUN_COMMAND = {0: "STOP", 1: "START"}  # Run_Control (added for bus/can/apac/port.py)
STOP_REASON = {0: "NONE", 1: "COMPLETE", 2: "ERROR"}


@dataclass(frozen=True)
class Sig:
    """One signal of the table: little-endian, start bit and length as in DBC."""

    name: str
    start: int
    length: int
    kind: str = "uint"  # "uint" | "float"
    unit: str = ""
    minimum: int | None = None
    maximum: int | None = None
    choices: dict[int, str] | None = None
    comment: str = ""


@dataclass(frozen=True)
class Msg:
    """One message of the table (per node unless ``broadcast``)."""

    name: str
    cmd_id: int
    length: int
    sender: str  # "Clock" | "Drive" | "Agent"
    signals: tuple[Sig, ...]
    comment: str
    fd: bool = False
    broadcast: bool = False
    receivers: tuple[str, ...] = field(default=())


def _f32(name: str, start: int, unit: str, comment: str) -> Sig:
    return Sig(name, start, 32, "float", unit, comment=comment)


def _cycle(start: int) -> Sig:
    return Sig(
        "Cycle", start, 32, unit="", minimum=0, maximum=0xFFFFFFFF,
        comment="Control cycle counter (wraps modulo 2^32): the SYNC cycle this frame belongs to.",
    )


_AGE_COMMENT = ("Cycles between the previous cycle and the cycle of the command in force: 0 "
                "when the previous cycle's command was applied, n when it was late and the "
                "drive held the one of n cycles before; 255 when not known (no command yet).")


def _fault_bits(start: int) -> tuple[Sig, ...]:
    return (
        Sig("Fault_Watchdog", start, 1, minimum=0, maximum=1,
            comment="No valid command for watchdog_s: latched, zero output until Clear_Errors."),
        Sig("Fault_Invalid_Command", start + 1, 1, minimum=0, maximum=1,
            comment="Last command was rejected (wrong mode, non-finite or out of range)."),
        Sig("Fault_Stopped_By_Policy", start + 2, 1, minimum=0, maximum=1,
            comment="Output stopped by the supervisor (run stopped, limits)."),
    )


MESSAGES: tuple[Msg, ...] = (
    Msg(
        "SYNC", 0x00, 4, "Clock",
        (Sig("Cycle", 0, 32, minimum=0, maximum=0xFFFFFFFF,
             comment="Cycle counter of the control period that starts."),),
        "Starts control cycle Cycle (lockstep clock). Node 0 is the broadcast address, id 0x000 "
        "has the highest priority on the bus. Deviation from ODrive: 0x00 is Get_Version there; "
        "this protocol defines no per-node message at cmd 0x00.",
        broadcast=True,
    ),
    Msg(
        "Heartbeat", 0x01, 8, "Drive",
        (*_fault_bits(0),
         Sig("Drive_State", 32, 8, minimum=0, maximum=255, choices=DRIVE_STATE,
             comment="ODrive AxisState values: 1 IDLE (not armed or faulted), "
                     "8 CLOSED_LOOP_CONTROL (applying commands)."),
         Sig("Drive_Kind", 40, 8, minimum=0, maximum=255, choices=DRIVE_KIND,
             comment="What the drive accepts: joint torque, armature current or voltage."),
         Sig("Command_Age", 48, 8, minimum=0, maximum=255, comment=_AGE_COMMENT)),
        "Drive status, sent when the fault bits or the command age change. Layout as ODrive "
        "Heartbeat (errors u32 in bytes 0-3, state u8 in byte 4) but bytes 0-3 hold the APAC "
        "fault bits (bits 3-31 reserved, sent 0, ignored), byte 5 the drive kind (ODrive: "
        "Procedure_Result) and byte 6 the command age (ODrive: Trajectory_Done). Byte 7 unused.",
    ),
    Msg(
        "Capabilities_A", 0x04, 8, "Drive",
        (Sig("Drive_Kind", 0, 8, minimum=0, maximum=255, choices=DRIVE_KIND,
             comment="torque: agent sends N m; current: A; voltage: V."),
         Sig("Has_Current_Servo", 8, 1, minimum=0, maximum=1,
             comment="1 if the drive closes a current loop (torque and current drives)."),
         Sig("Torque_Constant_Known", 9, 1, minimum=0, maximum=1,
             comment="1 if Torque_Constant is valid (known to the controller)."),
         Sig("Watchdog_Ms", 16, 16, unit="ms", minimum=1, maximum=65535,
             comment="Command watchdog: no valid command for this long latches Fault_Watchdog."),
         _f32("Torque_Constant", 32, "N m/A",
              "h = N * K_t at the joint; 0 and ignored when Torque_Constant_Known is 0.")),
        "Drive capabilities, part 1 of 2 (sent on request or at start-up). Deviation from "
        "ODrive: cmd 0x04 is RxSdo there; this drive has no SDO endpoints.",
    ),
    Msg(
        "Capabilities_B", 0x05, 8, "Drive",
        (_f32("Max_Command", 0, "", "Largest accepted |command| in the command unit (N m, A, V)."),
         _f32("Current_Bandwidth", 32, "Hz",
              "Current-loop bandwidth; 0 when unknown (voltage drives).")),
        "Drive capabilities, part 2 of 2. Deviation from ODrive: cmd 0x05 is TxSdo there.",
    ),
    Msg(
        "Set_Input_Current", 0x08, 8, "Agent",
        (_f32("Input_Current", 0, "A", "Armature current setpoint (current mode)."), _cycle(32)),
        "Current command of the agent in current mode. Not in ODrive: 0x08 is unassigned in "
        "firmware 0.6 (Set_Axis_Startup_Config in 0.5).",
    ),
    Msg(
        "Get_Encoder_Estimates", 0x09, 8, "Drive",
        (_f32("Pos_Estimate", 0, "rad", "Joint position q."),
         _f32("Vel_Estimate", 32, "rad/s", "Joint velocity q'.")),
        "Encoder estimates, as ODrive (same id and layout) but in rad and rad/s at the joint "
        "instead of motor turns and turns/s. Sent once per cycle after SYNC.",
    ),
    Msg(
        "Set_Input_Voltage", 0x0A, 8, "Agent",
        (_f32("Input_Voltage", 0, "V", "Armature voltage command (voltage mode)."), _cycle(32)),
        "Voltage command of the agent in voltage mode. Not in ODrive: 0x0A is unassigned in "
        "firmware 0.6 (Get_Encoder_Count in 0.5).",
    ),
    Msg(
        "Set_Input_Torque", 0x0E, 8, "Agent",
        (_f32("Input_Torque", 0, "N m", "Joint torque command (torque mode)."), _cycle(32)),
        "Torque command, as ODrive Set_Input_Torque (same id, float32 in bytes 0-3) but joint "
        "torque, and DLC 8 with the answered Cycle in bytes 4-7 (ODrive: DLC 4).",
    ),
    Msg(
        "State_FD", 0x10, 20, "Drive",
        (_f32("Pos_Estimate", 0, "rad", "Joint position q."),
         _f32("Vel_Estimate", 32, "rad/s", "Joint velocity q'."),
         _f32("Iq_Measured", 64, "A", "Measured armature current."),
         _cycle(96),
         *_fault_bits(128),
         Sig("Command_Age", 136, 8, minimum=0, maximum=255, comment=_AGE_COMMENT)),
        "CAN-FD only: the whole per-cycle state of one joint in one 20-byte frame (replaces "
        "Get_Encoder_Estimates + Get_Iq, and carries the cycle, fault bits and command age; "
        "bits 131-135 and 144-159 reserved). Not in ODrive: 0x10 is unassigned in firmware 0.6 "
        "(Start_Anticogging in 0.5).",
        fd=True,
    ),
    Msg(
        "Command_FD", 0x1E, 12, "Agent",
        (_f32("Input_Value", 0, "", "Command in the unit of Control_Mode (N m, A or V)."),
         _cycle(32),
         Sig("Control_Mode", 64, 8, minimum=0, maximum=255, choices=CONTROL_MODE,
             comment="Which command this is; must match the drive kind.")),
        "CAN-FD only: one command of any mode in one 12-byte frame (bytes 9-11 unused). "
        "Not in ODrive: 0x1E is unassigned in firmware 0.6.",
        fd=True,
    ),
    Msg(
        "Get_Iq", 0x14, 8, "Drive",
        (_f32("Iq_Setpoint", 0, "A", "Current setpoint of the drive's current loop (0 if none)."),
         _f32("Iq_Measured", 32, "A", "Measured armature current.")),
        "Measured current, as ODrive Get_Iq (same id and layout). Here Iq is the armature "
        "current of the DC-motor model, not a FOC q-axis current.",
    ),
    Msg(
        "Clear_Errors", 0x18, 1, "Agent",
        (Sig("Identify", 0, 1, minimum=0, maximum=1, comment="ODrive 0.6 field; ignored."),),
        "Clears latched faults and re-arms the watchdog, as ODrive Clear_Errors (firmware 0.6 "
        "layout, DLC 1).",
    ),
    # -- run control, added for bus/can/apac/port.py (the bus ports of the distributed run) --
    Msg(
        "Get_Capabilities", 0x06, 0, "Agent", (),
        "Capabilities request of the agent: the drive answers with Capabilities_A and "
        "Capabilities_B (DLC 0, no signals). Deviation from ODrive: 0x06 is Address there "
        "(firmware 0.6 discovery request/reply).",
    ),
    Msg(
        "Agent_Ready", 0x0B, 8, "Agent",
        (Sig("Control_Mode", 0, 8, minimum=0, maximum=255, choices=CONTROL_MODE,
             comment="The command mode the agent selected; its commands will be of this mode."),
         Sig("Agent_Pid", 32, 32, unit="", minimum=1, maximum=0xFFFFFFFF,
             comment="Process id of the agent (supervision and logs).")),
        "The agent is set up and waits for the start (repeated until Run_Control START). "
        "Like ODrive Set_Controller_Mode (same id: the host tells the drive its control mode; "
        "ODrive: Control_Mode u32 + Input_Mode u32), here Control_Mode u8 in byte 0 and the "
        "agent's pid u32 in bytes 4-7, bytes 1-3 unused.",
    ),
    Msg(
        "Run_Control", 0x07, 2, "Drive",
        (Sig("Run_Command", 0, 8, minimum=0, maximum=255, choices=RUN_COMMAND,
             comment="START: the first SYNC follows; STOP: the run is over, the agent exits."),
         Sig("Stop_Reason", 8, 8, minimum=0, maximum=255, choices=STOP_REASON,
             comment="Why the run stopped (NONE with START).")),
        "Start / stop of the run, sent by the lockstep clock master (the plant, on behalf of "
        "the drive of this node) to every node's agent: one frame per node, not a node-0 "
        "broadcast (node 0 carries SYNC only). Same id as ODrive Set_Axis_State (closed loop / "
        "idle) but from the clock master to the agent, with its own layout.",
    ),
)


def _dbc_choices(choices: dict[int, str]) -> str:
    return " ".join(f'{value} "{name}"' for value, name in sorted(choices.items()))


def _instances(msg: Msg, nodes: int) -> list[tuple[int, str, str, str]]:
    """(frame id, message name, sender, receivers) for every declared instance."""
    if msg.broadcast:
        receivers = ",".join(
            [f"Drive{n}" for n in range(1, nodes + 1)] + [f"Agent{n}" for n in range(1, nodes + 1)]
        )
        return [(msg.cmd_id, msg.name, msg.sender, receivers)]
    out = []
    for n in range(1, nodes + 1):
        sender = f"{msg.sender}{n}"
        receiver = f"Agent{n}" if msg.sender == "Drive" else f"Drive{n}"
        out.append(((n << 5) | msg.cmd_id, f"Node{n}_{msg.name}", sender, receiver))
    return out


def render(nodes: int = DEFAULT_NODES) -> str:
    """Return the DBC text for node ids ``1..nodes``.

    Parameters
    ----------
    nodes : int
        Highest node id declared (1..31).

    Returns
    -------
    str
        The DBC file content (LF line endings, deterministic).
    """
    if not 1 <= nodes <= MAX_NODE_ID:
        raise ValueError(f"nodes must be in 1..{MAX_NODE_ID}, got {nodes}")
    seen: set[int] = set()
    for msg in MESSAGES:
        if msg.cmd_id in seen or not 0 <= msg.cmd_id <= 0x1F:
            raise ValueError(f"bad or duplicate cmd id 0x{msg.cmd_id:02X} ({msg.name})")
        seen.add(msg.cmd_id)

    node_names = ["Clock"] + [f"Drive{n}" for n in range(1, nodes + 1)]
    node_names += [f"Agent{n}" for n in range(1, nodes + 1)]
    lines = [
        'VERSION "apac-can 1"',
        "",
        "NS_ :",
        *[f"\t{ns}" for ns in ("CM_", "BA_DEF_", "BA_", "VAL_", "BA_DEF_DEF_", "SIG_VALTYPE_")],
        "",
        "BS_:",
        "",
        "BU_: " + " ".join(node_names),
        "",
    ]
    comments: list[str] = [
        'CM_ "APAC drive protocol, modelled on ODrive CANSimple: 11-bit id = node_id << 5 | '
        "cmd_id, node_id = joint index + 1 (1..31), node 0 = broadcast, little-endian, "
        "float32 physical values in SI units at the joint. Every message is declared for "
        f"node ids 1..{nodes}. Generated by bus/can/apac/make_dbc.py, do not edit by hand.\";",
    ]
    for n in range(1, nodes + 1):
        comments.append(f'CM_ BU_ Drive{n} "Motor drive of joint {n - 1} (node id {n}).";')
        comments.append(f'CM_ BU_ Agent{n} "Joint agent (controller) of joint {n - 1}.";')
    comments.append('CM_ BU_ Clock "Lockstep clock master (the plant simulator): sends SYNC.";')
    attributes: list[str] = []
    valtypes: list[str] = []
    values: list[str] = []
    for msg in MESSAGES:
        for frame_id, name, sender, receivers in _instances(msg, nodes):
            lines.append(f"BO_ {frame_id} {name}: {msg.length} {sender}")
            for s in msg.signals:
                sign = "-" if s.kind == "float" else "+"
                lo = 0 if s.minimum is None else s.minimum
                hi = 0 if s.maximum is None else s.maximum
                lines.append(
                    f' SG_ {s.name} : {s.start}|{s.length}@1{sign} (1,0) [{lo}|{hi}] '
                    f'"{s.unit}" {receivers}'
                )
                if s.kind == "float":
                    valtypes.append(f"SIG_VALTYPE_ {frame_id} {s.name} : 1;")
                if s.choices:
                    values.append(f"VAL_ {frame_id} {s.name} {_dbc_choices(s.choices)} ;")
                if s.comment:
                    comments.append(f'CM_ SG_ {frame_id} {s.name} "{s.comment}";')
            lines.append("")
            comments.append(
                f'CM_ BO_ {frame_id} "cmd 0x{msg.cmd_id:02X}. {msg.comment}";'
            )
            if msg.fd:
                attributes.append(f'BA_ "VFrameFormat" BO_ {frame_id} 14;')
                attributes.append(f'BA_ "CANFD_BRS" BO_ {frame_id} 1;')
    frame_formats = ",".join(
        f'"{c}"' for c in ["StandardCAN", "ExtendedCAN", "reserved", "J1939PG"]
        + ["reserved"] * 10 + ["StandardCAN_FD", "ExtendedCAN_FD"]
    )
    lines += comments
    lines += [
        'BA_DEF_ "BusType" STRING ;',
        'BA_DEF_ "DBName" STRING ;',
        f'BA_DEF_ BO_ "VFrameFormat" ENUM {frame_formats};',
        'BA_DEF_ BO_ "CANFD_BRS" ENUM "0","1";',
        'BA_DEF_DEF_ "BusType" "";',
        'BA_DEF_DEF_ "DBName" "";',
        'BA_DEF_DEF_ "VFrameFormat" "StandardCAN";',
        'BA_DEF_DEF_ "CANFD_BRS" "1";',
        'BA_ "BusType" "CAN FD";',
        'BA_ "DBName" "apac_can";',
        *attributes,
        *values,
        *valtypes,
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point: write (or ``--check``) the DBC file."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", type=int, default=DEFAULT_NODES, help="highest node id")
    parser.add_argument("--output", type=Path, default=DBC_PATH)
    parser.add_argument("--check", action="store_true", help="fail if the file is stale")
    args = parser.parse_args(argv)
    text = render(args.nodes)
    if args.check:
        current = args.output.read_text(encoding="utf-8") if args.output.exists() else ""
        if current != text:
            print(f"{args.output} is stale: run python bus/can/apac/make_dbc.py", file=sys.stderr)
            return 1
        return 0
    args.output.write_text(text, encoding="utf-8", newline="\n")
    print(f"wrote {args.output} (node ids 1..{args.nodes})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
