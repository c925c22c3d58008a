"""The MuJoCo robot: physics, emulated motor drivers, true sensor samples, pushes,
terrain, payload and ground truth (true COM, CP, contacts, fallen flag).

The plant interface used by direct mode and by the CAN emulator:
  set_commands(JointCommands), advance(duration_s), sensors(t) -> SensorData (true values),
  time, push(force, duration), ground_truth().
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from robot import MODEL_PATH
from robot.kinematics import LegKinematics
from robot.types import JOINT_NAMES, ImuData, JointCommands, JointMode, SensorData, Wrench

from .motor_driver import MotorDriverBank
from .terrain import Block, blocks_mjcf, floor_at

SOLE_GEOMS = ("l_sole_geom", "r_sole_geom")
PAYLOAD_MAX_KG = 40.0
HOLD_KP, HOLD_KD = 5000.0, 40.0   # the servos holding the initial pose until the first command
START_CLEARANCE_M = 0.0005        # the soles start this far above the floor (no initial penetration)
FALLEN_PELVIS_FRACTION = 0.6      # fallen: the pelvis below this fraction of its standing height


@dataclass
class GroundTruth:
    t: float
    com: np.ndarray        # (3,)
    com_vel: np.ndarray    # (3,)
    cp: np.ndarray         # (2,)
    contact: tuple[bool, bool]
    bad_contact: str | None   # name of a non-sole geom touching the ground
    pelvis_z: float
    fallen: bool


class RobotSim:
    def __init__(self, model_path: str = MODEL_PATH, payload_kg: float = 0.0, blocks: list[Block] | None = None,
                 com_height: float = 0.90, step_width: float = 0.2, damping_kd: float = 5.0,
                 floor_z: float = 0.0):
        if not (0.0 <= payload_kg <= PAYLOAD_MAX_KG):
            raise ValueError(f"payload_kg must be in [0, {PAYLOAD_MAX_KG:g}] kg, got {payload_kg}")
        xml = open(model_path).read()
        if floor_z:                     # a lower floor (a step-down: sim_target.terrain)
            xml = floor_at(xml, floor_z)
        if blocks:
            xml = xml.replace("<!-- terrain -->", "")
            i = xml.index("</worldbody>")
            xml = xml[:i] + blocks_mjcf(blocks) + "\n" + xml[i:]
        self.model_path = model_path
        self.m = mujoco.MjModel.from_xml_string(xml)
        self.d = mujoco.MjData(self.m)
        m = self.m
        if payload_kg > 0:
            b = m.body("payload").id
            m.body_mass[b] = payload_kg
            m.body_inertia[b] = np.full(3, payload_kg * 0.01)
        self.payload_kg = payload_kg
        self.jnt_qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in JOINT_NAMES])
        self.jnt_vadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in JOINT_NAMES])
        self.act = np.array([m.actuator(n).id for n in JOINT_NAMES])
        limit = m.actuator_ctrlrange[self.act, 1].copy()
        self.drivers = MotorDriverBank(limit, damping_kd)
        self.dt_phys = float(m.opt.timestep)
        self.torso = m.body("torso").id
        self.pelvis = m.body("pelvis").id
        self.sole_geoms = {m.geom(n).id for n in SOLE_GEOMS}
        self.ground_geoms = {i for i in range(m.ngeom) if m.geom_bodyid[i] == 0}
        s = {n: m.sensor(n) for n in ("l_ft_force", "l_ft_torque", "r_ft_force", "r_ft_torque",
                                        "imu_quat", "imu_gyro", "imu_accel")}
        self._sadr = {n: int(v.adr[0]) for n, v in s.items()}
        self._push_force = np.zeros(3)
        self._push_until = -1.0
        self.time = 0.0
        self.com_height = com_height
        self.w = math.sqrt(9.81 / com_height)
        self._bad_contact: str | None = None
        self._min_pelvis = math.inf
        self._init_pose(com_height, step_width)

    def _init_pose(self, com_height: float, step_width: float) -> None:
        """Stand: soles flat on the floor at y = +-width/2, COM above the sole centres."""
        kin = LegKinematics(self.model_path)
        q0 = np.zeros(12)
        q0[[3, 9]] = 0.6
        q0[[2, 8]] = -0.3
        q0[[4, 10]] = -0.3
        kin.ik_reset(q0, np.array([0.0, 0.0, com_height]))
        # account for the payload in the COM target: IK model has no payload
        feet = (np.array([0.0, step_width / 2, 0.0]), np.array([0.0, -step_width / 2, 0.0]))
        q = kin.ik(np.array([0.0, 0.0, com_height]), feet, iterations=30)
        d, m = self.d, self.m
        d.qpos[:] = 0
        d.qpos[0:3] = kin.q_ik[0:3]
        d.qpos[3] = 1.0
        d.qpos[self.jnt_qadr] = q
        d.qpos[2] += START_CLEARANCE_M
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        self.nominal_pelvis_z = float(d.qpos[2])
        self.q_init = q.copy()
        # hold the pose with the servos until the controller's first command
        cmd = JointCommands.safe()
        cmd.mode[:] = int(JointMode.IMPEDANCE)
        cmd.q_des[:] = q
        cmd.kp[:] = HOLD_KP
        cmd.kd[:] = HOLD_KD
        self.drivers.set(cmd)

    # -- plant interface ---------------------------------------------------------------
    def set_commands(self, cmd: JointCommands) -> None:
        self.drivers.set(cmd)

    def push(self, force: np.ndarray, duration: float) -> None:
        """A horizontal force on the upper body's COM for `duration` seconds from now."""
        self._push_force = np.asarray(force, dtype=float)
        self._push_until = self.time + duration

    def advance(self, duration: float) -> None:
        m, d = self.m, self.d
        n = max(1, int(round(duration / self.dt_phys)))
        qa, va, act = self.jnt_qadr, self.jnt_vadr, self.act
        for _ in range(n):
            if self.time < self._push_until - 1e-9:
                d.xfrc_applied[self.torso, 0:3] = self._push_force
            else:
                d.xfrc_applied[self.torso, 0:3] = 0.0
            d.ctrl[act] = self.drivers.torque(d.qpos[qa], d.qvel[va])
            mujoco.mj_step(m, d)
            self.time += self.dt_phys
        self._check_contacts()

    def _check_contacts(self) -> None:
        d = self.d
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in self.ground_geoms and g2 not in self.sole_geoms and g2 not in self.ground_geoms:
                self._bad_contact = self._bad_contact or self.m.geom(g2).name
            elif g2 in self.ground_geoms and g1 not in self.sole_geoms and g1 not in self.ground_geoms:
                self._bad_contact = self._bad_contact or self.m.geom(g1).name
        self._min_pelvis = min(self._min_pelvis, float(d.qpos[2]))

    def sensors(self, t: float | None = None) -> SensorData:
        d, a = self.d, self._sadr
        sd = d.sensordata
        q = d.qpos[self.jnt_qadr].copy()
        qd = d.qvel[self.jnt_vadr].copy()
        tau = d.actuator_force[self.act].copy()
        # MuJoCo reports the force/torque on the sole body from its parent; the sensor
        # convention of the project is the ground wrench through the sole (loaded: Fz > 0)
        fl = Wrench(-sd[a["l_ft_force"]:a["l_ft_force"] + 3].copy(), -sd[a["l_ft_torque"]:a["l_ft_torque"] + 3].copy())
        fr = Wrench(-sd[a["r_ft_force"]:a["r_ft_force"] + 3].copy(), -sd[a["r_ft_torque"]:a["r_ft_torque"] + 3].copy())
        imu = ImuData(sd[a["imu_quat"]:a["imu_quat"] + 4].copy(), sd[a["imu_gyro"]:a["imu_gyro"] + 3].copy(),
                      sd[a["imu_accel"]:a["imu_accel"] + 3].copy())
        return SensorData(self.time if t is None else t, q, qd, tau, fl, fr, imu)

    def ft_normal_n(self) -> tuple[float, float]:
        """The two F/T sensors' normal force now (N, loaded > 0; as ``sensors`` reports it,
        without the sensor model): what a landing loads the sensor and the leg with."""
        sd, a = self.d.sensordata, self._sadr
        return -float(sd[a["l_ft_force"] + 2]), -float(sd[a["r_ft_force"] + 2])

    def ground_truth(self) -> GroundTruth:
        m, d = self.m, self.d
        mujoco.mj_subtreeVel(m, d)
        com = d.subtree_com[self.pelvis].copy()
        v = d.subtree_linvel[self.pelvis].copy()
        cp = com[:2] + v[:2] / self.w
        contact = [False, False]
        for i in range(d.ncon):
            c = d.contact[i]
            for k, n in enumerate(SOLE_GEOMS):
                gid = m.geom(n).id
                if gid in (c.geom1, c.geom2):
                    contact[k] = True
        pz = float(d.qpos[2])
        fallen = self._bad_contact is not None or self._min_pelvis < FALLEN_PELVIS_FRACTION * self.nominal_pelvis_z
        return GroundTruth(self.time, com, v, cp, (contact[0], contact[1]), self._bad_contact, pz, fallen)
