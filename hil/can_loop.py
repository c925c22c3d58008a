"""Direct mode's scenarios over the CAN path, in one process, lock-step.

``CanLoop`` has ``sim_target.direct.DirectLoop``'s interface (``t``, ``dt``, ``run``), so
that a scenario (``hil.scenarios.Run``, ``transport="can"``) and every ``hil bench`` cell
run unchanged over the robot's whole host side: the controller process
(``ControllerProcess``: state machine, safety monitor, operator commands) reading and
commanding the robot through ``CanRobotIO`` and the drivers on python-can ``virtual``,
and the fake robot (``CanEmulator``) answering with the same codec around the scenario's
own MuJoCo plant. One SYNC per tick advances the plant one control period, as in
``hil run --clock lockstep`` but without its second process, so a run is the same every
time (the two-process runs are not: their LCM commands land on ticks the harness does
not fix).

What differs from direct mode, by design (it is what the transport adds):
- the sensors: the fake robot's latency (``config/sim_can.toml [latency]``; the loop
  carries the IMU's orientation forward over its age, ``[sensors] imu_latency_s`` of the
  process config, here the fake robot's imu_ticks at the run's rate), the codec's
  quantisation and frame counters; the noise is direct mode's figures (``NoiseParams``)
  times the scenario's scale, from its seed, as ``hil sim --noise-scale``;
- the lead-in: the state machine starts in INIT and the operator's intent reaches the
  core as commands (``stand``, then ``walk`` after ``STAND_BEFORE_WALK_S`` of standing);
  the scenario's duration and its per-tick callback start when the core runs that intent
  (WALK, or STAND for a standing intent); the plant keeps the lead-in's time;
- a fault: the state machine leaving control (FAULT, DAMPING, ...) ends the run as a
  ``ControllerError`` naming the state and its reason, where direct mode raises the
  core's own error.
"""
from __future__ import annotations

import dataclasses
import uuid
from typing import Callable

from hil.control.controller import ControllerError
from hil.control.params import ControllerParams
from robot.types import Gait, OperatorIntent

STAND_BEFORE_WALK_S = 0.2    # standing in STAND before the walk command (the core re-initialises on entry)
LEAD_IN_MAX_S = 5.0          # INIT .. the intent's state: longer is a fault of the set-up


class CanLoop:
    """``sim`` (the plant, e.g. ``RobotSim``) and ``controller`` (the core the process
    steps) behind the CAN path; ``params`` the core's, at its ``rate_hz``."""

    def __init__(self, sim, controller, params: ControllerParams, seed: int, noise_scale: float,
                 process_config: str | None = None, sim_config: str | None = None,
                 imu_latency_s: float | None = None):
        import lcm

        from drivers.factory import open_buses
        from drivers.robot_bus import RobotBus
        from hil.controller_loop import ControllerProcess
        from hil.process_config import load_process_config
        from hil.robot_io import CanRobotIO
        from robot.config import config_path
        from sim_target.can_emulator import CanEmulator
        from sim_target.sim_config import load_sim_config, with_noise
        L = load_process_config(process_config or config_path("controller_process.toml"))
        cfg = L.process
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, rate_hz=params.rate_hz,
                                                                clock="lockstep", duration_s=0.0))
        sc = with_noise(load_sim_config(sim_config or config_path("sim_can.toml"), buses=L.buses),
                        noise_scale, seed)
        emu_cfg = dataclasses.replace(sc.emulator, clock="lockstep", control_rate_hz=params.rate_hz)
        # the loop is told its robot's IMU age, as a process config tells it: here the fake
        # robot's, in ticks of this rate (None), or as given (0: the orientation taken late)
        if imu_latency_s is None:
            imu_latency_s = emu_cfg.latency.imu_ticks / params.rate_hz
        cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, imu_latency_s=imu_latency_s))
        self.sim, self.ctrl = sim, controller
        self.dt = 1.0 / params.rate_hz
        self.lines: list[str] = []
        vb = L.buses.as_virtual(f"canloop-{uuid.uuid4().hex}")
        self._emu_buses = open_buses(vb)
        self.lc = lcm.LCM("memq://")
        self.emu = CanEmulator(sim, vb, emu_cfg, buses=self._emu_buses)
        self.bus = RobotBus(vb, poll=self.emu.poll)
        self.proc = ControllerProcess(cfg, params, CanRobotIO(self.bus), self.lc, controller=controller,
                                      out=self.lines.append, lease_clock=lambda: self.proc.t)
        self.t_start: float | None = None   # plant time at which the intent ran (after the lead-in)
        self._closed = False

    @property
    def t(self) -> float:
        """The plant's time (the lead-in included), as direct mode's clock."""
        return float(self.sim.time)

    def run(self, duration: float, intent_fn: Callable[[float], OperatorIntent],
            on_tick: Callable[["CanLoop"], bool | None] | None = None) -> None:
        """The lead-in to ``intent_fn``'s intent, then ``duration`` s of control with
        ``on_tick`` after every tick (True stops). The intent must not change."""
        from hil.operator_script import Script, parse_script
        from hil.state_machine import State
        intent = intent_fn(0.0)
        walk = intent.gait is Gait.WALK
        if intent.first_swing is not None or intent.stop:
            raise ValueError("CanLoop: an intent with first_swing or stop has no operator command")
        entries = [{"command": "stand"}]
        if walk:
            w = {"command": "walk", "when_state": "stand", "for_s": STAND_BEFORE_WALK_S,
                 "steps": intent.steps, "step_length": intent.step_length}
            w.update({k: v for k, v in (("step_width", intent.step_width), ("step_time", intent.step_time))
                      if v is not None})
            entries.append(w)
        proc, sm = self.proc, self.proc.sm
        proc.script = Script(parse_script({"command": entries}, "<CanLoop>"))
        target = State.WALK if walk else State.STAND
        try:
            for _ in range(int(round(LEAD_IN_MAX_S / self.dt))):
                self._tick()
                if sm.state is target:
                    break
            else:
                raise ControllerError(f"over CAN: the intent's state {target.value} not reached in "
                                      f"{LEAD_IN_MAX_S:g} s (state {sm.state.value}"
                                      f"{', fault: ' + sm.fault_reason if sm.fault_reason else ''})")
            self.t_start = self.t
            for _ in range(int(round(duration / self.dt))):
                if intent_fn(self.t) != intent:
                    raise ValueError("CanLoop: the intent changed during the run")
                self._tick()
                if sm.state not in (State.WALK, State.STAND):
                    raise ControllerError(f"over CAN: {sm.state.value}"
                                          f"{': ' + sm.fault_reason if sm.fault_reason else ''}")
                if on_tick is not None and on_tick(self):
                    break
        finally:
            self.close()

    def _tick(self) -> None:
        if not self.proc.tick():
            raise ControllerError(f"over CAN: the controller process exited ({self.proc.sm.state.value})")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        from drivers.factory import close_buses
        try:
            self.proc.close()
        finally:
            self.bus.close()
            close_buses(self._emu_buses)
