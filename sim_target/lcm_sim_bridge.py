"""LCM side of the fake robot: simulator commands in, ground truth out.

``LcmSimBridge(plant, lc).poll()`` is meant to be called once per emulator step (or
more often): it drains ``sim_command_t`` on ``HUBO_SIM_CMD`` with
``handle_timeout(0)`` (bounded) and acks each one on ``HUBO_SIM_ACK``:

- ``push``: ``plant.push(force, duration)`` with force = impulse / duration along
  the direction (world x forward, y left), acked with the sim time it started;
- ``reset``: ``plant.reset()`` if the plant has one, else the bridge's ``reset``
  callable (``BridgedPlant`` rebuilds the plant from its factory), else refused;
- ``terrain``: refused (terrain is built at start-up: ``[plant] args`` blocks).

and publishes ``sim_ground_truth_t`` on ``HUBO_SIM_TRUTH`` every ``1/gt_rate_hz``
seconds of *simulation* time (deterministic in lock-step). Ground truth is for
evaluation only; the controller never subscribes to it (no "cheater mode").

Wiring: the plant of the sim config, by name (``sim_target.sim_config.PLANTS``)::

    [plant]
    name = "bridged_robot_sim"
    args = { url = "udpm://239.255.76.67:7667?ttl=0", gt_rate_hz = 20.0, gantry = true }

``BridgedPlant`` wraps the plant (``RobotSim`` by default) and calls ``poll()`` at
the start of every ``advance()`` -- once per SYNC in lock-step, so a push published
by the controller before SYNC k+1 acts from physics step k+1 on. ``gantry`` keeps
the robot hanging still (physics paused, sim time running) until the first
command with every joint in IMPEDANCE, as a real robot hangs from its crane while
the drivers come up (the emulated drivers start OFF; without it the robot would
collapse before the controller's stop cycles are done). A reset hangs it again.

Opt-in, for ``hil check-signs``: ``gantry_script = "check-signs"`` plays
``sim_target.gantry_script`` (the routine's motions, on the plant's time) while the
robot hangs, and ``gantry_miswire = ["l_knee", "ft_left.fx", ...]`` reads those
channels with the wrong sign (a miswired robot). Both off by default.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np

from robot.types import JointCommands, JointMode, SensorData
from lcmtypes import channels, codec
from lcmtypes.messages import GroundTruth, SimCommand, SimCommandKind

GRAVITY = 9.81       # m/s^2, MuJoCo's default gravity (robot/hubo.xml sets none)


class LcmSimBridge:
    def __init__(self, plant: Any, lc=None, url: str | None = None, *, gt_rate_hz: float = 20.0,
                 reset: Callable[[], None] | None = None, max_per_poll: int = 16,
                 log: Callable[[str], None] | None = None):
        import lcm

        from lcmtypes.command_channel import CommandReceiver
        if not (math.isfinite(gt_rate_hz) and gt_rate_hz >= 0):
            raise ValueError(f"gt_rate_hz must be >= 0 (0 = no ground truth), got {gt_rate_hz}")
        self.plant = plant
        self.lc = lc if lc is not None else lcm.LCM(channels.resolve_url(url))
        self.receiver = CommandReceiver(self.lc, kind="sim", auto_ack=False,
                                        max_per_poll=max_per_poll)
        self.gt_period = 1.0 / gt_rate_hz if gt_rate_hz > 0 else 0.0
        self._next_gt = -math.inf
        self._reset = reset
        self._seq = 0
        self._log = log or (lambda s: print(s, flush=True))
        self.pushes: list[tuple[float, np.ndarray, float]] = []   # (sim time, force, duration)
        self.resets = 0
        self.truth_published = 0

    # ---------------------------------------------------------------- per step
    def poll(self) -> int:
        """Apply pending simulator commands, publish ground truth if due; returns the
        number of commands handled."""
        cmds = self.receiver.poll()
        for c in cmds:
            self._apply(c)
        if self.gt_period and self.plant.time >= self._next_gt - 1e-9:
            self.publish_ground_truth()
            base = self.plant.time if self._next_gt == -math.inf else self._next_gt
            self._next_gt = base + self.gt_period
            if self._next_gt <= self.plant.time:          # fell behind (reset, big step)
                self._next_gt = self.plant.time + self.gt_period
        return len(cmds)

    def _apply(self, c: SimCommand) -> None:
        t = float(self.plant.time)
        if c.command is SimCommandKind.PUSH:
            p = c.push
            d = p.direction_vector()
            f = p.force_n()
            force = np.array((d[0] * f, d[1] * f, 0.0))
            self.plant.push(force, p.duration_s)
            self.pushes.append((t, force, p.duration_s))
            why = (f"push {p.impulse_ns:g} Ns {p.direction}: {f:.0f} N for {p.duration_s:g} s "
                   f"from sim t={t:.3f} s")
            self._log(f"hil sim: {why}")
            self.receiver.ack(c, True, why)
        elif c.command is SimCommandKind.RESET:
            fn = getattr(self.plant, "reset", None) or self._reset
            if fn is None:
                self.receiver.ack(c, False, "reset refused: this plant cannot be reset")
                return
            fn()
            self.resets += 1
            self._next_gt = -math.inf
            self._log(f"hil sim: reset at sim t={t:.3f} s")
            self.receiver.ack(c, True, f"reset at sim t={t:.3f} s")
        else:
            self.receiver.ack(c, False, f"{c.command.value} refused: terrain is built at start-up "
                                        "(sim config [plant] args); restart the simulator")

    def ground_truth(self) -> GroundTruth:
        g = self.plant.ground_truth()
        return GroundTruth(float(g.t), np.asarray(g.com, float), np.asarray(g.com_vel, float),
                           np.asarray(g.cp, float), bool(g.contact[0]), bool(g.contact[1]),
                           bool(g.fallen))

    def publish_ground_truth(self) -> GroundTruth:
        g = self.ground_truth()
        self._seq += 1
        self.lc.publish(channels.GROUND_TRUTH, codec.ground_truth_to_lcm(g, seq=self._seq).encode())
        self.truth_published += 1
        return g

    def close(self) -> None:
        self.receiver.close()


class BridgedPlant:
    """A plant (``CanEmulator``'s interface) around another, polling an
    ``LcmSimBridge`` at the start of every ``advance``; optional gantry (above)."""

    def __init__(self, factory: Callable[[], Any], *, url: str | None = None, lc=None,
                 gt_rate_hz: float = 20.0, gantry: bool = True,
                 log: Callable[[str], None] | None = None, gantry_script: str = "",
                 gantry_miswire: tuple[str, ...] = ()):
        self._factory = factory
        self.plant = factory()
        self.on_reset: list[Callable[[], None]] = []   # told after every reset (the drivers)
        self.gantry = bool(gantry)
        self.on_gantry = self.gantry
        self._log = log or (lambda s: print(s, flush=True))
        self.script = None
        if gantry_script or gantry_miswire:
            from .gantry_script import SCRIPTS, GantryScript
            if gantry_script and gantry_script not in SCRIPTS:
                raise ValueError(f"gantry_script must be one of {', '.join(SCRIPTS)}, got {gantry_script!r}")
            self.script = GantryScript(gantry_miswire, _sole_offsets(self.plant))
            self._playing = bool(gantry_script)
        self.bridge = LcmSimBridge(self, lc=lc, url=url, gt_rate_hz=gt_rate_hz, reset=self.reset,
                                   log=self._log)

    # plant interface -----------------------------------------------------------
    @property
    def time(self) -> float:
        return self.plant.time

    def set_commands(self, cmd: JointCommands) -> None:
        if self.on_gantry and bool(np.all(np.asarray(cmd.mode) == int(JointMode.IMPEDANCE))):
            self.on_gantry = False
            self._log(f"hil sim: motors enabled at sim t={self.plant.time:.3f} s: off the gantry")
        self.plant.set_commands(cmd)

    def advance(self, duration_s: float) -> None:
        self.bridge.poll()
        if self.on_gantry:
            self.plant.time += duration_s           # hanging still: no physics
        else:
            self.plant.advance(duration_s)

    def sensors(self, t: float | None = None) -> SensorData:
        s = self.plant.sensors(t)
        if self.on_gantry:
            if self.script is not None and self._playing:
                self.script.move(s, self.plant.time)
            # held still, no physics: an accelerometer reads +g (specific force), not the
            # free fall a plant that is not stepped reports
            w, x, y, z = s.imu.quat_wxyz
            s.imu.accel = GRAVITY * np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
        if self.script is not None:
            self.script.miswire(s)
        return s

    def push(self, force, duration: float) -> None:
        self.plant.push(force, duration)

    def ground_truth(self):
        return self.plant.ground_truth()

    def reset(self) -> None:
        """A fresh plant from the factory (same time base), back on the gantry."""
        t = self.plant.time
        self.plant = self._factory()
        self.plant.time = t
        self.on_gantry = self.gantry
        for hook in self.on_reset:
            hook()

    def __getattr__(self, name: str) -> Any:     # anything else: the wrapped plant
        if name in ("plant", "_factory"):
            raise AttributeError(name)
        return getattr(self.plant, name)


def _sole_offsets(plant: Any) -> dict[str, np.ndarray] | None:
    """The sole centre seen from each F/T origin (both sites of the sole body of the
    MuJoCo model), None for a plant without one."""
    m = getattr(plant, "m", None)
    if m is None:
        return None
    return {f"ft_{side}": np.asarray(m.site(f"{s}_sole_center").pos - m.site(f"{s}_ft").pos, float)
            for side, s in (("left", "l"), ("right", "r"))}


def bridged_robot_sim(url: str = "", gt_rate_hz: float = 20.0, gantry: bool = True,
                      gantry_script: str = "", gantry_miswire: tuple[str, ...] = (),
                      **robot_args: Any) -> BridgedPlant:
    """Plant factory for ``hil sim`` ([plant] name = "bridged_robot_sim"): ``RobotSim(**robot_args)``
    with the LCM bridge and the gantry (and, opt-in, the gantry script / miswiring)."""
    from .robot_sim import RobotSim
    return BridgedPlant(lambda: RobotSim(**robot_args), url=url or None, gt_rate_hz=gt_rate_hz,
                        gantry=gantry, gantry_script=gantry_script,
                        gantry_miswire=tuple(gantry_miswire))
