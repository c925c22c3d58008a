"""Loading the control core's parameters (config/controller.toml) with their limits."""
from __future__ import annotations

import dataclasses
import os

from hil.control.params import ControllerParams

from .config import ROOT, ConfigError, config_path, load

LIMITS = {
    "rate_hz": (50.0, 2000.0),
    "com_height": (0.5, 1.2),
    "dT_cpt": (0.02, 0.5),
    "dT_min": (0.01, 0.3),
    "kf": (0.0, 2.0),
    "com_k_per_m": (1.0, 1000.0),
    "com_c_per_m": (0.05, 100.0),
    "polygon_margin": (0.0, 0.05),
    "swing_height": (0.01, 0.2),
    "swing_lift_time": (0.0, 0.3),
    "swing_arrive_lead": (0.0, 0.2),
    "swing_roll_deadband": (0.0, 0.3),
    "swing_roll_filter_s": (0.005, 1.0),
    "swing_roll_ramp_s": (0.0, 0.5),
    "landing_depth": (0.0, 0.05),
    "max_late_touchdown": (0.0, 0.5),
    "ankle_height": (0.0, 0.3),
    "fdc_gain": (0.0, 0.01),
    "landing_tilt": (0.0, 0.5),
    "landing_travel_m": (0.0, 1.0),
    "landing_travel_load": (0.0, 1.0),
    "touchdown_blend_s": (0.0, 0.5),
    "liftoff_hold_error": (0.0, 0.5),
    "liftoff_hold_max": (0.0, 2.0),
    "touchdown_blend_vz": (0.0, 2.0),
    "landing_cop_range": (0.0, 0.1),
    "cps_resync_error": (0.0, 1.0),
    "fdc_time_constant": (0.05, 100.0),
    "fdc_max": (0.0, 0.1),
    "support_height_omega": (1.0, 100.0),
    "gait.step_time": (0.3, 3.0),
    "gait.dsp_time": (0.02, 1.0),
    "gait.start_time": (0.2, 5.0),
    "gait.stop_time": (0.2, 5.0),
    "gait.step_width": (0.12, 0.45),
    "gait.zmp_inward_offset": (0.0, 0.06),
    "adjust.min_step_time": (0.2, 3.0),
    "adjust.min_remaining": (0.05, 1.0),
    "adjust.max_delay": (0.0, 1.0),
    "adjust.max_step_length": (0.05, 0.6),
    "adjust.min_step_width": (0.1, 0.4),
    "adjust.max_step_width": (0.15, 0.7),
    "adjust.deadband": (0.0, 0.1),
    "adjust.cp_error_threshold": (0.0, 0.2),
    "adjust.freeze_s": (0.0, 0.1),
    "adjust.swing_speed": (0.0, 5.0),
    "estimator.com_acc_noise": (0.01, 100.0),
    "estimator.com_meas_noise": (1e-5, 0.1),
    "estimator.disturbance_noise": (0.0, 10000.0),
    "estimator.contact_on_n": (5.0, 500.0),
    "estimator.contact_off_n": (1.0, 500.0),
    "estimator.settle_s": (0.0, 0.2),
    "estimator.switch_margin": (0.0, 0.9),
    "estimator.ft_height": (0.0, 0.2),
    "estimator.ft_behind_sole_center": (-0.1, 0.1),
    "sole.length": (0.1, 0.4),
    "servo.swing_ankle_kp": (0.0, 1000.0),
    "servo.swing_ankle_kd": (0.0, 50.0),
    "servo.landing_ankle_kp": (0.0, 1000.0),
    "servo.landing_ankle_kd": (0.0, 50.0),
    "sole.width": (0.05, 0.3),
    "sole.offset_x": (-0.1, 0.1),
}


def load_controller_params(path: str | None = None) -> ControllerParams:
    path = path or config_path("controller.toml")
    p = load(path, ControllerParams, LIMITS)
    if p.gait.dsp_time >= p.gait.step_time:
        raise ConfigError(f"{path}: gait.dsp_time ({p.gait.dsp_time}) must be < gait.step_time ({p.gait.step_time})")
    if p.estimator.contact_off_n >= p.estimator.contact_on_n:
        raise ConfigError(f"{path}: estimator.contact_off_n must be < estimator.contact_on_n")
    if p.adjust.min_step_width >= p.adjust.max_step_width:
        raise ConfigError(f"{path}: adjust.min_step_width must be < adjust.max_step_width")
    model = p.robot_model if os.path.isabs(p.robot_model) else os.path.join(ROOT, p.robot_model)
    if not os.path.exists(model):
        raise ConfigError(f"{path}: robot_model file not found: {p.robot_model}")
    return dataclasses.replace(p, robot_model=model)
