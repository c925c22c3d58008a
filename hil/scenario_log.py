"""A direct-mode scenario written as the HIL's LCM log (``hil scenario ... --log``), and
the sensor model wrapper that keeps the sample the log's telemetry carries."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from robot.types import Telemetry

if TYPE_CHECKING:  # the simulator is imported when a scenario runs, never with this module
    from sim_target.robot_sim import RobotSim


class KeepLastSensors:
    """A sensor model that remembers its last output (for the log's joint state)."""

    def __init__(self, model):
        self.model, self.last = model, None

    def apply(self, s):
        self.last = self.model.apply(s)
        return self.last


class ScenarioLog:
    """The LCM log the HIL writes, from a direct-mode run: telemetry at the controller
    process's decimation (``lcm.telemetry_rate_hz`` of config/controller_process.toml),
    ground truth at the fake robot's rate, each push as a sim command, all encoded by
    lcmtypes.codec. Event and message times are the simulation time in microseconds, so
    the log of a seeded run is the same every time."""

    PROCESS_CONFIG = "controller_process.toml"
    GROUND_TRUTH_RATE_HZ = 20.0        # sim_target.lcm_sim_bridge's default gt_rate_hz

    def __init__(self, path: str, control_rate_hz: float):
        import lcm

        from hil.lcm_bridge import TelemetryPublisher
        from hil.process_config import LIMITS, LcmSpec
        from robot.config import check_number, config_path, read_toml
        src = config_path(self.PROCESS_CONFIG)
        # only this one field: the rest of the process config is the CAN side's
        rate = read_toml(src).get("lcm", {}).get("telemetry_rate_hz", LcmSpec.telemetry_rate_hz)
        check_number("lcm.telemetry_rate_hz", rate, LIMITS, src)
        self.decimation = TelemetryPublisher.decimation_for(control_rate_hz, float(rate))
        self.gt_every = TelemetryPublisher.decimation_for(control_rate_hz, self.GROUND_TRUTH_RATE_HZ)
        self._log = lcm.EventLog(str(path), "w", overwrite=True)
        self.seq = {"tel": 0, "truth": 0, "push": 0}

    def _write(self, kind: str, channel: str, t: float, msg) -> None:
        self.seq[kind] += 1
        utime = int(round(t * 1e6))
        msg.seq, msg.utime = self.seq[kind], utime
        self._log.write_event(utime, channel, msg.encode())

    def tick(self, tick: int, t: float, tel: Telemetry, sensors, sim: RobotSim) -> None:
        from lcmtypes import channels, codec
        from lcmtypes.messages import GroundTruth
        if tick % self.decimation == 0:
            self._write("tel", channels.TELEMETRY, t, codec.telemetry_to_lcm(tel, sensors, tick=tick))
        # on the ticks the fall check reads the ground truth too (Run.on_tick: every 5th)
        if (tick + 1) % self.gt_every == 0:
            g = sim.ground_truth()
            gt = GroundTruth(float(g.t), np.asarray(g.com, float), np.asarray(g.com_vel, float),
                             np.asarray(g.cp, float), bool(g.contact[0]), bool(g.contact[1]), bool(g.fallen))
            self._write("truth", channels.GROUND_TRUTH, t, codec.ground_truth_to_lcm(gt))

    def push(self, t: float, impulse: float, direction: str, duration: float) -> None:
        from lcmtypes import channels, codec
        from lcmtypes.messages import PushParams, SimCommand, SimCommandKind
        cmd = SimCommand(SimCommandKind.PUSH, self.seq["push"] + 1, PushParams(impulse, direction, duration))
        self._write("push", channels.SIM_COMMAND, t, codec.sim_command_to_lcm(cmd))

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None
