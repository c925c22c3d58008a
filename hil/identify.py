"""System identification of the Cartesian COM input model (appendix, Fig. 11; eq. 8).

The standing robot (all joints position-servoed, the ankles with a stiff PD for this
experiment as on the paper's position-controlled robot) is driven by a sinusoidal
lateral COM input x_u through the IK; the measured COM (the estimator's eq. 20 COM, as a
real robot would measure it) is fitted per frequency with a sine (least squares), and
the complex responses are fitted with eq. 8's transfer function
    H(s) = X_d / X_u = (c s + k) / (s^2 + c s + k)      (k, c per unit mass)
by scipy's least_squares. Prints k/M, c/M and the fit quality.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from hil.control.estimator import StateEstimator
from robot.kinematics import LegKinematics
from hil.control.lip import omega
from robot.types import N_JOINTS, JointCommands, JointMode
from hil.controller_config import load_controller_params


@dataclass
class ComModelFit:
    k_per_m: float
    c_per_m: float
    freqs: list[float]
    gain: list[float]
    phase_deg: list[float]
    rms_residual: float        # RMS of |H_meas - H_model| over the frequencies

    def report(self) -> str:
        lines = ["f [Hz]   |H|     phase [deg]"]
        for f, g, ph in zip(self.freqs, self.gain, self.phase_deg):
            lines.append(f"{f:6.2f}  {g:6.3f}  {ph:8.1f}")
        lines.append(f"fit: k/M = {self.k_per_m:.1f} 1/s^2, c/M = {self.c_per_m:.2f} 1/s, "
                     f"natural frequency {math.sqrt(self.k_per_m) / (2 * math.pi):.2f} Hz, "
                     f"RMS residual {self.rms_residual:.3f}")
        return "\n".join(lines)

    def to_json(self) -> dict:
        return {"k_per_m": round(self.k_per_m, 3), "c_per_m": round(self.c_per_m, 4), "freqs_hz": self.freqs,
                "gain": [round(g, 4) for g in self.gain], "phase_deg": [round(p, 2) for p in self.phase_deg],
                "rms_residual": round(self.rms_residual, 4)}


def _response(freq: float, amplitude: float, p, kin: LegKinematics, periods: int = 5) -> complex:
    from sim_target.robot_sim import RobotSim
    sim = RobotSim(com_height=p.com_height, step_width=p.gait.step_width)
    dt = p.dt
    s = sim.sensors(0.0)
    ks = kin.measure(s.q)
    feet = [(float(ks.foot_pos[k][0]), float(ks.foot_pos[k][1]), 0.0) for k in (0, 1)]
    w = omega(p.com_height)
    est = StateEstimator(w, dt, p.estimator, (feet[0], feet[1]))
    est.reset((feet[0], feet[1]), 0)
    e0 = est.update(s, ks)
    kin.ik_reset(s.q, np.array(feet[0]) - ks.foot_pos[0])
    c0 = np.array(e0.com)
    feet_np = (np.array(feet[0]), np.array(feet[1]))
    cmd = JointCommands(np.full(N_JOINTS, int(JointMode.IMPEDANCE)), s.q.copy(), np.zeros(N_JOINTS),
                        np.full(N_JOINTS, p.servo.kp), np.full(N_JOINTS, p.servo.kd), np.zeros(N_JOINTS))
    T = 1.0 / freq
    settle = 1.0
    n = int(round((settle + periods * T) / dt))
    ts, us, ys = [], [], []
    t = 0.0
    for i in range(n):
        u = amplitude * math.sin(2 * math.pi * freq * t) if t >= settle else 0.0
        target = c0 + np.array((0.0, u, 0.0))
        cmd.q_des = kin.ik(target, feet_np)
        sim.set_commands(cmd)
        sim.advance(dt)
        t += dt
        s = sim.sensors(t)
        e = est.update(s, kin.measure(s.q))
        if t >= settle + 2 * T:          # skip the transient periods
            ts.append(t)
            us.append(u)
            ys.append(e.com[1] - c0[1])
    ts, us, ys = np.array(ts), np.array(us), np.array(ys)
    A = np.column_stack([np.sin(2 * math.pi * freq * ts), np.cos(2 * math.pi * freq * ts), np.ones_like(ts)])
    cu = np.linalg.lstsq(A, us, rcond=None)[0]
    cy = np.linalg.lstsq(A, ys, rcond=None)[0]
    return complex(cy[0], cy[1]) / complex(cu[0], cu[1])


def identify_com_model(amplitude: float = 0.01, freqs: list[float] | None = None, config: str | None = None) -> ComModelFit:
    if not (math.isfinite(amplitude) and 0.001 <= amplitude <= 0.05):
        raise ValueError(f"--amplitude must be in [0.001, 0.05] m, got {amplitude}")
    freqs = freqs or [0.3, 0.5, 0.8, 1.0, 1.3, 1.7, 2.2, 3.0]
    for f in freqs:
        if not (math.isfinite(f) and 0.05 <= f <= 10.0):
            raise ValueError(f"--freqs: each frequency must be in [0.05, 10] Hz, got {f}")
    p = load_controller_params(config)
    kin = LegKinematics(p.robot_model)
    H = np.array([_response(f, amplitude, p, kin) for f in freqs])
    s = 2j * math.pi * np.array(freqs)

    def resid(x):
        k, c = x
        m = (c * s + k) / (s * s + c * s + k)
        d = m - H
        return np.concatenate([d.real, d.imag])

    sol = least_squares(resid, x0=[40.0, 2.0], bounds=([0.1, 0.01], [1e4, 1e3]))
    k, c = sol.x
    r = resid(sol.x)
    rms = float(np.sqrt(np.mean(r[:len(freqs)] ** 2 + r[len(freqs):] ** 2)))
    return ComModelFit(float(k), float(c), list(freqs), [float(abs(h)) for h in H],
                       [float(np.degrees(np.angle(h))) for h in H], rms)
