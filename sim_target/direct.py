"""Direct mode: MuJoCo and the control core in one process, lock-step, seeded.

Each control period: sample the robot (true values through the sensor model), call
`WalkingController.step`, hand the commands to the emulated drivers, advance the
physics by one control period. The same SensorData / JointCommands dataclasses as on
the CAN path.
"""
from __future__ import annotations

from typing import Callable

from robot.types import Controller, JointCommands, OperatorIntent

from .robot_sim import RobotSim
from .sensor_model import SensorModel


class DirectLoop:
    def __init__(self, sim: RobotSim, controller: Controller, sensor_model: SensorModel):
        self.sim, self.ctrl, self.sensor_model = sim, controller, sensor_model
        self.dt = controller.dt
        self.t = 0.0
        self.last_cmd: JointCommands | None = None

    def tick(self, intent: OperatorIntent) -> JointCommands:
        s = self.sensor_model.apply(self.sim.sensors(self.t))
        cmd = self.ctrl.step(s, intent)
        self.sim.set_commands(cmd)
        self.sim.advance(self.dt)
        self.t += self.dt
        self.last_cmd = cmd
        return cmd

    def run(self, duration: float, intent_fn: Callable[[float], OperatorIntent],
            on_tick: Callable[["DirectLoop"], bool | None] | None = None) -> None:
        n = int(round(duration / self.dt))
        for _ in range(n):
            self.tick(intent_fn(self.t))
            if on_tick is not None and on_tick(self):
                break
