"""``hil buses``: what each CAN bus of a bus config is, how to record it, how to bring it up.

    hil buses [--config FILE] [--json] [--ip-commands] [--vcan]

Without options: per bus its interface, channel (and UDP port), bitrate / FD and link
settings, its devices with their node ids, and the exact command that records its
traffic (``candump -L`` / python-can's ``can_logger``; decode the ``.blf`` / ``.asc``
with ``cantools decode drivers/hubo.dbc``). ``--json``: the same as one JSON object on
the last line.

``--ip-commands``: the ``ip link`` commands that bring the config's SocketCAN
interfaces up with its settings, one per line, idempotent (down, type, up) - the list
``deploy/can-up.sh`` runs. A ``vcanN`` channel gets the vcan creation commands instead
(a virtual interface has no bit timing). ``--vcan``: the commands creating
``vcan0..N-1`` for the config's N buses (a development machine with the same layout).
Exit 2 on a bad option or config, and for ``--ip-commands`` on a config without a
SocketCAN bus.
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from drivers.bus_config import BusConfig, BusSpec, load_bus_config
from robot.config import ConfigError

PROG = "hil buses"
# as every hil tool: this checkout's development configuration (the one `make demo`
# runs); on the robot PC the configs are named (the units and deploy/can-up.sh do)
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "buses.toml"
_VCAN = re.compile(r"vcan\d+")


# ------------------------------------------------------------------ commands
def record_commands(b: BusSpec) -> list[str]:
    """Shell commands that record bus ``b``'s traffic to a file named after it."""
    if b.interface == "socketcan":
        fd = f" --fd --data-bitrate {b.data_bitrate}" if b.fd else ""
        return [f"candump -L {b.channel} > {b.name}.log",
                f"can_logger -i socketcan -c {b.channel}{fd} -f {b.name}.blf"]
    if b.interface == "udp_multicast":
        # python-can's udp_multicast bus takes the port and hop limit as bus kwargs
        return [f"can_logger -i udp_multicast -c {b.channel} --bus-kwargs port={b.port} "
                f"hop_limit={b.hop_limit} -f {b.name}.blf"]
    return [f"# {b.interface} bus {b.channel!r}: in-process only, record it from the "
            "process that opens it"]


def vcan_commands(channel: str) -> list[str]:
    """Idempotent commands creating and raising the virtual CAN interface ``channel``."""
    return [f"ip link show dev {channel} >/dev/null 2>&1 || ip link add dev {channel} type vcan",
            f"ip link set dev {channel} up"]


def link_commands(b: BusSpec) -> list[str]:
    """Idempotent ``ip link`` commands applying ``b``'s settings (down, type, up)."""
    if _VCAN.fullmatch(b.channel):
        return vcan_commands(b.channel)
    timing = f"bitrate {b.bitrate}"
    if b.sample_point is not None:
        timing += f" sample-point {b.sample_point:g}"
    if b.fd:
        timing += f" dbitrate {b.data_bitrate}"
        if b.data_sample_point is not None:
            timing += f" dsample-point {b.data_sample_point:g}"
        timing += " fd on"
    else:
        timing += " fd off"
    if b.restart_ms is not None:
        timing += f" restart-ms {b.restart_ms}"
    out = [f"ip link set dev {b.channel} down",
           f"ip link set dev {b.channel} type can {timing}"]
    if b.txqueuelen is not None:
        out.append(f"ip link set dev {b.channel} txqueuelen {b.txqueuelen}")
    out.append(f"ip link set dev {b.channel} up")
    return out


def ip_commands(cfg: BusConfig) -> list[str]:
    """Every SocketCAN bus's link commands; ConfigError if the config has none."""
    socketcan = [b for b in cfg.buses if b.interface == "socketcan"]
    if not socketcan:
        kinds = ", ".join(sorted({b.interface for b in cfg.buses}))
        raise ConfigError(f"{cfg.source}: no socketcan bus (interfaces: {kinds}); nothing to "
                          "bring up (use --vcan for virtual CAN interfaces of the same layout, "
                          "or a SocketCAN config such as config/buses_robot.toml)")
    return [c for b in socketcan for c in link_commands(b)]


def vcan_layout_commands(cfg: BusConfig) -> list[str]:
    """Commands creating ``vcan0..N-1`` for the config's N buses."""
    return [c for k in range(len(cfg.buses)) for c in vcan_commands(f"vcan{k}")]


# ------------------------------------------------------------------ report
def bus_record(b: BusSpec) -> dict:
    """One bus as the JSON object of ``--json``."""
    return {"name": b.name, "interface": b.interface, "channel": b.channel, "port": b.port,
            "bitrate": b.bitrate, "fd": b.fd, "data_bitrate": b.data_bitrate,
            "sample_point": b.sample_point, "data_sample_point": b.data_sample_point,
            "restart_ms": b.restart_ms, "txqueuelen": b.txqueuelen,
            "devices": [{"name": d.label, "kind": d.kind, "node": d.node} for d in b.devices],
            "record": record_commands(b)}


def report(cfg: BusConfig) -> dict:
    return {"config": cfg.source, "buses": [bus_record(b) for b in cfg.buses]}


def _settings(b: BusSpec) -> str:
    s = f"{b.bitrate} bit/s"
    if b.fd:
        s += f", FD data {b.data_bitrate} bit/s"
    names = {"sample_point": "sample-point", "data_sample_point": "dsample-point",
             "restart_ms": "restart-ms", "txqueuelen": "txqueuelen"}
    for field, name in names.items():
        v = getattr(b, field)
        if v is not None:
            s += f", {name} {v:g}"
    return s


def format_report(cfg: BusConfig) -> str:
    lines = [f"{cfg.source}: {len(cfg.buses)} buses, {len(cfg.devices)} devices"]
    for b in cfg.buses:
        where = f"{b.channel}:{b.port}" if b.port is not None else b.channel
        lines.append(f"{b.name}: {b.interface} {where}, {_settings(b)}")
        devs = ", ".join(f"{d.label} (node {d.node:#04x})" for d in b.devices)
        lines.append(f"  devices: {devs or '(none)'}")
        for i, c in enumerate(record_commands(b)):
            lines.append(("  record:  " if i == 0 else "           ") + c)
    lines.append("decode a recording: cantools decode drivers/hubo.dbc < BUS.log "
                 "(a .blf: can_logconvert BUS.blf BUS.log first)")
    return "\n".join(lines)


# ------------------------------------------------------------------ CLI
def main(argv: list[str] | None = None) -> int:
    from robot.options import ArgParser, path_arg
    ap = ArgParser(prog=PROG, description="CAN buses of a bus config: devices, recording, "
                                          "bring-up commands")
    ap.add_argument("--config", type=path_arg("file"), default=DEFAULT_CONFIG,
                    help="bus config TOML (default config/buses.toml; the robot PC's: "
                         "config/buses_robot.toml)")
    out = ap.add_mutually_exclusive_group()
    out.add_argument("--json", action="store_true", help="last line: one JSON object")
    out.add_argument("--ip-commands", action="store_true",
                     help="print the ip link commands bringing the SocketCAN interfaces up")
    out.add_argument("--vcan", action="store_true",
                     help="print the commands creating vcan0..N-1 for the config's N buses")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:            # bad option: argparse printed which and why
        return int(e.code or 0)
    try:
        cfg = load_bus_config(args.config)
        if args.ip_commands:
            print("\n".join(ip_commands(cfg)))
        elif args.vcan:
            print("\n".join(vcan_layout_commands(cfg)))
        else:
            print(format_report(cfg))
            if args.json:
                print(json.dumps(report(cfg), separators=(",", ":")))
    except ConfigError as exc:
        print(f"{PROG}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
