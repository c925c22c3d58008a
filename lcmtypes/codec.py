"""Conversions between the typed dataclasses and the generated LCM types.

``*_to_lcm`` build a message (checking array sizes), ``*_from_lcm`` read one.
Commands are validated both ways: a sender cannot emit an invalid command, and a
received one raises :class:`~lcmtypes.messages.CommandError` (field, value,
limit) which the receiver turns into a refusing ack.

:func:`encode` / :func:`decode` dispatch on the dataclass type / the LCM
fingerprint, for code that handles several message kinds (publisher, logs).
"""
from __future__ import annotations

import time

import numpy as np

from robot.types import ANKLE_INDEX, N_JOINTS, SensorData, Telemetry
from lcmtypes.hubo_lcm import (command_ack_t, controller_status_t, controller_telemetry_t,
                               operator_command_t, sim_command_t, sim_ground_truth_t)
from lcmtypes.messages import (LIMITS, CommandAck, CommandLimits, ControllerState,
                               ControllerStatus, DeviceHealth, GroundTruth, LoopStats,
                               LoopTiming, OperatorCommand, OperatorCommandKind, PushParams,
                               SimCommand, SimCommandKind, TelemetrySample, _finite, _kind)

LCM_TYPES = (controller_telemetry_t, controller_status_t, operator_command_t, command_ack_t,
             sim_command_t, sim_ground_truth_t)
_BY_FINGERPRINT = {t._get_packed_fingerprint(): t for t in LCM_TYPES}


def now_utime() -> int:
    return time.time_ns() // 1000


def _vec(a, n: int, name: str) -> list[float]:
    v = np.asarray(a, dtype=float).ravel()
    if v.size != n:
        raise ValueError(f"{name}: expected {n} values, got {v.size}")
    return v.tolist()


def _arr(x) -> np.ndarray:
    return np.array(x, dtype=float)


# ---------------------------------------------------------------- telemetry
def telemetry_to_lcm(tel: Telemetry, sensors: SensorData | None = None,
                     timing: LoopTiming | None = None, *, tick: int = 0, seq: int = 0,
                     utime: int | None = None) -> controller_telemetry_t:
    m = controller_telemetry_t()
    m.utime = now_utime() if utime is None else int(utime)
    m.seq = int(seq)
    m.tick = int(tick)
    m.t = float(tel.t)
    m.phase = int(tel.phase)
    m.support = int(tel.support)
    m.step_index = int(tel.step_index)
    m.steps_completed = int(tel.steps_completed)
    m.zmp_alpha = float(tel.zmp_alpha)
    for name in ("czmp_raw", "czmp", "zmp", "cp", "cp_ref", "com_vel", "dp_czmp",
                 "delta_xi_eos", "xi_eos"):
        setattr(m, name, _vec(getattr(tel, name), 2, name))
    for name in ("com", "foot_l_des", "foot_r_des", "foot_l", "foot_r"):
        setattr(m, name, _vec(getattr(tel, name), 3, name))
    m.delta_t = float(tel.delta_t)
    m.ankle_tau_des = _vec(tel.ankle_tau_des, 4, "ankle_tau_des")
    if sensors is not None:
        tau = np.asarray(sensors.tau, dtype=float)
        m.q = _vec(sensors.q, N_JOINTS, "q")
        m.qd = _vec(sensors.qd, N_JOINTS, "qd")
        m.tau = _vec(tau, N_JOINTS, "tau")
        m.ankle_tau_meas = tau[list(ANKLE_INDEX)].tolist()
    if timing is not None:
        m.lateness_us = float(timing.lateness_us)
        m.compute_us = float(timing.compute_us)
        m.overruns = int(timing.overruns)
    return m


def telemetry_from_lcm(m: controller_telemetry_t) -> TelemetrySample:
    tel = Telemetry(
        t=m.t, phase=m.phase, support=m.support, step_index=m.step_index,
        com=_arr(m.com), com_vel=_arr(m.com_vel), cp=_arr(m.cp), cp_ref=_arr(m.cp_ref),
        czmp_raw=_arr(m.czmp_raw), czmp=_arr(m.czmp), zmp=_arr(m.zmp),
        dp_czmp=_arr(m.dp_czmp), delta_xi_eos=_arr(m.delta_xi_eos), delta_t=m.delta_t,
        xi_eos=_arr(m.xi_eos), foot_l=_arr(m.foot_l), foot_r=_arr(m.foot_r),
        foot_l_des=_arr(m.foot_l_des), foot_r_des=_arr(m.foot_r_des),
        ankle_tau_des=_arr(m.ankle_tau_des), zmp_alpha=m.zmp_alpha,
        steps_completed=m.steps_completed)
    return TelemetrySample(tel, _arr(m.q), _arr(m.qd), _arr(m.tau), _arr(m.ankle_tau_meas),
                           LoopTiming(m.lateness_us, m.compute_us, m.overruns),
                           tick=m.tick, seq=m.seq, utime=m.utime)


# ---------------------------------------------------------------- status
def status_to_lcm(s: ControllerStatus, *, seq: int = 0,
                  utime: int | None = None) -> controller_status_t:
    m = controller_status_t()
    m.utime = now_utime() if utime is None else int(utime)
    m.seq = int(seq)
    m.t = float(s.t)
    m.tick = int(s.tick)
    code = s.state_code if s.state_code is not None else ControllerState.from_name(s.state)
    m.state_code = int(code)
    m.state = str(s.state)
    m.fault_reason = str(s.fault_reason)
    m.last_transition = str(s.last_transition)
    m.read_only = bool(s.read_only)
    m.n_devices = len(s.devices)
    m.device_names = [str(d.name) for d in s.devices]
    m.age_ticks = [int(d.age_ticks) for d in s.devices]
    m.missed = [int(d.missed) for d in s.devices]
    m.error_frames = [int(d.error_frames) for d in s.devices]
    m.conflicts = [int(d.conflicts) for d in s.devices]
    m.frames_malformed = int(s.frames_malformed)
    m.lease_id = int(s.lease_id)
    m.lease_operator = str(s.lease_operator)
    m.lease_age_s = float(s.lease_age_s)
    m.commands_refused = int(s.commands_refused)
    m.auth_failures = int(s.auth_failures)
    lp = s.loop
    m.ticks = int(lp.ticks)
    m.compute_us_p50 = float(lp.compute_us_p50)
    m.compute_us_p99 = float(lp.compute_us_p99)
    m.compute_us_max = float(lp.compute_us_max)
    m.lateness_us_p99 = float(lp.lateness_us_p99)
    m.lateness_us_max = float(lp.lateness_us_max)
    m.overruns = int(lp.overruns)
    m.telemetry_drops = int(s.telemetry_drops)
    return m


def status_from_lcm(m: controller_status_t) -> ControllerStatus:
    try:
        code = ControllerState(m.state_code)
    except ValueError:
        code = ControllerState.UNKNOWN
    devices = [DeviceHealth(n, a, mi, e, c) for n, a, mi, e, c in
               zip(m.device_names, m.age_ticks, m.missed, m.error_frames, m.conflicts)]
    loop = LoopStats(m.ticks, m.compute_us_p50, m.compute_us_p99, m.compute_us_max,
                     m.lateness_us_p99, m.lateness_us_max, m.overruns)
    return ControllerStatus(m.state, code, m.fault_reason, devices, loop, m.t, m.tick,
                            m.telemetry_drops, m.frames_malformed, m.lease_id, m.lease_operator,
                            m.lease_age_s, m.commands_refused, m.auth_failures,
                            m.last_transition, bool(m.read_only))


# ---------------------------------------------------------------- operator commands
def operator_command_to_lcm(cmd: OperatorCommand, *, seq: int = 0, utime: int | None = None,
                            limits: CommandLimits = LIMITS) -> operator_command_t:
    c = cmd.validate(limits)
    m = operator_command_t()
    m.utime = now_utime() if utime is None else int(utime)
    m.seq = int(seq)
    m.request_id = c.request_id
    m.command = c.command.value
    m.steps = c.steps
    m.step_length = c.step_length
    m.step_width = 0.0 if c.step_width is None else c.step_width
    m.step_time = 0.0 if c.step_time is None else c.step_time
    if c.push is not None:
        m.impulse_ns, m.push_direction, m.push_duration_s = (c.push.impulse_ns,
                                                             c.push.direction, c.push.duration_s)
    m.lease_id = c.lease_id
    m.operator_name = c.operator
    m.auth_len, m.auth = 0, b""
    return m


def operator_command_from_lcm(m: operator_command_t,
                              limits: CommandLimits = LIMITS) -> OperatorCommand:
    """Validated command; raises CommandError (the receiver acks the refusal)."""
    kind = _kind(OperatorCommandKind, m.command, "command")
    # "0 = configured" on the wire; NaN/inf are errors, not "configured"
    sw = _finite("step_width", m.step_width)
    st = _finite("step_time", m.step_time)
    push = None
    if kind is OperatorCommandKind.PUSH:
        push = PushParams(m.impulse_ns, m.push_direction, m.push_duration_s)
    cmd = OperatorCommand(kind, m.request_id, m.steps, m.step_length,
                          None if sw == 0.0 else sw, None if st == 0.0 else st, push,
                          m.lease_id, m.operator_name)
    return cmd.validate(limits)


# ---------------------------------------------------------------- acks
def ack_to_lcm(a: CommandAck, *, seq: int = 0, utime: int | None = None) -> command_ack_t:
    m = command_ack_t()
    m.utime = now_utime() if utime is None else int(utime)
    m.seq = int(seq)
    m.lease_id = int(a.lease_id)
    m.request_id = int(a.request_id)
    m.accepted = bool(a.accepted)
    m.reason = str(a.reason)
    return m


def ack_from_lcm(m: command_ack_t) -> CommandAck:
    return CommandAck(m.request_id, bool(m.accepted), m.reason, m.lease_id)


# ---------------------------------------------------------------- sim commands
def sim_command_to_lcm(cmd: SimCommand, *, seq: int = 0, utime: int | None = None,
                       limits: CommandLimits = LIMITS) -> sim_command_t:
    c = cmd.validate(limits)
    m = sim_command_t()
    m.utime = now_utime() if utime is None else int(utime)
    m.seq = int(seq)
    m.request_id = c.request_id
    m.command = c.command.value
    if c.push is not None:
        m.impulse_ns, m.direction, m.duration_s = (c.push.impulse_ns, c.push.direction,
                                                   c.push.duration_s)
    m.terrain_seed = c.terrain_seed
    m.block_height = c.block_height
    return m


def sim_command_from_lcm(m: sim_command_t, limits: CommandLimits = LIMITS) -> SimCommand:
    kind = _kind(SimCommandKind, m.command, "command")
    push = PushParams(m.impulse_ns, m.direction, m.duration_s) \
        if kind is SimCommandKind.PUSH else None
    return SimCommand(kind, m.request_id, push, m.terrain_seed, m.block_height).validate(limits)


# ---------------------------------------------------------------- ground truth
def ground_truth_to_lcm(g: GroundTruth, *, seq: int = 0,
                        utime: int | None = None) -> sim_ground_truth_t:
    m = sim_ground_truth_t()
    m.utime = now_utime() if utime is None else int(utime)
    m.seq = int(seq)
    m.sim_time = float(g.sim_time)
    m.com = _vec(g.com, 3, "com")
    m.com_vel = _vec(g.com_vel, 3, "com_vel")
    m.cp = _vec(g.cp, 2, "cp")
    m.contact_left = bool(g.contact_left)
    m.contact_right = bool(g.contact_right)
    m.fallen = bool(g.fallen)
    return m


def ground_truth_from_lcm(m: sim_ground_truth_t) -> GroundTruth:
    return GroundTruth(m.sim_time, _arr(m.com), _arr(m.com_vel), _arr(m.cp),
                       bool(m.contact_left), bool(m.contact_right), bool(m.fallen))


# ---------------------------------------------------------------- dispatch
_TO = {ControllerStatus: status_to_lcm, OperatorCommand: operator_command_to_lcm,
       CommandAck: ack_to_lcm, SimCommand: sim_command_to_lcm, GroundTruth: ground_truth_to_lcm}
_FROM = {controller_telemetry_t: telemetry_from_lcm, controller_status_t: status_from_lcm,
         operator_command_t: operator_command_from_lcm, command_ack_t: ack_from_lcm,
         sim_command_t: sim_command_from_lcm, sim_ground_truth_t: ground_truth_from_lcm}


def to_lcm(obj, *, seq: int = 0, utime: int | None = None):
    """The LCM message of any typed message (Telemetry without sensors/timing)."""
    if isinstance(obj, Telemetry):
        return telemetry_to_lcm(obj, seq=seq, utime=utime)
    try:
        fn = _TO[type(obj)]
    except KeyError:
        raise TypeError(f"no LCM type for {type(obj).__name__}") from None
    return fn(obj, seq=seq, utime=utime)


def encode(obj, *, seq: int = 0, utime: int | None = None) -> bytes:
    return to_lcm(obj, seq=seq, utime=utime).encode()


def lcm_type_of(data: bytes):
    """The generated class of an encoded message (by fingerprint), or None."""
    return _BY_FINGERPRINT.get(bytes(data[:8]))


def decode_lcm(data: bytes):
    """The generated LCM object of an encoded message; ValueError if unknown."""
    t = lcm_type_of(data)
    if t is None:
        raise ValueError("not a hubo_lcm message (unknown fingerprint)")
    return t.decode(data)


def decode(data: bytes):
    """The typed message of an encoded one (commands are validated)."""
    m = decode_lcm(data)
    return _FROM[type(m)](m)
