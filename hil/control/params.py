"""Typed parameters of the control core (loaded and validated by robot.config).

Every default is the value config/controller.toml ships (tests/test_control_params.py
compares them field by field): a `ControllerParams()` is the production controller.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from robot import MODEL_PATH

from .estimator import EstimatorParams
from .footsteps import GaitParams
from .step_adjustment import AdjustorLimits
from .support_polygon import SoleGeometry


@dataclass(frozen=True)
class ServoGains:
    kp: float = 5000.0          # N*m/rad, hip pitch/roll and knee
    kd: float = 40.0            # N*m*s/rad
    yaw_kp: float = 1500.0
    yaw_kd: float = 15.0
    swing_ankle_kp: float = 150.0  # N*m/rad, swing foot held flat
    swing_ankle_kd: float = 3.0
    landing_ankle_kp: float = 60.0  # N*m/rad, a tilted landing sole pulled gently flat (IV-A)
    landing_ankle_kd: float = 3.0
    ankle_pitch_limit: float = 150.0  # N*m
    ankle_roll_limit: float = 100.0


@dataclass(frozen=True)
class ControllerParams:
    robot_model: str = MODEL_PATH       # MJCF file (the loader resolves the TOML's relative path)
    rate_hz: float = 500.0
    com_height: float = 0.90            # m, LIP height z_c
    dT_cpt: float = 0.10                # s, CPT time gap (eq. 5)
    dT_min: float = 0.05                # s, CPS clamp
    kf: float = 0.3                     # eq. 7 (normalised)
    com_k_per_m: float = 46.5           # 1/s^2, eq. 8, from `hil identify com-model`
    com_c_per_m: float = 3.5            # 1/s, eq. 8
    polygon_margin: float = 0.01        # m
    swing_height: float = 0.05          # m
    swing_lift_time: float = 0.06       # s, vertical lift before the foot travels
    swing_arrive_lead: float = 0.04     # s, a far-retargeted swing foot is over its landing point this early
    swing_roll_compensation: bool = True  # swing foot IK target raised by its drop under body roll
    swing_roll_deadband: float = 0.03   # rad, roll below which that never acts
    swing_roll_filter_s: float = 0.05   # s, time constant of the roll's complementary filter
    swing_roll_ramp_s: float = 0.1      # s, that lift fades in over this after lift-off
    landing_depth: float = 0.01         # m
    max_late_touchdown: float = 0.15    # s
    ankle_height: float = 0.08          # m, ankle axis above the sole surface
    fdc_gain: float = 0.0005            # m/(N*s), foot force difference control
    fdc_time_constant: float = 1.0      # s, leak of the height difference
    fdc_max: float = 0.03               # m
    support_height_omega: float = 12.0  # rad/s, COM height follows the support height (critically damped)
    cps_resync_error: float = 0.08      # m, CP error that re-seeds the CPS at support changes (0 = never)
    landing_travel_m: float = 0.05      # m, a contact this far from the landing target is not touchdown
    landing_travel_load: float = 0.3    # ... unless it carries this fraction of the normal force (sagittal)
    liftoff_hold_error: float = 0.03    # m, CP farther than its reference from the next stance foot: wait
    liftoff_hold_max: float = 0.6       # s per step (0 = never hold lift-off)
    touchdown_blend_s: float = 0.1      # s, the landing foot's command joins its anchor smoothly (0 = at once)
    touchdown_blend_vz: float = 0.15    # m/s, mean rate of the vertical part of that blend (0 = no limit)
    landing_tilt: float = 0.05          # rad, sole tilt beyond which its CoP is kept central
    landing_cop_range: float = 0.035    # m, half-range of that CoP across the contact line
    cps_pattern: bool = True            # false (ablation): CPT tracks the plan's CP trajectory, no CPS
    touchdown_travel_rule: bool = True  # false (ablation): a travelling swing foot's contact lands it
    use_step_time: bool = True
    use_step_position: bool = True
    gait: GaitParams = field(default_factory=GaitParams)
    adjust: AdjustorLimits = field(default_factory=AdjustorLimits)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    sole: SoleGeometry = field(default_factory=SoleGeometry)
    servo: ServoGains = field(default_factory=ServoGains)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz
