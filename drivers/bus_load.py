"""Bus budget: worst-case load of every bus at a control rate.

For the frames actually sent per tick (SYNC, one command and one feedback per
motor, two F/T frames, three IMU frames, plus the motors' status frames averaged
over their period; mode/clear/tare/e-stop are event frames outside the budget; in
the grouped layout one BOARD_CMD and one BOARD_FB per board, one FT_WRENCH per F/T,
one IMU_ALL):

- classical CAN, 11-bit id, n data bytes, worst-case bit stuffing::

      bits = 47 + 8n + floor((34 + 8n - 1) / 4)         (135 for n = 8, 65 for n = 1)

- CAN FD, 11-bit id, bit-rate switch: arbitration phase at the nominal rate, data
  phase at the data rate (stuffing counted per phase, worst case)::

      nominal = 17 (SOF..BRS) + floor((17 - 1) / 4) + 13 (CRC del, ACK, EOF, IFS)
      data    = 5 + 8n (ESI, DLC, data) + floor((5 + 8n - 1) / 4)
                + 4 + crc + ceil((4 + crc) / 4)            crc = 17 (n <= 16) or 21
      time    = nominal / bitrate + data / data_bitrate

Load % = sum(frames per tick x frame time) x rate x 100. ``peak_load_pct`` is the
tick that also carries a status frame.

CLI (wired as ``hil bus-load``): ``python -m drivers.bus_load [--config FILE]
[--rate HZ] [--json] [--max-load PCT]``; with ``--json`` the last stdout line is one
JSON object ``{rate_hz, buses: [{name, frames_per_tick, load_pct, ...}], max_load_pct}``.
"""
from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from robot.config import ConfigError

from . import protocol as p
from .bus_config import BusConfig, BusSpec, load_bus_config

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "buses.toml"
LIMIT_PCT = 50.0


def classic_frame_bits(dlc: int) -> int:
    """Worst-case bits of a classical CAN frame with an 11-bit id (with stuffing and
    the 3-bit interframe space)."""
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def fd_frame_bits(dlc: int) -> tuple[int, int]:
    """(nominal-rate bits, data-rate bits) of a worst-case CAN FD frame, 11-bit id, BRS."""
    nominal = 17 + (17 - 1) // 4 + 13
    crc = 17 if dlc <= 16 else 21
    data = 5 + 8 * dlc + (5 + 8 * dlc - 1) // 4 + 4 + crc + math.ceil((4 + crc) / 4)
    return nominal, data


def frame_time_s(dlc: int, bus: BusSpec) -> float:
    if bus.fd:
        nominal, data = fd_frame_bits(dlc)
        return nominal / bus.bitrate + data / (bus.data_bitrate or bus.bitrate)
    return classic_frame_bits(dlc) / bus.bitrate


@dataclass(frozen=True)
class FrameLoad:
    kind: str
    dlc: int
    per_tick: float
    time_us: float          # worst-case duration of one frame


@dataclass(frozen=True)
class BusLoad:
    name: str
    bitrate: int
    fd: bool
    frames_per_tick: float
    peak_frames_per_tick: int
    busy_us_per_tick: float
    load_pct: float
    peak_load_pct: float
    frames: tuple[FrameLoad, ...]


@dataclass(frozen=True)
class LoadReport:
    rate_hz: float
    buses: tuple[BusLoad, ...]
    max_load_pct: float
    max_peak_load_pct: float
    limit_pct: float
    layout: str = "per_joint"

    @property
    def ok(self) -> bool:
        return self.max_load_pct <= self.limit_pct

    def to_json(self) -> dict:
        d = asdict(self)
        d["ok"] = self.ok
        return d


def tick_frames(bus: BusSpec, rate_hz: float, status_rate_hz: float,
                grouped: bool = False) -> list[tuple[str, int, float]]:
    """(kind, dlc, frames per tick) sent on ``bus`` every tick, on average (``grouped``:
    the grouped CAN FD layout's frames, drivers/PROTOCOL.md)."""
    n_motor, n_ft, n_imu = len(bus.motors), len(bus.ft), len(bus.imu)
    out = [("sync", p.SYNC.dlc, 1.0)]
    if grouped:
        n_board = len({p.BOARD_OF_JOINT[j] for j in bus.motors})
        if n_motor:
            out += [("board_cmd", p.BOARD_CMD.dlc, float(n_board)),
                    ("board_fb", p.BOARD_FB.dlc, float(n_board)),
                    ("motor_status", p.MOTOR_STATUS.dlc,
                     n_motor * min(1.0, status_rate_hz / rate_hz))]
        if n_ft:
            out.append(("ft_wrench", p.FT_WRENCH.dlc, float(n_ft)))
        if n_imu:
            out.append(("imu_all", p.IMU_ALL.dlc, float(n_imu)))
        return out
    if n_motor:
        out += [("motor_cmd", p.MOTOR_CMD.dlc, float(n_motor)),
                ("motor_fb", p.MOTOR_FB.dlc, float(n_motor)),
                ("motor_status", p.MOTOR_STATUS.dlc,
                 n_motor * min(1.0, status_rate_hz / rate_hz))]
    if n_ft:
        out += [("ft_force", p.FT_FORCE.dlc, float(n_ft)),
                ("ft_torque", p.FT_TORQUE.dlc, float(n_ft))]
    if n_imu:
        out += [(s.kind, s.dlc, float(n_imu)) for s in p.IMU_FRAMES]
    return out


def bus_load(bus: BusSpec, rate_hz: float, status_rate_hz: float,
             grouped: bool = False) -> BusLoad:
    frames = []
    busy = 0.0
    peak_busy = 0.0
    peak_frames = 0
    for kind, dlc, per_tick in tick_frames(bus, rate_hz, status_rate_hz, grouped):
        t = frame_time_s(dlc, bus)
        frames.append(FrameLoad(kind, dlc, round(per_tick, 4), round(t * 1e6, 3)))
        busy += per_tick * t
        # the status frames are staggered: at most one per bus per tick
        peak_n = math.ceil(per_tick) if kind != "motor_status" else (1 if per_tick else 0)
        peak_busy += peak_n * t
        peak_frames += peak_n
    return BusLoad(bus.name, bus.bitrate, bus.fd,
                   round(sum(f.per_tick for f in frames), 4), peak_frames,
                   round(busy * 1e6, 2), round(busy * rate_hz * 100, 2),
                   round(peak_busy * rate_hz * 100, 2), tuple(frames))


def load_report(cfg: BusConfig, rate_hz: float, limit_pct: float = LIMIT_PCT) -> LoadReport:
    if not rate_hz > 0:
        raise ValueError(f"rate_hz = {rate_hz}: must be > 0")
    buses = tuple(bus_load(b, rate_hz, cfg.protocol.status_rate_hz, cfg.protocol.grouped)
                  for b in cfg.buses)
    return LoadReport(rate_hz, buses, max(b.load_pct for b in buses),
                      max(b.peak_load_pct for b in buses), limit_pct, cfg.protocol.layout)


def format_report(r: LoadReport) -> str:
    lines = [f"bus load at {r.rate_hz:g} Hz (worst-case stuffing; limit {r.limit_pct:g} %)"
             + (f", {r.layout} layout" if r.layout != "per_joint" else ""),
             f"{'bus':<14}{'rate':>10}{'frames/tick':>13}{'us/tick':>10}{'load %':>9}"
             f"{'peak %':>9}"]
    for b in r.buses:
        rate = f"{b.bitrate / 1e6:g}M" + ("/FD" if b.fd else "")
        lines.append(f"{b.name:<14}{rate:>10}{b.frames_per_tick:>13.2f}"
                     f"{b.busy_us_per_tick:>10.1f}{b.load_pct:>9.1f}{b.peak_load_pct:>9.1f}")
    lines.append(f"max load {r.max_load_pct:.1f} % (peak tick {r.max_peak_load_pct:.1f} %): "
                 + ("OK" if r.ok else f"OVER the {r.limit_pct:g} % budget"))
    if not r.ok:
        lines.append("  to fit: more buses (fewer motors per bus), or CAN FD 1/5 Mbit/s "
                     "(config/buses_fd.toml), or the grouped FD layout "
                     "(config/buses_fd_grouped.toml)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    from robot.options import ArgParser, float_arg, path_arg
    ap = ArgParser(prog="hil bus-load", description="CAN bus budget per bus")
    ap.add_argument("--config", type=path_arg("file"), default=DEFAULT_CONFIG,
                    help="bus config TOML")
    ap.add_argument("--rate", type=float_arg(1.0, 10000.0, "Hz"), default=500.0,
                    help="control rate, Hz")
    ap.add_argument("--json", action="store_true", help="last line: one JSON object")
    ap.add_argument("--max-load", type=float_arg(0.0, 100.0, "%"), default=None, metavar="PCT",
                    help="exit 1 if any bus's load exceeds PCT")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:            # bad option: argparse printed which and why
        return int(e.code or 0)
    try:
        cfg = load_bus_config(args.config)
        report = load_report(cfg, args.rate,
                             LIMIT_PCT if args.max_load is None else args.max_load)
    except (ConfigError, ValueError) as exc:
        print(f"hil bus-load: {exc}", file=sys.stderr)
        return 2
    print(format_report(report))
    if args.json:
        print(json.dumps(report.to_json(), separators=(",", ":")))
    if args.max_load is not None and not report.ok:
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
