"""Safety checks of the controller process (DESIGN §1 step 6).

Every check returns ``None`` or a one-line reason; the loop turns a reason into
FAULT and sends ``JointCommands.safe()`` in the *same* tick (the check runs before
the tick's commands are written), so the robot is in the safe state within one
tick of the fault. A FAULT is cleared only by the operator's ``clear``.

Checks:
- devices (READY, STAND, WALK): a device without a complete sample for more than
  ``stale_ticks`` ticks; a bus conflict (a second sender on a device's ids, latched
  by the host); a latched driver fault (watchdog TIMEOUT, ESTOP, BUS_CONFLICT seen by
  the driver, ...); a driver whose mode disagrees with the request beyond the retry
  (left it without a request: another sender's MOTOR_MODE, a restarted driver; or
  never took it);
- sensors (READY ...): a non-finite value anywhere in the sample; a joint whose
  measured position moved between two fresh samples by more than its measured
  velocity allows (twice the larger of the two velocities over the time between
  them, plus ``joint_jump_rad``): the robot's state changed under the controller (a
  plant reset of the fake robot, an encoder fault, a driver answering for another
  joint), and every estimate built on the old state is wrong;
- output (when the control core ran): non-finite command; |tau_ff| above the joint's
  torque limit; measured torque at >= 99 % of the limit for ``torque_saturation_ticks``
  consecutive ticks; a measured joint outside the model's range by more than
  ``joint_margin_rad``; a fall: IMU tilt above ``max_tilt_rad``, or the measured CP
  farther from both feet than ``cp_fall_factor`` x the LIP capture distance with
  infinitely many steps, d_inf = r + l / (e^(omega dt_min) - 1) (Koolen / Pratt 2012;
  r = half the sole length, l = max step length, dt_min = minimum step time): beyond it
  no sequence of steps within the robot's limits can capture the CP.
The control core's ``ControllerError`` (NaN, estimator failure) is turned into a
FAULT by the loop itself.

Every tick runs these checks, so the common case (all finite, nothing beyond a
limit, no joint near a jump) is one conservative test over a preallocated buffer per
check (``_sensors_finite``, ``_joints_still``, ``_output_nominal``, ``_upright``): it
only ever answers "certainly nothing to report", and anything else runs the exact
checks (``_check_sensors_exact``, ``_check_output_exact``), which name the joint or
field; the messages, their order of precedence and the state kept between ticks are
the same either way (tests/test_process_cost.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hil.control.params import ControllerParams
from robot.types import JOINT_NAMES, N_JOINTS, JointCommands, SensorData, Telemetry

from .robot_io import RobotIO

G = 9.81
# the model's actuator ranges (robot/hubo.xml ctrlrange), one leg
DEFAULT_TORQUE_LIMITS = (150.0, 300.0, 300.0, 300.0, 150.0, 100.0) * 2


@dataclass(frozen=True)
class SafetySpec:
    stale_ticks: int = 5                 # K: no complete sample for more than K ticks => FAULT
    joint_margin_rad: float = 0.05       # measured joint beyond the model range by more
    torque_limit_nm: tuple[float, ...] = DEFAULT_TORQUE_LIMITS  # JOINT_NAMES order
    torque_saturation_ticks: int = 250   # |tau| >= 99 % of the limit this long => FAULT
    max_tilt_rad: float = 0.6            # pelvis z axis vs vertical (IMU)
    cp_fall_factor: float = 1.5          # x d_inf (see module docstring)
    joint_jump_rad: float = 0.05         # allowed beyond what the measured velocity explains


def capture_distance_inf(params: ControllerParams) -> float:
    """d_inf = r + l / (e^(omega dt_min) - 1): the farthest CP (from the stance sole
    centre) that some number of steps can still capture, for the LIP."""
    w = math.sqrt(G / params.com_height)
    r = 0.5 * max(params.sole.length, params.sole.width)
    l_max = params.adjust.max_step_length
    dt = params.adjust.min_step_time
    return r + l_max / (math.exp(w * dt) - 1.0)


def tilt_rad(quat_wxyz) -> float:
    """Angle between the body z axis and the world vertical."""
    x, y = float(quat_wxyz[1]), float(quat_wxyz[2])
    n = float(np.dot(quat_wxyz, quat_wxyz))
    c = 1.0 - 2.0 * (x * x + y * y) / (n if n > 0 else 1.0)
    return math.acos(max(-1.0, min(1.0, c)))


_SENSOR_VALUES = 3 * N_JOINTS + 4 * 3 + 4 + 3 + 3   # q, qd, tau, two wrenches, IMU
_COMMAND_VALUES = 6 * N_JOINTS          # q_des, qd_des, kp, kd, tau_ff, tau (and q): below
_FAR = float(np.finfo(float).max)       # |x| <= this: finite


class SafetyMonitor:
    def __init__(self, spec: SafetySpec, params: ControllerParams, q_lo, q_hi):
        if len(spec.torque_limit_nm) != N_JOINTS:
            raise ValueError(f"safety.torque_limit_nm: expected {N_JOINTS} values (JOINT_NAMES "
                             f"order), got {len(spec.torque_limit_nm)}")
        self.spec = spec
        self.tau_lim = np.asarray(spec.torque_limit_nm, dtype=float)
        self.q_lo = np.asarray(q_lo, dtype=float) - spec.joint_margin_rad
        self.q_hi = np.asarray(q_hi, dtype=float) + spec.joint_margin_rad
        self.d_inf = capture_distance_inf(params)
        self.cp_limit = spec.cp_fall_factor * self.d_inf
        self._sat_lim = 0.99 * self.tau_lim
        self._sat = np.zeros(N_JOINTS, dtype=np.int64)
        self._sat_zero = True               # every _sat counter is 0
        self.checks = 0
        self._prev: tuple[float, np.ndarray, np.ndarray] | None = None   # last fresh (t, q, |qd|)
        # samples further apart than this are not compared (the stale-device check
        # faults before; after INIT the first sample only starts the record)
        self._max_gap_s = (spec.stale_ticks + 1) / params.rate_hz
        self._init_fast_paths()

    def _init_fast_paths(self) -> None:
        """Buffers and bounds of the common-case tests (module docstring)."""
        spec = self.spec
        self._sbuf = np.empty(_SENSOR_VALUES)
        self._sok = np.empty(_SENSOR_VALUES, dtype=bool)
        self._dq = np.empty(N_JOINTS)
        # the output test: [q_des, qd_des, kp, kd | tau_ff | tau | q] within [lo, hi]
        # <=> finite commands, |tau_ff| <= limit, |tau| < saturation (the largest float
        # below it: strict), q within the range; the exact checks' conditions, negated
        n = N_JOINTS
        below_sat = np.nextafter(self._sat_lim, -np.inf)
        tau_ff = np.minimum(self.tau_lim, _FAR)       # (an infinite limit: still finite)
        # (with no saturation the counters are 0, which fires only for a limit below 1)
        self._fast_output = spec.torque_saturation_ticks >= 1
        try:                                # joint ranges as given, one per joint
            q_lo, q_hi = np.broadcast_to(self.q_lo, (n,)), np.broadcast_to(self.q_hi, (n,))
        except ValueError:                  # (the exact check says what is wrong)
            q_lo = q_hi = np.full(n, np.nan)
            self._fast_output = False
        self._ohi = np.concatenate((np.full(4 * n, _FAR), tau_ff, below_sat, q_hi))
        self._olo = np.concatenate((np.full(4 * n, -_FAR), -tau_ff, -below_sat, q_lo))
        self._obuf = np.empty(_COMMAND_VALUES + n)
        self._ok_hi = np.empty(_COMMAND_VALUES + n, dtype=bool)
        self._ok_lo = np.empty(_COMMAND_VALUES + n, dtype=bool)
        # cos of the tilt limit, with a margin far beyond the rounding of _upright's sum
        self._upright_c = math.cos(min(max(spec.max_tilt_rad, 0.0), math.pi)) + 1e-9

    def reset(self) -> None:
        self._sat[:] = 0
        self._sat_zero = True
        self._prev = None

    # ----------------------------------------------------------------- inputs
    def check_devices(self, robot: RobotIO) -> str | None:
        stale = robot.stale(self.spec.stale_ticks)
        if stale:
            who = ", ".join(f"{n} ({a} ticks)" for n, a in stale[:5])
            return f"stale device: {who} without a fresh sample (limit {self.spec.stale_ticks} ticks)"
        conflict = robot.conflict_reason()
        if conflict:
            return conflict
        latched = robot.latched()
        if latched:
            desc = ", ".join(f"{j}={f}" for j, f in sorted(latched.items()))
            return f"driver fault latched: {desc}"
        wrong = robot.mode_mismatch()
        if wrong:
            return "driver mode: " + ", ".join(f"{j} {why}" for j, why in wrong[:4])
        return None

    def check_sensors(self, s: SensorData, continuity: bool = True) -> str | None:
        """Non-finite values; with ``continuity`` (the control core runs on the
        samples: STAND, WALK, STOPPING) also the joint-jump check. Not in READY: the
        motors are damped, nothing is built on the old samples, and the core starts
        from the present one on the next stand (a fake robot reset there is the usual
        way back after a fall)."""
        if self._sensors_finite(s):
            if continuity:
                return self._check_continuity(s)
            self._prev = None
            return None
        return self._check_sensors_exact(s, continuity)

    def _sensors_finite(self, s: SensorData) -> bool:
        """True: every sensor value is finite (copied into one buffer, one test; the
        first False of the mask, if any, found by ``argmin``). False: something is
        not, or a field is missing or odd-shaped: ``_check_sensors_exact`` decides."""
        b, ok = self._sbuf, self._sok
        try:
            np.concatenate((s.q, s.qd, s.tau, s.ft_left.force, s.ft_left.torque,
                            s.ft_right.force, s.ft_right.torque,
                            s.imu.quat_wxyz, s.imu.gyro, s.imu.accel), out=b)
        except (ValueError, TypeError):
            return False
        np.isfinite(b, out=ok)
        return bool(ok[ok.argmin()])

    def _check_sensors_exact(self, s: SensorData, continuity: bool) -> str | None:
        try:
            if np.isfinite(np.concatenate((s.q, s.qd, s.tau, s.ft_left.force, s.ft_left.torque,
                                           s.ft_right.force, s.ft_right.torque,
                                           s.imu.quat_wxyz, s.imu.gyro, s.imu.accel))).all():
                if continuity:
                    return self._check_continuity(s)
                self._prev = None
                return None
        except (ValueError, TypeError):     # odd shapes: the field-by-field check says
            pass
        for name, v in (("q", s.q), ("qd", s.qd), ("tau", s.tau), ("ft_left.force", s.ft_left.force),
                        ("ft_left.torque", s.ft_left.torque), ("ft_right.force", s.ft_right.force),
                        ("ft_right.torque", s.ft_right.torque), ("imu.quat", s.imu.quat_wxyz),
                        ("imu.gyro", s.imu.gyro), ("imu.accel", s.imu.accel)):
            if not np.all(np.isfinite(v)):
                i = int(np.flatnonzero(~np.isfinite(np.asarray(v, float)))[0])
                what = JOINT_NAMES[i] if len(v) == N_JOINTS else f"[{i}]"
                return f"non-finite sensor value: {name} {what} = {v[i]}"
        return None

    def _check_continuity(self, s: SensorData) -> str | None:
        if not s.fresh:
            return None
        q = np.asarray(s.q, dtype=float)
        v = np.abs(np.asarray(s.qd, dtype=float))
        prev, self._prev = self._prev, (float(s.t), q, v)
        if prev is None:
            return None
        t0, q0, v0 = prev
        dt = float(s.t) - t0
        if not 0.0 < dt <= self._max_gap_s:
            return None
        if self._joints_still(q, q0):
            return None
        jump = np.abs(q - q0)
        allowed = 2.0 * np.maximum(v, v0) * dt + self.spec.joint_jump_rad
        bad = jump > allowed
        if not bad.any():
            return None
        i = int(np.argmax(jump - allowed))
        self._prev = None                  # one report; the record restarts after clear
        return (f"joint jump: {JOINT_NAMES[i]} moved {jump[i]:.3f} rad in {dt * 1e3:.0f} ms, "
                f"its measured velocity allows {allowed[i]:.3f} rad (the robot's state changed "
                "under the controller: plant reset, encoder fault?)")

    def _joints_still(self, q: np.ndarray, q0: np.ndarray) -> bool:
        """True: no joint moved by more than ``joint_jump_rad``, the least the jump
        check allows (its allowance adds a velocity term >= 0 to it), so none jumped.
        False: not known."""
        d = self._dq
        try:
            np.subtract(q, q0, out=d)       # = the exact check's q - q0
        except ValueError:                  # odd shapes: the exact check
            return False
        np.abs(d, out=d)
        return bool(d[d.argmax()] <= self.spec.joint_jump_rad)

    # ----------------------------------------------------------------- outputs
    def check_output(self, s: SensorData, cmd: JointCommands, tel: Telemetry) -> str | None:
        """``tel``: the telemetry, or anything with its ``cp``, ``foot_l`` and ``foot_r``
        (``WalkingController.fall_state``: the same values without building it)."""
        self.checks += 1
        if self._fast_output and self._output_nominal(s, cmd):
            if not self._sat_zero:           # nothing saturated: every counter restarts
                self._sat[:] = 0
                self._sat_zero = True
        else:
            why = self._check_output_exact(s, cmd)
            if why:
                return why
        if not self._upright(s.imu.quat_wxyz):
            tilt = tilt_rad(s.imu.quat_wxyz)
            if tilt > self.spec.max_tilt_rad:
                return f"fall: IMU tilt {tilt:.2f} rad beyond {self.spec.max_tilt_rad:g} rad"
        cp = tel.cp
        d = min(math.hypot(cp[0] - tel.foot_l[0], cp[1] - tel.foot_l[1]),
                math.hypot(cp[0] - tel.foot_r[0], cp[1] - tel.foot_r[1]))
        if d > self.cp_limit:
            return (f"fall: capture point {d:.2f} m from the nearest foot, beyond "
                    f"{self.spec.cp_fall_factor:g} x d_inf = {self.cp_limit:.2f} m "
                    f"(not capturable)")
        return None

    def _output_nominal(self, s: SensorData, cmd: JointCommands) -> bool:
        """True: finite commands, every |tau_ff| within its limit, every joint within
        its range, no measured torque at the saturation level (``_init_fast_paths``).
        False: something to report or not known: ``_check_output_exact`` decides."""
        b = self._obuf
        q_des, qd_des, kp, kd, tau_ff, tau, q = parts = (
            cmd.q_des, cmd.qd_des, cmd.kp, cmd.kd, cmd.tau_ff, s.tau, s.q)
        try:
            if not (len(q_des) == len(qd_des) == len(kp) == len(kd) == len(tau_ff)
                    == len(tau) == len(q) == N_JOINTS):      # each at its bounds' place
                return False
            np.concatenate(parts, out=b)
        except (ValueError, TypeError):
            return False
        hi, lo = self._ok_hi, self._ok_lo
        np.less_equal(b, self._ohi, out=hi)
        np.greater_equal(b, self._olo, out=lo)
        return bool(hi[hi.argmin()] and lo[lo.argmin()])

    def _upright(self, quat_wxyz) -> bool:
        """True: the IMU tilt is certainly within ``max_tilt_rad`` (its cosine, summed
        in another order than ``tilt_rad``, beyond the limit's by a margin). False:
        not known: ``tilt_rad`` decides."""
        try:
            w, x, y, z = quat_wxyz.tolist()
            n = w * w + x * x + y * y + z * z
            return n > 0.0 and 1.0 - 2.0 * (x * x + y * y) / n >= self._upright_c
        except (AttributeError, ValueError, TypeError, ZeroDivisionError):
            return False

    def _check_output_exact(self, s: SensorData, cmd: JointCommands) -> str | None:
        """Command finiteness, torque and joint limits, torque saturation (counters
        updated): the first of them to report, in that order."""
        tau_ff = cmd.tau_ff
        if not np.isfinite(np.concatenate((cmd.q_des, cmd.qd_des, cmd.kp, cmd.kd,
                                           tau_ff))).all():
            for name in ("q_des", "qd_des", "kp", "kd", "tau_ff"):
                v = getattr(cmd, name)
                if not np.all(np.isfinite(v)):
                    i = int(np.flatnonzero(~np.isfinite(v))[0])
                    return f"non-finite command: {name} {JOINT_NAMES[i]} = {v[i]}"
        over = np.abs(tau_ff) > self.tau_lim
        if over.any():
            i = int(np.flatnonzero(over)[0])
            return (f"torque limit: commanded tau_ff {JOINT_NAMES[i]} = {cmd.tau_ff[i]:.1f} N*m "
                    f"beyond +-{self.tau_lim[i]:g}")
        q = s.q
        bad = (q < self.q_lo) | (q > self.q_hi)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            m = self.spec.joint_margin_rad
            return (f"joint limit: {JOINT_NAMES[i]} = {q[i]:.3f} rad outside "
                    f"[{self.q_lo[i] + m:.3f}, {self.q_hi[i] - m:.3f}] (+-{m:g} margin)")
        sat = self._sat
        sat += 1                                     # consecutive saturated ticks
        sat *= np.abs(s.tau) >= self._sat_lim        # ... reset where not saturated
        self._sat_zero = False
        n = self.spec.torque_saturation_ticks
        if sat.max() >= n:
            i = int(np.argmax(sat))
            return (f"torque limit: {JOINT_NAMES[i]} saturated at {s.tau[i]:.1f} N*m "
                    f"(limit {self.tau_lim[i]:g}) for {n} ticks")
        return None
