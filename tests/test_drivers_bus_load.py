"""Bus budget: the frame-time formulas, the shipped layouts' load and the CLI's
JSON line."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from drivers import bus_load
from drivers.bus_config import load_bus_config

ROOT = Path(__file__).resolve().parents[1]


def test_classic_worst_case_bits():
    assert bus_load.classic_frame_bits(8) == 135
    assert bus_load.classic_frame_bits(1) == 65
    assert bus_load.classic_frame_bits(0) == 55
    assert bus_load.classic_frame_bits(7) == 125


def test_fd_frame_bits_and_time():
    nominal, data = bus_load.fd_frame_bits(8)
    assert (nominal, data) == (34, 113)
    assert bus_load.fd_frame_bits(64)[1] == 5 + 512 + (5 + 512 - 1) // 4 + 4 + 21 + 7
    cfg = load_bus_config(ROOT / "config/buses_fd.toml")
    assert bus_load.frame_time_s(8, cfg.buses[0]) == pytest.approx(34e-6 + 113 / 5e6)


def test_default_layout_within_half_load_at_500_hz(capsys):
    assert bus_load.main(["--config", str(ROOT / "config/buses.toml"), "--rate", "500",
                          "--json", "--max-load", "50"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    report = json.loads(out[-1])
    assert report["rate_hz"] == 500
    assert report["max_load_pct"] <= 50.0
    assert report["max_peak_load_pct"] <= 50.0
    names = [b["name"] for b in report["buses"]]
    assert names == ["leg_l_upper", "leg_l_lower", "leg_r_upper", "leg_r_lower", "ft", "imu"]
    leg = report["buses"][0]
    assert leg["frames_per_tick"] == pytest.approx(1 + 3 + 3 + 3 * 10 / 500)
    assert leg["load_pct"] == pytest.approx((65 + 6 * 135 + 0.06 * 125) * 500 / 1e6 * 100,
                                            abs=0.01)
    assert report["buses"][4]["frames_per_tick"] == 5
    assert report["buses"][5]["frames_per_tick"] == 4
    assert report["max_load_pct"] == max(b["load_pct"] for b in report["buses"])


def test_1khz_needs_fd_classic_is_over_budget(capsys):
    assert bus_load.main(["--rate", "1000", "--json", "--max-load", "50"]) == 1
    classic = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert classic["max_load_pct"] > 80
    assert bus_load.main(["--config", str(ROOT / "config/buses_fd.toml"), "--rate", "1000",
                          "--json", "--max-load", "50"]) == 0
    fd = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert fd["max_peak_load_pct"] < 50


def test_robot_layout_same_load_as_sim():
    a = bus_load.load_report(load_bus_config(ROOT / "config/buses.toml"), 500)
    b = bus_load.load_report(load_bus_config(ROOT / "config/buses_robot.toml"), 500)
    assert [x.load_pct for x in a.buses] == [x.load_pct for x in b.buses]


def test_bad_config_or_rate_is_a_clear_error(tmp_path, capsys):
    assert bus_load.main(["--config", str(tmp_path / "missing.toml")]) == 2
    assert "--config: no such file" in capsys.readouterr().err
    assert bus_load.main(["--rate", "0"]) == 2
    assert "--rate: must be a finite number in [1.0, 10000.0] Hz" in capsys.readouterr().err


def test_grouped_layout_counts_the_grouped_fd_frames(capsys):
    assert bus_load.main(["--config", str(ROOT / "config/buses_fd_grouped.toml"), "--rate",
                          "1000", "--json", "--max-load", "50"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert out[0].endswith(", grouped layout")
    g = json.loads(out[-1])
    assert g["layout"] == "grouped"
    leg, ft, imu = g["buses"][0], g["buses"][4], g["buses"][5]
    assert {f["kind"]: f["per_tick"] for f in leg["frames"]} == {
        "sync": 1, "board_cmd": 1, "board_fb": 1, "motor_status": 0.03}
    assert [(f["kind"], f["dlc"], f["per_tick"]) for f in ft["frames"]] == [
        ("sync", 1, 1), ("ft_wrench", 16, 2)]
    assert [(f["kind"], f["dlc"]) for f in imu["frames"]] == [("sync", 1), ("imu_all", 24)]
    cfg = load_bus_config(ROOT / "config/buses_fd_grouped.toml")
    t24, t8 = bus_load.frame_time_s(24, cfg.buses[0]), bus_load.frame_time_s(8, cfg.buses[0])
    assert leg["busy_us_per_tick"] == pytest.approx(
        (bus_load.frame_time_s(1, cfg.buses[0]) + 2 * t24
         + 0.03 * bus_load.frame_time_s(7, cfg.buses[0])) * 1e6, abs=0.01)
    assert t24 < 3 * t8               # one board frame is cheaper than its 3 motor frames
    per_joint = bus_load.load_report(load_bus_config(ROOT / "config/buses_fd.toml"), 1000)
    assert g["max_load_pct"] < per_joint.max_load_pct
