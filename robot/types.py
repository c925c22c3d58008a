"""Typed boundary of the control core: what comes in (sensors, operator intent) and
what goes out (joint commands). The same dataclasses are used by direct mode
(MuJoCo in-process) and by the CAN process, so the core runs unchanged on both.

Conventions (everywhere in the project):
- world frame x forward, y left, z up; SI units (m, rad, N, N*m, s);
- joint order is ``JOINT_NAMES``; a joint's positive direction is the right-hand
  rotation about its axis in the model (``robot/hubo.xml``);
- a foot wrench is the wrench the ground exerts on the robot through that sole,
  measured at the F/T sensor origin and expressed in the sensor (sole) frame:
  ``force[2] > 0`` when the foot is loaded.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

LEG_JOINTS = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
JOINT_NAMES = tuple(f"{side}_{j}" for side in ("l", "r") for j in LEG_JOINTS)
N_JOINTS = len(JOINT_NAMES)
# Torque-controlled joints (the ankles); the others are position servos.
ANKLE_JOINTS = ("l_ankle_pitch", "l_ankle_roll", "r_ankle_pitch", "r_ankle_roll")
ANKLE_INDEX = tuple(JOINT_NAMES.index(n) for n in ANKLE_JOINTS)
SERVO_INDEX = tuple(i for i in range(N_JOINTS) if i not in ANKLE_INDEX)


# Telemetry.support: which feet carry the robot
SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT = 0, 1, 2


class JointMode(enum.IntEnum):
    """Motor driver mode per joint (the CAN protocol uses the same numbers)."""

    OFF = 0        # no current: the joint is free
    DAMPING = 1    # safe state: tau = -kd_safe * qd, no position hold
    IMPEDANCE = 2  # tau = kp (q_des - q) + kd (qd_des - qd) + tau_ff


@dataclass
class Wrench:
    force: np.ndarray   # (3,) N
    torque: np.ndarray  # (3,) N*m

    @staticmethod
    def zero() -> "Wrench":
        return Wrench(np.zeros(3), np.zeros(3))


@dataclass
class ImuData:
    quat_wxyz: np.ndarray   # (4,) orientation of the pelvis in the world
    gyro: np.ndarray        # (3,) rad/s, pelvis frame
    accel: np.ndarray       # (3,) m/s^2 specific force, pelvis frame


@dataclass
class SensorData:
    """One tick of measurements, as the robot delivers them."""

    t: float                # s, controller time of the sample
    q: np.ndarray           # (12,) joint positions, rad
    qd: np.ndarray          # (12,) joint velocities, rad/s
    tau: np.ndarray         # (12,) measured joint torques, N*m
    ft_left: Wrench
    ft_right: Wrench
    imu: ImuData
    # freshness per device (True = a fresh sample arrived this tick)
    fresh: bool = True


@dataclass
class JointCommands:
    """Per-joint command. Position servos use q_des with their kp/kd; the torque-
    controlled ankles use kp = kd = 0 and tau_ff."""

    mode: np.ndarray    # (12,) int JointMode
    q_des: np.ndarray   # (12,) rad
    qd_des: np.ndarray  # (12,) rad/s
    kp: np.ndarray      # (12,) N*m/rad
    kd: np.ndarray      # (12,) N*m*s/rad
    tau_ff: np.ndarray  # (12,) N*m

    @staticmethod
    def safe() -> "JointCommands":
        """The safe state: every joint damping, zero torque."""
        z = np.zeros(N_JOINTS)
        return JointCommands(np.full(N_JOINTS, int(JointMode.DAMPING)), z.copy(), z.copy(),
                             z.copy(), z.copy(), z.copy())


class Gait(enum.IntEnum):
    STAND = 0
    WALK = 1


@dataclass
class OperatorIntent:
    """What the operator asks for. The core turns it into a footstep plan."""

    gait: Gait = Gait.STAND
    steps: int = 0                 # number of steps to walk (0 = until stop)
    step_length: float = 0.0       # m, forward per step
    step_width: float | None = None  # m, None = configured
    step_time: float | None = None   # s, None = configured
    stop: bool = False             # finish the current step, then stand
    first_swing: int | None = None  # 0 left / 1 right foot swings first (None = right)


@dataclass
class Telemetry:
    """What the core reports each tick (Fig. 8 quantities and more)."""

    t: float = 0.0
    phase: int = 0
    support: int = 0              # SUPPORT_DOUBLE, SUPPORT_LEFT or SUPPORT_RIGHT
    step_index: int = 0
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    com_vel: np.ndarray = field(default_factory=lambda: np.zeros(2))
    cp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    cp_ref: np.ndarray = field(default_factory=lambda: np.zeros(2))
    czmp_raw: np.ndarray = field(default_factory=lambda: np.zeros(2))
    czmp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    zmp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    dp_czmp: np.ndarray = field(default_factory=lambda: np.zeros(2))
    delta_xi_eos: np.ndarray = field(default_factory=lambda: np.zeros(2))
    delta_t: float = 0.0
    xi_eos: np.ndarray = field(default_factory=lambda: np.zeros(2))
    foot_l: np.ndarray = field(default_factory=lambda: np.zeros(3))
    foot_r: np.ndarray = field(default_factory=lambda: np.zeros(3))
    foot_l_des: np.ndarray = field(default_factory=lambda: np.zeros(3))
    foot_r_des: np.ndarray = field(default_factory=lambda: np.zeros(3))
    ankle_tau_des: np.ndarray = field(default_factory=lambda: np.zeros(4))
    zmp_alpha: float = 0.5
    steps_completed: int = 0


class Controller(Protocol):
    """What a loop drives each control period (``hil.control.WalkingController``): the
    simulator's direct mode and the controller process depend on this, not on the core."""

    dt: float     # s, control period

    def step(self, sensors: SensorData, intent: OperatorIntent) -> JointCommands: ...
