"""Open the python-can buses of a ``BusConfig``.

Always ``ignore_config=True`` so a stray ``~/.canrc`` or ``CAN_*`` environment
variable cannot leak in. No kernel-level filters are set: error frames must reach
``RobotBus`` (python-can's software filters would drop them on udp_multicast /
virtual), and the id check in the drain loop is one ``&``.
"""
from __future__ import annotations

from typing import Any

import can

from .bus_config import BusConfig, BusSpec


def bus_kwargs(spec: BusSpec) -> dict[str, Any]:
    """The keyword arguments ``can.Bus`` gets for ``spec`` (separate for testing)."""
    kw: dict[str, Any] = {"interface": spec.interface, "channel": spec.channel,
                          "ignore_config": True}
    if spec.interface == "socketcan":
        # bitrate / restart-ms / txqueuelen are set by deploy/can-up.sh (ip link, from this config).
        kw.update(fd=spec.fd, receive_own_messages=False)
    elif spec.interface == "virtual":
        kw.update(receive_own_messages=spec.receive_own_messages,
                  protocol=can.CanProtocol.CAN_FD if spec.fd else can.CanProtocol.CAN_20)
    elif spec.interface == "udp_multicast":
        kw.update(port=spec.port, hop_limit=0, fd=spec.fd)
    else:  # validated in bus_config; kept for direct callers
        raise ValueError(f"bus {spec.name}: unsupported interface {spec.interface!r}")
    return kw


def open_bus(spec: BusSpec) -> can.BusABC:
    try:
        return can.Bus(**bus_kwargs(spec))
    except (can.CanError, OSError) as exc:
        raise can.CanInitializationError(
            f"bus {spec.name}: cannot open {spec.interface} channel {spec.channel!r}"
            f"{f' port {spec.port}' if spec.port else ''}: {exc}") from exc


def open_buses(cfg: BusConfig) -> dict[str, can.BusABC]:
    """Open every bus of ``cfg`` (in config order); on failure the ones already open
    are shut down before the error propagates."""
    out: dict[str, can.BusABC] = {}
    try:
        for spec in cfg.buses:
            out[spec.name] = open_bus(spec)
    except BaseException:
        close_buses(out)
        raise
    return out


def close_buses(buses: dict[str, can.BusABC]) -> None:
    for bus in buses.values():
        try:
            bus.shutdown()
        except Exception:  # noqa: BLE001 - best effort on shutdown
            pass
