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

Node ids are not configured: they are the protocol's fixed node map (the DBC).
Every error is a ``ConfigError`` naming the file, the field and its limit.
"""
from __future__ import annotations

import dataclasses
import ipaddress
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.control.types import JOINT_NAMES

from . import protocol as p

INTERFACES = ("socketcan", "virtual", "udp_multicast")


class ConfigError(ValueError):
    """Invalid configuration; the message names the field and its limit."""


@dataclass(frozen=True)
class ProtocolSpec:
    """Device-side parameters (flashed into the real drivers, used by the emulator)."""

    watchdog_ms: float = 20.0       # 1..1000
    status_rate_hz: float = 10.0    # 0.1..100, heartbeat per motor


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
                                          port=None, receive_own_messages=receive_own_messages)
                      for b in self.buses)
        return _validated(dataclasses.replace(self, buses=buses))


# ------------------------------------------------------------------ parsing
def read_toml(path: str | Path) -> dict:
    """A TOML file as a dict; ConfigError naming the file if missing or invalid."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from None


def load_bus_config(path: str | Path) -> BusConfig:
    """Load and validate a bus configuration TOML file."""
    return parse_bus_config(read_toml(path), source=str(path))


def parse_bus_config(data: dict[str, Any], source: str = "<dict>") -> BusConfig:
    """Build a validated ``BusConfig`` from a parsed TOML document."""
    _no_unknown(data, {"protocol", "host", "bus", "complete"}, source, "")
    proto = _section(data.get("protocol", {}), ProtocolSpec, source, "protocol")
    host = _section(data.get("host", {}), HostSpec, source, "host")
    raw_buses = data.get("bus")
    if not isinstance(raw_buses, list) or not raw_buses:
        raise ConfigError(f"{source}: [[bus]]: at least one bus is required")
    buses = tuple(_bus(b, source, f"bus[{i}]") for i, b in enumerate(raw_buses))
    complete = data.get("complete", True)
    if not isinstance(complete, bool):
        raise ConfigError(f"{source}: complete = {complete!r}: must be true or false")
    return _validated(BusConfig(buses, proto, host, complete, source))


_LIMITS: dict[str, tuple[float, float]] = {
    "watchdog_ms": (1.0, 1000.0), "status_rate_hz": (0.1, 100.0),
    "rx_deadline_ms": (0.05, 1000.0), "tx_timeout_ms": (0.0, 100.0),
    "mode_retry_ticks": (1, 100000), "max_frames_per_tick": (16, 100000),
    "rx_spin_ms": (0.0, 1000.0),
    "bitrate": (10_000, 1_000_000), "data_bitrate": (10_000, 8_000_000),
    "port": (1024, 65535),
}


def _no_unknown(d: dict, allowed: set[str], source: str, where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        prefix = f"{where}." if where else ""
        raise ConfigError(f"{source}: {prefix}{extra[0]}: unknown field "
                          f"(allowed: {', '.join(sorted(allowed))})")


def _number(v: Any, source: str, name: str, integer: bool) -> float:
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok:
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{source}: {name} = {v!r}: must be {kind}")
    key = name.rsplit(".", 1)[-1]
    lo, hi = _LIMITS[key]
    if not lo <= v <= hi:
        raise ConfigError(f"{source}: {name} = {v!r}: must be in {lo:g}..{hi:g}")
    return v


def _section(d: Any, cls: type, source: str, where: str) -> Any:
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: [{where}] must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    _no_unknown(d, set(fields), source, where)
    kwargs = {}
    for name, value in d.items():
        integer = fields[name].type in ("int", int)
        kwargs[name] = _number(value, source, f"{where}.{name}", integer)
    return cls(**kwargs)


def _str_list(v: Any, source: str, name: str) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise ConfigError(f"{source}: {name} = {v!r}: must be a list of strings")
    return tuple(v)


def _bus(d: Any, source: str, where: str) -> BusSpec:
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: {where} must be a table")
    allowed = {f.name for f in dataclasses.fields(BusSpec)}
    _no_unknown(d, allowed, source, where)
    for key in ("name", "interface", "channel"):
        if not isinstance(d.get(key), str) or not d[key]:
            raise ConfigError(f"{source}: {where}.{key}: required non-empty string")
    where = f"bus[{d['name']}]"
    kw: dict[str, Any] = {"name": d["name"], "interface": d["interface"],
                          "channel": d["channel"]}
    for key in ("bitrate", "port", "data_bitrate"):
        if key in d:
            kw[key] = int(_number(d[key], source, f"{where}.{key}", True))
    if "hop_limit" in d:
        if d["hop_limit"] != 0 or isinstance(d["hop_limit"], bool):
            raise ConfigError(f"{source}: {where}.hop_limit = {d['hop_limit']!r}: must be 0 "
                              "(no CAN-over-UDP traffic may leave the machine)")
    for key in ("fd", "receive_own_messages"):
        if key in d:
            if not isinstance(d[key], bool):
                raise ConfigError(f"{source}: {where}.{key} = {d[key]!r}: must be true/false")
            kw[key] = d[key]
    for key in ("motors", "ft", "imu"):
        if key in d:
            kw[key] = _str_list(d[key], source, f"{where}.{key}")
    return BusSpec(**kw)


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
