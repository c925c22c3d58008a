"""Generate the DBC contract ``drivers/hubo.dbc`` from ``drivers/protocol.py``.

One DBC message per (frame kind, device) of the default node map, so the file can
be loaded as-is by cantools / SavvyCAN / can-monitor. The committed file is checked
to be up to date by ``tests/test_can_dbc.py``; regenerate with::

    python -m drivers.dbc            # writes drivers/hubo.dbc
    python -m drivers.dbc --check    # exit 1 if the file is out of date
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Node, Signal
from cantools.database.can.attribute import Attribute
from cantools.database.can.attribute_definition import AttributeDefinition
from cantools.database.can.formats.dbc_specifics import DbcSpecifics
from cantools.database.conversion import BaseConversion

from . import protocol as p

DBC_PATH = Path(__file__).with_name("hubo.dbc")


def _signal(f: p.FieldSpec, receiver: str) -> Signal:
    conversion = BaseConversion.factory(
        scale=int(f.scale) if float(f.scale).is_integer() else f.scale, offset=0,
        choices={raw: name for raw, name in f.choices} or None, is_float=False)
    return Signal(name=f.name, start=f.start, length=f.length, byte_order="little_endian",
                  is_signed=f.signed, conversion=conversion,
                  minimum=f.minimum, maximum=f.maximum, unit=f.unit or None,
                  comment=f.comment or None, receivers=[receiver])


def _message(spec: p.FrameSpec, node: int, suffix: str, sender: str,
             receiver: str) -> Message:
    name = spec.kind.upper() + (f"_{suffix}" if suffix else "")
    fd = {"is_fd": True} if spec.slots else {}      # the grouped layout's CAN FD frames
    return Message(frame_id=p.frame_id(spec.func, node), name=name, length=spec.dlc,
                   signals=[_signal(f, receiver) for f in spec.fields], comment=spec.comment,
                   senders=[sender], strict=True, **fd)


def grouped_messages() -> tuple[list[Node], list[Message]]:
    """The grouped layout's messages: BOARD_CMD / BOARD_FB per board (a DBC node of
    its own), FT_WRENCH per F/T sensor, IMU_ALL per IMU."""
    nodes, messages = [], []
    for board, node in p.BOARD_NODES.items():
        name = f"BOARD_{board.upper()}"
        nodes.append(Node(name, comment=f"node id {node}: motor board of "
                                         f"{', '.join(p.BOARD_SLOTS[board])}"))
        messages += [_message(p.BOARD_CMD, node, board.upper(), "HOST", name),
                     _message(p.BOARD_FB, node, board.upper(), name, "HOST")]
    for side, node in p.FT_NODES.items():
        messages.append(_message(p.FT_WRENCH, node, side.upper(), f"FT_{side.upper()}", "HOST"))
    for imu, node in p.IMU_NODES.items():
        messages.append(_message(p.IMU_ALL, node, imu.upper(), f"IMU_{imu.upper()}", "HOST"))
    return nodes, messages


def device_nodes() -> list[tuple[str, str, int, tuple[p.FrameSpec, ...]]]:
    """(dbc node name, message suffix, node id, frames) for every default device."""
    out = []
    for joint, node in p.MOTOR_NODES.items():
        out.append((f"MOTOR_{joint.upper()}", joint.upper(), node, p.MOTOR_FRAMES))
    for side, node in p.FT_NODES.items():
        out.append((f"FT_{side.upper()}", side.upper(), node, p.FT_FRAMES))
    for name, node in p.IMU_NODES.items():
        out.append((f"IMU_{name.upper()}", name.upper(), node, p.IMU_FRAMES))
    return out


def build_database() -> Database:
    """The cantools database of the whole protocol with the default node map."""
    messages = [_message(p.SYNC, p.SYNC_ID & p.NODE_MASK, "", "HOST", "Vector__XXX"),
                _message(p.ESTOP, p.ESTOP_ID & p.NODE_MASK, "", "HOST", "Vector__XXX")]
    nodes = [Node("HOST", comment="controller (hil)")]
    for dbc_node, suffix, node, frames in device_nodes():
        nodes.append(Node(dbc_node, comment=f"node id {node}"))
        for spec in frames:
            sender, receiver = ("HOST", dbc_node) if spec.sender == "host" \
                else (dbc_node, "HOST")
            messages.append(_message(spec, node, suffix, sender, receiver))
    g_nodes, g_messages = grouped_messages()
    nodes += g_nodes
    messages += g_messages
    messages.sort(key=lambda m: m.frame_id)
    return Database(messages=messages, nodes=nodes, version="hubo-can-1", strict=True,
                    dbc_specifics=_fd_specifics())


def _fd_specifics() -> DbcSpecifics:
    """``BusType "CAN FD"``: cantools then writes (and reads back) ``VFrameFormat`` =
    StandardCAN_FD on the grouped layout's messages; the others stay StandardCAN."""
    bus_type = AttributeDefinition("BusType", default_value="CAN", kind=None,
                                   type_name="STRING")
    return DbcSpecifics(attributes={"BusType": Attribute("CAN FD", bus_type)},
                        attribute_definitions={"BusType": bus_type})


def render() -> str:
    """The DBC text (deterministic, LF line endings)."""
    return build_database().as_dbc_string().replace("\r\n", "\n")


def frame_tables() -> str:
    """Markdown field tables of every frame (the end of ``drivers/PROTOCOL.md``;
    a test checks the document still contains exactly this text)."""
    from fractions import Fraction
    out = []
    for f in p.FRAMES:
        idtxt = {"estop": "0x000", "sync": "0x001"}.get(
            f.kind, f"0x{p.frame_id(f.func, 0):03X} + node")
        dest = "devices" if f.sender == "host" else "host"
        out += [f"### `{f.kind}` — id {idtxt}, dlc {f.dlc}, {f.sender} → {dest}", "",
                f"{f.comment}.", "",
                "| field | bits | type | resolution | range | unit | note |",
                "|---|---|---|---|---|---|---|"]
        for x in f.fields:
            typ = ("s" if x.signed else "u") + str(x.length)
            if x.scale == 1.0:
                res, rng = "1", f"{x.raw_min}..{x.raw_max}"
            else:
                res, rng = f"{Fraction(x.scale)}", f"{x.minimum:g} .. {x.maximum:g}"
            note = x.comment + ("; " + ", ".join(f"{a}={b}" for a, b in x.choices)
                                if x.choices else "")
            out.append(f"| {x.name} | {x.start}..{x.start + x.length - 1} | {typ} | {res} "
                       f"| {rng} | {x.unit} | {note} |")
        out.append("")
    for f in p.GROUPED_FRAMES:
        nodes = p.BOARD_NODES.values() if f.kind == "board_cmd" else p.GROUPED_FB_NODES[f.kind]
        ids = ", ".join(f"0x{p.frame_id(f.func, n):03X}" for n in nodes)
        dest = "devices" if f.sender == "host" else "host"
        out += [f"### `{f.kind}` — ids {ids}, CAN FD dlc {f.dlc}, {f.sender} → {dest}", "",
                f"{f.comment}. Slot i's fields are named `<field>_i` in the DBC.", "",
                "| slot | bits | payload |", "|---|---|---|"]
        at = 0
        for i, s in enumerate(f.slots):
            out.append(f"| {i} | {at}..{at + 8 * s.dlc - 1} | `{s.kind}` |")
            at += 8 * s.dlc
        out.append("")
    return "\n".join(out) + "\n"


def load() -> cantools.database.can.Database:
    """Load the committed DBC file."""
    return cantools.database.load_file(str(DBC_PATH), database_format="dbc")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m drivers.dbc", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail if hubo.dbc is out of date")
    ap.add_argument("--out", type=Path, default=DBC_PATH)
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        current = args.out.read_bytes().decode() if args.out.exists() else ""
        if current != text:
            print(f"{args.out} is out of date: run python -m drivers.dbc", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date")
        return 0
    args.out.write_bytes(text.encode())
    print(f"wrote {args.out} ({len(build_database().messages)} messages)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
