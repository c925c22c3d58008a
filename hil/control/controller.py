"""The walking controller: one object, `step(sensors, intent) -> commands` (Fig. 7).

`step` is a fixed sequence of phases, each a method over the controller's state
(state.py) and the tick's record (tick.py):
  estimate          eq. 20, Kalman COM velocity, measured ZMP and CP (estimator.py)
  step bookkeeping  the operator's intent, the footstep plan and its CP end-of-step
                    (backward recursion), lift-off, touchdown from the F/T normal force
                    (touchdown.py: an early touchdown ends the single support at once; a
                    late one holds the step for at most `max_late_touchdown`), lift-off
                    hold (liftoff_hold.py)
  pattern           CPS (eq. 5, 6), run dT_CPT ahead of the robot: the robot's COM
                    reference is the CPS output delayed by dT_CPT (the paper's time gap
                    between CPS and CPT); CPT's cZMP (eq. 5)
  projection and adjustors
                    cZMP on the support polygon (dP_cZMP); step time and landing position
                    adjustors (eq. 13-19)
  feet and IK       ZMP controller (eq. 7), Cartesian COM input model (eq. 8, 9), COM over
                    the support height (support_height.py), swing trajectory (raised by
                    its drop when the body rolls: swing_roll.py), touchdown blend, foot
                    force difference control (foot_force_control.py), IK
  ankles            ZMP distributor (eq. 10-12) -> ankle torques, swing foot held flat,
                    landing orientation control (ankle_control.py)
  telemetry         the tick's record, turned into `Telemetry` when read
Pure: no I/O, no python-can/lcm/mujoco.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from robot.kinematics import LegKinematics
from robot.types import (ANKLE_INDEX, JOINT_NAMES, N_JOINTS, SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT,
                         JointCommands, JointMode, OperatorIntent, SensorData, Telemetry)

from .ankle_control import AnkleControl, ankles_and_forces
from .com_input_model import ComInputModel
from .cp_trajectory import PlannedCpTrajectory
from .cps import CapturePointEndOfStepController
from .cpt import CapturePointTracking
from .estimator import Estimate, StateEstimator
from .foot_force_control import FootForceDifferenceControl
from .footsteps import LEFT, RIGHT, FootstepPlan, Phase, Segment
from .frames import both_soles, sole, tilt_of
from .liftoff_hold import holds_liftoff
from .lip import omega
from .operator_requests import OperatorRequests, Request, walk_plan
from .params import ControllerParams
from .state import FeetCommand, StepState
from .step_adjustment import StepAdjustor
from .support_height import SupportHeightFilter, support_height
from .support_polygon import PolygonCache
from .swing_roll import RollFilter, ramped_swing_lift
from .swing_trajectory import SwingTrajectory
from .tick import FallState, Tick, fill_telemetry
from .touchdown import TouchdownBlend, lands_on_contact, late_touchdown
from .zmp_controller import ZmpController
from .zmp_distributor import distribute, distribution_ratio

__all__ = ["ControllerError", "WalkingController"]

_IDX = {n: i for i, n in enumerate(JOINT_NAMES)}
_YAW = (_IDX["l_hip_yaw"], _IDX["r_hip_yaw"])


class ControllerError(RuntimeError):
    pass


class WalkingController:
    """The control core. State between ticks: the footstep plan `plan` and its current
    segment `k`, the step `step_state` (StepState), the landing foot's `blend`
    (TouchdownBlend), the feet commands `feet` (FeetCommand), the filters (`roll_filter`,
    `fdc`, `support_height`) and the pattern's delay line of dT_CPT."""

    def __init__(self, params: ControllerParams, kinematics: LegKinematics | None = None):
        p = self.p = params
        self.dt = params.dt                     # s, control period
        self.kin = kinematics or LegKinematics(params.robot_model)
        self.mass = self.kin.mass               # kg
        self.w = omega(params.com_height)       # 1/s, LIP natural frequency (eq. 1)
        # the pattern: the CPS, or (ablation, cps_pattern off) the plan's own CP trajectory
        self.cps = (CapturePointEndOfStepController(self.w, self.dt, params.dT_min) if params.cps_pattern
                    else PlannedCpTrajectory(self.w, self.dt))
        self.cpt = CapturePointTracking(self.w, params.dT_cpt)
        self.zmpc = ZmpController(self.w, params.kf, self.mass)
        self.cim = ComInputModel(params.com_k_per_m, params.com_c_per_m, self.dt)
        self.adjustor = StepAdjustor(self.w, params.adjust, params.use_step_time, params.use_step_position)
        self.swing = SwingTrajectory(params.swing_height, params.landing_depth, freeze_s=params.adjust.freeze_s,
                                     lift_s=params.swing_lift_time, arrive_lead_s=params.swing_arrive_lead)
        self.roll_filter = RollFilter(p.swing_roll_filter_s, self.dt)
        self.fdc = FootForceDifferenceControl(p.fdc_gain, p.fdc_time_constant, p.fdc_max, self.dt)
        self.support_height = SupportHeightFilter(p.support_height_omega, self.dt)
        self.ankles = AnkleControl(p)
        self.n_delay = max(1, int(round(params.dT_cpt / self.dt)))    # ticks of dT_CPT
        self._delay: deque = deque(maxlen=self.n_delay + 1)          # CPS outputs, oldest = COM reference
        self.estimator: StateEstimator | None = None
        self.plan: FootstepPlan | None = None
        self.k = 0                              # current plan segment
        self.initialized = False
        self.steps_completed = 0                # steps landed since the walk started
        self.step_state: StepState | None = None        # None outside a STEP segment
        self.blend: TouchdownBlend | None = None        # None when no landing foot is blending
        self.feet = FeetCommand([(0.0, 0.0, 0.0)] * 2, [np.zeros(3), np.zeros(3)])
        self._standing = (True, True)           # feet the gait has on the ground (estimator input)
        self.requests = OperatorRequests()
        s = params.servo
        kp = np.full(N_JOINTS, s.kp)
        kd = np.full(N_JOINTS, s.kd)
        for i in _YAW:
            kp[i], kd[i] = s.yaw_kp, s.yaw_kd
        for i in ANKLE_INDEX:
            kp[i] = kd[i] = 0.0
        self._kp0, self._kd0 = kp, kd
        self._mode0 = np.full(N_JOINTS, int(JointMode.IMPEDANCE))
        self._q_des_prev: np.ndarray | None = None
        self._polygons = PolygonCache(p.sole, p.polygon_margin)
        self._telemetry = Telemetry()
        self._last: Tick | None = None          # the tick whose telemetry is not yet built
        self._tick: Tick | None = None          # the last tick (``fall_state``, ``support``)

    # ----------------------------------------------------------------------------------
    def reset(self, s: SensorData) -> None:
        """Initialise from the first measurement: the robot stands on flat ground with
        both soles flat; the world frame has its origin under the pelvis."""
        kin = self.kin.measure(s.q)
        feet = []
        for k in (0, 1):
            f = kin.foot_pos[k]
            feet.append((float(f[0]), float(f[1]), 0.0))
        self.estimator = StateEstimator(self.w, self.dt, self.p.estimator, (feet[0], feet[1]))
        self.estimator.reset((feet[0], feet[1]), 0)
        est = self.estimator.update(s, kin)
        self._standing = (True, True)
        self.plan = FootstepPlan.stand(self.w, self.p.gait, (feet[0][:2], feet[1][:2]), s.t)
        self.k = 0
        self.cps.reset(est.com[:2], (0.0, 0.0))
        self.cim.reset(est.com[:2])
        self._delay.clear()
        out = self._pattern_step(self.plan.segments[0], math.inf)
        for _ in range(self.n_delay + 1):
            self._delay.append(out)
        pelvis = np.array(feet[0]) - kin.foot_pos[0]
        self.kin.ik_reset(s.q, pelvis)
        self.feet = FeetCommand([feet[0], feet[1]], [np.array(feet[0]), np.array(feet[1])])
        self.step_state = None
        self.blend = None
        self.roll_filter.reset()
        self.fdc.reset()
        self.support_height.reset()
        self.initialized = True
        self.steps_completed = 0
        self._q_des_prev = None

    def reinitialize(self) -> None:
        """Forget the state: the next `step` re-initialises from its sample (the robot
        standing on flat ground, as at start-up)."""
        self.initialized = False

    # ----------------------------------------------------------------------------------
    def step(self, s: SensorData, intent: OperatorIntent) -> JointCommands:
        """One control period: the phases of the module docstring, in order."""
        if not self.initialized:
            self.reset(s)
        tick = self._estimate(s)
        self._step_bookkeeping(tick, intent)
        self._pattern(tick)
        self._projection_and_adjustors(tick)
        q_des = self._feet_and_ik(tick)
        cmd = self._ankles(tick, s, q_des)
        self._record(tick)
        return cmd

    @property
    def telemetry(self) -> Telemetry:
        """The Fig. 8 quantities of the last tick (built when read, not on every tick)."""
        if self._last is not None:
            fill_telemetry(self._telemetry, self._last)
            self._last = None
        return self._telemetry

    @property
    def fall_state(self) -> FallState:
        """The last tick's CP and sole centres (what the output check's fall test reads),
        without building the telemetry (that copies every vector: the process builds it
        only for the ticks it publishes)."""
        est = self._tick.est
        return FallState(est.cp, est.feet[0], est.feet[1])

    @property
    def support(self) -> int:
        """The last tick's support (telemetry's ``support``), without the telemetry."""
        return self._telemetry.support if self._tick is None else self._tick.support

    @property
    def walking(self) -> bool:
        if self.plan is None:
            return False
        return self.plan.segments[self.k].phase != Phase.STAND or self.requests.walk_requested

    # -- phases ------------------------------------------------------------------------
    def _estimate(self, s: SensorData) -> Tick:
        """Estimate (eq. 20, Kalman COM velocity, CP) and the filtered body roll."""
        # (np.add.reduce: the value of ndarray.sum without its Python-level wrapper)
        if not (math.isfinite(float(np.add.reduce(s.q))) and math.isfinite(float(np.add.reduce(s.qd)))):
            raise ControllerError("non-finite joint measurement")
        kin = self.kin.measure(s.q)
        est = self.estimator.update(s, kin, self._standing)
        roll = self.roll_filter.update(tilt_of(est.pelvis_rot_rows)[0], float(s.imu.gyro[0]))
        cp, com, finite = est.cp, est.com, math.isfinite
        if not (finite(cp[0]) and finite(cp[1]) and finite(com[0]) and finite(com[1]) and finite(com[2])):
            raise ControllerError("estimator produced a non-finite state")
        return Tick(s.t, est, roll)

    def _step_bookkeeping(self, tick: Tick, intent: OperatorIntent) -> None:
        """The operator's intent, the plan's current segment, lift-off and touchdown
        (robot time), and which feet the gait has on the ground."""
        t, est = tick.t, tick.est
        self._handle_intent(t, intent, est)
        plan = self.plan
        plan.extend_if_continuous(self.k)
        k = self.k = plan.index_at(t, self.k)
        plan.retire_before(k)          # the segments before the current one are history
        seg = plan.segments[k]
        in_ssp = False
        if seg.phase == Phase.STEP:
            in_ssp = self._in_step(k, t, est, seg)
        elif self.step_state is not None:
            self.step_state = None
        seg = plan.segments[k]
        if in_ssp:
            self._standing = (seg.stance == LEFT, seg.stance == RIGHT)
        else:
            self._standing = (True, True)
        tick.k, tick.seg, tick.in_ssp = k, seg, in_ssp

    def _pattern(self, tick: Tick) -> None:
        """CPS (eq. 5, 6) dT_CPT ahead; the COM reference is its output dT_CPT old;
        CPT's cZMP (eq. 5) from the CPS's CP and the measured one."""
        tau = tick.t + self.p.dT_cpt
        kc = self.plan.index_at(tau, tick.k)
        sc = self.plan.segments[kc]
        out = self._pattern_step(sc, sc.t_end - tau)
        self._delay.append(out)
        tick.ref = self._delay[0]
        tick.czmp_raw = self.cpt.czmp(out.cp, tick.est.cp)

    def _pattern_step(self, sc: Segment, t_remaining: float):
        """The pattern's output for segment `sc`, `t_remaining` s before its end: the CPS
        (eq. 5, 6), or with `cps_pattern` off the plan's CP trajectory (cp_trajectory.py)."""
        if self.p.cps_pattern:
            return self.cps.step(sc.xi_eos, t_remaining)
        return self.cps.step(sc.xi_eos, t_remaining, sc.zmp)

    def _projection_and_adjustors(self, tick: Tick) -> None:
        """The cZMP projected on the support polygon (dP_cZMP); in single support the
        step time and landing position adjustors (eq. 13-19) act on it."""
        est = tick.est
        if tick.in_ssp:
            st = tick.seg.stance
            tick.support = SUPPORT_LEFT if st == LEFT else SUPPORT_RIGHT
            feet_poly = [sole(est, st)]
        else:
            tick.support = SUPPORT_DOUBLE
            feet_poly = both_soles(est)
        tick.czmp, tick.dP = self._polygons.get(feet_poly).project(tick.czmp_raw)
        if tick.in_ssp:
            self._adjust_step(tick.k, tick.t, est, tick.czmp, tick.dP)

    def _feet_and_ik(self, tick: Tick) -> np.ndarray:
        """Joint position targets: the COM (eq. 7-9, over the support height) and both
        feet (with the foot force difference offset and the roll lift) through the IK."""
        xu = self._com_input(tick)
        fc = self._feet_targets(tick)
        com_t = self._com_target(tick, xu)
        return self.kin.ik(com_t, self._ik_feet(tick, fc))

    def _ankles(self, tick: Tick, s: SensorData, q_des: np.ndarray) -> JointCommands:
        """The joint commands: hips and knees at the IK's targets (their rate as
        reference), the ankles from the ZMP distributor (eq. 10-12, ankle_control.py)."""
        est, czmp = tick.est, tick.czmp
        P3 = (czmp[0], czmp[1], tick.z_sup)
        Rl = est.feet_rot_rows
        ankles, F = ankles_and_forces(est, s, Rl, self.p.sole.offset_x, self.p.ankle_height)
        tau_w = distribute(P3, ankles[0], F[0], ankles[1], F[1], tick.alpha)
        cmd = JointCommands(self._mode0.copy(), q_des.copy(),
                            np.zeros(N_JOINTS) if self._q_des_prev is None else (q_des - self._q_des_prev) / self.dt,
                            self._kp0.copy(), self._kd0.copy(), np.zeros(N_JOINTS))
        self._q_des_prev = q_des
        tick.ankle_tau = self.ankles.command(cmd, s, Rl, tau_w, F, tick.seg.swing if tick.in_ssp else -1)
        return cmd

    def _record(self, tick: Tick) -> None:
        """Keep the tick for `telemetry` (the segment's values as they end the tick)."""
        seg = tick.seg
        tick.phase, tick.delta_xi, tick.delta_t, tick.xi_eos = seg.phase, seg.delta_xi, seg.delta_t, seg.xi_eos
        tick.foot_cmd = (self.feet.cmd[0], self.feet.cmd[1])
        tick.steps_completed = self.steps_completed
        self._last = self._tick = tick

    # -- step bookkeeping --------------------------------------------------------------
    def _handle_intent(self, t: float, intent: OperatorIntent, est: Estimate) -> None:
        plan = self.plan
        req = self.requests.update(intent, plan.segments[plan.index_at(t, self.k)].phase)
        if req is Request.WALK:
            self.plan = walk_plan(self.w, self.p.gait, intent, (est.feet[0][:2], est.feet[1][:2]), t)
            self.k = 0
            self.steps_completed = 0
        elif req is Request.STOP:
            plan.request_stop(plan.index_at(t, self.k))

    def _in_step(self, k: int, t: float, est: Estimate, seg: Segment) -> bool:
        """Step k (a STEP segment): start it, detect its touchdown, hold its double
        support's end if the next lift-off must wait. True while in single support."""
        st = self.step_state
        if st is None or st.index != k:
            st = self._begin_step(k, t, est)
        if not st.touchdown:
            return self._swing_until_touchdown(k, t, est, seg, st)
        if holds_liftoff(self.p, self.plan, k, t, self.dt, st.hold, est, self._delay[0].cp, self._polygons.get):
            st.hold += self.dt
            self._wait_one_tick(k)
        return False

    def _swing_until_touchdown(self, k: int, t: float, est: Estimate, seg: Segment, st: StepState) -> bool:
        """Touchdown from the contact (touchdown.py), or, past its planned time, the step
        waits for it tick by tick up to `max_late_touchdown`. True while still swinging."""
        p = self.p
        td_time = seg.t_end - p.gait.dsp_time
        if lands_on_contact(p, seg, est, self.feet.cmd[seg.swing], st.lift_z, t - seg.t_start):
            self._land(k, t, est)
            return False
        if t >= td_time:
            st.late, land = late_touchdown(st.late, self.dt, p.max_late_touchdown)
            if land:
                self._land(k, t, est)
                return False
            self._wait_one_tick(k)      # the step waits for its touchdown
        return True

    def _begin_step(self, k: int, t: float, est: Estimate) -> StepState:
        seg = self.plan.segments[k]
        sw = seg.swing
        self.step_state = StepState(k, seg.t_end, seg.xi_eos, seg.target, float(est.feet[sw][2]))
        self.resync_cps(t, est)
        if self.blend is not None and self.blend.foot == sw:
            self.blend = None          # a foot that lifts off starts its swing where it is
        self.swing.start(t, tuple(float(v) for v in est.feet[sw]), seg.ssp_time)
        return self.step_state

    def _land(self, k: int, t: float, est: Estimate) -> None:
        plan = self.plan
        seg = plan.segments[k]
        self.step_state.touchdown = True
        # early touchdown: double support starts now and lasts to the planned step end
        # (the timeline is kept); late touchdown was already held tick by tick
        if t + self.p.gait.dsp_time > seg.t_end:
            plan.shift_time_from(k, (t + self.p.gait.dsp_time) - seg.t_end)
        sw = seg.swing
        f = est.feet[sw]
        if self.p.touchdown_blend_s > 0.0:
            self.blend = TouchdownBlend.at_touchdown(sw, t, self.feet.target[sw], self.feet.swing_lift, f)
        plan.rebase_after_landing(k, f[:2])
        self.steps_completed += 1
        self.resync_cps(t, est)

    def _wait_one_tick(self, k: int) -> None:
        """Step k lasts one tick longer (a late touchdown, a lift-off hold), counted in its
        delta_t so telemetry, plot and JSON show it (the adjustors are frozen by then, so
        they never take it back)."""
        self.plan.shift_time_from(k, self.dt)
        self.plan.segments[k].delta_t += self.dt
        self.plan.recompute()

    def resync_cps(self, t: float, est: Estimate) -> bool:
        """Re-seed the CPS pattern from the measured state when the CP error is large.

        The CPS is a feed-forward pattern: after a push it keeps heading for the plan
        while the robot's CP is elsewhere, and CPT saturates trying to pull the robot
        back onto an unreachable reference. At support changes (lift-off, touchdown) a
        CP error above `cps_resync_error` restarts the pattern from the measured COM
        state (propagated dT_CPT ahead under the measured ZMP by eq. 6), so eq. 5 plans
        from where the robot is; the adjustors then see the real remaining error."""
        p = self.p
        ref = self._delay[0].cp
        if p.cps_resync_error <= 0 or math.hypot(est.cp[0] - ref[0], est.cp[1] - ref[1]) < p.cps_resync_error:
            return False
        self.cps.reset(est.com[:2], est.com_vel)
        self._delay.clear()
        plan = self.plan
        out = None
        for i in range(self.n_delay + 1):
            tau = t + i * self.dt
            sc = plan.segments[plan.index_at(tau, self.k)]
            out = self._pattern_step(sc, sc.t_end - tau)
            self._delay.append(out)
        return True

    # -- projection and adjustors ------------------------------------------------------
    def _adjust_step(self, k: int, t: float, est: Estimate, czmp, dP) -> None:
        p = self.p
        seg = self.plan.segments[k]
        base = self.step_state
        rem_td = seg.t_end - p.gait.dsp_time - t
        if rem_td <= p.adjust.freeze_s:
            return
        # a projection with a small CP error is the nominal hand-over of the cZMP between
        # the feet (the CPS runs dT_CPT ahead), not a disturbance
        ref = self._delay[0].cp
        if math.hypot(est.cp[0] - ref[0], est.cp[1] - ref[1]) < p.adjust.cp_error_threshold:
            return
        sw_cmd = self.feet.cmd[seg.swing]
        sw_pos = (float(sw_cmd[0]), float(sw_cmd[1]))
        adj = self.adjustor.solve(est.cp, czmp, dP, base.xi_eos, base.t_end - t, p.gait.dsp_time,
                                  t - seg.t_start, base.target, est.feet[seg.stance][:2], seg.swing == LEFT,
                                  sw_pos if p.adjust.swing_speed > 0 else None, dT_now=seg.t_end - t)
        if adj is None:
            return
        self.plan.adjust_step(k, adj.delta_xi, adj.delta_t)

    # -- feet and IK -------------------------------------------------------------------
    def _com_input(self, tick: Tick) -> tuple[float, float]:
        """ZMP controller (eq. 7) on the COM reference, through the COM input model
        (eq. 8, 9): the horizontal COM position the IK is given (m)."""
        est, ref = tick.est, tick.ref
        fz_tot = est.fz[0] + est.fz[1]
        a_fb = self.zmpc.com_acc(est.zmp, tick.czmp, fz_tot)
        acc = (ref.com_acc[0] + a_fb[0], ref.com_acc[1] + a_fb[1])
        return self.cim.step(ref.com, ref.com_vel, acc)

    def _feet_targets(self, tick: Tick) -> list:
        """Support feet where the estimator anchors them (their landing position, held
        while they stand: a target that followed its own measurement would float); the
        swing foot on its trajectory; a landing foot blending into its anchor."""
        p, est, seg, t = self.p, tick.est, tick.seg, tick.t
        if tick.in_ssp:
            st, sw = seg.stance, seg.swing
            ground = float(est.feet[st][2])
            t0 = self.step_state.target
            moved = math.hypot(seg.target[0] - t0[0], seg.target[1] - t0[1])
            pos = self.swing.update(t, seg.target, ground, seg.t_end - p.gait.dsp_time, self.dt, moved,
                                    late=self.step_state.late > 0.0)
            fc = [None, None]
            fc[sw], fc[st] = pos, est.feet[st]
            self.feet.swing_lift = self._roll_lift(t - seg.t_start, tick.roll, est, pos, st)
        else:
            fc = [est.feet[0], est.feet[1]]
            self.feet.swing_lift = 0.0
        if self.blend is not None:
            blended = self.blend.apply(t, fc, p.touchdown_blend_s, p.touchdown_blend_vz)
            if blended is None:
                self.blend = None
            else:
                fc = blended
        self.feet.target = fc
        return fc

    def _roll_lift(self, tau: float, roll: float, est: Estimate, pos, stance: int) -> float:
        """Height (m) the swing foot's IK target is raised by for the body roll
        (swing_roll.py), `tau` s after lift-off."""
        p = self.p
        if not p.swing_roll_compensation:
            return 0.0
        return ramped_swing_lift(roll, est.feet_rot_rows[stance], pos, est.feet[stance], p.swing_roll_deadband, tau,
                                 p.swing_roll_ramp_s)

    def _com_target(self, tick: Tick, xu) -> np.ndarray:
        """The COM's IK target: `xu` horizontally, `com_height` above the filtered support
        height (the feet's heights weighted by eq. 11's alpha; the stance foot in single
        support)."""
        est, seg = tick.est, tick.seg
        if tick.in_ssp:
            alpha = 0.0 if seg.stance == LEFT else 1.0
        else:
            alpha = distribution_ratio(tick.czmp, est.feet[0], est.feet[1])
        tick.alpha = alpha
        tick.z_sup = support_height(alpha, float(est.feet[0][2]), float(est.feet[1][2]))
        zg = self.support_height.update(tick.z_sup)
        return np.array((xu[0], xu[1], zg + self.p.com_height))

    def _ik_feet(self, tick: Tick, fc: list) -> tuple[np.ndarray, np.ndarray]:
        """The feet's IK targets: `fc` with the foot force difference offset (the feet's
        commands), the swing foot's raised by its roll lift."""
        h = 0.5 * self.fdc.update(not tick.in_ssp, tick.alpha, tick.est.fz)
        cmd = self.feet.cmd
        cmd[0] = np.array((fc[0][0], fc[0][1], fc[0][2] - h))
        cmd[1] = np.array((fc[1][0], fc[1][1], fc[1][2] + h))
        ik_feet = [cmd[0], cmd[1]]
        lift = self.feet.swing_lift
        if lift > 0.0:          # only ever set in single support
            sw = tick.seg.swing
            f = ik_feet[sw]
            ik_feet[sw] = np.array((f[0], f[1], f[2] + lift))
        return ik_feet[0], ik_feet[1]
