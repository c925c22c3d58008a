"""Typed dataclasses <-> LCM messages, and validation of incoming commands."""
from __future__ import annotations

import math

import numpy as np
import pytest

from robot.types import (ANKLE_INDEX, Gait, ImuData, N_JOINTS, SensorData, Telemetry,
                               Wrench)
from lcmtypes import codec
from lcmtypes.hubo_lcm import (controller_telemetry_t, operator_command_t, sim_command_t)
from lcmtypes.messages import (CommandAck, CommandError, CommandLimits, ControllerState,
                               ControllerStatus, DeviceHealth, GroundTruth, LoopStats,
                               LoopTiming, OperatorCommand, OperatorCommandKind as K,
                               PushParams, SimCommand, SimCommandKind as SK)


def make_telemetry(t: float = 1.5) -> Telemetry:
    r = np.random.default_rng(3)
    return Telemetry(t=t, phase=3, support=1, step_index=4, com=r.normal(size=3),
                     com_vel=r.normal(size=2), cp=r.normal(size=2), cp_ref=r.normal(size=2),
                     czmp_raw=r.normal(size=2), czmp=r.normal(size=2), zmp=r.normal(size=2),
                     dp_czmp=r.normal(size=2), delta_xi_eos=r.normal(size=2), delta_t=-0.04,
                     xi_eos=r.normal(size=2), foot_l=r.normal(size=3), foot_r=r.normal(size=3),
                     foot_l_des=r.normal(size=3), foot_r_des=r.normal(size=3),
                     ankle_tau_des=r.normal(size=4), zmp_alpha=0.3, steps_completed=3)


def make_sensors() -> SensorData:
    q = np.arange(N_JOINTS) * 0.1
    return SensorData(t=1.5, q=q, qd=-q, tau=q * 10, ft_left=Wrench.zero(),
                      ft_right=Wrench.zero(),
                      imu=ImuData(np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3)))


def test_telemetry_round_trip_with_sensors_and_timing():
    tel, sens = make_telemetry(), make_sensors()
    m = codec.telemetry_to_lcm(tel, sens, LoopTiming(12.5, 310.0, 2), tick=99, seq=5,
                               utime=1000)
    s = codec.telemetry_from_lcm(controller_telemetry_t.decode(m.encode()))
    for f in ("com", "com_vel", "cp", "cp_ref", "czmp_raw", "czmp", "zmp", "dp_czmp",
              "delta_xi_eos", "xi_eos", "foot_l", "foot_r", "foot_l_des", "foot_r_des",
              "ankle_tau_des"):
        np.testing.assert_array_equal(getattr(s.telemetry, f), getattr(tel, f), err_msg=f)
    for f in ("t", "phase", "support", "step_index", "delta_t", "zmp_alpha", "steps_completed"):
        assert getattr(s.telemetry, f) == getattr(tel, f), f
    np.testing.assert_array_equal(s.q, sens.q)
    np.testing.assert_array_equal(s.qd, sens.qd)
    np.testing.assert_array_equal(s.tau, sens.tau)
    np.testing.assert_array_equal(s.ankle_tau_meas, sens.tau[list(ANKLE_INDEX)])
    assert s.timing == LoopTiming(12.5, 310.0, 2)
    assert (s.tick, s.seq, s.utime) == (99, 5, 1000)


def test_telemetry_without_sensors_has_zero_joint_state():
    s = codec.decode(codec.encode(Telemetry(t=0.2)))
    assert s.telemetry.t == 0.2 and not s.q.any() and s.timing.overruns == 0


def test_telemetry_wrong_array_size_names_the_field():
    tel = make_telemetry()
    tel.cp = np.zeros(3)
    with pytest.raises(ValueError, match="cp: expected 2 values, got 3"):
        codec.telemetry_to_lcm(tel)


def test_status_round_trip():
    st = ControllerStatus(
        state="walk", fault_reason="", t=3.0, tick=1500, telemetry_drops=4,
        devices=[DeviceHealth("l_knee", 0, 2, 0), DeviceHealth("ft_left", 3, 10, 1)],
        loop=LoopStats.from_samples([100, 200, 300, 400], [5, 6, 7, 80], overruns=1))
    back = codec.decode(codec.encode(st))
    assert back.state == "walk" and back.state_code is ControllerState.WALK
    assert back.devices == st.devices and back.tick == 1500 and back.telemetry_drops == 4
    assert back.loop.ticks == 4 and back.loop.compute_us_max == 400 and back.loop.overruns == 1
    assert back.loop.compute_us_p50 == 250 and back.loop.lateness_us_max == 80


def test_status_unknown_state_name_maps_to_unknown_code():
    back = codec.decode(codec.encode(ControllerStatus(state="homing")))
    assert back.state == "homing" and back.state_code is ControllerState.UNKNOWN


def test_ground_truth_and_ack_round_trip():
    g = GroundTruth(2.0, np.array([0.1, 0.0, 0.85]), np.array([0.2, 0, 0]),
                    np.array([0.16, 0.0]), True, False, False)
    b = codec.decode(codec.encode(g))
    np.testing.assert_array_equal(b.com, g.com)
    assert (b.sim_time, b.contact_left, b.contact_right, b.fallen) == (2.0, True, False, False)
    a = codec.decode(codec.encode(CommandAck(9, False, "nope")))
    assert a == CommandAck(9, False, "nope")


def test_operator_walk_round_trip_and_intent():
    cmd = OperatorCommand(K.WALK, request_id=12, steps=10, step_length=0.2, step_time=0.8)
    back = codec.decode(codec.encode(cmd))
    assert back == OperatorCommand(K.WALK, 12, 10, 0.2, None, 0.8, None)
    it = back.to_intent()
    assert it.gait is Gait.WALK and it.steps == 10 and it.step_length == 0.2
    assert it.step_width is None and it.step_time == 0.8
    assert OperatorCommand(K.STOP).to_intent().stop is True
    assert OperatorCommand(K.STAND).to_intent().gait is Gait.STAND
    assert OperatorCommand(K.ESTOP).to_intent() is None


def test_push_round_trip_operator_and_sim():
    p = PushParams(30.0, "left", 0.1)
    back = codec.decode(codec.encode(OperatorCommand(K.PUSH, 3, push=p)))
    assert back.push == p and back.push.force_n() == pytest.approx(300.0)
    np.testing.assert_array_equal(back.push.direction_vector(), [0.0, 1.0])
    s = codec.decode(codec.encode(SimCommand(SK.PUSH, 4, push=p)))
    assert s.push == p and s.command is SK.PUSH
    t = codec.decode(codec.encode(SimCommand(SK.TERRAIN, 5, terrain_seed=7, block_height=0.02)))
    assert (t.terrain_seed, t.block_height, t.push) == (7, 0.02, None)


def _op_wire(**kw) -> operator_command_t:
    m = operator_command_t()
    m.request_id = 1
    m.command = "walk"
    m.push_direction = "forward"
    m.push_duration_s = 0.1
    for k, v in kw.items():
        setattr(m, k, v)
    return m


@pytest.mark.parametrize("fields, field, limit", [
    (dict(command="dance"), "command", "expected one of stand|walk|stop|estop|clear|push"),
    (dict(command=""), "command", "unknown command"),
    (dict(step_length=0.36), "step_length", "[-0.35, 0.35] m"),
    (dict(step_length=-0.5), "step_length", "[-0.35, 0.35] m"),
    (dict(step_length=math.nan), "step_length", "finite"),
    (dict(step_length=math.inf), "step_length", "finite"),
    (dict(step_width=math.nan), "step_width", "finite"),
    (dict(step_width=0.9), "step_width", "[0.05, 0.5] m"),
    (dict(step_time=0.1), "step_time", "[0.3, 3] s"),
    (dict(step_time=-math.inf), "step_time", "finite"),
    (dict(steps=-1), "steps", "[0, 1000]"),
    (dict(steps=5000), "steps", "[0, 1000]"),
    (dict(command="push", impulse_ns=0.0), "impulse_ns", "(0, 200] N*s"),
    (dict(command="push", impulse_ns=-3.0), "impulse_ns", "(0, 200] N*s"),
    (dict(command="push", impulse_ns=250.0), "impulse_ns", "(0, 200] N*s"),
    (dict(command="push", impulse_ns=math.nan), "impulse_ns", "finite"),
    (dict(command="push", impulse_ns=30.0, push_duration_s=0.0), "duration_s", "(0, 1] s"),
    (dict(command="push", impulse_ns=30.0, push_duration_s=1.5), "duration_s", "(0, 1] s"),
    (dict(command="push", impulse_ns=30.0, push_direction="up"), "direction",
     "forward|backward|left|right"),
])
def test_invalid_operator_commands_name_field_and_limit(fields, field, limit):
    with pytest.raises(CommandError) as ei:
        codec.operator_command_from_lcm(_op_wire(**fields))
    assert ei.value.field == field
    assert str(ei.value).startswith(field + "=")
    assert limit in str(ei.value)


def test_irrelevant_push_fields_do_not_matter_for_walk():
    c = codec.operator_command_from_lcm(_op_wire(impulse_ns=0.0, push_direction=""))
    assert c.command is K.WALK and c.push is None


def test_command_words_are_case_and_space_insensitive():
    assert codec.operator_command_from_lcm(_op_wire(command=" Stand ")).command is K.STAND


@pytest.mark.parametrize("fields, field", [
    (dict(command="jump"), "command"),
    (dict(command="push", impulse_ns=201.0, direction="left", duration_s=0.1), "impulse_ns"),
    (dict(command="push", impulse_ns=20.0, direction="left", duration_s=0.0), "duration_s"),
    (dict(command="terrain", block_height=0.2), "block_height"),
    (dict(command="terrain", block_height=math.nan), "block_height"),
])
def test_invalid_sim_commands(fields, field):
    m = sim_command_t()
    m.request_id = 2
    for k, v in fields.items():
        setattr(m, k, v)
    with pytest.raises(CommandError) as ei:
        codec.sim_command_from_lcm(m)
    assert ei.value.field == field


def test_sender_cannot_encode_an_invalid_command():
    with pytest.raises(CommandError, match="step_length"):
        codec.encode(OperatorCommand(K.WALK, step_length=1.0))
    with pytest.raises(CommandError, match="impulse_ns"):
        codec.encode(OperatorCommand(K.PUSH))           # push without parameters
    with pytest.raises(CommandError, match="request_id"):
        codec.encode(OperatorCommand(K.STAND, request_id=1.5))


def test_limits_are_configurable():
    lim = CommandLimits(step_length_max_m=0.1)
    with pytest.raises(CommandError, match=r"\[-0.1, 0.1\] m"):
        codec.operator_command_from_lcm(_op_wire(step_length=0.2), lim)


def test_decode_rejects_foreign_bytes():
    with pytest.raises(ValueError, match="unknown fingerprint"):
        codec.decode(b"\x00" * 16)
    assert codec.lcm_type_of(codec.encode(Telemetry())) is controller_telemetry_t
    with pytest.raises(TypeError):
        codec.encode(object())
