"""Generate ``bus/can/odrive/odrive_cansimple.dbc``: the ODrive CANSimple profile of the
emulated axes.

Written from the protocol facts in :data:`bus.can.odrive.codec.MESSAGES` (not from the
vendor's file). Every message is declared per axis ``0..axes-1`` as ``Axis<n>_<Message>``
(ids ``n << 5 | cmd``), float signals as IEEE float32. ``python -m bus.can.odrive.make_dbc``
rewrites the committed file; ``--check`` exits 1 when it is stale. A test encodes every
message of the profile with this DBC and with the DBC that ``odrive-can`` ships and requires
equal bytes.
"""

from __future__ import annotations

import argparse
import sys
from collections import OrderedDict
from pathlib import Path
from typing import cast

import cantools
from cantools.database.can import Message, Node, Signal
from cantools.database.conversion import BaseConversion

from . import codec as od

DBC_PATH = Path(__file__).with_name("odrive_cansimple.dbc")
DEFAULT_AXES = 8


def _signal(s: od.Signal, receiver: str) -> Signal:
    conv = BaseConversion.factory(scale=1, offset=0, choices=OrderedDict(s.choices) if s.choices
                                  else None, is_float=s.kind == "f")
    return Signal(s.name, start=s.start, length=s.length, byte_order="little_endian",
                  is_signed=False, conversion=conv, unit=s.unit or None, receivers=[receiver])


def database(axes: int = DEFAULT_AXES) -> cantools.database.can.Database:
    """The profile as a cantools database for axes ``0..axes-1``."""
    messages = []
    for n in range(axes):
        axis = f"ODrive_Axis{n}"
        for m in od.MESSAGES:
            sender, receiver = (axis, "Master") if m.sender == "ODrive" else ("Master", axis)
            messages.append(Message(
                frame_id=od.arbitration_id(n, m.cmd_id), name=f"Axis{n}_{m.name}",
                length=m.length, signals=[_signal(s, receiver) for s in m.signals],
                senders=[sender], is_extended_frame=False))
    nodes = [Node("Master")] + [Node(f"ODrive_Axis{n}") for n in range(axes)]
    return cantools.database.can.Database(messages=messages, nodes=nodes)


def dbc_text(axes: int = DEFAULT_AXES) -> str:
    """The DBC file's text."""
    return database(axes).as_dbc_string().replace("\r\n", "\n")


def load() -> cantools.database.can.Database:
    """The committed DBC."""
    return cast(cantools.database.can.Database, cantools.database.load_file(str(DBC_PATH)))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--axes", type=int, default=DEFAULT_AXES)
    ap.add_argument("--check", action="store_true", help="exit 1 if the file is stale")
    args = ap.parse_args(argv)
    text = dbc_text(args.axes)
    if args.check:
        if not DBC_PATH.is_file() or DBC_PATH.read_text() != text:
            print(f"{DBC_PATH} is stale: python -m bus.can.odrive.make_dbc", file=sys.stderr)
            return 1
        return 0
    DBC_PATH.write_text(text)
    print(f"wrote {DBC_PATH}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
