"""`hil export` (LCM log -> tables with units) and direct-mode `hil scenario ... --log`."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from collections import Counter

import lcm
import pytest

from hil import cli
from hil.export import main as export_main, read_log
from hil.plot import main as plot_main
from lcmtypes import channels

PUSH = ["scenario", "push", "--steps", "6", "--impulse", "30", "--direction", "left", "--json"]


def _last_json(out: str) -> dict:
    d = json.loads(out.strip().splitlines()[-1])
    d.pop("wall_time_s")
    return d


@pytest.fixture(scope="module")
def scenario_log(tmp_path_factory):
    """A short direct-mode push scenario written with --log, and its JSON."""
    path = tmp_path_factory.mktemp("scenario") / "push.lcmlog"
    cap = pytest.MonkeyPatch()
    import io
    buf = io.StringIO()
    cap.setattr(sys, "stdout", buf)
    try:
        rc = cli.main([*PUSH, "--log", str(path)])
    finally:
        cap.undo()
    assert rc == 0
    assert f"LCM log written to {path}" in buf.getvalue()
    return path, _last_json(buf.getvalue())


def _events(path) -> Counter:
    return Counter(ev.channel for ev in lcm.EventLog(str(path), "r"))


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def test_log_does_not_change_the_scenario(scenario_log, capsys):
    _, with_log = scenario_log
    assert cli.main(PUSH) == 0
    assert _last_json(capsys.readouterr().out) == with_log


def test_scenario_log_has_the_hil_channels(scenario_log):
    path, res = scenario_log
    n = _events(path)
    # telemetry decimated to lcm.telemetry_rate_hz (100 Hz of the 500 Hz loop), ground
    # truth at the fake robot's 20 Hz, the one push as a sim command
    ticks = round(res["sim_time_s"] * 500)
    assert n[channels.TELEMETRY] == -(-ticks // 5)
    assert n[channels.GROUND_TRUTH] == ticks // 25
    assert n[channels.SIM_COMMAND] == 1 and res["pushed"] is True


def test_export_writes_tables_with_units(scenario_log, tmp_path, capsys):
    path, _ = scenario_log
    out = tmp_path / "tables"
    assert export_main([str(path), "--csv", str(out)]) == 0
    printed = capsys.readouterr().out
    n = _events(path)
    for name, ch in (("telemetry", channels.TELEMETRY), ("ground_truth", channels.GROUND_TRUTH),
                     ("sim_command", channels.SIM_COMMAND)):
        header, rows = _read_csv(out / f"{name}.csv")
        assert len(rows) == n[ch] and f"{name}.csv: {n[ch]} rows" in printed
        assert len({len(r) for r in rows}) == 1 and len(rows[0]) == len(header)
    header, rows = _read_csv(out / "telemetry.csv")
    for col in ("log_utime_us", "t_s", "com_x_m", "cp_y_m", "q_l_knee_rad", "qd_r_hip_yaw_rad_per_s",
                "tau_r_ankle_roll_Nm", "ankle_tau_des_l_ankle_pitch_Nm", "delta_t_s"):
        assert col in header, col
    ticks = [int(r[header.index("tick")]) for r in rows]
    assert ticks[:3] == [0, 5, 10] and all(b - a == 5 for a, b in zip(ticks, ticks[1:]))
    knee = [float(r[header.index("q_l_knee_rad")]) for r in rows]
    assert max(knee) > 0.1          # a bent knee: the joint state is the controller's input
    header, rows = _read_csv(out / "ground_truth.csv")
    assert {"sim_time_s", "com_z_m", "com_vel_y_m_per_s", "fallen"} <= set(header)
    header, rows = _read_csv(out / "sim_command.csv")
    row = dict(zip(header, rows[0]))
    assert row["command"] == "push" and float(row["impulse_ns"]) == 30.0 and row["direction"] == "left"
    assert "0 malformed" in printed


def test_plot_reads_the_scenario_log(scenario_log, tmp_path, capsys):
    path, _ = scenario_log
    png = tmp_path / "fig8.png"
    assert plot_main([str(path), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "1 push(es)" in capsys.readouterr().out


def test_truncated_and_corrupt_logs_are_counted(scenario_log, tmp_path, capsys):
    path, _ = scenario_log
    data = path.read_bytes()
    cut = tmp_path / "cut.lcmlog"
    cut.write_bytes(data[: len(data) // 2 + 7])       # ends inside an event
    assert export_main([str(cut), "--csv", str(tmp_path / "cut")]) == 0
    out = capsys.readouterr().out
    assert "bytes not readable as events (truncated or damaged log)" in out
    res = read_log(cut)
    assert res.unread_bytes > 0 and 0 < len(res.tables["telemetry"].rows) < _events(path)[channels.TELEMETRY]

    bad = tmp_path / "bad.lcmlog"
    log = lcm.EventLog(str(bad), "w")
    good = next(ev for ev in lcm.EventLog(str(path), "r") if ev.channel == channels.TELEMETRY)
    log.write_event(1, channels.TELEMETRY, good.data)
    log.write_event(2, channels.TELEMETRY, b"\x00" * 40)           # unknown fingerprint
    log.write_event(3, channels.TELEMETRY, good.data[:100])        # cut short
    log.write_event(4, channels.LOG_SYNC, b"")
    log.write_event(5, "SOMEONE_ELSE", b"\x01" * 12)
    log.close()
    res = read_log(bad)
    assert res.malformed == {channels.TELEMETRY: 2} and res.ignored == 2
    assert len(res.tables["telemetry"].rows) == 1
    assert export_main([str(bad), "--csv", str(tmp_path / "bad")]) == 0
    assert "2 malformed (skipped: HUBO_TELEMETRY 2)" in capsys.readouterr().out

    junk = tmp_path / "junk.lcmlog"
    junk.write_bytes(b"not a log " * 50)
    assert export_main([str(junk), "--csv", str(tmp_path / "junk")]) == 2
    assert "not an LCM log" in capsys.readouterr().err


def test_bad_options_exit_2(scenario_log, tmp_path, capsys):
    path, _ = scenario_log
    a_file = tmp_path / "f.txt"
    a_file.write_text("x")
    for argv, word in (([str(path)], "--csv"), ([str(tmp_path / "missing.lcmlog"), "--csv", str(tmp_path)], "logfile"),
                       ([str(path), "--csv", str(a_file)], "--csv"),
                       ([str(path), "--csv", str(tmp_path / "no" / "such")], "--csv"),
                       ([str(path), "--csv", str(tmp_path), "--rows", "3"], "--rows")):
        assert export_main(argv) == 2, argv
        assert word in capsys.readouterr().err, argv


def test_parquet(scenario_log, tmp_path):
    import pyarrow.parquet as pq          # a dev dependency: the Parquet path always runs
    path, _ = scenario_log
    assert export_main([str(path), "--csv", str(tmp_path), "--parquet"]) == 0
    t = pq.read_table(tmp_path / "telemetry.parquet")
    assert "q_l_knee_rad" in t.column_names and t.num_rows == _events(path)[channels.TELEMETRY]
    csv_rows = (tmp_path / "telemetry.csv").read_text().count("\n") - 1
    assert csv_rows == t.num_rows


def test_parquet_without_pyarrow_is_refused_before_writing(scenario_log, tmp_path, capsys,
                                                          monkeypatch):
    import importlib
    real = importlib.import_module

    def no_pyarrow(name, *a):
        if name.startswith("pyarrow"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *a)
    monkeypatch.setattr(importlib, "import_module", no_pyarrow)
    path, _ = scenario_log
    assert export_main([str(path), "--csv", str(tmp_path), "--parquet"]) == 2
    assert "--parquet: pyarrow is not installed" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())          # refused before writing anything


def test_help_through_hil():
    p = subprocess.run([sys.executable, "-m", "hil.cli", "export", "--help"], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0 and p.stdout.startswith("usage: hil export")
    p = subprocess.run([sys.executable, "-m", "hil.cli", "--help"], capture_output=True, text=True, timeout=120)
    assert all(f"    {c} " in p.stdout for c in ("export", "buses", "doctor"))


def test_missing_subcommand_module_is_a_clear_error(monkeypatch, capsys):
    monkeypatch.setitem(cli.OPTIONAL, "doctor", ("hil.no_such_module_here", "main"))
    assert cli.main(["doctor", "--quick"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "hil: error: hil doctor is not installed in this version"


def _cli_rc(argv) -> int:
    try:
        return cli.main(argv)
    except SystemExit as e:            # argparse's exit on a bad option
        return int(e.code)


def test_scenario_log_option_is_checked(tmp_path, capsys):
    walk = ["scenario", "walk", "--steps", "2"]
    for extra in (["--log", str(tmp_path / "x.png")], ["--log", str(tmp_path / "no" / "x.lcmlog")],
                  ["--transport", "can", "--log", str(tmp_path / "x.lcmlog")]):
        assert _cli_rc(walk + extra) == 2, extra
        assert "--log" in capsys.readouterr().err, extra
    assert not (tmp_path / "x.lcmlog").exists()


def test_status_and_commands_of_a_hil_log(tmp_path, capsys):
    """The HIL's other channels: the status with one column per device, operator commands
    (without the HMAC tag), acks; a newer type's unlisted field still gets a column."""
    from lcmtypes import codec
    from lcmtypes.messages import (CommandAck, ControllerStatus, DeviceHealth, OperatorCommand,
                                   OperatorCommandKind)
    path = tmp_path / "hil.lcmlog"
    log = lcm.EventLog(str(path), "w")
    for i in range(3):
        st = ControllerStatus("walk", devices=[DeviceHealth("l_knee", age_ticks=i), DeviceHealth("imu", missed=7)],
                              t=0.1 * i, tick=50 * i)
        log.write_event(10 + i, channels.STATUS, codec.status_to_lcm(st, seq=i).encode())
    cmd = OperatorCommand(OperatorCommandKind.WALK, request_id=4, steps=3, step_length=0.1, lease_id=9,
                          operator="me@here")
    log.write_event(20, channels.OPERATOR_COMMAND, codec.operator_command_to_lcm(cmd).encode())
    log.write_event(21, channels.OPERATOR_ACK, codec.ack_to_lcm(CommandAck(4, True, "ok", 9)).encode())
    log.close()
    out = tmp_path / "t"
    assert export_main([str(path), "--csv", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "status.csv: 3 rows" in printed and "operator_command.csv: 1 rows" in printed
    header, rows = _read_csv(out / "status.csv")
    assert {"t_s", "state", "age_ticks_l_knee", "missed_imu", "lease_age_s"} <= set(header)
    assert [r[header.index("age_ticks_l_knee")] for r in rows] == ["0", "1", "2"]
    header, rows = _read_csv(out / "operator_command.csv")
    row = dict(zip(header, rows[0]))
    assert row["command"] == "walk" and row["step_length_m"] == "0.1" and "auth" not in header
    header, rows = _read_csv(out / "operator_ack.csv")
    assert dict(zip(header, rows[0]))["accepted"] == "True"


def test_unlisted_fields_get_a_column(monkeypatch):
    from hil import export
    from lcmtypes.hubo_lcm import command_ack_t
    spec = [s for s in export.SPECS["command_ack_t"] if s[0] != "reason"]
    monkeypatch.setitem(export.SPECS, "command_ack_t", spec + [("gone_in_this_version", "s", None)])
    m = command_ack_t()
    m.reason = "why"
    row = export.columns_of(m)
    assert row["reason"] == "why" and not any(k.startswith("gone") for k in row)
