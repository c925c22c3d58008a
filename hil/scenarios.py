"""Scenarios in direct mode (MuJoCo in-process, seeded, lock-step): stand, walk, push,
terrain. Each returns a `ScenarioResult` (the JSON of `hil scenario ... --json`).

Survived (issue definition, never softened): for the whole run no geom other than the
foot soles touches the ground, the pelvis stays above 60 % of its nominal height, and the
robot completes the commanded steps and ends standing.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from hil.control.controller import ControllerError, WalkingController
from hil.control.footsteps import LEFT, RIGHT, Phase
from hil.control.params import ControllerParams
from robot.types import Gait, OperatorIntent, Telemetry
from hil.push_recovery import PushRecovery
from hil.controller_config import load_controller_params
from hil.scenario_log import KeepLastSensors, ScenarioLog

if TYPE_CHECKING:  # the simulator is imported when a scenario runs, never with this module
    from sim_target.direct import DirectLoop
    from sim_target.robot_sim import RobotSim

DIRECTIONS = {"left": (0.0, 1.0), "right": (0.0, -1.0), "forward": (1.0, 0.0), "backward": (-1.0, 0.0)}
ABLATIONS = ("none", "no-step-time", "no-step-position", "no-adjustors")
SUPPORTS = ("single", "double")   # run_push: the support phase the push starts in
TRANSPORTS = ("direct", "can")    # ScenarioOptions.transport


@dataclass
class ScenarioOptions:
    seed: int = 0
    payload_kg: float = 0.0
    noise_scale: float = 0.0
    plot: str | None = None
    config: str | None = None          # controller TOML
    params: ControllerParams | None = None  # instead of loading `config` (tests, ablations)
    ablation: str = "none"
    record: bool = False               # keep the telemetry trace (tests, plots)
    log: str | None = None             # write the run as the HIL's LCM log (ScenarioLog)
    latency_ticks: int = 0             # control-loop latency in periods (sim_target.direct.DirectLoop)
    transport: str = "direct"          # direct (DirectLoop) | can (hil.can_loop.CanLoop: the CAN path in-process)


@dataclass
class ScenarioResult:
    scenario: str
    survived: bool
    fall_time_s: float | None
    sim_time_s: float
    steps_completed: int
    distance_m: float
    max_cp_error_m: float
    wall_time_s: float
    extra: dict = field(default_factory=dict)
    reason: str = ""
    trace: list[Telemetry] | None = None
    push_times: list[float] = field(default_factory=list)

    def to_json(self) -> dict:
        d = {k: getattr(self, k) for k in ("scenario", "survived", "fall_time_s", "sim_time_s", "steps_completed",
                                            "distance_m", "max_cp_error_m", "wall_time_s")}
        d.update(self.extra)
        if self.reason:
            d["reason"] = self.reason
        return _jsonable(d)


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if not math.isfinite(float(v)) else round(float(v), 5)
    if isinstance(v, np.integer):
        return int(v)
    return v


def controller_params(opts: ScenarioOptions) -> ControllerParams:
    if opts.ablation not in ABLATIONS:
        raise ValueError(f"--ablation must be one of {', '.join(ABLATIONS)}, got {opts.ablation!r}")
    if opts.params is not None and opts.config is not None:
        raise ValueError("ScenarioOptions: give config (a TOML file) or params, not both")
    p = opts.params if opts.params is not None else load_controller_params(opts.config)
    if opts.ablation == "no-step-time":
        p = dataclasses.replace(p, use_step_time=False)
    elif opts.ablation == "no-step-position":
        p = dataclasses.replace(p, use_step_position=False)
    elif opts.ablation == "no-adjustors":
        p = dataclasses.replace(p, use_step_time=False, use_step_position=False)
    return p


class Run:
    """One direct-mode run with its bookkeeping (fall detection, CP error, trace)."""

    def __init__(self, name: str, opts: ScenarioOptions, blocks=None, params: ControllerParams | None = None,
                 floor_z: float = 0.0):
        if not (0.0 <= opts.payload_kg <= 40.0) or not math.isfinite(opts.payload_kg):
            raise ValueError(f"--payload-kg must be in [0, 40] kg, got {opts.payload_kg}")
        if not (0.0 <= opts.noise_scale <= 10.0) or not math.isfinite(opts.noise_scale):
            raise ValueError(f"--noise-scale must be in [0, 10], got {opts.noise_scale}")
        if opts.transport not in TRANSPORTS:
            raise ValueError(f"transport must be one of {', '.join(TRANSPORTS)}, got {opts.transport!r}")
        if opts.transport == "can" and (opts.latency_ticks or opts.log):
            raise ValueError("--latency-ticks and --log are direct mode's; over CAN the sensors' latency "
                             "is config/sim_can.toml's [latency]")
        self.name, self.opts, self.p = name, opts, params or controller_params(opts)
        from sim_target.direct import DirectLoop
        from sim_target.robot_sim import RobotSim
        from sim_target.sensor_model import NoiseParams, SensorModel
        self.sim = RobotSim(payload_kg=opts.payload_kg, blocks=blocks, com_height=self.p.com_height,
                            step_width=self.p.gait.step_width, floor_z=floor_z)
        self.ctrl = WalkingController(self.p)
        model = SensorModel(NoiseParams(), opts.noise_scale, opts.seed)
        self.log: ScenarioLog | None = None
        if opts.log:
            # the log's telemetry carries the joint state the controller was given
            model = KeepLastSensors(model)
            self.log = ScenarioLog(opts.log, self.p.rate_hz)
        if opts.transport == "can":
            from hil.can_loop import CanLoop
            self.loop = CanLoop(self.sim, self.ctrl, self.p, opts.seed, opts.noise_scale)
        else:
            self.loop = DirectLoop(self.sim, self.ctrl, model, opts.latency_ticks)
        self.trace: list[Telemetry] | None = [] if (opts.record or opts.plot) else None
        self.max_cp_err = 0.0
        self.fall_time: float | None = None
        self.reason = ""
        self.x0 = float(self.sim.ground_truth().com[0])
        self.push_times: list[float] = []
        self.saturated_s = 0.0
        self.max_dxi = np.zeros(2)
        self.max_dt = 0.0
        self.t_push_end: float | None = None
        self._tick = 0
        self.weight_n = float(self.sim.m.body_mass.sum()) * abs(float(self.sim.m.opt.gravity[2]))   # the model's own g
        self.peak_ft_n = 0.0              # the larger F/T normal force of any tick (landing impacts)

    def on_tick(self, loop: DirectLoop) -> bool:
        tm = self.ctrl.telemetry
        err = math.hypot(tm.cp[0] - tm.cp_ref[0], tm.cp[1] - tm.cp_ref[1])
        self.max_cp_err = max(self.max_cp_err, err)
        if abs(tm.dp_czmp[0]) + abs(tm.dp_czmp[1]) > 1e-6 and self.t_push_end is not None:
            self.saturated_s += loop.dt
        for a in (0, 1):
            if abs(tm.delta_xi_eos[a]) > abs(self.max_dxi[a]):
                self.max_dxi[a] = tm.delta_xi_eos[a]
        if abs(tm.delta_t) > abs(self.max_dt):
            self.max_dt = tm.delta_t
        fl, fr = self.sim.ft_normal_n()
        if fl > self.peak_ft_n or fr > self.peak_ft_n:
            self.peak_ft_n = max(fl, fr)
        if self.trace is not None and self._tick % 2 == 0:
            self.trace.append(dataclasses.replace(tm))
        if self.log is not None:
            self.log.tick(self._tick, loop.t, tm, self.loop.sensor_model.last, self.sim)
        self._tick += 1
        if self._tick % 5 == 0:
            g = self.sim.ground_truth()
            if g.fallen:
                self.fall_time = loop.t
                self.reason = (f"{g.bad_contact} touched the ground" if g.bad_contact
                               else "pelvis below 60 % of its nominal height")
                return True
        return False

    def run(self, duration: float, intent_fn, extra_tick=None) -> None:
        def cb(loop):
            if extra_tick is not None:
                extra_tick(self, loop)
            return self.on_tick(loop)
        try:
            self.loop.run(duration, intent_fn, cb)
        except ControllerError as e:
            self.fall_time = self.loop.t
            self.reason = f"controller fault: {e}"
        finally:
            if self.log is not None:
                self.log.close()

    def standing_at_end(self) -> bool:
        c = self.ctrl
        if c.plan is None or c.plan.segments[c.k].phase != Phase.STAND:
            return False
        g = self.sim.ground_truth()
        return bool(g.contact[0] and g.contact[1] and np.linalg.norm(g.com_vel[:2]) < 0.15)

    def result(self, steps_wanted: int, wall0: float, extra: dict | None = None) -> ScenarioResult:
        g = self.sim.ground_truth()
        survived = self.fall_time is None
        if survived and self.ctrl.steps_completed < steps_wanted:
            survived, self.reason = False, f"completed {self.ctrl.steps_completed} of {steps_wanted} steps"
        if survived and not self.standing_at_end():
            survived, self.reason = False, "not standing at the end"
        extra = {**(extra or {}), "peak_ft_normal_bw": self.peak_ft_n / self.weight_n}
        res = ScenarioResult(self.name, survived, self.fall_time, round(self.loop.t, 4), self.ctrl.steps_completed,
                             float(g.com[0] - self.x0), self.max_cp_err, round(time.time() - wall0, 3),
                             extra, self.reason, self.trace, self.push_times)
        if self.opts.plot:
            plot_result(res, self.opts.plot, seed=self.opts.seed, ablation=self.opts.ablation)
        return res


def plot_result(res: ScenarioResult, path: str, seed: int | None = None, ablation: str | None = None) -> None:
    """The run's Fig. 8, from 1 s before to 3 s after its first push (hil.plot.default_window),
    its parameters in the title."""
    from hil.plot import Fig8Series, default_window, plot_fig8, run_title
    if not res.trace:
        return
    s = Fig8Series.from_telemetry(res.trace, push_times=res.push_times)
    s = s.window(*default_window(s))
    e = res.extra
    support = e.get("support", "single" if "phase" in e else None)   # run_push: single unless said
    title = run_title({"scenario": res.scenario, "direction": e.get("direction"), "impulse_ns": e.get("impulse_ns")
                       or None, "support": support, "phase": e.get("phase"),
                       "block_height_m": e.get("block_height_m"), "drop_m": e.get("drop_m"),
                       "seed": seed, "ablation": ablation or e.get("ablation"), "survived": res.survived})
    plot_fig8(s, path, title=title)


def _walk_duration(p: ControllerParams, steps: int, step_time: float) -> float:
    g = p.gait
    return g.start_time + steps * (step_time + 0.25) + g.stop_time + 1.5


# ---------------------------------------------------------------------------------------
def run_stand(duration: float, push_impulse: float = 0.0, push_direction: str = "forward",
              push_duration: float = 0.1, opts: ScenarioOptions | None = None) -> ScenarioResult:
    opts = opts or ScenarioOptions()
    _check_positive("--duration", duration, 0.1, 600.0)
    if push_impulse:
        _check_push(push_impulse, push_direction, push_duration)
    wall0 = time.time()
    r = Run("stand", opts)
    t_push = min(1.0, duration / 2)
    feet0 = _true_feet(r.sim)

    def tick(run: Run, loop):
        if push_impulse and not run.push_times and loop.t >= t_push:
            _apply_push(run, push_impulse, push_direction, push_duration, loop.t)

    r.run(duration, lambda t: OperatorIntent(), tick)
    moved = float(np.max(np.abs(_true_feet(r.sim) - feet0)))
    return r.result(0, wall0, {"impulse_ns": push_impulse, "stepped": bool(moved > 0.03 or r.ctrl.steps_completed > 0),
                               "feet_moved_m": moved})


def run_walk(steps: int, step_length: float = 0.0, step_width: float | None = None, step_time: float | None = None,
             opts: ScenarioOptions | None = None, blocks=None, name: str = "walk",
             floor_z: float = 0.0) -> ScenarioResult:
    opts = opts or ScenarioOptions()
    p = controller_params(opts)
    _check_walk(p, steps, step_length, step_width, step_time)
    wall0 = time.time()
    r = Run(name, opts, blocks=blocks, params=p, floor_z=floor_z)
    st = step_time or p.gait.step_time
    intent = OperatorIntent(Gait.WALK, steps, step_length, step_width, step_time)
    r.run(_walk_duration(p, steps, st), lambda t: intent)
    return r.result(steps, wall0)


def run_terrain(block_height: float, steps: int, step_length: float = 0.15, opts: ScenarioOptions | None = None,
                ) -> ScenarioResult:
    opts = opts or ScenarioOptions()
    if not (math.isfinite(block_height) and 0.0 < block_height <= 0.1):
        raise ValueError(f"--block-height must be in (0, 0.1] m, got {block_height}")
    from sim_target.terrain import TerrainParams, random_blocks
    tp = TerrainParams(block_height=block_height, x_end=max(1.0, steps * step_length + 0.3))
    blocks = random_blocks(tp, opts.seed)
    res = run_walk(steps, step_length, opts=_plot_later(opts), blocks=blocks, name="terrain")
    res.extra.update({"block_height_m": block_height, "blocks": len(blocks)})
    if opts.plot:
        plot_result(res, opts.plot, seed=opts.seed, ablation=opts.ablation)
    return res


def blind_geometry() -> dict:
    """sim_target.terrain's blind-terrain sizes (m), for hil.bench.terrain's grid, limits and table."""
    from sim_target import terrain as t
    return {"edge_x_min": t.EDGE_X_MIN, "hole_width": t.HOLE_WIDTH, "hole_depth": t.HOLE_DEPTH, "max_drop": t.MAX_DROP}


def _plot_later(opts: ScenarioOptions) -> ScenarioOptions:
    """The options of an inner run_walk whose caller plots once its result's extra is complete."""
    return dataclasses.replace(opts, plot=None, record=opts.record or bool(opts.plot))


def run_blind(kind: str, height: float, steps: int = 10, step_length: float = 0.15,
              opts: ScenarioOptions | None = None) -> ScenarioResult:
    """Walking straight ahead onto a step-down of `height` m or over a hole
    (sim_target.terrain.blind_terrain: where and how wide), which the controller is not
    told about; the edge's position comes from the seed."""
    opts = opts or ScenarioOptions()
    from sim_target.terrain import blind_terrain
    bt = blind_terrain(kind, height, opts.seed, step_length)
    res = run_walk(steps, step_length, opts=_plot_later(opts), blocks=list(bt.blocks), name=kind,
                   floor_z=bt.floor_z)
    res.extra.update({"kind": kind, "drop_m": bt.drop, "edge_x_m": bt.edge_x, "gap_m": bt.gap,
                      "ablation": opts.ablation})
    if opts.plot:
        plot_result(res, opts.plot, seed=opts.seed, ablation=opts.ablation)
    return res


def run_push(direction: str, impulse: float, push_duration: float = 0.1, phase: float = 0.5, inward: bool = False,
             steps: int = 12, opts: ScenarioOptions | None = None, support: str = "single") -> ScenarioResult:
    """Walking in place; the push starts at fraction `phase` of a single-support phase
    after a warm-up of 4 steps. Lateral pushes: by default during the single support whose
    swing leg is on the push side (outward), `inward` the other one.
    `support="double"`: at fraction `phase` of the double support just before that swing
    leg lifts off (from the other foot's touchdown to this one's lift-off)."""
    opts = opts or ScenarioOptions()
    _check_push(impulse, direction, push_duration)
    if not (math.isfinite(phase) and 0.0 <= phase <= 1.0):
        raise ValueError(f"--phase must be in [0, 1], got {phase}")
    if support not in SUPPORTS:
        raise ValueError(f"support must be one of {', '.join(SUPPORTS)}, got {support!r}")
    p = controller_params(opts)
    if not 6 <= steps <= 200:
        raise ValueError(f"--steps must be in [6, 200] for a push, got {steps}")
    _check_walk(p, steps, 0.0, None, None)
    wall0 = time.time()
    r = Run("push", opts, params=p)
    dvec = DIRECTIONS[direction]
    if dvec[1] > 0:
        swing_side = RIGHT if inward else LEFT
    elif dvec[1] < 0:
        swing_side = LEFT if inward else RIGHT
    else:
        swing_side = RIGHT   # sagittal: push during a right swing (left stance)
    state = {"t_ssp": None, "k": None, "ssp_len": None, "open": None}
    recovery = PushRecovery()
    warmup = 4

    def tick(run: Run, loop):
        c = run.ctrl
        tm = c.telemetry
        if run.push_times:
            recovery.update(math.hypot(tm.cp[0] - tm.cp_ref[0], tm.cp[1] - tm.cp_ref[1]), c.steps_completed)
            return
        seg = c.plan.segments[c.k]
        if support == "double":
            _double_support_tick(run, loop, seg, state, swing_side, warmup, phase, push)
            return
        in_ssp = seg.phase == Phase.STEP and tm.support != 0 and seg.swing == swing_side
        # the single supports of this swing side as they really last (a touchdown comes
        # before the planned time when the foot meets the ground early): the phase is a
        # fraction of the last one measured, not of the plan's
        if in_ssp and state["open"] is None:
            state["open"] = (c.k, loop.t)
        elif not in_ssp and state["open"] is not None:
            state["ssp_len"] = loop.t - state["open"][1]
            state["open"] = None
        if not in_ssp or c.k < warmup or state["ssp_len"] is None:
            return
        if state["k"] != c.k:
            state["k"], state["t_ssp"] = c.k, loop.t
        if loop.t >= state["t_ssp"] + phase * state["ssp_len"]:
            push(run, loop)

    def push(run: Run, loop):
        _apply_push(run, impulse, direction, push_duration, loop.t)
        recovery.pushed(run.ctrl.steps_completed)

    intent = OperatorIntent(Gait.WALK, steps, 0.0)
    r.run(_walk_duration(p, steps, p.gait.step_time) + 1.0, lambda t: intent, tick)
    res = r.result(steps, wall0, {
        "impulse_ns": impulse, "direction": direction, "phase": phase, "inward": inward,
        "ablation": opts.ablation, "pushed": bool(r.push_times),
        "max_delta_xi_eos_m": [float(r.max_dxi[0]), float(r.max_dxi[1])], "max_delta_t_s": float(r.max_dt),
        "steps_to_recover": recovery.steps_to_recover, "czmp_saturated_s": r.saturated_s})
    if support != "single":   # the key only where it is new, so single-support results read as before
        res.extra["support"] = support
    if not r.push_times and res.survived:
        res.survived, res.reason = False, "the push was never applied"
    return res


# ---------------------------------------------------------------------------------------
def _double_support_tick(run: Run, loop, seg, state: dict, swing_side: int, warmup: int, phase: float,
                         push) -> None:
    """run_push's trigger in double support: the double supports that end with
    `swing_side` lifting off, timed as they really last (a touchdown can come early, a
    lift-off can be held); the push at `phase` of the one after the warm-up, as a
    fraction of the last one measured."""
    c, tm = run.ctrl, run.ctrl.telemetry
    if tm.support != 0:
        state["last_swing"] = seg.swing
    in_dsp = seg.phase == Phase.STEP and tm.support == 0 and state.get("last_swing") == 1 - swing_side
    if in_dsp and state["open"] is None:
        state["open"] = (c.k, loop.t)
    elif not in_dsp and state["open"] is not None:
        state["dsp_len"] = loop.t - state["open"][1]
        state["open"] = None
    if not in_dsp or c.k < warmup or state.get("dsp_len") is None:
        return
    if loop.t >= state["open"][1] + phase * state["dsp_len"]:
        push(run, loop)


def _apply_push(run: Run, impulse: float, direction: str, duration: float, t: float) -> None:
    d = DIRECTIONS[direction]
    f = impulse / duration
    run.sim.push(np.array((d[0] * f, d[1] * f, 0.0)), duration)
    run.push_times.append(t)
    run.t_push_end = t + duration
    if run.log is not None:
        run.log.push(t, impulse, direction, duration)


def _true_feet(sim: RobotSim) -> np.ndarray:
    m, d = sim.m, sim.d
    return np.array([d.site_xpos[m.site(n).id][:2] for n in ("l_sole_center", "r_sole_center")])


def _check_positive(name: str, v: float, lo: float, hi: float) -> None:
    if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {v}")


def _check_push(impulse: float, direction: str, duration: float) -> None:
    if direction not in DIRECTIONS:
        raise ValueError(f"--direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    if not (math.isfinite(impulse) and 0.0 < impulse <= 200.0):
        raise ValueError(f"--impulse must be in (0, 200] Ns, got {impulse}")
    if not (math.isfinite(duration) and 0.0 < duration <= 1.0):
        raise ValueError(f"--push-duration must be in (0, 1] s, got {duration}")


def _check_walk(p: ControllerParams, steps: int, step_length: float, step_width, step_time) -> None:
    if not (isinstance(steps, int) and 1 <= steps <= 1000):
        raise ValueError(f"--steps must be an integer in [1, 1000], got {steps}")
    L = p.adjust.max_step_length
    if not (math.isfinite(step_length) and abs(step_length) <= L):
        raise ValueError(f"--step-length must be within +-{L} m (adjust.max_step_length), got {step_length}")
    if step_width is not None:
        lo, hi = p.adjust.min_step_width, p.adjust.max_step_width
        if not (math.isfinite(step_width) and lo <= step_width <= hi):
            raise ValueError(f"--step-width must be in [{lo}, {hi}] m, got {step_width}")
    if step_time is not None:
        lo = max(p.adjust.min_step_time, p.gait.dsp_time + 0.2)
        if not (math.isfinite(step_time) and lo <= step_time <= 3.0):
            raise ValueError(f"--step-time must be in [{lo}, 3.0] s, got {step_time}")
