"""The sensor model of the simulated robot (seeded): the one noise model of direct mode
and of the fake robot on CAN.

Applied to the plant's true sample: joint encoders quantised at
``encoder_resolution_rad`` (or, with 0, exact plus Gaussian noise ``q_rad``: over CAN
the codec quantises), Gaussian noise on joint velocities and torques, on both F/T
wrenches and on the IMU (a small random rotation of the orientation, gyro,
accelerometer), and a constant bias per F/T sensor (removed by a tare). ``scale``
multiplies every figure (``--noise-scale``); scale 0 = ideal sensors, nothing drawn.

The random stream, the same in both transports: per sample one draw of standard
normals from ``numpy.random.default_rng(seed)``, one per channel and axis whatever the
figures are (a figure 0 still draws, so changing one figure does not shift the
others), in the order of ``LAYOUT`` for the encoder model: with quantised encoders
qd, tau (one per joint each), IMU orientation, gyro, accel, F/T left force, torque,
right force, torque (3 each); with exact encoders q first, then qd, tau, the F/T
wrenches, the IMU. (The two orders are those of direct mode's and the CAN emulator's
models before they were one, so that their runs stayed the same bit for bit.) The
F/T biases come from ``default_rng([seed, 2])``, one sensor after the other.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from robot.types import N_JOINTS, ImuData, SensorData, Wrench

FT_BIAS_STREAM = 2          # default_rng([seed, FT_BIAS_STREAM]): the F/T biases
FAULT_STREAM = 1            # default_rng([seed, FAULT_STREAM]): the fake robot's frame drops
_IMU = (("quat", 3), ("gyro", 3), ("accel", 3))
_FT = (("ft", 12),)
_JOINTS = (("qd", N_JOINTS), ("tau", N_JOINTS))
# channel order of one draw, by encoder model (True: quantised); module docstring
LAYOUT = {True: _JOINTS + _IMU + _FT, False: (("q", N_JOINTS),) + _JOINTS + _FT + _IMU}


@dataclass(frozen=True)
class NoiseParams:
    """Standard deviations at scale 1 (0 = that channel exact). The defaults are the
    simulated robot's sensors (direct mode's ``--noise-scale 1``)."""

    encoder_resolution_rad: float = 2 * np.pi / 2 ** 17   # quantisation; 0 = exact + q_rad
    q_rad: float = 0.0            # only without quantisation (encoder_resolution_rad = 0)
    qd_rad_s: float = 0.01
    tau_nm: float = 0.5
    force_n: float = 2.0
    torque_nm: float = 0.2
    force_bias_n: float = 0.0     # constant per F/T sensor (a tare removes it)
    torque_bias_nm: float = 0.0
    quat_rad: float = 0.002       # small-angle orientation noise
    gyro_rad_s: float = 0.005
    accel_m_s2: float = 0.05

    def __post_init__(self) -> None:
        # a NaN or negative standard deviation makes every sample NaN (or numpy raises
        # at the first one): refuse it where the figures are made
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"NoiseParams.{f.name} must be a finite number >= 0, got {v!r}")
        if self.q_rad > 0 and self.encoder_resolution_rad > 0:
            raise ValueError(f"NoiseParams.q_rad = {self.q_rad!r} needs encoder_resolution_rad = 0 "
                             "(an encoder is either quantised or exact with Gaussian noise)")


# every channel exact, no quantisation: the fake robot's sensors unless configured
EXACT = NoiseParams(**{f.name: 0.0 for f in dataclasses.fields(NoiseParams)})


@dataclass(frozen=True)
class SensorNoise:
    """A whole sensor model: which figures, times what, from which seed."""

    params: NoiseParams = EXACT
    scale: float = 1.0
    seed: int = 0

    def model(self) -> "SensorModel":
        return SensorModel(self.params, self.scale, self.seed)


@dataclass(frozen=True)
class Noise:
    """One sample's noise, scaled (figure x scale x a standard normal)."""

    q: np.ndarray | None     # (N_JOINTS,); None: the encoders quantise instead
    qd: np.ndarray
    tau: np.ndarray
    ft: np.ndarray           # (12,): left force, torque, right force, torque
    dtheta: np.ndarray       # (3,) small rotation of the orientation, rad
    gyro: np.ndarray
    accel: np.ndarray


class SensorModel:
    def __init__(self, params: NoiseParams, scale: float, seed: int):
        if isinstance(scale, bool) or not (scale >= 0 and np.isfinite(scale)):
            raise ValueError(f"noise scale must be a finite number >= 0, got {scale}")
        self.p, self.scale = params, float(scale)
        self.rng = np.random.default_rng(seed)
        self._bias_rng = np.random.default_rng([seed, FT_BIAS_STREAM])
        self.quantise = params.encoder_resolution_rad > 0
        k, p = self.scale, params
        sigma = {"q": [p.q_rad], "qd": [p.qd_rad_s], "tau": [p.tau_nm],
                 "ft": [p.force_n] * 3 + [p.torque_nm] * 3 + [p.force_n] * 3 + [p.torque_nm] * 3,
                 "quat": [p.quat_rad], "gyro": [p.gyro_rad_s], "accel": [p.accel_m_s2]}
        self._slices: dict[str, slice] = {}
        parts, o = [], 0
        for name, n in LAYOUT[self.quantise]:
            sig = sigma[name]
            parts.append(np.array([x * k for x in sig]) if len(sig) == n else np.full(n, sig[0] * k))
            self._slices[name] = slice(o, o + n)
            o += n
        self._sigma = np.concatenate(parts)
        self._ft_bias_sigma = np.array([p.force_bias_n * k] * 3 + [p.torque_bias_nm * k] * 3)
        self._ft_bias_lr: tuple[np.ndarray, np.ndarray] | None = None

    # ------------------------------------------------------------ pieces
    def draw(self) -> Noise | None:
        """The next sample's noise (None at scale 0: ideal sensors)."""
        if self.scale == 0.0:
            return None
        x = self.rng.standard_normal(len(self._sigma)) * self._sigma
        sl = self._slices
        return Noise(None if self.quantise else x[sl["q"]], x[sl["qd"]], x[sl["tau"]],
                     x[sl["ft"]], x[sl["quat"]], x[sl["gyro"]], x[sl["accel"]])

    def ft_bias(self) -> np.ndarray:
        """The constant (6,) bias of the next F/T sensor (force, torque)."""
        return self._bias_rng.normal(0.0, 1.0, 6) * self._ft_bias_sigma

    def joints(self, s: SensorData, n: Noise | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, qd, tau) as measured."""
        if n is None:
            return np.asarray(s.q, float), np.asarray(s.qd, float), np.asarray(s.tau, float)
        if n.q is None:
            res = self.p.encoder_resolution_rad
            q = np.round(s.q / res) * res
        else:
            q = s.q + n.q
        return q, s.qd + n.qd, s.tau + n.tau

    @staticmethod
    def imu(imu: ImuData, n: Noise | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(quat_wxyz, gyro, accel) as measured."""
        quat = np.asarray(imu.quat_wxyz, dtype=float)
        if n is None:
            return quat, np.asarray(imu.gyro, float), np.asarray(imu.accel, float)
        q = quat_mul(quat, np.array([1.0, *(0.5 * n.dtheta)]))
        q /= np.linalg.norm(q)
        return q, np.asarray(imu.gyro) + n.gyro, np.asarray(imu.accel) + n.accel

    # ------------------------------------------------------------ direct mode
    def apply(self, s: SensorData) -> SensorData:
        """The measured sample of the true sample ``s`` (direct mode)."""
        n = self.draw()
        if n is None:
            return s
        q, qd, tau = self.joints(s, n)
        wl, wr = self._wrench(s.ft_left, n.ft[0:6], 0), self._wrench(s.ft_right, n.ft[6:12], 1)
        return SensorData(s.t, q, qd, tau, wl, wr, ImuData(*self.imu(s.imu, n)), s.fresh)

    def _wrench(self, w: Wrench, noise: np.ndarray, k: int) -> Wrench:
        if self.p.force_bias_n == 0.0 and self.p.torque_bias_nm == 0.0:
            return Wrench(w.force + noise[:3], w.torque + noise[3:])
        if self._ft_bias_lr is None:
            self._ft_bias_lr = (self.ft_bias(), self.ft_bias())
        raw = np.concatenate((w.force, w.torque)) + self._ft_bias_lr[k] + noise
        return Wrench(raw[:3], raw[3:])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product of two (w, x, y, z) quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
