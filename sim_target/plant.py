"""The plant behind the fake robot and its adapter to the emulated devices.

Plant interface (``sim_target.robot_sim.RobotSim`` or any fake with the same)::

    plant.time                      # s
    plant.set_commands(cmd)         # JointCommands (mode per joint: OFF/DAMPING/IMPEDANCE)
    plant.advance(duration_s)
    plant.sensors(t) -> SensorData  # true values

``PlantAdapter`` hands the drivers' commands to the plant and samples it for the
devices: the true sample through the sensor model (``sim_target.sensor_model``, the
same model as direct mode) into each device's history, from which a device replies
with the sample as old as its latency.
"""
from __future__ import annotations

from collections import deque
from typing import Any, Protocol

import numpy as np

from drivers import codec
from robot.types import JointCommands, JointMode, SensorData

from .devices import EmulatedFt, EmulatedMotor
from .faults import DeviceFault, active
from .sensor_model import SensorModel

HISTORY = 64                  # samples kept per device (latency is at most 60 ticks)
FT_SIDES = ("left", "right")  # the plant's wrenches, in the sensor model's order
_NO_NOISE = np.zeros(6)


class Plant(Protocol):
    time: float

    def set_commands(self, cmd: JointCommands) -> None: ...

    def advance(self, duration_s: float) -> None: ...

    def sensors(self, t: float) -> SensorData: ...


class PlantAdapter:
    """Commands in, samples out, between ``plant`` and the devices: the motors in
    ``motor_order``, the F/T sensors by side, the IMU (``has_imu``)."""

    def __init__(self, plant: Plant, model: SensorModel, motor_order: list[EmulatedMotor],
                 fts: dict[str, EmulatedFt], has_imu: bool, saturate: tuple[DeviceFault, ...]):
        self.plant = plant
        self.model = model
        self.motor_order = motor_order
        self.fts = fts
        self.has_imu = has_imu
        self.saturate = saturate
        self.imu_history: deque = deque(maxlen=HISTORY)
        self.applied = JointCommands.safe()   # the last commands handed to the plant

    def commands(self, now: float) -> JointCommands:
        """The drivers' watchdogs at ``now``, then what they drive: their mode and the
        impedance command in hand (OFF for a joint no driver emulates)."""
        cmd = JointCommands.safe()
        cmd.mode[:] = int(JointMode.OFF)
        for m in self.motor_order:
            m.check_watchdog(now)
            i = m.index
            cmd.mode[i] = m.mode
            c = m.cmd
            cmd.q_des[i], cmd.qd_des[i], cmd.kp[i], cmd.kd[i], cmd.tau_ff[i] = (
                c.position, c.velocity, c.kp, c.kd, c.torque_ff)
        self.applied = cmd
        return cmd

    def measure(self, step: int) -> tuple:
        """One sample of every device, not yet in the histories: (motor (q, qd, tau)
        in ``motor_order``, [(F/T, raw 6-vector, saturated)], IMU (quat, gyro, accel)).
        The noise is drawn once per sample whatever is dropped or silenced. Plain
        floats (what the codec's encoders take)."""
        s = self.plant.sensors(self.plant.time)
        model = self.model
        n = model.draw()
        q, qd, tau = (x.tolist() for x in model.joints(s, n))
        motors = [(q[m.index], qd[m.index], tau[m.index]) for m in self.motor_order]
        sat_faults = self.saturate
        fts = []
        for k, (side_name, w) in enumerate(zip(FT_SIDES, (s.ft_left, s.ft_right))):
            ft = self.fts.get(side_name)
            if ft is not None:
                noise = _NO_NOISE if n is None else n.ft[6 * k:6 * k + 6]
                sat = bool(sat_faults) and active(sat_faults, ft.spec.label, step)
                fts.append((ft, ft.raw(np.asarray(w.force), np.asarray(w.torque), noise), sat))
        quat, gyro, accel = model.imu(s.imu, n)
        if self.has_imu and sat_faults and active(sat_faults, "imu", step):
            # an overloaded IMU reads twice its range
            gyro = gyro + 2.0 * codec.VEC3_LIMITS["imu_gyro"][2]
            accel = accel + 2.0 * codec.VEC3_LIMITS["imu_accel"][2]
        return motors, fts, (quat.tolist(), gyro.tolist(), accel.tolist())

    def commit(self, sample: tuple) -> None:
        """``sample`` into the histories (a pending tare taken now)."""
        motors, fts, imu = sample
        for m, v in zip(self.motor_order, motors):
            m.history.append(v)
        for ft, raw, sat in fts:
            ft.history.append(ft.apply(raw, sat).tolist())
        self.imu_history.append(imu)

    def pending_view(self, sample: tuple) -> dict:
        """Age-0 values of ``sample`` per device, as ``commit`` would store them."""
        motors, fts, imu = sample
        view: dict = {id(m.history): v for m, v in zip(self.motor_order, motors)}
        for ft, raw, sat in fts:
            view[id(ft.history)] = ft.peek(raw, sat).tolist()
        view[id(self.imu_history)] = imu
        return view


def aged(history: deque, ticks: int, pending: dict | None = None) -> Any:
    """The sample ``ticks`` old; with ``pending`` (``pending_view``) as if that sample
    had been committed."""
    if pending is None:
        return history[-1 - min(ticks, len(history) - 1)]
    k = min(ticks, len(history))
    return pending[id(history)] if k == 0 else history[-k]
