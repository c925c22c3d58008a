"""Typed, validated CAN bus configuration, loaded from TOML (``tomllib``).

Example (``config/buses.toml``)::

    [protocol]
    watchdog_ms = 20.0          # device: no valid command this long => DAMPING, latched
    status_rate_hz = 10.0       # device: heartbeat rate per motor

    [host]
    rx_deadline_ms = 1.0        # per tick: wait at most this long for feedback

    [[bus]]
    name = "leg_l_upper"
    interface = "udp_multicast" # socketcan | virtual | udp_multicast
    channel = "239.74.163.1"
    port = 43101
    hop_limit = 0
    bitrate = 1_000_000
    motors = ["l_hip_yaw", "l_hip_roll", "l_hip_pitch"]

A ``socketcan`` bus may also carry the link settings ``deploy/can-up.sh`` applies with
``ip link`` (``hil buses --ip-commands``): ``sample_point``, ``data_sample_point`` (FD),
``restart_ms``, ``txqueuelen``; unset, the kernel's setting is left alone.

Node ids are not configured: they are the protocol's fixed node map (the DBC).
Every error is a ``ConfigError`` (``robot.config``'s, the one class of every config
file) naming the file, the field, the value and its limit; the limits and units of
every number are in ``LIMITS``.
"""
from __future__ import annotations

import dataclasses
import ipaddress
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# robot.config is standard library only (checked by tests/test_config_limits.py): one
# ConfigError class and one loader for every config file of the project
from robot.config import ConfigError, build, read_toml
from robot.types import JOINT_NAMES

from . import protocol as p

INTERFACES = ("socketcan", "virtual", "udp_multicast")
LAYOUTS = ("per_joint", "grouped")


@dataclass(frozen=True)
class ProtocolSpec:
    """Device-side parameters (flashed into the real drivers, used by the emulator)."""

    watchdog_ms: float = 20.0       # 1..1000
    status_rate_hz: float = 10.0    # 0.1..100, heartbeat per motor
    layout: str = "per_joint"       # LAYOUTS: one frame per device and part, or the
    #                                 grouped CAN FD frames (drivers/PROTOCOL.md)

    @property
    def grouped(self) -> bool:
        return self.layout == "grouped"


@dataclass(frozen=True)
class HostSpec:
    """Host-side parameters of ``RobotBus``."""

    rx_deadline_ms: float = 1.0     # 0.05..1000, per tick feedback deadline
    tx_timeout_ms: float = 0.0      # 0..100, send timeout (0 = non-blocking)
    mode_retry_ticks: int = 25      # 1..100000, resend a mode request this often
    max_frames_per_tick: int = 512  # 16..100000, bound of the drain loop per bus
    rx_spin_ms: float = 0.0         # 0..1000, busy-poll the drain this long after SYNC
    #                                 before blocking in select (0 = select only)


@dataclass(frozen=True)
class DeviceSpec:
    kind: str      # "motor" | "ft" | "imu"
    name: str      # joint name, "left"/"right", "pelvis"
    node: int
    bus: str

    @property
    def label(self) -> str:
        """Unique device name: the joint, ``ft_left``, ``imu`` (as in fault injection)."""
        return self.name if self.kind == "motor" else \
            f"ft_{self.name}" if self.kind == "ft" else "imu"


@dataclass(frozen=True)
class BusSpec:
    name: str
    interface: str
    channel: str
    bitrate: int = 1_000_000
    port: int | None = None          # udp_multicast only
    hop_limit: int = 0               # udp_multicast only; must be 0
    fd: bool = False
    data_bitrate: int | None = None  # CAN FD data phase
    receive_own_messages: bool = False  # virtual only: emulate udp echo in tests
    # SocketCAN link settings, applied by deploy/can-up.sh (`hil buses --ip-commands`);
    # None = leave the kernel's setting alone
    sample_point: float | None = None       # nominal bit's sample point (ip: sample-point)
    data_sample_point: float | None = None  # FD data phase's (ip: dsample-point)
    restart_ms: int | None = None           # bus-off auto restart (ip: restart-ms)
    txqueuelen: int | None = None           # netdev TX queue, frames
    motors: tuple[str, ...] = ()
    ft: tuple[str, ...] = ()
    imu: tuple[str, ...] = ()

    @property
    def devices(self) -> tuple[DeviceSpec, ...]:
        out = [DeviceSpec("motor", j, p.MOTOR_NODES[j], self.name) for j in self.motors]
        out += [DeviceSpec("ft", s, p.FT_NODES[s], self.name) for s in self.ft]
        out += [DeviceSpec("imu", s, p.IMU_NODES[s], self.name) for s in self.imu]
        return tuple(out)


@dataclass(frozen=True)
class BusConfig:
    buses: tuple[BusSpec, ...]
    protocol: ProtocolSpec = field(default_factory=ProtocolSpec)
    host: HostSpec = field(default_factory=HostSpec)
    complete: bool = True     # every joint, both F/T and the IMU present
    source: str = "<dict>"

    @property
    def devices(self) -> tuple[DeviceSpec, ...]:
        return tuple(d for b in self.buses for d in b.devices)

    def bus(self, name: str) -> BusSpec:
        for b in self.buses:
            if b.name == name:
                return b
        raise KeyError(name)

    def with_ports(self, base: int) -> "BusConfig":
        """A copy whose udp_multicast buses use ports base, base+1, ... (unique per
        test / per run: same port = cross-talk)."""
        buses = []
        i = 0
        for b in self.buses:
            if b.interface == "udp_multicast":
                b = dataclasses.replace(b, port=base + i)
                i += 1
            buses.append(b)
        return _validated(dataclasses.replace(self, buses=tuple(buses)))

    def as_virtual(self, prefix: str, receive_own_messages: bool = False) -> "BusConfig":
        """A copy on python-can ``virtual`` with channels ``{prefix}-{bus name}``
        (one process only; use a unique prefix per test)."""
        buses = tuple(dataclasses.replace(b, interface="virtual", channel=f"{prefix}-{b.name}",
                                          port=None, receive_own_messages=receive_own_messages,
                                          **dict.fromkeys(SOCKETCAN_LINK))   # kernel's only
                      for b in self.buses)
        return _validated(dataclasses.replace(self, buses=buses))


# ------------------------------------------------------------------ parsing
# Every number of a bus config file: (lo, hi, unit). [[bus]] tables share the
# ``bus.`` entries.
LIMITS: dict[str, tuple] = {
    "protocol.watchdog_ms": (1.0, 1000.0, "ms"),
    "protocol.status_rate_hz": (0.1, 100.0, "Hz"),
    "host.rx_deadline_ms": (0.05, 1000.0, "ms"),
    "host.tx_timeout_ms": (0.0, 100.0, "ms"),
    "host.mode_retry_ticks": (1, 100000, "ticks"),
    "host.max_frames_per_tick": (16, 100000, "frames"),
    "host.rx_spin_ms": (0.0, 1000.0, "ms"),
    "bus.bitrate": (10_000, 1_000_000, "bit/s"),
    "bus.data_bitrate": (10_000, 8_000_000, "bit/s"),
    "bus.port": (1024, 65535, "(UDP port)"),
    "bus.hop_limit": (0, 0, "hops (no CAN-over-UDP frame may leave the machine)"),
    "bus.sample_point": (0.5, 0.95, "fraction of the nominal bit time"),
    "bus.data_sample_point": (0.5, 0.95, "fraction of the data bit time"),
    "bus.restart_ms": (0, 60000, "ms (0 = stay bus-off until restarted by hand)"),
    "bus.txqueuelen": (10, 100000, "frames"),
}
CHOICES = {"bus.interface": INTERFACES, "protocol.layout": LAYOUTS}
SOCKETCAN_LINK = ("sample_point", "data_sample_point", "restart_ms", "txqueuelen")


def load_bus_config(path: str | Path) -> BusConfig:
    """Load and validate a bus configuration TOML file."""
    return parse_bus_config(read_toml(path), source=str(path))


def parse_bus_config(data: dict[str, Any], source: str = "<dict>") -> BusConfig:
    """Build a validated ``BusConfig`` from a parsed TOML document."""
    extra = sorted(set(data) - {"protocol", "host", "bus", "complete"})
    if extra:
        raise ConfigError(f"{source}: {extra[0]}: unknown field "
                          "(allowed: bus, complete, host, protocol)")
    proto = build(ProtocolSpec, data.get("protocol", {}), LIMITS, source, "protocol.",
                  choices=CHOICES, defaults=True)
    host = build(HostSpec, data.get("host", {}), LIMITS, source, "host.", defaults=True)
    raw_buses = data.get("bus")
    if not isinstance(raw_buses, list) or not raw_buses:
        raise ConfigError(f"{source}: [[bus]]: at least one bus is required")
    buses = tuple(_bus(b, source, i) for i, b in enumerate(raw_buses))
    complete = data.get("complete", True)
    if not isinstance(complete, bool):
        raise ConfigError(f"{source}: complete = {complete!r}: must be true or false")
    return _validated(BusConfig(buses, proto, host, complete, source))


def _bus(d: Any, source: str, i: int) -> BusSpec:
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: bus[{i}] must be a table")
    name = d.get("name")
    where = f"bus[{name}]" if isinstance(name, str) and name else f"bus[{i}]"
    for key in ("name", "interface", "channel"):
        if key in d and (not isinstance(d[key], str) or not d[key]):
            raise ConfigError(f"{source}: {where}.{key} = {d[key]!r}: must be a non-empty string")
    return build(BusSpec, d, LIMITS, source, where + ".", key="bus.", choices=CHOICES,
                 defaults=True)


def _validated(cfg: BusConfig) -> BusConfig:
    src = cfg.source
    names: set[str] = set()
    channels: set[tuple[str, str, int | None]] = set()
    udp_ports: dict[int, str] = {}
    for b in cfg.buses:
        w = f"bus[{b.name}]"
        if b.name in names:
            raise ConfigError(f"{src}: {w}.name: duplicate bus name {b.name!r}")
        names.add(b.name)
        if b.interface not in INTERFACES:
            raise ConfigError(f"{src}: {w}.interface = {b.interface!r}: must be one of "
                              f"{', '.join(INTERFACES)}")
        key = (b.interface, b.channel, b.port)
        if key in channels:
            raise ConfigError(f"{src}: {w}.channel = {b.channel!r}: used by two buses")
        channels.add(key)
        if b.interface == "udp_multicast":
            try:
                addr = ipaddress.ip_address(b.channel)
            except ValueError:
                addr = None
            if addr is None or not addr.is_multicast:
                raise ConfigError(f"{src}: {w}.channel = {b.channel!r}: must be a multicast "
                                  "group address (224.0.0.0/4 or ff00::/8)")
            if b.port is None:
                raise ConfigError(f"{src}: {w}.port: required for udp_multicast "
                                  "(1024..65535, unique per bus)")
            if b.port in udp_ports:
                raise ConfigError(f"{src}: {w}.port = {b.port}: already used by bus "
                                  f"{udp_ports[b.port]!r} (same port = cross-talk)")
            udp_ports[b.port] = b.name
        else:
            if b.port is not None:
                raise ConfigError(f"{src}: {w}.port: only for udp_multicast")
            if b.interface == "socketcan" and not re.fullmatch(r"[A-Za-z][\w.-]{0,14}",
                                                               b.channel):
                raise ConfigError(f"{src}: {w}.channel = {b.channel!r}: must be a network "
                                  "interface name like can0 or vcan0")
        for f in SOCKETCAN_LINK:
            if getattr(b, f) is not None and b.interface != "socketcan":
                raise ConfigError(f"{src}: {w}.{f}: only for socketcan buses (a link "
                                  "setting of the kernel's CAN interface)")
        if b.data_sample_point is not None and not b.fd:
            raise ConfigError(f"{src}: {w}.data_sample_point: only with fd = true")
        if b.receive_own_messages and b.interface != "virtual":
            raise ConfigError(f"{src}: {w}.receive_own_messages: only for virtual buses")
        if b.fd:
            if b.data_bitrate is None or b.data_bitrate < b.bitrate:
                raise ConfigError(f"{src}: {w}.data_bitrate = {b.data_bitrate}: required with "
                                  f"fd = true, must be >= bitrate ({b.bitrate}) and <= 8000000")
        elif b.data_bitrate is not None:
            raise ConfigError(f"{src}: {w}.data_bitrate: only with fd = true")
        for j in b.motors:
            if j not in p.MOTOR_NODES:
                raise ConfigError(f"{src}: {w}.motors: unknown joint {j!r} "
                                  f"(one of {', '.join(JOINT_NAMES)})")
        for s in b.ft:
            if s not in p.FT_NODES:
                raise ConfigError(f"{src}: {w}.ft: unknown F/T sensor {s!r} "
                                  f"(one of {', '.join(p.FT_NODES)})")
        for s in b.imu:
            if s not in p.IMU_NODES:
                raise ConfigError(f"{src}: {w}.imu: unknown IMU {s!r} "
                                  f"(one of {', '.join(p.IMU_NODES)})")
    if cfg.protocol.layout not in LAYOUTS:
        raise ConfigError(f"{src}: protocol.layout = {cfg.protocol.layout!r}: must be one "
                          f"of {' | '.join(LAYOUTS)}")
    if cfg.protocol.grouped:
        _check_grouped(cfg)
    seen: dict[str, str] = {}
    for d in cfg.devices:
        if d.label in seen:
            raise ConfigError(f"{src}: bus[{d.bus}]: device {d.label!r} is already on bus "
                              f"{seen[d.label]!r} (each device on exactly one bus)")
        seen[d.label] = d.bus
    if cfg.complete:
        missing = [j for j in JOINT_NAMES if j not in seen]
        missing += [f"ft_{s}" for s in p.FT_NODES if f"ft_{s}" not in seen]
        missing += ["imu"] if "imu" not in seen else []
        if missing:
            raise ConfigError(f"{src}: devices missing from every bus: {', '.join(missing)} "
                              "(set complete = false for a partial bench setup)")
    return cfg


def _check_grouped(cfg: BusConfig) -> None:
    """The grouped layout's frames are CAN FD (16 / 24 bytes), and a board's one frame
    carries its 3 motors, so they share a bus."""
    src = cfg.source
    for b in cfg.buses:
        if (b.motors or b.ft or b.imu) and not b.fd:
            raise ConfigError(f"{src}: bus[{b.name}].fd = false: protocol.layout = "
                              "\"grouped\" needs fd = true on every bus with a device "
                              "(its frames are 16 and 24 bytes; classical CAN carries 8)")
    bus_of = {j: b.name for b in cfg.buses for j in b.motors}
    for board, joints in p.BOARD_SLOTS.items():
        buses = {bus_of.get(j) for j in joints}
        if buses == {None}:
            continue
        if len(buses) != 1:
            where = ", ".join(f"{j} on {bus_of[j]!r}" if j in bus_of else f"{j} on no bus"
                              for j in joints)
            raise ConfigError(f"{src}: motors: board {board!r} spans buses ({where}): "
                              "protocol.layout = \"grouped\" needs a board's 3 motors "
                              "on one bus")
