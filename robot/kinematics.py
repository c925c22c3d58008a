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
        self._e = np.empty(15)
        self._J = np.empty((15, 15), order="F")      # LAPACK's layout: gesv factors it in place
        # views of J and e the Newton step fills (no per-tick slicing or fancy indexing);
        # the pelvis's angular columns 3:6 are not unknowns (it stays upright)
        J, e = self._J, self._e
        self._J_rows = tuple((J[r:r + n, 0:3], J[r:r + n, 3:15]) for r, n in ((0, 3), (3, 6), (9, 6)))
        self._e_com = e[0:3]
        self._e_pos = (e[3:6], e[9:12])
        self._e_rot = (e[6:9], e[12:15])

    def measure(self, q: np.ndarray) -> KinematicState:
        m, d = self.model, self.data
        qq = self._q
        qq[7:] = q
        pin.forwardKinematics(m, d, qq)
        # only the two sole frames (not all of the model's), and the COM of the placements
        # just computed (the `q` overload repeats the forward pass)
        fl = pin.updateFramePlacement(m, d, self.fid[0])
        fr = pin.updateFramePlacement(m, d, self.fid[1])
        com = pin.centerOfMass(m, d, pin.POSITION, False)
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
        qb, qj = q[0:3], q[7:]          # pelvis position, joints (views)
        e, J = self._e, self._J
        for _ in range(iterations):
            # computeJointJacobians runs the forward pass: the COM and its Jacobian below
            # reuse it (their `q` overloads would repeat it; same results bit for bit)
            pin.computeJointJacobians(m, d, q)
            c = pin.centerOfMass(m, d, pin.POSITION, False)
            Jc = pin.jacobianCenterOfMass(m, d, False)
            self._fill_rows(0, Jc)
            np.subtract(com, c, out=self._e_com)
            for k in (0, 1):
                fid = self.fid[k]
                oMf = pin.updateFramePlacement(m, d, fid)     # the sole frames only
                self._fill_rows(1 + k, pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED))
                np.subtract(feet[k], oMf.translation, out=self._e_pos[k])
                # soles flat: the target rotation is the identity (its product is skipped)
                Rerr = oMf.rotation.T if foot_rot is None else foot_rot[k].dot(oMf.rotation.T)
                self._e_rot[k][:] = pin.log3(Rerr)
            # LAPACK gesv directly: numpy.linalg.solve's wrapper costs more than the solve here
            # (J and e are refilled every iteration: gesv may overwrite them, no copies)
            _, _, dq, info = lapack.dgesv(J, e, overwrite_a=1, overwrite_b=1)
            if info != 0:
                raise np.linalg.LinAlgError(f"IK Jacobian singular (dgesv info {info})")
            np.add(qb, dq[:3], out=qb)
            # np.clip's wrapper costs more than its two ufuncs (same result, in place)
            np.add(qj, dq[3:], out=qj)
            np.maximum(qj, self.q_lo, out=qj)
            np.minimum(qj, self.q_hi, out=qj)
        return q[7:].copy()

    def _fill_rows(self, block: int, Jfull: np.ndarray) -> None:
        """Rows of J for task `block` (0 COM, 1 left sole, 2 right sole) from a 6 x 18 or
        3 x 18 Jacobian: the pelvis's linear columns and the 12 joints'."""
        lin, joints = self._J_rows[block]
        lin[:] = Jfull[:, 0:3]
        joints[:] = Jfull[:, 6:18]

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
