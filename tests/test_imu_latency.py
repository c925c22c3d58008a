"""The IMU sample carried forward over its age (hil.control.imu_latency), and what it
buys over the CAN path: the fake robot's IMU two ticks late costs the paper's 30 Ns
lateral push a step and a larger CP error; carried forward, the run recovers in direct
mode's steps, its peak CP error within 1 % of direct mode's."""
from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hil.control.imu_latency import carry_forward, with_imu_carried_forward
from robot.types import ImuData

ROOT = Path(__file__).resolve().parents[1]


def _wxyz(r: Rotation) -> np.ndarray:
    x, y, z, w = r.as_quat()
    return np.array((w, x, y, z))


@pytest.mark.parametrize("rate", [(0.0, 0.0, 1.5), (0.8, -0.3, 0.2), (-2.0, 1.0, 4.0)])
@pytest.mark.parametrize("age", [0.002, 0.004, 0.03])
def test_a_constant_body_rate_carries_the_orientation_exactly(rate, age):
    q0 = Rotation.from_euler("xyz", (0.1, -0.2, 0.7))
    w = np.array(rate)
    truth = q0 * Rotation.from_rotvec(w * age)      # body rate: turn about the body axes
    got = carry_forward(ImuData(_wxyz(q0), w, np.zeros(3)), age)
    assert np.allclose(got.quat_wxyz, _wxyz(truth), atol=1e-12) or np.allclose(-got.quat_wxyz, _wxyz(truth),
                                                                                atol=1e-12)
    assert np.array_equal(got.gyro, w)               # the rate as sampled (not extrapolated)


def test_no_age_no_rate_or_a_non_finite_rate_leave_the_sample_as_it_is():
    imu = ImuData(np.array((1.0, 0.0, 0.0, 0.0)), np.array((0.5, 0.0, 0.0)), np.zeros(3))
    assert carry_forward(imu, 0.0) is imu
    still = ImuData(imu.quat_wxyz, np.zeros(3), imu.accel)
    assert carry_forward(still, 0.002) is still
    bad = ImuData(imu.quat_wxyz, np.array((math.nan, 0.0, 0.0)), imu.accel)
    assert carry_forward(bad, 0.002) is bad          # the safety monitor faults on it first
    from robot.types import SensorData, Wrench
    s = SensorData(0.0, np.zeros(12), np.zeros(12), np.zeros(12), Wrench(np.zeros(3), np.zeros(3)),
                   Wrench(np.zeros(3), np.zeros(3)), imu)
    assert with_imu_carried_forward(s, 0.0) is s
    moved = with_imu_carried_forward(s, 0.01)
    assert moved is not s and s.imu is imu and not np.array_equal(moved.imu.quat_wxyz, imu.quat_wxyz)


def _push_30_left(transport: str):
    from hil.scenarios import ScenarioOptions, run_push
    r = run_push("left", 30.0, 0.1, 0.5, False, 12, ScenarioOptions(seed=0, noise_scale=0.0, transport=transport))
    assert r.survived, r.reason
    return r.extra["steps_to_recover"], r.max_cp_error_m


def test_over_can_an_imu_two_ticks_late_costs_the_push_steps_unless_carried_forward(tmp_path, monkeypatch):
    import hil.can_loop as can_loop
    cfg = tmp_path / "sim.toml"
    text = (ROOT / "config" / "sim_can.toml").read_text().replace('buses = "buses.toml"',
                                                                  f'buses = "{ROOT / "config" / "buses.toml"}"')
    assert "imu_ticks = 1" in text
    cfg.write_text(text.replace("imu_ticks = 1", "imu_ticks = 2"))
    steps_direct, peak_direct = _push_30_left("direct")
    monkeypatch.setattr(can_loop, "CanLoop", functools.partial(can_loop.CanLoop, sim_config=str(cfg),
                                                               imu_latency_s=0.0))
    steps_late, peak_late = _push_30_left("can")
    monkeypatch.setattr(can_loop, "CanLoop", functools.partial(can_loop.CanLoop.func, sim_config=str(cfg)))
    steps_fwd, peak_fwd = _push_30_left("can")      # the loop told the fake robot's age: 2 ticks
    assert steps_direct == 1
    assert steps_late > steps_direct and peak_late > 1.05 * peak_direct
    assert steps_fwd == steps_direct and abs(peak_fwd - peak_direct) < 0.01 * peak_direct
