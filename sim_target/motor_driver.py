"""Emulated motor driver servo law, run every physics step (1 kHz here).

The same law the real drivers run: per joint mode OFF (no torque), DAMPING
(tau = -kd_safe qd, the safe state) or IMPEDANCE (tau = kp (q_des - q) + kd (qd_des - qd)
+ tau_ff), saturated at the joint's torque limit. Hip and knee joints receive stiff
kp/kd (position servos of finite stiffness); the ankles kp = kd = 0 (torque control).
"""
from __future__ import annotations

import numpy as np

from robot.types import JointCommands, JointMode


class MotorDriverBank:
    def __init__(self, torque_limit: np.ndarray, damping_kd: float = 5.0):
        self.limit = np.asarray(torque_limit, dtype=float)
        self.kd_safe = damping_kd
        n = len(self.limit)
        self.mode = np.full(n, int(JointMode.DAMPING))
        self.q_des = np.zeros(n)
        self.qd_des = np.zeros(n)
        self.kp = np.zeros(n)
        self.kd = np.zeros(n)
        self.tau_ff = np.zeros(n)
        self._imp = np.zeros(n, bool)
        self._damp = np.ones(n, bool)

    def set(self, cmd: JointCommands) -> None:
        self.mode = np.asarray(cmd.mode, dtype=int).copy()
        self.q_des, self.qd_des = cmd.q_des.copy(), cmd.qd_des.copy()
        self.kp, self.kd, self.tau_ff = cmd.kp.copy(), cmd.kd.copy(), cmd.tau_ff.copy()
        self._imp = self.mode == int(JointMode.IMPEDANCE)
        self._damp = self.mode == int(JointMode.DAMPING)

    def force_damping(self, mask: np.ndarray) -> None:
        """Watchdog/fault: the masked joints go to damping."""
        self.mode[mask] = int(JointMode.DAMPING)
        self._imp = self.mode == int(JointMode.IMPEDANCE)
        self._damp = self.mode == int(JointMode.DAMPING)

    def torque(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        tau = self.kp * (self.q_des - q) + self.kd * (self.qd_des - qd) + self.tau_ff
        tau = np.where(self._imp, tau, np.where(self._damp, -self.kd_safe * qd, 0.0))
        return np.clip(tau, -self.limit, self.limit)
