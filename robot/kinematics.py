"""Leg kinematics from the robot description (pinocchio reads the MJCF).

- `measure(q)`: forward kinematics of the measured joints with the pelvis at the origin
  and upright: kinematic COM and both sole frames in the pelvis frame (eq. 20 input).
- `ik(...)`: inverse kinematics from the COM input x_u and the two foot poses to the
  12 joint angles. Unknowns: pelvis position (3) + 12 joints; the pelvis stays upright.
  Tasks: COM position (3) + two sole poses (6 + 6) = 15 equations, 15 unknowns:
  a square Newton step J dq = e, warm-started from the previous tick (one iteration per
  tick tracks a smooth reference; more iterations at start-up).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from robot.types import N_JOINTS

SOLE_FRAMES = ("l_sole_center", "r_sole_center")


@dataclass
class KinematicState:
    com: np.ndarray            # (3,) COM in the pelvis frame
    foot_pos: tuple[np.ndarray, np.ndarray]   # sole centres in the pelvis frame
    foot_rot: tuple[np.ndarray, np.ndarray]   # sole rotations (sole -> pelvis)


class LegKinematics:
    def __init__(self, mjcf_path: str):
        self.model = pin.buildModelFromMJCF(mjcf_path)
        if self.model.nq != 7 + N_JOINTS:
            raise ValueError(f"robot model {mjcf_path}: expected a floating base and {N_JOINTS} joints, "
                             f"got nq={self.model.nq}")
        self.data = self.model.createData()
        self.ik_data = self.model.createData()
        self.fid = tuple(self.model.getFrameId(n) for n in SOLE_FRAMES)
        self.mass = float(sum(i.mass for i in self.model.inertias))
        self.q_lo = self.model.lowerPositionLimit[7:].copy()
        self.q_hi = self.model.upperPositionLimit[7:].copy()
        self._q = pin.neutral(self.model)
        self.q_ik = pin.neutral(self.model)
        self._cols = np.r_[0:3, 6:18]
        self._e = np.empty(15)
        self._J = np.empty((15, 15))
        self._eye = np.eye(3)

    def measure(self, q: np.ndarray) -> KinematicState:
        m, d = self.model, self.data
        qq = self._q
        qq[7:] = q
        pin.forwardKinematics(m, d, qq)
        pin.updateFramePlacements(m, d)
        com = pin.centerOfMass(m, d, qq, False)
        fl, fr = d.oMf[self.fid[0]], d.oMf[self.fid[1]]
        return KinematicState(com.copy(), (fl.translation.copy(), fr.translation.copy()),
                              (fl.rotation.copy(), fr.rotation.copy()))

    # -- inverse kinematics -----------------------------------------------------------
    def ik_reset(self, q: np.ndarray, pelvis_pos: np.ndarray) -> None:
        self.q_ik = pin.neutral(self.model)
        self.q_ik[:3] = pelvis_pos
        self.q_ik[7:] = q

    def ik(self, com: np.ndarray, feet: tuple[np.ndarray, np.ndarray], iterations: int = 1,
           foot_rot: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Newton steps towards COM and sole-centre targets (world frame, soles flat
        unless `foot_rot` is given); returns the 12 joint angles."""
        m, d = self.model, self.ik_data
        q = self.q_ik
        e = self._e
        J = self._J
        eye = self._eye
        for _ in range(iterations):
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            c = pin.centerOfMass(m, d, q, False)
            Jc = pin.jacobianCenterOfMass(m, d, q, False)
            J[0:3] = Jc[:, self._cols]
            e[0:3] = com - c
            for k in (0, 1):
                oMf = d.oMf[self.fid[k]]
                Jf = pin.getFrameJacobian(m, d, self.fid[k], pin.LOCAL_WORLD_ALIGNED)
                J[3 + 6 * k:9 + 6 * k] = Jf[:, self._cols]
                e[3 + 6 * k:6 + 6 * k] = feet[k] - oMf.translation
                Rd = eye if foot_rot is None else foot_rot[k]
                e[6 + 6 * k:9 + 6 * k] = pin.log3(Rd @ oMf.rotation.T)
            # LAPACK gesv directly: numpy.linalg.solve's wrapper costs ~4x the solve here
            _, _, dq, info = lapack.dgesv(J, e)
            if info != 0:
                raise np.linalg.LinAlgError(f"IK Jacobian singular (dgesv info {info})")
            q[:3] += dq[:3]
            q[7:] = np.clip(q[7:] + dq[3:], self.q_lo, self.q_hi)
        return q[7:].copy()

    def ik_error(self, com: np.ndarray, feet: tuple[np.ndarray, np.ndarray]) -> float:
        """Largest position error of the current IK solution (m)."""
        m, d = self.model, self.ik_data
        q = self.q_ik
        pin.forwardKinematics(m, d, q)
        pin.updateFramePlacements(m, d)
        c = pin.centerOfMass(m, d, q, False)
        errs = [np.abs(com - c).max()]
        for k in (0, 1):
            errs.append(np.abs(feet[k] - d.oMf[self.fid[k]].translation).max())
        return float(max(errs))
