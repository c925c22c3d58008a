"""State estimation (appendix, eq. 20; DESIGN §1 step 4).

- Contact per foot from the F/T normal force with hysteresis (on above `contact_on_n`,
  off below `contact_off_n`).
- The reference foot is the most loaded foot in contact (a newly loaded foot must have
  been in contact `settle_s` first and carry `switch_margin` of the load more: without
  that hysteresis the anchor flips with every load oscillation in double support); it is assumed flat at its world position, which is
  taken from kinematics at the moment it becomes the reference and held — so the anchor
  never jumps at a support switch. The other foot follows kinematics.
- Kinematic COM: the COM from joint encoders with the pelvis oriented so the reference
  foot is flat (R_kin), then rotated about the measured ZMP by the orientation the IMU
  measures beyond R_kin (eq. 20): P_com = P_zmp + R_gyro (P_com,kine - P_zmp),
  R_gyro = R_imu R_kin^T.
- Measured ZMP from both F/T sensors (each sole's CoP, force-weighted).
- COM velocity from a Kalman filter on the LIP (state [x, x'], input the measured ZMP,
  measurement the eq. 20 COM), steady-state gain computed with filterpy's Riccati
  iteration at start-up, instead of a raw finite difference of eq. 20.
- Measured CP by eq. 2.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.linalg import expm

from robot.kinematics import KinematicState
from robot.types import SensorData, Wrench

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class EstimatorParams:
    com_acc_noise: float = 5.0       # m/s^2, LIP model error (process noise)
    com_meas_noise: float = 0.003    # m, eq. 20 COM noise
    disturbance_noise: float = 0.0   # m/s^3/sqrt(Hz); > 0 adds the disturbance state (pushes)
    contact_on_n: float = 50.0
    contact_off_n: float = 20.0
    settle_s: float = 0.02
    switch_margin: float = 0.3       # the other foot must carry this fraction of the load more
    ft_height: float = 0.04          # m, F/T origin above the sole surface
    zmp_pivot: bool = False          # eq. 20 pivot: measured ZMP (True) or reference sole (False)
    ft_behind_sole_center: float = 0.02  # m, F/T origin behind the sole centre (sole x axis)


def lip_matrices(w: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of eq. 1 over dt with the ZMP held: state [x, x']."""
    ch, sh = math.cosh(w * dt), math.sinh(w * dt)
    A = np.array([[ch, sh / w], [w * sh, ch]])
    B = np.array([[1 - ch], [-w * sh]])
    return A, B


def lip_disturbance_matrices(w: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 1 with an unknown horizontal disturbance acceleration d (a push, a model
    error) as a third, random-walk state: x'' = w^2 (x - p) + d. Exact discretisation
    (matrix exponential) of the state [x, x', d] with the ZMP held over dt."""
    Ac = np.array([[0.0, 1.0, 0.0], [w * w, 0.0, 1.0], [0.0, 0.0, 0.0]])
    Bc = np.array([[0.0], [-w * w], [0.0]])
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3:] = Ac * dt, Bc * dt
    E = expm(M)
    return E[:3, :3], E[:3, 3:]


def steady_state_gain(w: float, dt: float, acc_noise: float, meas_noise: float,
                      disturbance_noise: float = 0.0) -> np.ndarray:
    """Steady-state Kalman gain of the LIP filter, by iterating filterpy's filter.
    With `disturbance_noise` > 0 (m/s^3 per sqrt(Hz)) the filter has the disturbance
    state and the gain has three rows. Cached: a pure function of its arguments, and
    the controller re-initialises on every READY -> STAND."""
    return np.array(_steady_state_gain(float(w), float(dt), float(acc_noise), float(meas_noise),
                                       float(disturbance_noise)))


@functools.lru_cache(maxsize=32)
def _steady_state_gain(w: float, dt: float, acc_noise: float, meas_noise: float,
                       disturbance_noise: float) -> tuple[float, ...]:
    n = 3 if disturbance_noise > 0 else 2
    kf = KalmanFilter(dim_x=n, dim_z=1, dim_u=1)
    if n == 2:
        kf.F, kf.B = lip_matrices(w, dt)
        kf.Q = Q_discrete_white_noise(2, dt=dt, var=acc_noise ** 2)
    else:
        kf.F, kf.B = lip_disturbance_matrices(w, dt)
        Q = np.zeros((3, 3))
        Q[:2, :2] = Q_discrete_white_noise(2, dt=dt, var=acc_noise ** 2)
        Q[2, 2] = disturbance_noise ** 2 * dt
        kf.Q = Q
    kf.H = np.zeros((1, n))
    kf.H[0, 0] = 1.0
    kf.R = np.array([[meas_noise ** 2]])
    kf.P = np.eye(n)
    K_prev = None
    for _ in range(20000):
        kf.predict(u=np.zeros(1))
        kf.update(np.zeros(1))
        if K_prev is not None and np.max(np.abs(kf.K - K_prev)) < 1e-12:
            break
        K_prev = kf.K.copy()
    return tuple(float(k) for k in kf.K[:, 0])


def sole_cop(wr: Wrench, d: float) -> tuple[float, float, float]:
    """(x, y, F_z) of one sole's CoP in its sole frame from its F/T wrench."""
    f, t = wr.force.tolist(), wr.torque.tolist()
    fz = f[2]
    if fz <= 1.0:
        return 0.0, 0.0, 0.0
    return (-t[1] - f[0] * d) / fz, (t[0] - f[1] * d) / fz, fz


@dataclass
class Estimate:
    com: tuple[float, float, float]
    com_vel: tuple[float, float]
    cp: tuple[float, float]
    zmp: tuple[float, float]
    fz: tuple[float, float]             # normal force per foot
    contact: tuple[bool, bool]
    ref_foot: int
    feet: tuple[Vec3, Vec3]              # sole centres, world
    feet_rot: tuple[np.ndarray, np.ndarray]  # sole rotations, world
    pelvis_rot: np.ndarray               # R_imu
    com_kine: tuple[float, float, float]
    # the same rotations as nested lists of floats (what the per-tick geometry reads:
    # numpy's per-element indexing costs more than the arithmetic); from the arrays if not given
    feet_rot_rows: tuple[list, list] | None = field(default=None, repr=False)
    pelvis_rot_rows: list | None = field(default=None, repr=False)

    def __post_init__(self):
        if self.feet_rot_rows is None:
            self.feet_rot_rows = (self.feet_rot[0].tolist(), self.feet_rot[1].tolist())
        if self.pelvis_rot_rows is None:
            self.pelvis_rot_rows = self.pelvis_rot.tolist()


def _quat_to_rows(q) -> list[list[float]]:
    """The rotation matrix of a unit quaternion (w, x, y, z), normalised first, as rows."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]


class StateEstimator:
    def __init__(self, w: float, dt: float, params: EstimatorParams, feet0: tuple[Vec3, Vec3]):
        self.w, self.dt, self.p = w, dt, params
        self.nx = 3 if params.disturbance_noise > 0 else 2
        self.A, B = (lip_disturbance_matrices(w, dt) if self.nx == 3 else lip_matrices(w, dt))
        self.B = B[:, 0]
        self.K = steady_state_gain(w, dt, params.com_acc_noise, params.com_meas_noise, params.disturbance_noise)
        self._A = [list(map(float, row)) for row in self.A]
        self._B = [float(b) for b in self.B]
        self._K = [float(k) for k in self.K]
        self.contact = [True, True]
        self.contact_since = [0.0, 0.0]
        self.ref = 0
        self.ref_pos: Vec3 = feet0[0]
        self.feet0 = feet0
        # world position of each foot while it stands (None = free, follows kinematics)
        self.anchor: list[Vec3 | None] = [feet0[0], feet0[1]]
        self._anchor_settled = [True, True]
        self._anchor_t = [0.0, 0.0]
        self.x = None  # per axis [pos, vel]
        self.last_zmp = (0.0, 0.0)

    def reset(self, feet: tuple[Vec3, Vec3], ref: int = 0) -> None:
        self.ref, self.ref_pos = ref, feet[ref]
        self.anchor = [feet[0], feet[1]]
        self._anchor_settled = [True, True]
        self.x = None

    def update(self, s: SensorData, kin: KinematicState, standing: tuple[bool, bool] | None = None) -> Estimate:
        """`standing`: which feet the gait has on the ground (the controller's support
        state: a foot is standing from its detected touchdown to its lift-off); None =
        from the F/T contact flags."""
        p = self.p
        fts = (s.ft_left, s.ft_right)
        fz = (float(fts[0].force[2]), float(fts[1].force[2]))
        self._update_contact(fz, s.t)
        R_rows = _quat_to_rows(s.imu.quat_wxyz)
        R_imu = np.array(R_rows)
        # kinematic pelvis orientation: the reference sole flat, yaw from the IMU
        yaw = math.atan2(R_rows[1][0], R_rows[0][0])
        cy, sy = math.cos(yaw), math.sin(yaw)
        Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        # ndarray.dot throughout: `@`'s BLAS call (the same floats) without its ufunc overhead
        R_kin = Rz.dot(kin.foot_rot[self.ref].T)
        ref_a = np.array(self.ref_pos)
        pelvis = ref_a - R_kin.dot(kin.foot_pos[self.ref])
        feet = [None, None]
        feet[self.ref] = self.ref_pos
        o = 1 - self.ref
        # the other foot relative to the reference foot, rotated by the measured pelvis
        # orientation (robust to the reference sole rolling on an edge) ...
        fo = ref_a + R_imu.dot(kin.foot_pos[o] - kin.foot_pos[self.ref])
        fo_t = tuple(fo.tolist())
        feet[o] = self._anchor_other(o, fo_t, self.contact[o] if standing is None else standing[o], s.t)
        com_k = pelvis + R_kin.dot(kin.com)
        if self._switch_reference(o, fz, s.t):
            feet[o] = fo_t
            R_kin, ref_a, com_k = self._take_reference(o, fo_t, Rz, kin)
        feet_rot = [R_imu.dot(kin.foot_rot[0]), R_imu.dot(kin.foot_rot[1])]
        feet_rows = (feet_rot[0].tolist(), feet_rot[1].tolist())
        # (all soles through the IMU: a reference sole resting on an edge is not flat)
        zmp, zmp_z, loaded = self._measured_zmp(fts, feet, feet_rows, com_k)
        if p.zmp_pivot:
            # eq. 20 as printed: the kinematic COM rotated about the measured ZMP by R_gyro
            Rg = R_imu.dot(R_kin.T)
            piv = np.array((zmp[0], zmp[1], zmp_z)) if loaded else com_k
            com = piv + Rg.dot(com_k - piv)
        else:
            # eq. 20 with the pivot at the reference sole: COM = P_ref + R_imu (COM_b - P_ref,b)
            # (= R_gyro applied to the kinematic COM about the reference sole). Identical
            # for a flat sole; continuous when the reference switches to a foot that is
            # not yet flat, where the ZMP pivot jumps the estimate by tilt x lever.
            com = ref_a + R_imu.dot(kin.com - kin.foot_pos[self.ref])
        comt = tuple(com.tolist())
        pos, vel = self._kalman(comt, zmp if loaded else (comt[0], comt[1]))
        w = self.w
        cp = (pos[0] + vel[0] / w, pos[1] + vel[1] / w)
        self.last_zmp = zmp
        return Estimate((pos[0], pos[1], comt[2]), (vel[0], vel[1]), cp, zmp, fz,
                        (self.contact[0], self.contact[1]), self.ref, (feet[0], feet[1]), feet_rot,
                        R_imu, tuple(com_k.tolist()), feet_rows, R_rows)

    def _take_reference(self, o: int, fo_t: Vec3, Rz: np.ndarray, kin: KinematicState):
        """Foot `o` becomes the reference: it is loaded and flat, so its kinematic position
        `fo_t` is the best value of its anchor. Returns R_kin, the reference position and
        the kinematic COM from it."""
        self.ref, self.ref_pos = o, fo_t
        self.anchor[o] = fo_t
        self._anchor_settled[o] = True
        R_kin = Rz.dot(kin.foot_rot[o].T)
        ref_a = np.array(self.ref_pos)
        pelvis = ref_a - R_kin.dot(kin.foot_pos[o])
        return R_kin, ref_a, pelvis + R_kin.dot(kin.com)

    def _update_contact(self, fz: tuple[float, float], t: float) -> None:
        """Contact per foot from its normal force `fz` (N), with hysteresis."""
        p = self.p
        for k in (0, 1):
            if self.contact[k]:
                if fz[k] < p.contact_off_n:
                    self.contact[k] = False
            elif fz[k] > p.contact_on_n:
                self.contact[k] = True
                self.contact_since[k] = t

    def _anchor_other(self, o: int, fo_t: Vec3, stands: bool, t: float) -> Vec3:
        """The world position of the non-reference foot `o` (kinematics: `fo_t`), anchored
        where it stands: a standing foot's position is taken from kinematics at contact and
        re-taken once after `settle_s` (the sole is flat then), and held while it stands,
        so both support feet live in one frame with the reference foot and never drift
        against each other."""
        if not stands:
            self.anchor[o] = None
        elif self.anchor[o] is None:
            self.anchor[o], self._anchor_settled[o] = fo_t, False
            self._anchor_t[o] = t
        elif not self._anchor_settled[o] and t - self._anchor_t[o] >= self.p.settle_s:
            self.anchor[o], self._anchor_settled[o] = fo_t, True
        return self.anchor[o] if self.anchor[o] is not None else fo_t

    def _switch_reference(self, o: int, fz: tuple[float, float], t: float) -> bool:
        """Whether the reference switches to the other foot `o`: it is in contact, settled
        and carries `switch_margin` of the load more, or the reference foot lost contact
        (its kinematic position becomes its held world position: no jump of the anchor)."""
        p = self.p
        return bool((self.contact[o] and fz[o] > fz[self.ref] + p.switch_margin * (fz[o] + fz[self.ref])
                     and t - self.contact_since[o] >= p.settle_s)
                    or not self.contact[self.ref] and self.contact[o])

    def _measured_zmp(self, fts, feet, feet_rows, com_k) -> tuple[tuple[float, float], float, bool]:
        """(ZMP xy, its height, loaded) from both soles' CoPs (`feet_rows`: the soles'
        rotations as nested lists), force-weighted; the kinematic COM's xy when the soles
        carry less than `contact_on_n`."""
        p = self.p
        zx = zy = ztot = 0.0
        zz = 0.0
        for k in (0, 1):
            cx, cy_, f = sole_cop(fts[k], p.ft_height)
            cx -= p.ft_behind_sole_center      # relative to the sole centre
            if f > 0.0:
                R = feet_rows[k]
                wx = feet[k][0] + R[0][0] * cx + R[0][1] * cy_
                wy = feet[k][1] + R[1][0] * cx + R[1][1] * cy_
                zx += f * wx
                zy += f * wy
                zz += f * feet[k][2]
                ztot += f
        loaded = ztot > p.contact_on_n
        if loaded:
            return (zx / ztot, zy / ztot), zz / ztot, True
        return (float(com_k[0]), float(com_k[1])), 0.0, False

    def _kalman(self, comt: Vec3, u: tuple[float, float]) -> tuple[tuple[float, float], list[float]]:
        """One step of the LIP Kalman filter per axis (steady-state gain), measurement the
        eq. 20 COM `comt`, input the ZMP `u`: (filtered COM xy, COM velocity xy)."""
        if self.x is None:
            self.x = [[comt[0]] + [0.0] * (self.nx - 1), [comt[1]] + [0.0] * (self.nx - 1)]
        step = _kalman_step2 if self.nx == 2 else _kalman_step3
        A, B, K = self._A, self._B, self._K
        x = self.x
        x[0] = step(A, B, K, x[0], u[0], comt[0])
        x[1] = step(A, B, K, x[1], u[1], comt[1])
        return (x[0][0], x[1][0]), [x[0][1], x[1][1]]


# One axis of the LIP Kalman filter with a steady-state gain: predict x' = A x + B u,
# correct by K (z - x'_0). Unrolled for 2 and 3 states (the operation order of a
# left-to-right sum starting at 0.0, as Python's `sum` does: the same floats).
def _kalman_step2(A, B, K, xs, u, z) -> list[float]:
    x0, x1 = xs
    p0 = 0.0 + A[0][0] * x0 + A[0][1] * x1 + B[0] * u
    p1 = 0.0 + A[1][0] * x0 + A[1][1] * x1 + B[1] * u
    r = z - p0
    return [p0 + K[0] * r, p1 + K[1] * r]


def _kalman_step3(A, B, K, xs, u, z) -> list[float]:
    x0, x1, x2 = xs
    p0 = 0.0 + A[0][0] * x0 + A[0][1] * x1 + A[0][2] * x2 + B[0] * u
    p1 = 0.0 + A[1][0] * x0 + A[1][1] * x1 + A[1][2] * x2 + B[1] * u
    p2 = 0.0 + A[2][0] * x0 + A[2][1] * x1 + A[2][2] * x2 + B[2] * u
    r = z - p0
    return [p0 + K[0] * r, p1 + K[1] * r, p2 + K[2] * r]
