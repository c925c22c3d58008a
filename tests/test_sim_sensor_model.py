"""The one sensor model (``sim_target.sensor_model``) of direct mode and of the fake
robot on CAN: its random stream, its encoder models, and the CAN emulator sampling the
plant through it (the same noise as direct mode for the same figures and seed)."""
from __future__ import annotations

import dataclasses
import uuid

import numpy as np
import pytest

from robot.types import N_JOINTS
from sim_target.can_emulator import CanEmulator
from sim_target.emulator_config import EmulatorConfig
from sim_target.sensor_model import (EXACT, LAYOUT, NoiseParams, SensorModel, SensorNoise,
                                     quat_mul)
from tests.test_can_fakeplant import FakePlant
from tests.test_can_robot_bus import base_config


def _sample():
    return FakePlant(q0=0.1).sensors(0.0)


def test_scale_zero_is_ideal_sensors_and_draws_nothing():
    m = SensorModel(NoiseParams(), 0.0, 4)
    s = _sample()
    assert m.apply(s) is s and m.draw() is None
    state = m.rng.bit_generator.state
    m.apply(s)
    assert m.rng.bit_generator.state == state


@pytest.mark.parametrize("quantise", [True, False])
def test_one_draw_per_sample_in_the_layout_order(quantise):
    p = NoiseParams() if quantise else dataclasses.replace(NoiseParams(), encoder_resolution_rad=0.0,
                                                           q_rad=0.01)
    m = SensorModel(p, 2.0, 9)
    n = m.draw()
    z = np.random.default_rng(9).standard_normal(sum(k for _, k in LAYOUT[quantise]))
    o = 0
    for name, k in LAYOUT[quantise]:
        got = n.q if name == "q" else n.dtheta if name == "quat" else getattr(n, name)
        sigma = {"q": p.q_rad, "qd": p.qd_rad_s, "tau": p.tau_nm, "quat": p.quat_rad,
                 "gyro": p.gyro_rad_s, "accel": p.accel_m_s2}.get(name)
        if name == "ft":
            sigma = np.array(([p.force_n] * 3 + [p.torque_nm] * 3) * 2)
        np.testing.assert_array_equal(got, z[o:o + k] * (sigma * 2.0 if name != "ft" else sigma * 2.0))
        o += k
    assert (n.q is None) == quantise


def test_quantised_encoders_and_the_noisy_channels():
    p = NoiseParams()
    s = _sample()
    out = SensorModel(p, 1.0, 0).apply(s)
    res = p.encoder_resolution_rad
    np.testing.assert_array_equal(out.q, np.round(s.q / res) * res)
    assert not np.array_equal(out.qd, s.qd) and not np.array_equal(out.ft_left.force, s.ft_left.force)
    assert np.linalg.norm(out.imu.quat_wxyz) == pytest.approx(1.0)
    # the same seed, the same samples
    again = SensorModel(p, 1.0, 0).apply(s)
    np.testing.assert_array_equal(out.tau, again.tau)
    np.testing.assert_array_equal(out.imu.gyro, again.imu.gyro)


def test_q_noise_only_without_quantisation():
    with pytest.raises(ValueError, match="q_rad = 0.01 needs encoder_resolution_rad = 0"):
        NoiseParams(q_rad=0.01)
    with pytest.raises(ValueError, match="NoiseParams.qd_rad_s must be a finite number >= 0"):
        NoiseParams(qd_rad_s=float("nan"))
    with pytest.raises(ValueError, match="noise scale must be a finite number >= 0"):
        SensorModel(NoiseParams(), float("inf"), 0)


def test_ft_bias_is_constant_per_sensor_and_scaled():
    p = dataclasses.replace(EXACT, force_bias_n=10.0, torque_bias_nm=1.0)
    m = SensorModel(p, 1.0, 5)
    s = _sample()
    a, b = m.apply(s), m.apply(s)
    z = np.random.default_rng([5, 2]).normal(0.0, 1.0, 6)
    np.testing.assert_allclose(a.ft_left.force - s.ft_left.force, z[:3] * 10.0)
    np.testing.assert_array_equal(a.ft_left.force, b.ft_left.force)       # constant
    assert not np.allclose(a.ft_left.force - s.ft_left.force, a.ft_right.force - s.ft_right.force)


def test_quat_mul_identity_and_inverse():
    q = np.array([np.cos(0.3), np.sin(0.3), 0.0, 0.0])
    np.testing.assert_allclose(quat_mul(q, [1.0, 0.0, 0.0, 0.0]), q)
    np.testing.assert_allclose(quat_mul(q, q * [1, -1, -1, -1]), [1.0, 0.0, 0.0, 0.0], atol=1e-15)


def _emulator(noise: SensorNoise) -> tuple[CanEmulator, FakePlant]:
    cfg = base_config().as_virtual(f"sm-{uuid.uuid4().hex}")
    plant = FakePlant(q0=0.1)
    return CanEmulator(plant, cfg, EmulatorConfig(noise=noise)), plant


def test_the_fake_robot_samples_with_the_noise_of_direct_mode():
    """``hil sim --noise-scale 1 --seed 3`` gives the emulator direct mode's sensor
    model: the same numbers as ``SensorModel(NoiseParams(), 1, 3)`` on the same sample."""
    emu, plant = _emulator(SensorNoise(NoiseParams(), 1.0, 3))
    direct = SensorModel(NoiseParams(), 1.0, 3)
    try:
        for step in range(1, 6):
            s = plant.sensors(plant.time)
            want = direct.apply(s)
            motors, fts, (quat, gyro, accel) = emu.adapter.measure(step)
            order = emu.adapter.motor_order
            assert [v[0] for v in motors] == [want.q[m.index] for m in order]
            assert [v[1] for v in motors] == [want.qd[m.index] for m in order]
            assert [v[2] for v in motors] == [want.tau[m.index] for m in order]
            for ft, raw, _ in fts:
                w = want.ft_left if ft.spec.name == "left" else want.ft_right
                assert raw.tolist() == list(w.force) + list(w.torque)
            assert quat == want.imu.quat_wxyz.tolist() and gyro == want.imu.gyro.tolist()
            assert accel == want.imu.accel.tolist()
            plant.advance(0.002)
    finally:
        emu.close()


def test_the_fake_robot_with_exact_sensors_samples_the_truth():
    emu, plant = _emulator(SensorNoise())          # EXACT figures: zero noise, still drawn
    try:
        s = plant.sensors(plant.time)
        motors, fts, (quat, gyro, accel) = emu.adapter.measure(1)
        assert [v[0] for v in motors] == [s.q[m.index] for m in emu.adapter.motor_order]
        assert len(motors) == N_JOINTS and gyro == list(s.imu.gyro)
        assert quat == pytest.approx(list(s.imu.quat_wxyz))
    finally:
        emu.close()
