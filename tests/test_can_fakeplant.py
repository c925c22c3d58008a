"""A small deterministic fake plant for the CAN-room tests (no MuJoCo), with the
``RobotSim`` interface the emulator wraps: ``time``, ``set_commands``, ``advance``,
``sensors``. Importable by the cross-process test's subprocess as
``tests.test_can_fakeplant:FakePlant``.

Each joint is a 1-DoF inertia driven by the driver law of its mode; the F/T wrenches
and the IMU are smooth functions of time and joint state so tests can predict them.
"""
from __future__ import annotations

import numpy as np

from robot.types import (N_JOINTS, ImuData, JointCommands, JointMode, SensorData,
                               Wrench)

INERTIA = 0.2        # kg m^2 per joint
KD_SAFE = 5.0        # N m s / rad in DAMPING
SUBSTEP = 0.0005     # s


class FakePlant:
    def __init__(self, q0: float = 0.0, weight_n: float = 784.8):
        self.time = 0.0
        self.q = np.full(N_JOINTS, float(q0))
        self.qd = np.zeros(N_JOINTS)
        self.tau = np.zeros(N_JOINTS)
        self.weight_n = weight_n
        self.cmd = JointCommands.safe()
        self.commands: list[JointCommands] = []   # every set_commands call, in order

    def set_commands(self, cmd: JointCommands) -> None:
        self.cmd = cmd
        self.commands.append(cmd)

    def _torque(self) -> np.ndarray:
        c = self.cmd
        imp = c.kp * (c.q_des - self.q) + c.kd * (c.qd_des - self.qd) + c.tau_ff
        mode = np.asarray(c.mode)
        return np.where(mode == JointMode.IMPEDANCE, imp,
                        np.where(mode == JointMode.DAMPING, -KD_SAFE * self.qd, 0.0))

    def advance(self, duration_s: float) -> None:
        n = max(1, int(round(duration_s / SUBSTEP)))
        h = duration_s / n
        for _ in range(n):
            self.tau = self._torque()
            self.qd = self.qd + h * self.tau / INERTIA
            self.q = self.q + h * self.qd
        self.time += duration_s

    def sensors(self, t: float) -> SensorData:
        half = 0.5 * self.weight_n
        s = np.sin(2 * np.pi * t)
        left = Wrench(np.array([10.0 * s, -5.0, half + 20.0 * s]),
                      np.array([1.0, -2.0 * s, 0.5]))
        right = Wrench(np.array([-10.0 * s, 5.0, half - 20.0 * s]),
                       np.array([-1.0, 2.0 * s, -0.5]))
        yaw = 0.1 * s
        imu = ImuData(np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]),
                      np.array([0.01, -0.02, 0.2 * np.pi * np.cos(2 * np.pi * t)]),
                      np.array([0.1, 0.0, 9.81]))
        return SensorData(t=t, q=self.q.copy(), qd=self.qd.copy(), tau=self.tau.copy(),
                          ft_left=left, ft_right=right, imu=imu)


def test_fake_plant_tracks_impedance_and_damps():
    plant = FakePlant()
    cmd = JointCommands.safe()
    cmd.mode[:] = JointMode.IMPEDANCE
    cmd.q_des[:] = 0.3
    cmd.kp[:] = 100.0
    cmd.kd[:] = 8.0
    plant.set_commands(cmd)
    for _ in range(1000):
        plant.advance(0.002)
    assert np.allclose(plant.q, 0.3, atol=1e-3)
    plant.set_commands(JointCommands.safe())
    plant.qd[:] = 1.0
    plant.advance(0.5)
    assert np.all(np.abs(plant.qd) < 1e-3)
    assert abs(plant.time - 2.5) < 1e-9
