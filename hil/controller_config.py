"""Loading the control core's parameters (config/controller.toml) with their limits.

`LIMITS` is the one table of what every number of controller.toml may be: (lo, hi,
unit). The servo gains and torque limits are bounded by what the motor command
frame can carry (drivers/protocol.py MOTOR_CMD): a value the codec would clip is
refused here instead of being sent as something else. `robot_model` must be an MJCF
file the kinematics loads (it is loaded once, here, so a bad file is a ConfigError,
not a traceback at start-up).
"""
from __future__ import annotations

import dataclasses
import os
import xml.etree.ElementTree as ET

from drivers.protocol import MOTOR_CMD
from hil.control.params import ControllerParams

from robot.config import ROOT, ConfigError, config_path, existing_file, load


def _codec(field: str) -> tuple[float, float]:
    """(one step, largest value) of a MOTOR_CMD field: the smallest non-zero and the
    largest magnitude a command can carry."""
    f = next(f for f in MOTOR_CMD.fields if f.name == field)
    return f.scale, f.maximum


KP_STEP, KP_MAX = _codec("kp")           # N*m/rad
KD_STEP, KD_MAX = _codec("kd")           # N*m*s/rad
TAU_STEP, TAU_MAX = _codec("torque_ff")  # N*m

LIMITS = {
    "rate_hz": (50.0, 2000.0, "Hz"),
    "com_height": (0.5, 1.2, "m"),
    "dT_cpt": (0.02, 0.5, "s"),
    "dT_min": (0.01, 0.3, "s"),
    "kf": (0.0, 2.0, "1"),
    "com_k_per_m": (1.0, 1000.0, "1/s^2"),
    "com_c_per_m": (0.05, 100.0, "1/s"),
    "polygon_margin": (0.0, 0.05, "m"),
    "swing_height": (0.01, 0.2, "m"),
    "swing_lift_time": (0.0, 0.3, "s"),
    "swing_arrive_lead": (0.0, 0.2, "s"),
    "swing_roll_deadband": (0.0, 0.3, "rad"),
    "swing_roll_filter_s": (0.005, 1.0, "s"),
    "swing_roll_ramp_s": (0.0, 0.5, "s"),
    "landing_depth": (0.0, 0.05, "m"),
    "max_late_touchdown": (0.0, 0.5, "s"),
    "ankle_height": (0.0, 0.3, "m"),
    "fdc_gain": (0.0, 0.01, "m/(N*s)"),
    "fdc_time_constant": (0.05, 100.0, "s"),
    "fdc_max": (0.0, 0.1, "m"),
    "support_height_omega": (1.0, 100.0, "rad/s"),
    "cps_resync_error": (0.0, 1.0, "m"),
    "landing_travel_m": (0.0, 1.0, "m"),
    "landing_travel_load": (0.0, 1.0, "1 (fraction of the normal force)"),
    "liftoff_hold_error": (0.0, 0.5, "m"),
    "liftoff_hold_max": (0.0, 2.0, "s"),
    "touchdown_blend_s": (0.0, 0.5, "s"),
    "touchdown_blend_vz": (0.0, 2.0, "m/s"),
    "landing_tilt": (0.0, 0.5, "rad"),
    "landing_cop_range": (0.0, 0.1, "m"),
    "gait.step_time": (0.3, 3.0, "s"),
    "gait.dsp_time": (0.02, 1.0, "s"),
    "gait.start_time": (0.2, 5.0, "s"),
    "gait.stop_time": (0.2, 5.0, "s"),
    "gait.step_width": (0.12, 0.45, "m"),
    "gait.zmp_inward_offset": (0.0, 0.06, "m"),
    "adjust.min_step_time": (0.2, 3.0, "s"),
    "adjust.min_remaining": (0.05, 1.0, "s"),
    "adjust.max_delay": (0.0, 1.0, "s"),
    "adjust.max_step_length": (0.05, 0.6, "m"),
    "adjust.min_step_width": (0.1, 0.4, "m"),
    "adjust.max_step_width": (0.15, 0.7, "m"),
    "adjust.deadband": (0.0, 0.1, "m"),
    "adjust.cp_error_threshold": (0.0, 0.2, "m"),
    "adjust.freeze_s": (0.0, 0.1, "s"),
    "adjust.swing_speed": (0.0, 5.0, "m/s"),
    "estimator.com_acc_noise": (0.01, 100.0, "m/s^2"),
    "estimator.com_meas_noise": (1e-5, 0.1, "m"),
    "estimator.disturbance_noise": (0.0, 10000.0, "m/s^3/sqrt(Hz)"),
    "estimator.contact_on_n": (5.0, 500.0, "N"),
    "estimator.contact_off_n": (1.0, 500.0, "N"),
    "estimator.settle_s": (0.0, 0.2, "s"),
    "estimator.switch_margin": (0.0, 0.9, "1 (fraction of the load)"),
    "estimator.ft_height": (0.0, 0.2, "m"),
    "estimator.ft_behind_sole_center": (-0.1, 0.1, "m"),
    "sole.length": (0.1, 0.4, "m"),
    "sole.width": (0.05, 0.3, "m"),
    "sole.offset_x": (-0.1, 0.1, "m"),
    # position servos (hips, knees): positive -- zero or negative stiffness on a
    # stance leg drops the robot -- and at most what the command frame carries
    "servo.kp": (KP_STEP, KP_MAX, "N*m/rad"),
    "servo.kd": (KD_STEP, KD_MAX, "N*m*s/rad"),
    "servo.yaw_kp": (KP_STEP, KP_MAX, "N*m/rad"),
    "servo.yaw_kd": (KD_STEP, KD_MAX, "N*m*s/rad"),
    # ankles are torque controlled: their holding gains may be 0
    "servo.swing_ankle_kp": (0.0, 1000.0, "N*m/rad"),
    "servo.swing_ankle_kd": (0.0, 50.0, "N*m*s/rad"),
    "servo.landing_ankle_kp": (0.0, 1000.0, "N*m/rad"),
    "servo.landing_ankle_kd": (0.0, 50.0, "N*m*s/rad"),
    # the ZMP distributor's ankle torque clamp: positive, within the frame's torque_ff
    "servo.ankle_pitch_limit": (TAU_STEP, TAU_MAX, "N*m"),
    "servo.ankle_roll_limit": (TAU_STEP, TAU_MAX, "N*m"),
}


def load_controller_params(path: str | None = None) -> ControllerParams:
    path = str(path or config_path("controller.toml"))
    p = load(path, ControllerParams, LIMITS)
    if p.gait.dsp_time >= p.gait.step_time:
        raise ConfigError(f"{path}: gait.dsp_time ({p.gait.dsp_time}) must be < gait.step_time ({p.gait.step_time})")
    if p.estimator.contact_off_n >= p.estimator.contact_on_n:
        raise ConfigError(f"{path}: estimator.contact_off_n must be < estimator.contact_on_n")
    if p.adjust.min_step_width >= p.adjust.max_step_width:
        raise ConfigError(f"{path}: adjust.min_step_width must be < adjust.max_step_width")
    model = p.robot_model if os.path.isabs(p.robot_model) else os.path.join(ROOT, p.robot_model)
    check_robot_model(model, f"{path}: robot_model")
    return dataclasses.replace(p, robot_model=model)


def check_robot_model(model: str, what: str) -> None:
    """ConfigError naming ``what`` unless ``model`` is an MJCF file the controller's
    kinematics loads (a floating base, the 12 leg joints, both sole frames)."""
    existing_file(model, what)
    try:
        root = ET.parse(model).getroot().tag
    except (ET.ParseError, OSError) as e:
        raise ConfigError(f"{what} = {model!r}: not an XML robot description ({e})") from None
    if root != "mujoco":
        raise ConfigError(f"{what} = {model!r}: not an MJCF model (root element <{root}>, "
                          "expected <mujoco>)")
    from robot.kinematics import SOLE_FRAMES, LegKinematics
    try:
        kin = LegKinematics(model)
    except (RuntimeError, ValueError) as e:
        raise ConfigError(f"{what} = {model!r}: the kinematic model does not load: {e}") from None
    missing = [n for n, fid in zip(SOLE_FRAMES, kin.fid) if fid >= kin.model.nframes]
    if missing:
        raise ConfigError(f"{what} = {model!r}: no frame(s) {', '.join(missing)} in the model")
