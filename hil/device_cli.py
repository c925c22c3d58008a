"""``hil device``: one device at a time, on the buses of a process config.

    hil device [--config PROCESS.toml] [--port-base N] list [--json]
    hil device query NAME [--json] [--ticks N]
    hil device clear NAME [--json]
    hil device mode NAME off|damping [--json]
    hil device tare ft_left|ft_right [--json]

NAME is a device of the bus config (``hil device list``): a joint (``l_knee``),
``ft_left`` / ``ft_right`` or ``imu``. ``list`` sends nothing. The others open the
buses as ``hil controller`` does and run a few SYNC periods (SYNC, then the tick's
feedback), addressing frames as the controller does (drivers/PROTOCOL.md); no motor
command and no mode request goes to any other device, so nothing else changes mode.
``query`` prints the device's fresh feedback, mode, fault and counters (exit 1 if it
does not answer); ``clear`` sends it CLEAR_FAULT and queries it (exit 1 if the fault
is still latched); ``mode`` requests OFF or DAMPING - never IMPEDANCE, which would
enable a motor with nothing commanding it (exit 2); ``tare`` sends FT_TARE to an
F/T sensor (its present reading becomes the zero). The protocol has no frame that
zeroes a joint's encoder, so there is no ``zero``.

A running ``hil controller`` holds the buses' lock (``hil.device_lock``): everything
but ``list`` then exits 1 naming its pid - a second host sending SYNC on a bus is a
bus conflict; while the controller runs, its status (``hil console``, ``hil spy``)
is where a device's state is read.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Iterator, Sequence

from hil.doctor_checks_devices import WARMUP_TICKS as SETTLE_TICKS   # before a request
from robot.config import ConfigError
from robot.options import ArgParser, int_arg, path_arg

PROG = "hil device"
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller_process.toml"
QUERY_TICKS = 20           # SYNC periods of a query: the sensors' latency and a few fresh replies
MODES = {"off": 0, "damping": 1}              # JointMode values
REFUSED_MODES = ("impedance",)


class Usage(Exception):
    """A bad device name or request: exit 2."""


def build_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog=PROG, description="one device at a time: list, query, clear a fault, "
                   "request OFF/DAMPING, tare an F/T sensor (refused while hil controller "
                   "holds the buses)")
    ap.add_argument("--config", type=path_arg("file"), default=DEFAULT_CONFIG,
                    help="process config (its bus config names the devices)")
    ap.add_argument("--port-base", type=int_arg(1024, 65000), default=None,
                    help="udp_multicast buses on ports BASE, BASE+1, ... (as hil controller's)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    ls = sub.add_parser("list", help="every configured device: bus, node id, kind (no bus traffic)")
    ls.add_argument("--json", action="store_true")
    q = sub.add_parser("query", help="the device's feedback, mode, fault, counters")
    q.add_argument("name", metavar="NAME")
    q.add_argument("--ticks", type=int_arg(SETTLE_TICKS, 10000), default=QUERY_TICKS,
                   help=f"SYNC periods to listen (default {QUERY_TICKS})")
    c = sub.add_parser("clear", help="CLEAR_FAULT to the device, then query it")
    c.add_argument("name", metavar="NAME")
    m = sub.add_parser("mode", help="request OFF or DAMPING (never IMPEDANCE: that would enable "
                       "a motor without the controller, refused with exit 2)")
    m.add_argument("name", metavar="NAME")
    m.add_argument("mode", metavar="off|damping", type=str.lower,
                   help="OFF (no current) or DAMPING; IMPEDANCE is refused (exit 2)")
    t = sub.add_parser("tare", help="FT_TARE to an F/T sensor (unload the foot first)")
    t.add_argument("name", metavar="ft_left|ft_right")
    for p in (q, c, m, t):
        p.add_argument("--json", action="store_true", help="last stdout line is one JSON object")
    return ap


# ------------------------------------------------------------------ names
def device_spec(buses, name: str):
    """The bus config's device called ``name``; ``Usage`` naming the known ones."""
    for d in buses.devices:
        if d.label == name:
            return d
    known = ", ".join(d.label for d in buses.devices)
    raise Usage(f"NAME: unknown device {name!r}; the devices of {buses.source}: {known}")


def check_request(a: argparse.Namespace, spec) -> None:
    if a.cmd == "mode":
        if a.mode in REFUSED_MODES:
            raise Usage(f"mode: {a.mode.upper()} refused: it would enable {spec.label} with "
                        "nothing commanding it (the controller enables motors); allowed: off, damping")
        if a.mode not in MODES:
            raise Usage(f"mode: must be one of off, damping, got {a.mode!r}")
    if a.cmd in ("mode", "clear") and spec.kind != "motor":
        raise Usage(f"{a.cmd}: {spec.label} is not a motor driver (a {spec.kind})")
    if a.cmd == "tare" and spec.kind != "ft":
        raise Usage(f"tare: {spec.label} is not an F/T sensor (a {spec.kind})")


def list_devices(buses) -> list[dict]:
    return [{"name": d.label, "kind": d.kind, "bus": d.bus, "node": d.node} for d in buses.devices]


# ------------------------------------------------------------------ the bus
def open_bus(loaded, port_base: int | None):
    """``RobotBus`` over the bus config as ``hil controller`` opens it (its feedback
    deadline from the process config)."""
    from drivers.robot_bus import RobotBus
    from hil.process_config import effective_rx_deadline_ms
    buses = loaded.buses if port_base is None else loaded.buses.with_ports(port_base)
    host = dataclasses.replace(
        buses.host, rx_deadline_ms=effective_rx_deadline_ms(loaded.process, buses.host.rx_deadline_ms))
    return RobotBus(dataclasses.replace(buses, host=host))


class Window:
    """SYNC periods on ``bus`` (paced at the loop's rate in real time; in lock-step
    the fake robot steps once per SYNC) counting the fresh ones of ``dev``."""

    def __init__(self, bus, dev, rate_hz: float, paced: bool):
        self.bus, self.dev, self.period, self.paced = bus, dev, 1.0 / rate_hz, paced
        self.k, self.fresh, self.t0 = 0, 0, time.monotonic()

    def run(self, ticks: int) -> None:
        for _ in range(ticks):
            if self.paced:
                delay = self.t0 + self.k * self.period - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            self.bus.read(self.k * self.period)     # SYNC -> drain; no command is sent
            self.k += 1
            if self.dev.ever_fresh and self.dev.age_ticks == 0:
                self.fresh += 1


def _num(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def fault_of(m) -> str:
    """A motor's latched fault (as ``hil doctor`` names it), "NONE" if none."""
    from drivers import protocol as p
    if not m.latched:
        return "NONE"
    return ("TIMEOUT" if m.fb_status & p.FbStatus.TIMEOUT else
            m.fault.name if m.fault != p.Fault.NONE else "DRIVER_FAULT")


def report(w: Window) -> dict:
    """What the device said in the window (plain data, JSON-able)."""
    from robot.types import JointMode
    d = w.dev
    r = {"name": d.label, "kind": d.kind, "bus": d.spec.bus, "node": d.node,
         "answered": bool(d.ever_fresh), "fresh_ticks": w.fresh, "ticks": w.k,
         "counters": {"missed_ticks": d.missed_ticks, "stale_frames": d.stale_frames,
                      "duplicate_frames": d.duplicate_frames, "decode_errors": d.decode_errors,
                      "conflicts": d.conflicts, "conflict_latched": bool(d.conflict_latched)}}
    if d.kind == "motor":
        r.update(mode=JointMode(d.reported_mode).name if d.ever_fresh else None,
                 fault=fault_of(d) if d.ever_fresh else None,
                 position_rad=_num(d.q), velocity_rad_s=_num(d.qd), torque_nm=_num(d.tau),
                 temperature_c=_num(d.temperature), bus_voltage_v=_num(d.bus_voltage))
        r["counters"].update(status_frames=d.status_frames, status_missed=d.status_missed)
    elif d.kind == "ft":
        r.update(force_n=[_num(v) for v in d.force], torque_nm=[_num(v) for v in d.torque],
                 saturated=d.saturated)
    else:
        r.update(quat_wxyz=[_num(v) for v in d.quat], gyro_rad_s=[_num(v) for v in d.gyro],
                 accel_m_s2=[_num(v) for v in d.accel], saturated=d.saturated)
    return r


def _vec(v) -> str:
    return "(" + ", ".join("nan" if x is None else f"{x:.3f}" for x in v) + ")"


def describe(r: dict) -> list[str]:
    head = f"{r['name']} ({r['kind']}, bus {r['bus']}, node 0x{r['node']:02x})"
    if not r["answered"]:
        return [f"FAIL {head}: no reply in {r['ticks']} SYNCs; check its power and wiring, its "
                "node id (drivers/PROTOCOL.md) and the bus (candump)"]
    out = [f"{head}: fresh in {r['fresh_ticks']}/{r['ticks']} SYNCs"]
    if r["kind"] == "motor":
        out.append(f"  mode {r['mode']}, fault {r['fault']}"
                   + (f" (latched: hil device clear {r['name']})" if r["fault"] != "NONE" else ""))
        out.append(f"  position {r['position_rad']:.4f} rad, velocity {r['velocity_rad_s']:.4f} rad/s, "
                   f"torque {r['torque_nm']:.3f} Nm")
    elif r["kind"] == "ft":
        out.append(f"  force {_vec(r['force_n'])} N, torque {_vec(r['torque_nm'])} Nm"
                   + (", SATURATED" if r["saturated"] else ""))
    else:
        out.append(f"  quat {_vec(r['quat_wxyz'])}, gyro {_vec(r['gyro_rad_s'])} rad/s, "
                   f"accel {_vec(r['accel_m_s2'])} m/s^2" + (", SATURATED" if r["saturated"] else ""))
    out.append("  counters: " + ", ".join(f"{k} {v}" for k, v in r["counters"].items()))
    return out


# ------------------------------------------------------------------ commands
def _find(bus, name: str):
    return next(d for d in bus.devices if d.label == name)


def _request(bus, a: argparse.Namespace, dev) -> None:
    """The one-shot frame of ``a.cmd``, right after a SYNC (it carries its counter)."""
    if a.cmd == "clear":
        bus.clear_faults((dev.joint,))
    elif a.cmd == "tare":
        bus.tare((dev.side,))
    else:
        bus.request_mode(dev.joint, MODES[a.mode])


def converse(bus, a: argparse.Namespace, rate_hz: float, paced: bool) -> tuple[dict, dict | None]:
    """(after, before): the device's report after the request (``query``: no
    request, ``before`` None)."""
    dev = _find(bus, a.name)
    w = Window(bus, dev, rate_hz, paced)
    if a.cmd == "query":
        w.run(a.ticks)
        return report(w), None
    w.run(SETTLE_TICKS)
    before = report(w)
    if not before["answered"]:
        return before, None               # nothing sent
    _request(bus, a, dev)
    start = w.k
    w.fresh = 0
    w.run(QUERY_TICKS)
    after = report(w)
    after["ticks"] = w.k - start          # the window after the request
    return after, before


def verdict(a: argparse.Namespace, r: dict, before: dict | None) -> tuple[int, str | None]:
    """(exit code, a closing line) of a query / request."""
    if not r["answered"]:
        return 1, None if a.cmd == "query" else f"FAIL {r['name']}: nothing sent ({a.cmd})"
    if a.cmd == "clear":
        if r["fault"] != "NONE":
            return 1, f"FAIL {r['name']}: fault {r['fault']} still latched after CLEAR_FAULT"
        return 0, f"OK {r['name']}: fault {before['fault']} -> NONE, mode {r['mode']}"
    if a.cmd == "mode":
        want = a.mode.upper()
        if r["mode"] != want:
            return 1, f"FAIL {r['name']}: reports {r['mode']} after the request for {want}"
        return 0, f"OK {r['name']}: mode {before['mode']} -> {r['mode']}"
    if a.cmd == "tare":
        return 0, f"OK {r['name']}: tared (force before {_vec(before['force_n'])} N)"
    return 0, None


class BusUnavailable(Exception):
    """The buses could not be used (held by a controller, the lock, opening them): the
    message is printed as it is, exit 1."""


@contextlib.contextmanager
def held_bus(loaded, port_base: int | None, prog: str, held_hint: str) -> Iterator[Any]:
    """The buses of a loaded process config, opened as hil controller opens them, with
    the buses' lock held (``hil.device_lock``) for as long as they are open."""
    import can

    from hil import device_lock
    try:
        lock = device_lock.acquire(loaded.buses.source, port_base)
    except device_lock.BusesHeld as e:
        raise BusUnavailable(f"{prog}: error: {e}: hil controller is running; {held_hint}") from None
    except OSError as e:
        raise BusUnavailable(f"{prog}: error: cannot take the buses' lock: {e}") from None
    try:
        try:
            bus = open_bus(loaded, port_base)
        except (can.CanError, OSError) as e:
            raise BusUnavailable(f"{prog}: error: cannot open the buses: {e}") from None
        try:
            yield bus
        finally:
            bus.close()
    finally:
        device_lock.release(lock)


def _on_bus(a: argparse.Namespace, loaded) -> int:
    try:
        with held_bus(loaded, a.port_base, PROG, "read its status with hil console or hil spy "
                      "instead") as bus:
            r, before = converse(bus, a, loaded.process.loop.rate_hz,
                                 loaded.process.loop.clock == "realtime")
    except BusUnavailable as e:
        print(e, file=sys.stderr)
        return 1
    rc, last = verdict(a, r, before)
    lines = describe(r) + ([last] if last else [])
    print("\n".join(lines))
    if a.json:
        print(json.dumps({"ok": rc == 0, "command": a.cmd, "before": before, **r}))
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    from hil.process_config import load_process_config
    try:
        loaded = load_process_config(a.config)
        if a.cmd == "list":
            devs = list_devices(loaded.buses)
            for d in devs:
                print(f"{d['name']:<14} {d['kind']:<5} bus {d['bus']:<12} node 0x{d['node']:02x}")
            print(f"{len(devs)} devices on {len(loaded.buses.buses)} buses ({loaded.buses.source})")
            if a.json:
                print(json.dumps({"devices": devs}))
            return 0
        check_request(a, device_spec(loaded.buses, a.name))
    except (ConfigError, Usage) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    return _on_bus(a, loaded)


if __name__ == "__main__":   # run the importable module
    from hil.device_cli import main as _main
    sys.exit(_main())
