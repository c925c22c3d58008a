"""Direct mode: MuJoCo and the control core in one process, lock-step, seeded.

Each control period: sample the robot (true values through the sensor model), call
`WalkingController.step`, hand the commands to the emulated drivers, advance the
physics by one control period. The same SensorData / JointCommands dataclasses as on
the CAN path.

`latency_ticks` N adds control-loop latency: the commands computed from the sample of
period k act during period k + N (N = 0: the sample's own period, as on the lock-step
CAN path, where a tick's commands reach the drivers before the next SYNC). Until N
commands exist the first one acts. The joint servo loops of the plant stay at the
physics rate (a real driver closes its own PD loop locally); only the controller's
balance loop sees the delay.
"""
from __future__ import annotations

from collections import deque
from typing import Callable

from robot.types import Controller, JointCommands, OperatorIntent

from .robot_sim import RobotSim
from .sensor_model import SensorModel



class DirectLoop:
    def __init__(self, sim: RobotSim, controller: Controller, sensor_model: SensorModel,
                 latency_ticks: int = 0):
        if not (isinstance(latency_ticks, int) and latency_ticks >= 0):
            raise ValueError(f"latency_ticks must be an integer >= 0, got {latency_ticks!r}")
        self.sim, self.ctrl, self.sensor_model = sim, controller, sensor_model
        self.dt = controller.dt
        self.t = 0.0
        self.last_cmd: JointCommands | None = None
        self.latency_ticks = latency_ticks
        self._pending: deque[JointCommands] = deque(maxlen=latency_ticks + 1)

    def tick(self, intent: OperatorIntent) -> JointCommands:
        s = self.sensor_model.apply(self.sim.sensors(self.t))
        cmd = self.ctrl.step(s, intent)
        if self.latency_ticks:
            # a copy: the queue must hold what was commanded then, whatever the caller reuses
            self._pending.append(JointCommands(*(a.copy() for a in (cmd.mode, cmd.q_des, cmd.qd_des,
                                                                    cmd.kp, cmd.kd, cmd.tau_ff))))
            self.sim.set_commands(self._pending[0])
        else:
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
