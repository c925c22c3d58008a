"""The walking controller: one object, `step(sensors, intent) -> commands` (Fig. 7).

Per tick:
  estimate (eq. 20, Kalman COM velocity, measured ZMP and CP)
  -> footstep plan and CP end-of-step (backward recursion)
  -> CPS (eq. 5, 6), run dT_CPT ahead of the robot; the robot's COM reference is the
     CPS output delayed by dT_CPT (the paper's time gap between CPS and CPT)
  -> CPT cZMP (eq. 5) -> projection on the support polygon (dP_cZMP)
  -> ZMP controller (eq. 7) -> Cartesian COM input model (eq. 8, 9) -> IK
  -> ZMP distributor (eq. 10-12) -> ankle torques
  -> step time / landing position adjustors (eq. 13-19) -> swing-foot retargeting
     (its IK target raised by its drop when the body rolls: swing_roll.py).
Touchdown comes from the F/T normal force (estimator contact with hysteresis), not the
clock: an early touchdown ends the single support at once; a late one holds the step
(the swing foot keeps reaching down) for at most `max_late_touchdown`.
Pure: no I/O, no python-can/lcm/mujoco.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from .com_input_model import ComInputModel
from .cps import CapturePointEndOfStepController
from .cpt import CapturePointTracking
from .estimator import Estimate, StateEstimator
from .footsteps import LEFT, RIGHT, FootstepPlan, Phase
from robot.kinematics import LegKinematics
from .lip import omega
from .params import ControllerParams
from .step_adjustment import StepAdjustor
from .support_polygon import SupportPolygon
from .swing_roll import RollFilter, swing_lift
from .swing_trajectory import SwingTrajectory
from robot.types import (ANKLE_INDEX, N_JOINTS, Gait, JointCommands, JointMode, JOINT_NAMES, OperatorIntent,
                    SensorData, Telemetry)
from .zmp_controller import ZmpController
from .zmp_distributor import ankle_joint_torques, distribute, limit_to_sole, to_foot_frame
from .zmp_distributor import distribution_ratio

SUPPORT_DOUBLE, SUPPORT_LEFT, SUPPORT_RIGHT = 0, 1, 2
_IDX = {n: i for i, n in enumerate(JOINT_NAMES)}
_ANKLE = ((_IDX["l_ankle_pitch"], _IDX["l_ankle_roll"]), (_IDX["r_ankle_pitch"], _IDX["r_ankle_roll"]))
_YAW = (_IDX["l_hip_yaw"], _IDX["r_hip_yaw"])


class ControllerError(RuntimeError):
    pass


class WalkingController:
    def __init__(self, params: ControllerParams, kinematics: LegKinematics | None = None):
        self.p = params
        self.dt = params.dt
        self.kin = kinematics or LegKinematics(params.robot_model)
        self.mass = self.kin.mass
        self.w = omega(params.com_height)
        self.cps = CapturePointEndOfStepController(self.w, self.dt, params.dT_min)
        self.cpt = CapturePointTracking(self.w, params.dT_cpt)
        self.zmpc = ZmpController(self.w, params.kf, self.mass)
        self.cim = ComInputModel(params.com_k_per_m, params.com_c_per_m, self.dt)
        self.adjustor = StepAdjustor(self.w, params.adjust, params.use_step_time, params.use_step_position)
        self.swing = SwingTrajectory(params.swing_height, params.landing_depth, freeze_s=params.adjust.freeze_s,
                                     lift_s=params.swing_lift_time, arrive_lead_s=params.swing_arrive_lead)
        self.n_delay = max(1, int(round(params.dT_cpt / self.dt)))
        self._telemetry = Telemetry()
        self._tm_args = None
        self.estimator: StateEstimator | None = None
        self.plan: FootstepPlan | None = None
        self.initialized = False
        self.steps_completed = 0
        self._walk_requested = False
        self._stop_requested = False
        self._prev_gait = Gait.STAND
        hl, hw = params.sole.length / 2 - params.polygon_margin, params.sole.width / 2 - params.polygon_margin
        self._sole_x = (params.sole.offset_x - hl, params.sole.offset_x + hl)
        self._sole_y = (-hw, hw)
        s = params.servo
        kp = np.full(N_JOINTS, s.kp)
        kd = np.full(N_JOINTS, s.kd)
        for i in _YAW:
            kp[i], kd[i] = s.yaw_kp, s.yaw_kd
        for i in ANKLE_INDEX:
            kp[i] = kd[i] = 0.0
        self._kp0, self._kd0 = kp, kd
        self._q_des_prev: np.ndarray | None = None
        self._poly_cache: dict = {}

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
        self._t = s.t
        self.plan = FootstepPlan.stand(self.w, self.p.gait, (feet[0][:2], feet[1][:2]), s.t)
        self.k = 0
        self.cps.reset(est.com[:2], (0.0, 0.0))
        self.cim.reset(est.com[:2])
        self._delay = deque(maxlen=self.n_delay + 1)
        out = self.cps.step(self.plan.segments[0].xi_eos, math.inf)
        for _ in range(self.n_delay + 1):
            self._delay.append(out)
        pelvis = np.array(feet[0]) - kin.foot_pos[0]
        self.kin.ik_reset(s.q, pelvis)
        self._feet_cmd = [np.array(feet[0]), np.array(feet[1])]
        self._touchdown = False
        self._step_base = None
        self._late = 0.0
        self._hold = 0.0
        self._td_blend = None
        self._fc_raw = [feet[0], feet[1]]
        self.roll_filter = RollFilter(self.p.swing_roll_filter_s, self.dt)
        self._swing_lift = 0.0
        self._dz = 0.0
        self._fdc_leak = math.exp(-self.dt / self.p.fdc_time_constant)
        self.initialized = True
        self.steps_completed = 0
        self._q_des_prev = None
        self._zs = None

    def _support_height(self, z: float) -> float:
        """Critically damped second-order filter (natural frequency
        ``support_height_omega``) of the support height: continuous in value and rate."""
        if self._zs is None:
            self._zs = [z, 0.0]
            return z
        w, dt = self.p.support_height_omega, self.dt
        h, v = self._zs
        a = w * w * (z - h) - 2.0 * w * v
        v += a * dt
        h += v * dt
        self._zs = [h, v]
        return h

    def reinitialize(self) -> None:
        """Forget the state: the next `step` re-initialises from its sample (the robot
        standing on flat ground, as at start-up)."""
        self.initialized = False

    def request_stop(self) -> None:
        self._stop_requested = True

    # ----------------------------------------------------------------------------------
    def step(self, s: SensorData, intent: OperatorIntent) -> JointCommands:
        if not self.initialized:
            self.reset(s)
        if not (math.isfinite(float(s.q.sum())) and math.isfinite(float(s.qd.sum()))):
            raise ControllerError("non-finite joint measurement")
        p = self.p
        t = s.t
        kin = self.kin.measure(s.q)
        est = self.estimator.update(s, kin, self._standing)
        roll = self.roll_filter.update(_tilt(est.pelvis_rot)[0], float(s.imu.gyro[0]))
        if not all(math.isfinite(v) for v in est.cp + est.com):
            raise ControllerError("estimator produced a non-finite state")
        self._handle_intent(t, intent, est)
        plan = self.plan
        plan.extend_if_continuous(self.k)
        k = self.k = plan.index_at(t, self.k)
        seg = plan.segments[k]

        # -- step bookkeeping (robot time) -------------------------------------------
        in_ssp = False
        if seg.phase == Phase.STEP:
            if self._step_base is None or self._step_base[0] != k:
                self._begin_step(k, t, est)
            td_time = seg.t_end - p.gait.dsp_time
            if not self._touchdown:
                in_ssp = True
                elapsed = t - seg.t_start
                sw = seg.swing
                fc = self._feet_cmd[sw]
                # a swing foot meeting the ground on its way to a far retargeted landing
                # point has not landed: it lifts again and travels on (a late lateral push:
                # the foot touched down 27 cm short and the re-swing caught the push) -
                # unless the body is on it: the stance foot has lost contact, or the foot
                # carries `landing_travel_load` of the weight on a mostly sagittal way (a
                # body pitched forward after a push falls onto it; a command that went on
                # forward dragged the planted leg and launched the robot)
                dx, dy = seg.target[0] - fc[0], seg.target[1] - fc[1]
                fz0, fz1 = max(0.0, est.fz[0]), max(0.0, est.fz[1])
                light = est.fz[sw] < p.landing_travel_load * (fz0 + fz1)
                travelling = est.contact[seg.stance] and math.hypot(dx, dy) > p.landing_travel_m \
                    and (light or abs(dy) > abs(dx))
                # low: commanded *or* measured (a foot that meets the ground early - a block,
                # a body pitched forward after a push - is loaded while its command is
                # still centimetres up; waiting for the command to come down would keep
                # the stiff leg pressing it into the ground)
                low = min(fc[2], est.feet[sw][2]) < self._lift_z + 0.5 * p.swing_height
                if est.contact[sw] and elapsed > 0.5 * seg.ssp_time and low and not travelling:
                    self._land(k, t, est)
                    in_ssp = False
                elif t >= td_time:
                    self._late += self.dt
                    if self._late >= p.max_late_touchdown:
                        self._land(k, t, est)
                        in_ssp = False
                    else:
                        self._wait_one_tick(k)      # the step waits for its touchdown
            elif self._hold_liftoff(k, t, est):
                self._wait_one_tick(k)
        elif self._step_base is not None:
            self._step_base = None
        seg = plan.segments[k]
        if in_ssp:
            self._standing = (seg.stance == LEFT, seg.stance == RIGHT)
        else:
            self._standing = (True, True)

        # -- CPS, dT_CPT ahead ---------------------------------------------------------
        tau = t + p.dT_cpt
        kc = plan.index_at(tau, k)
        sc = plan.segments[kc]
        out = self.cps.step(sc.xi_eos, sc.t_end - tau)
        self._delay.append(out)
        ref = self._delay[0]
        xi_d = out.cp

        # -- CPT and the support polygon ------------------------------------------------
        czmp_raw = self.cpt.czmp(xi_d, est.cp)
        if in_ssp:
            st = seg.stance
            support = SUPPORT_LEFT if st == LEFT else SUPPORT_RIGHT
            feet_poly = [_sole(est, st)]
        else:
            support = SUPPORT_DOUBLE
            feet_poly = _both_feet(est)
        poly = self._polygon(feet_poly)
        czmp, dP = poly.project(czmp_raw)

        # -- adjustors (eq. 13-19) -------------------------------------------------------
        if in_ssp:
            self._adjust_step(k, t, est, czmp, dP)
            seg = plan.segments[k]

        # -- ZMP controller (eq. 7) and COM input model (eq. 8, 9) ----------------------
        fz_tot = est.fz[0] + est.fz[1]
        a_fb = self.zmpc.com_acc(est.zmp, czmp, fz_tot)
        acc = (ref.com_acc[0] + a_fb[0], ref.com_acc[1] + a_fb[1])
        xu = self.cim.step(ref.com, ref.com_vel, acc)

        # -- feet targets and IK ----------------------------------------------------------
        # Support feet: where the estimator anchors them (their landing position, held
        # while they stand: a target that followed its own measurement would float).
        # The swing foot follows its trajectory.
        if in_ssp:
            st, sw = seg.stance, seg.swing
            ground = float(est.feet[st][2])
            t0 = self._step_base[3]
            moved = math.hypot(seg.target[0] - t0[0], seg.target[1] - t0[1])
            pos = self.swing.update(t, seg.target, ground, seg.t_end - p.gait.dsp_time, self.dt, moved,
                                    late=self._late > 0.0)
            fc = [None, None]
            fc[sw], fc[st] = pos, est.feet[st]
            self._swing_lift = self._roll_lift(t - seg.t_start, roll, est, pos, st)
        else:
            fc = [est.feet[0], est.feet[1]]
            self._swing_lift = 0.0
        if self._td_blend is not None:
            fc = self._blend_touchdown(t, fc)
        self._fc_raw = fc
        # COM height over the support height: the feet's heights weighted as the
        # distributor shares the load (eq. 11's alpha; the stance foot in single support),
        # through a critically damped second-order filter, so landing on a block (or
        # stepping off one) raises the COM smoothly instead of by a step the stiff legs
        # would turn into a jump
        if in_ssp:
            alpha = 0.0 if seg.stance == LEFT else 1.0
        else:
            alpha = distribution_ratio(czmp, est.feet[0], est.feet[1])
        z_sup = (1.0 - alpha) * float(est.feet[0][2]) + alpha * float(est.feet[1][2])
        zg = self._support_height(z_sup)
        com_t = np.array((xu[0], xu[1], zg + p.com_height))
        # foot force difference control (double support): the stiff position-controlled
        # legs share the load by millimetres of height error, not by the COM position;
        # adjust the feet heights so the measured normal forces split as the distributor's
        # alpha asks (F_L = (1 - alpha) F, F_R = alpha F).
        # In single support the offset decays smoothly (never jumps at lift-off).
        if not in_ssp:
            alpha_d = alpha
            ftot = max(0.0, est.fz[0]) + max(0.0, est.fz[1])
            dF_des = (1.0 - 2.0 * alpha_d) * ftot
            dF = max(0.0, est.fz[0]) - max(0.0, est.fz[1])
            self._dz += self.dt * p.fdc_gain * (dF_des - dF)
        self._dz *= self._fdc_leak
        self._dz = min(p.fdc_max, max(-p.fdc_max, self._dz))
        h = 0.5 * self._dz
        self._feet_cmd[0] = np.array((fc[0][0], fc[0][1], fc[0][2] - h))
        self._feet_cmd[1] = np.array((fc[1][0], fc[1][1], fc[1][2] + h))
        ik_feet = [self._feet_cmd[0], self._feet_cmd[1]]
        if self._swing_lift > 0.0:          # only ever set in single support
            f = ik_feet[seg.swing]
            ik_feet[seg.swing] = np.array((f[0], f[1], f[2] + self._swing_lift))
        q_des = self.kin.ik(com_t, (ik_feet[0], ik_feet[1]))

        # -- ZMP distributor (eq. 10-12) ---------------------------------------------------
        P3 = (czmp[0], czmp[1], z_sup)
        ankles, F = [], []
        # plain nested lists: numpy's per-element indexing costs more than the arithmetic
        Rl = (est.feet_rot[0].tolist(), est.feet_rot[1].tolist())
        for f in (0, 1):
            R = Rl[f]
            c = est.feet[f]
            ox, ah = p.sole.offset_x, p.ankle_height
            a = (c[0] - R[0][0] * ox + R[0][2] * ah,
                 c[1] - R[1][0] * ox + R[1][2] * ah,
                 c[2] - R[2][0] * ox + R[2][2] * ah)
            ankles.append(a)
            wr = s.ft_left if f == 0 else s.ft_right
            fv = est.feet_rot[f] @ wr.force
            F.append((float(fv[0]), float(fv[1]), float(fv[2])))
        tau_w = distribute(P3, ankles[0], F[0], ankles[1], F[1], alpha)

        cmd = JointCommands(np.full(N_JOINTS, int(JointMode.IMPEDANCE)), q_des.copy(),
                            np.zeros(N_JOINTS) if self._q_des_prev is None else (q_des - self._q_des_prev) / self.dt,
                            self._kp0.copy(), self._kd0.copy(), np.zeros(N_JOINTS))
        self._q_des_prev = q_des
        ankle_tau = [0.0] * 4
        lim = (p.servo.ankle_pitch_limit, p.servo.ankle_roll_limit)
        for f in (0, 1):
            ip, ir = _ANKLE[f]
            roll_w, pitch_w = _tilt(Rl[f])
            if in_ssp and f == seg.swing:
                # swing foot held flat in the world (IMU x kinematics), not relative to
                # the shank: the body tilts about the torque-controlled stance ankle
                cmd.kp[ip] = cmd.kp[ir] = p.servo.swing_ankle_kp
                cmd.kd[ip] = cmd.kd[ir] = p.servo.swing_ankle_kd
                cmd.q_des[ip] = float(s.q[ip]) - pitch_w
                cmd.q_des[ir] = float(s.q[ir]) - roll_w
                # the damping reference is the IK's ankle rate (the rate that keeps the
                # sole flat while the leg swings): a zero reference would brake the ankle
                # against the leg's motion and tip the sole by kd x shank rate (~8 deg)
                continue
            tf = to_foot_frame(tau_w[f], Rl[f])
            pitched, rolled = abs(pitch_w) > p.landing_tilt, abs(roll_w) > p.landing_tilt
            if pitched or rolled:
                # landing orientation control (IV-A): a sole that is not flat (an edge,
                # a block, a heel strike) touches only along a line; keep its CoP near
                # that line across it (along it the sole still supports: a sole rolled
                # on a block's edge keeps its heel-to-toe range) and pull it gently
                # towards flat in the world, so the compliant ankle lets it settle
                # instead of rolling it over its edge
                sx = (p.sole.offset_x - p.landing_cop_range, p.sole.offset_x + p.landing_cop_range) \
                    if pitched else self._sole_x
                sy = (-p.landing_cop_range, p.landing_cop_range) if rolled else self._sole_y
                tf = limit_to_sole(tf, F[f][2], sx, sy)
                cmd.kp[ip] = cmd.kp[ir] = p.servo.landing_ankle_kp
                cmd.kd[ip] = cmd.kd[ir] = p.servo.landing_ankle_kd
                cmd.q_des[ip] = float(s.q[ip]) - pitch_w
                cmd.q_des[ir] = float(s.q[ir]) - roll_w
            else:
                tf = limit_to_sole(tf, F[f][2], self._sole_x, self._sole_y)
            tp, tr = ankle_joint_torques(tf, float(s.q[ir]))
            tp = min(lim[0], max(-lim[0], tp))
            tr = min(lim[1], max(-lim[1], tr))
            cmd.tau_ff[ip], cmd.tau_ff[ir] = tp, tr
            cmd.qd_des[ip] = cmd.qd_des[ir] = 0.0
            ankle_tau[2 * f], ankle_tau[2 * f + 1] = tp, tr

        # telemetry is assembled when read (`telemetry`), not on every tick
        self._tm_args = (t, k, seg.phase, seg.delta_xi, seg.delta_t, seg.xi_eos, support, est, czmp_raw, czmp,
                         dP, alpha, ankle_tau, self._feet_cmd[0], self._feet_cmd[1], self._delay[0].cp,
                         self.steps_completed)
        return cmd

    @property
    def telemetry(self) -> Telemetry:
        """The Fig. 8 quantities of the last tick."""
        if self._tm_args is not None:
            self._fill_telemetry(*self._tm_args)
            self._tm_args = None
        return self._telemetry

    # ----------------------------------------------------------------------------------
    def _handle_intent(self, t: float, intent: OperatorIntent, est: Estimate) -> None:
        plan = self.plan
        seg = plan.segments[plan.index_at(t, self.k)]
        if intent.gait == Gait.WALK and self._prev_gait != Gait.WALK:
            self._walk_requested = True
        self._prev_gait = intent.gait
        if intent.stop:
            self._stop_requested = True
        if self._walk_requested and seg.phase == Phase.STAND:
            self._walk_requested = False
            self._stop_requested = False
            gp = self.p.gait
            if intent.step_time is not None or intent.step_width is not None:
                from dataclasses import replace
                gp = replace(gp, step_time=intent.step_time or gp.step_time,
                             step_width=intent.step_width or gp.step_width)
            feet = (est.feet[0][:2], est.feet[1][:2])
            first = RIGHT if intent.first_swing is None else intent.first_swing
            self.plan = FootstepPlan.walk(self.w, gp, feet, t, intent.steps, intent.step_length, first)
            self.k = 0
            self.steps_completed = 0
        elif self._stop_requested and seg.phase in (Phase.START, Phase.STEP):
            self._stop_requested = False
            plan.request_stop(plan.index_at(t, self.k))
        elif self._stop_requested and seg.phase in (Phase.STAND, Phase.STOP):
            self._stop_requested = False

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
            out = self.cps.step(sc.xi_eos, sc.t_end - tau)
            self._delay.append(out)
        return True

    def _polygon(self, feet_poly) -> SupportPolygon:
        key = tuple(feet_poly)
        poly = self._poly_cache.get(key)
        if poly is None:
            # the polygon changes only when the feet do (exact key: same result as
            # building it every tick)
            poly = SupportPolygon.from_feet(feet_poly, self.p.sole, self.p.polygon_margin)
            if len(self._poly_cache) > 64:
                self._poly_cache.clear()
            self._poly_cache[key] = poly
        return poly

    def _hold_liftoff(self, k: int, t: float, est: Estimate) -> bool:
        """Keep double support one tick longer instead of lifting a foot that carries
        the CP (a step-time adjustment of the *next* step, IV-C, made before it starts).

        After a large lateral catch the CP can end up over the foot that just landed,
        centimetres inside its outer edge, while the plan lifts that very foot next:
        the remaining stance foot is then 0.2 m away from the CP and the robot falls
        sideways. While the CP is inside the double-support polygon (the ZMP can still
        bring it back) and farther from the next stance foot than the reference CP is
        by more than `liftoff_hold_error`, lift-off waits - up to `liftoff_hold_max`
        per step, after which the plan goes on. A CP outside the polygon (a forward
        push) needs a step, not a wait, and is never held. Part of the step time
        adjustor: off with it (--ablation no-step-time / no-adjustors)."""
        p = self.p
        if not p.use_step_time or p.liftoff_hold_max <= 0.0 or t + self.dt < self.plan.segments[k].t_end:
            return False
        if self._hold >= p.liftoff_hold_max or k + 1 >= len(self.plan.segments):
            return False
        nxt = self.plan.segments[k + 1]
        if nxt.phase != Phase.STEP:
            return False
        c = est.feet[nxt.stance]
        ref = self._delay[0].cp
        cp = est.cp
        excess = math.hypot(cp[0] - c[0], cp[1] - c[1]) - math.hypot(ref[0] - c[0], ref[1] - c[1])
        if excess <= p.liftoff_hold_error:
            return False
        poly = self._polygon(_both_feet(est))
        _, dP = poly.project(cp)
        if dP[0] != 0.0 or dP[1] != 0.0:
            return False
        self._hold += self.dt
        return True

    def _wait_one_tick(self, k: int) -> None:
        """Step k lasts one tick longer (a late touchdown, a lift-off hold), counted in its
        delta_t so telemetry, plot and JSON show it (the adjustors are frozen by then, so
        they never take it back)."""
        self.plan.shift_time_from(k, self.dt)
        self.plan.segments[k].delta_t += self.dt
        self.plan.recompute()

    def _begin_step(self, k: int, t: float, est: Estimate) -> None:
        seg = self.plan.segments[k]
        self._step_base = (k, seg.t_end, seg.xi_eos, seg.target)
        self._touchdown = False
        self._late = 0.0
        self._hold = 0.0
        self.resync_cps(t, est)
        sw = seg.swing
        if self._td_blend is not None and self._td_blend[0] == sw:
            self._td_blend = None          # a foot that lifts off starts its swing where it is
        self._lift_z = float(est.feet[sw][2])
        self.swing.start(t, tuple(float(v) for v in est.feet[sw]), seg.ssp_time)

    def _land(self, k: int, t: float, est: Estimate) -> None:
        plan = self.plan
        seg = plan.segments[k]
        self._touchdown = True
        # early touchdown: double support starts now and lasts to the planned step end
        # (the timeline is kept); late touchdown was already held tick by tick
        if t + self.p.gait.dsp_time > seg.t_end:
            plan.shift_time_from(k, (t + self.p.gait.dsp_time) - seg.t_end)
        sw = seg.swing
        f = est.feet[sw]
        if self.p.touchdown_blend_s > 0.0:
            # from what the IK was given (the swing command and its roll lift): neither
            # jumps at touchdown
            c = self._fc_raw[sw]
            self._td_blend = (sw, t, (c[0] - f[0], c[1] - f[1], c[2] + self._swing_lift - f[2]))
        plan.rebase_after_landing(k, f[:2])
        self.steps_completed += 1
        self.resync_cps(t, est)

    def _roll_lift(self, tau: float, roll: float, est: Estimate, pos, stance: int) -> float:
        """Height the swing foot's IK target is raised by for the body roll
        (swing_roll.py), faded in with a half-cosine over `swing_roll_ramp_s` after
        lift-off: in double support the feet stand where they are, and a body still
        rolled from a push would otherwise jerk the lifting leg by centimetres."""
        p = self.p
        if not p.swing_roll_compensation:
            return 0.0
        R = est.feet_rot[stance]
        lift = swing_lift(roll, _yaw(R), pos, est.feet[stance], p.swing_roll_deadband)
        T = p.swing_roll_ramp_s
        if tau < T:
            lift *= 0.5 * (1.0 - math.cos(math.pi * tau / T))
        return lift

    def _blend_touchdown(self, t: float, fc: list) -> list:
        """The landing foot's command joins its anchor (where it landed) smoothly.

        At touchdown the swing command is wherever the trajectory was (centimetres from
        the anchor after an early or pushed landing: still above the ground, behind or
        beside the point). Switching it to the anchor in one tick would extend or shift
        the stiff, loaded leg by that much in 2 ms and kick the body (after a 25 Ns push
        the kick launched the robot). The offset command - anchor fades out with a
        half-cosine (continuous in value and rate at both ends): horizontally over
        `touchdown_blend_s`, vertically over at least that and slowly enough that the
        loaded leg extends at no more than about `touchdown_blend_vz` (a foot that met
        the ground 5 cm early otherwise still pushed the body off the ground)."""
        f, t0, off = self._td_blend
        T = self.p.touchdown_blend_s
        Tz = max(T, abs(off[2]) / self.p.touchdown_blend_vz) if self.p.touchdown_blend_vz > 0 else T
        tau = t - t0
        if tau >= max(T, Tz):
            self._td_blend = None
            return fc
        w = 0.5 * (1.0 + math.cos(math.pi * min(tau, T) / T))
        wz = 0.5 * (1.0 + math.cos(math.pi * min(tau, Tz) / Tz))
        fc = list(fc)
        a = fc[f]
        fc[f] = (a[0] + w * off[0], a[1] + w * off[1], a[2] + wz * off[2])
        return fc

    def _adjust_step(self, k: int, t: float, est: Estimate, czmp, dP) -> None:
        p = self.p
        seg = self.plan.segments[k]
        _, t_end0, xi_eos0, target0 = self._step_base
        rem_td = seg.t_end - p.gait.dsp_time - t
        if rem_td <= p.adjust.freeze_s:
            return
        # a projection with a small CP error is the nominal hand-over of the cZMP between
        # the feet (the CPS runs dT_CPT ahead), not a disturbance
        ref = self._delay[0].cp
        if math.hypot(est.cp[0] - ref[0], est.cp[1] - ref[1]) < p.adjust.cp_error_threshold:
            return
        sw_pos = (float(self._feet_cmd[seg.swing][0]), float(self._feet_cmd[seg.swing][1]))
        adj = self.adjustor.solve(est.cp, czmp, dP, xi_eos0, t_end0 - t, p.gait.dsp_time,
                                  t - seg.t_start, target0, est.feet[seg.stance][:2], seg.swing == LEFT,
                                  sw_pos if p.adjust.swing_speed > 0 else None, dT_now=seg.t_end - t)
        if adj is None:
            return
        self.plan.adjust_step(k, adj.delta_xi, adj.delta_t)

    def _fill_telemetry(self, t, k, phase, delta_xi, delta_t, xi_eos, support, est: Estimate, czmp_raw, czmp, dP,
                        alpha, ankle_tau, foot_l_cmd, foot_r_cmd, cp_ref, steps_completed):
        tm = self._telemetry
        tm.t = t
        tm.phase = int(phase)
        tm.support = support
        tm.step_index = k
        tm.com = np.array(est.com)
        tm.com_vel = np.array(est.com_vel)
        tm.cp = np.array(est.cp)
        tm.cp_ref = np.array(cp_ref)
        tm.czmp_raw = np.array(czmp_raw)
        tm.czmp = np.array(czmp)
        tm.zmp = np.array(est.zmp)
        tm.dp_czmp = np.array(dP)
        tm.delta_xi_eos = np.array(delta_xi)
        tm.delta_t = delta_t
        tm.xi_eos = np.array(xi_eos)
        tm.foot_l = np.array(est.feet[0])
        tm.foot_r = np.array(est.feet[1])
        tm.foot_l_des = np.array(foot_l_cmd)
        tm.foot_r_des = np.array(foot_r_cmd)
        tm.ankle_tau_des = np.array(ankle_tau)
        tm.zmp_alpha = alpha
        tm.steps_completed = steps_completed

    @property
    def walking(self) -> bool:
        if self.plan is None:
            return False
        return self.plan.segments[self.k].phase != Phase.STAND or self._walk_requested


def _yaw(R) -> float:
    return math.atan2(R[1][0], R[0][0])


def _sole(est: Estimate, f: int) -> tuple:
    """A foot of the support polygon: (sole centre xy, yaw rounded to mrad)."""
    return est.feet[f][:2], round(_yaw(est.feet_rot[f]), 3)


def _both_feet(est: Estimate) -> list:
    """The double-support polygon's feet."""
    return [_sole(est, 0), _sole(est, 1)]


def _tilt(R) -> tuple[float, float]:
    """(roll, pitch) of a sole or pelvis rotation (x-y-z fixed-axis angles)."""
    return math.atan2(R[2][1], R[2][2]), -math.asin(max(-1.0, min(1.0, R[2][0])))
