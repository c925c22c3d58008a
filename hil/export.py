"""`hil export LOG --csv DIR [--parquet]`: an LCM log as one table per channel.

    hil export run.lcmlog --csv out/            # out/telemetry.csv, status.csv, ground_truth.csv, ...
    hil export run.lcmlog --csv out/ --parquet  # and out/*.parquet (needs pyarrow)

Every message of the project's types (lcmtypes.hubo_lcm, recognised by fingerprint) is
decoded and flattened into one row: the column names carry their units (``t_s``,
``com_x_m``, ``cp_y_m``, ``q_l_knee_rad``); arrays are split by joint name
(robot.types.JOINT_NAMES, ANKLE_JOINTS), axis (x, y, z) or, in the status, device name.
``log_utime_us`` is the event's timestamp in the log. An event that does not decode is
counted and skipped; bytes of the file that are no event (a truncated or damaged log)
are counted. Exit status 0 written, 2 bad arguments or an unreadable log.
"""
from __future__ import annotations

import csv
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from robot.types import ANKLE_JOINTS, JOINT_NAMES
from lcmtypes import channels

__all__ = ["Table", "ExportResult", "read_log", "write_tables", "columns_of", "main"]

XY = ("x", "y")
XYZ = ("x", "y", "z")
DEVICES = "devices"         # element names: the message's device_names

# per LCM type: (field, unit, element names); a unit already in the field name is not
# repeated. A field of a newer type version not listed here still gets a column (no
# unit; arrays by index); the HMAC tag and the device names (column names) do not
_COMMON = [("utime", "us", None), ("seq", "", None)]
SPECS: dict[str, list[tuple[str, str, Sequence[str] | str | None]]] = {
    "controller_telemetry_t": _COMMON + [
        ("tick", "", None), ("t", "s", None), ("phase", "", None), ("support", "", None),
        ("step_index", "", None), ("steps_completed", "", None), ("zmp_alpha", "", None),
        ("czmp_raw", "m", XY), ("czmp", "m", XY), ("zmp", "m", XY), ("cp", "m", XY),
        ("cp_ref", "m", XY), ("com", "m", XYZ), ("com_vel", "m_per_s", XY),
        ("dp_czmp", "m", XY), ("delta_xi_eos", "m", XY), ("delta_t", "s", None),
        ("xi_eos", "m", XY), ("foot_l_des", "m", XYZ), ("foot_r_des", "m", XYZ),
        ("foot_l", "m", XYZ), ("foot_r", "m", XYZ), ("ankle_tau_des", "Nm", ANKLE_JOINTS),
        ("ankle_tau_meas", "Nm", ANKLE_JOINTS), ("q", "rad", JOINT_NAMES),
        ("qd", "rad_per_s", JOINT_NAMES), ("tau", "Nm", JOINT_NAMES),
        ("lateness_us", "", None), ("compute_us", "", None), ("overruns", "", None)],
    "controller_status_t": _COMMON + [
        ("t", "s", None), ("tick", "", None), ("state_code", "", None), ("state", "", None),
        ("fault_reason", "", None), ("last_transition", "", None), ("n_devices", "", None),
        ("age_ticks", "", DEVICES), ("missed", "", DEVICES), ("error_frames", "", DEVICES),
        ("conflicts", "", DEVICES), ("frames_malformed", "", None), ("lease_id", "", None),
        ("lease_operator", "", None), ("lease_age_s", "", None), ("commands_refused", "", None),
        ("auth_failures", "", None), ("ticks", "", None), ("compute_us_p50", "", None),
        ("compute_us_p99", "", None), ("compute_us_max", "", None),
        ("lateness_us_p99", "", None), ("lateness_us_max", "", None), ("overruns", "", None),
        ("telemetry_drops", "", None), ("read_only", "", None)],
    "sim_ground_truth_t": _COMMON + [
        ("sim_time", "s", None), ("com", "m", XYZ), ("com_vel", "m_per_s", XYZ),
        ("cp", "m", XY), ("contact_left", "", None), ("contact_right", "", None),
        ("fallen", "", None)],
    "operator_command_t": _COMMON + [
        ("request_id", "", None), ("command", "", None), ("steps", "", None),
        ("step_length", "m", None), ("step_width", "m", None), ("step_time", "s", None),
        ("impulse_ns", "", None), ("push_direction", "", None), ("push_duration_s", "", None),
        ("lease_id", "", None), ("operator_name", "", None), ("auth_len", "", None)],
    "sim_command_t": _COMMON + [
        ("request_id", "", None), ("command", "", None), ("impulse_ns", "", None),
        ("direction", "", None), ("duration_s", "", None), ("terrain_seed", "", None),
        ("block_height", "m", None)],
    "command_ack_t": _COMMON + [
        ("lease_id", "", None), ("request_id", "", None), ("accepted", "", None),
        ("reason", "", None)],
}

# the file of each project channel; a project type on another channel gets the
# channel's name in lower case
TABLE_OF_CHANNEL = {channels.TELEMETRY: "telemetry", channels.STATUS: "status",
                    channels.GROUND_TRUTH: "ground_truth", channels.OPERATOR_COMMAND: "operator_command",
                    channels.OPERATOR_ACK: "operator_ack", channels.ESTOP: "estop",
                    channels.SIM_COMMAND: "sim_command", channels.SIM_ACK: "sim_ack"}
IGNORED_CHANNELS = (channels.LOG_SYNC,)    # the recorder's barrier, no data
EVENT_HEADER_BYTES = 28                    # sync, event number, timestamp, two lengths


UNLISTED_SKIPPED = {"auth", "device_names"}


def _col(fieldname: str, unit: str, elem: str | None = None) -> str:
    return "_".join(p for p in (fieldname, elem, unit) if p)


def columns_of(msg) -> dict:
    """One message as {column: value}; ValueError if an array has the wrong length."""
    spec = SPECS[type(msg).__name__]
    row: dict = {}
    slots = set(type(msg).__slots__)
    for name, unit, elems in spec:
        if name not in slots:          # an older version of the type
            continue
        v = getattr(msg, name)
        if elems is None:
            row[_col(name, unit)] = v
            continue
        names = list(msg.device_names) if elems == DEVICES else elems
        if len(v) != len(names):
            raise ValueError(f"{name}: {len(v)} values for {len(names)} names")
        for e, x in zip(names, v):
            row[_col(name, unit, str(e))] = x
    listed = {name for name, _, _ in spec}
    for name in type(msg).__slots__:
        if name in listed or name in UNLISTED_SKIPPED:
            continue
        v = getattr(msg, name)
        if isinstance(v, (list, tuple)):
            row.update({f"{name}_{i}": x for i, x in enumerate(v)})
        else:
            row[name] = v
    return row


@dataclass
class Table:
    name: str
    columns: list[str] = field(default_factory=lambda: ["log_utime_us"])
    rows: list[dict] = field(default_factory=list)

    def add(self, log_utime: int, row: dict) -> None:
        for k in row:
            if k not in self._known:
                self._known.add(k)
                self.columns.append(k)
        self.rows.append({"log_utime_us": log_utime, **row})

    def __post_init__(self) -> None:
        self._known = set(self.columns)


@dataclass
class ExportResult:
    tables: dict[str, Table] = field(default_factory=dict)
    events: int = 0
    malformed: dict[str, int] = field(default_factory=dict)   # channel -> events
    ignored: int = 0                                          # barriers, foreign types
    unread_bytes: int = 0                                     # truncated / damaged log

    def summary(self) -> str:
        bad = sum(self.malformed.values())
        text = (f"{self.events} events, {bad} malformed (skipped"
                + (": " + ", ".join(f"{c} {n}" for c, n in sorted(self.malformed.items())) if bad else "")
                + f"), {self.ignored} ignored")
        if self.unread_bytes:
            text += f", {self.unread_bytes} bytes not readable as events (truncated or damaged log)"
        return text


def _table_name(channel: str) -> str:
    return TABLE_OF_CHANNEL.get(channel) or re.sub(r"[^a-z0-9_]+", "_", channel.lower()).strip("_") or "unnamed"


def read_log(path: str | Path) -> ExportResult:
    """Every event of the log decoded into its channel's table."""
    import lcm

    from lcmtypes import hubo_lcm
    types = {getattr(hubo_lcm, n)._get_packed_fingerprint(): getattr(hubo_lcm, n) for n in SPECS}
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such log file: {path}")
    size = path.stat().st_size
    res = ExportResult()
    read_bytes = 0
    log = lcm.EventLog(str(path), "r")
    try:
        for ev in log:
            res.events += 1
            read_bytes += EVENT_HEADER_BYTES + len(ev.channel.encode()) + len(ev.data)
            if ev.channel in IGNORED_CHANNELS:
                res.ignored += 1
                continue
            t = types.get(bytes(ev.data[:8]))
            if t is None and ev.channel not in TABLE_OF_CHANNEL:
                res.ignored += 1              # somebody else's type on somebody else's channel
                continue
            try:
                if t is None:
                    raise ValueError("unknown fingerprint")
                row = columns_of(t.decode(ev.data))
            except Exception:                 # whatever a damaged message raises
                res.malformed[ev.channel] = res.malformed.get(ev.channel, 0) + 1
                continue
            name = _table_name(ev.channel)
            res.tables.setdefault(name, Table(name)).add(int(ev.timestamp), row)
    finally:
        log.close()
    res.unread_bytes = max(0, size - read_bytes)
    if size and not res.events:
        raise ValueError(f"{path}: not an LCM log (no event in {size} bytes)")
    return res


def write_tables(res: ExportResult, out_dir: str | Path, parquet: bool = False) -> list[tuple[Path, int]]:
    """CSV files (and Parquet with ``parquet``) of the tables; [(path, rows)]."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name in sorted(res.tables):
        tab = res.tables[name]
        p = out / f"{name}.csv"
        with open(p, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=tab.columns, restval="")
            w.writeheader()
            w.writerows(tab.rows)
        written.append((p, len(tab.rows)))
        if parquet:
            import pyarrow as pa
            import pyarrow.parquet as pq
            cols = {c: [r.get(c) for r in tab.rows] for c in tab.columns}
            pq.write_table(pa.table(cols), out / f"{name}.parquet")
            written.append((out / f"{name}.parquet", len(tab.rows)))
    return written


def main(argv: Sequence[str] | None = None) -> int:
    from robot.options import ArgParser, dir_arg, path_arg
    ap = ArgParser(prog="hil export", description="Write the tables of an LCM log (telemetry, status, "
                   "ground truth, commands): one CSV per channel, units in the column names "
                   "(exit status 0 written, 2 bad arguments or an unreadable log).")
    ap.add_argument("logfile", type=path_arg("file"), help="LCM log (hil log, hil run, hil scenario --log)")
    ap.add_argument("--csv", metavar="DIR", type=dir_arg(create=True), required=True,
                    help="directory for the tables (created if missing)")
    ap.add_argument("--parquet", action="store_true", help="also write DIR/<table>.parquet (needs pyarrow)")
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:            # bad option: argparse said which and why
        return int(e.code or 0)
    if args.parquet:
        import importlib
        try:
            importlib.import_module("pyarrow.parquet")
        except ImportError:
            print("hil export: error: --parquet: pyarrow is not installed (pip install pyarrow)",
                  file=sys.stderr)
            return 2
    try:
        res = read_log(args.logfile)
        written = write_tables(res, args.csv, parquet=args.parquet)
    except (OSError, ValueError) as e:
        print(f"hil export: error: {e}", file=sys.stderr)
        return 2
    for p, n in written:
        print(f"{p}: {n} rows")
    if not written:
        print("no messages of the project's types in the log")
    print(f"{args.logfile}: {res.summary()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
