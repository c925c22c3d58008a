"""The bus checks of ``hil doctor``: sample every configured device for a short
window with only safe commands, then judge the devices and the sensors.

``sample`` opens the buses as ``hil controller`` does (``RobotBus`` over the bus
config with the process config's feedback deadline) and runs ``ticks`` ticks of
SYNC -> drain -> ``JointCommands.safe()`` (damping, zero torque; the controller's
INIT "stop cycles"): no driver is ever enabled. In lock-step the fake robot steps
once per SYNC, so the window is not paced; in real time it is paced at the loop's
rate. What it records per device (``DeviceSample``) and the mean of the last half of
the sensor values (``SensorMeans``) are plain data, judged by ``check_devices`` and
``check_sensors`` (testable on synthetic samples).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from drivers import protocol as p
from hil.doctor_checks import Check, fail, ok
from robot.types import JOINT_NAMES, JointCommands, JointMode

G = 9.81
ACCEL_TOL = 0.5            # m/s^2: |accel| of a still IMU within this of g
WARMUP_TICKS = 10          # the sensors' latency: the first replies may come a few ticks late
# Sum of the soles' Fz: 0 (on a gantry, feet free) .. weight (standing); 1.5 x weight
# leaves room for a robot pressed down while it is held, and any more is a sensor
# fault or a wrong scale. A foot reading below -FZ_TARE_TOL_FRAC x weight is pulled
# upwards: an untared sensor (its offset) or a wrong sign.
FZ_MAX_WEIGHTS = 1.5
FZ_TARE_TOL_FRAC = 0.03
# A standing (or gantry-hung) pose: the knees bent forward at most this far, the
# yaw/roll joints near zero, and both legs alike (the controller's INIT starts from
# such a pose; a leg folded up or twisted means a sign or an offset is wrong).
KNEE_MAX_RAD = 1.6
SIDE_MAX_RAD = 0.35        # |hip_yaw|, |hip_roll|, |ankle_roll|
SYMMETRY_MAX_RAD = 0.35    # |left - right| of hip pitch, knee, ankle pitch
STATE_FIX = "check the device's power and wiring, its node id (drivers/PROTOCOL.md), and the bus (candump)"


@dataclass
class DeviceSample:
    label: str
    bus: str
    fresh_ticks: int = 0
    ever_fresh: bool = False
    max_age: int = 0               # after the warm-up
    fault: str = ""                # latched driver fault ("" = none)
    mode: int | None = None        # motors: reported mode (None = not a motor / never heard)
    saturated: bool = False
    conflict: bool = False


@dataclass
class SensorMeans:
    q: np.ndarray
    ft_fz: tuple[float, float]              # left, right
    ft_force_max: float                     # largest |force| component of both
    accel: np.ndarray
    quat: np.ndarray
    samples: int = 0


@dataclass
class Samples:
    ticks: int
    devices: list[DeviceSample] = field(default_factory=list)
    sensors: SensorMeans | None = None


def sample(loaded, ticks: int = 100, robot_bus=None) -> Samples:
    """``ticks`` safe ticks on the buses of ``loaded`` (``LoadedConfig``); a
    ``robot_bus`` may be given (tests), else one is opened and closed here.
    ``can.CanError`` / ``OSError`` if the buses cannot be opened."""
    from drivers.robot_bus import RobotBus
    from hil.process_config import effective_rx_deadline_ms
    cfg = loaded.process
    if robot_bus is None:
        buses = loaded.buses
        host = dataclasses.replace(
            buses.host, rx_deadline_ms=effective_rx_deadline_ms(cfg, buses.host.rx_deadline_ms))
        robot_bus = RobotBus(dataclasses.replace(buses, host=host))
        owned = True
    else:
        owned = False
    try:
        return _run(robot_bus, ticks, cfg.loop.rate_hz, cfg.loop.clock == "realtime")
    finally:
        if owned:
            robot_bus.close()


def _run(bus, ticks: int, rate_hz: float, paced: bool) -> Samples:
    period = 1.0 / rate_hz
    safe = JointCommands.safe()
    res = Samples(ticks, [DeviceSample(d.label, d.spec.bus) for d in bus.devices])
    keep = []
    t0 = time.monotonic()
    for k in range(ticks):
        if paced:
            delay = t0 + k * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        s = bus.read(k * period)
        bus.write(safe)             # damping, zero torque: never an enable
        for d, rec in zip(bus.devices, res.devices):
            if d.age_ticks == 0 and d.ever_fresh:
                rec.fresh_ticks += 1
            if k >= WARMUP_TICKS:
                rec.max_age = max(rec.max_age, d.age_ticks if d.ever_fresh else k + 1)
        if k >= ticks // 2:
            keep.append(s)
    for d, rec in zip(bus.devices, res.devices):
        rec.ever_fresh = d.ever_fresh
        rec.saturated = d.saturated
        rec.conflict = d.conflict_latched
        if hasattr(d, "reported_mode"):
            rec.mode = int(d.reported_mode) if d.ever_fresh else None
            if d.latched:
                rec.fault = ("TIMEOUT" if d.fb_status & p.FbStatus.TIMEOUT else
                             d.fault.name if d.fault != p.Fault.NONE else "DRIVER_FAULT")
    if keep:
        res.sensors = SensorMeans(
            q=np.mean([s.q for s in keep], axis=0),
            ft_fz=(float(np.mean([s.ft_left.force[2] for s in keep])),
                   float(np.mean([s.ft_right.force[2] for s in keep]))),
            ft_force_max=float(max(np.abs(np.r_[s.ft_left.force, s.ft_right.force]).max()
                                   for s in keep)),
            accel=np.mean([s.imu.accel for s in keep], axis=0),
            quat=np.mean([s.imu.quat_wxyz for s in keep], axis=0), samples=len(keep))
    return res


def check_devices(samples: Samples, stale_ticks: int) -> Check:
    """Every device answered, stayed fresh (no gap longer than the safety's
    ``stale_ticks``), reports no fault, and a motor is in DAMPING or OFF."""
    bad = []
    for d in samples.devices:
        if not d.ever_fresh:
            bad.append(f"{d.label} (bus {d.bus}): no reply in {samples.ticks} SYNCs")
        elif d.max_age > stale_ticks:
            bad.append(f"{d.label} (bus {d.bus}): stale for {d.max_age} ticks (limit {stale_ticks}), "
                       f"fresh in {d.fresh_ticks}/{samples.ticks}")
        elif d.fault and d.fault != "TIMEOUT":
            bad.append(f"{d.label}: fault {d.fault} latched")
        elif d.conflict:
            bad.append(f"{d.label}: bus conflict (a second sender on its ids)")
        elif d.mode is not None and d.mode not in (int(JointMode.DAMPING), int(JointMode.OFF)):
            bad.append(f"{d.label}: mode {JointMode(d.mode).name} with nothing enabling it")
    if bad:
        return fail("devices", "; ".join(bad), STATE_FIX + "; a latched fault: hil device clear NAME")
    notes = [d.label for d in samples.devices if d.fault == "TIMEOUT"]
    extra = (f"; watchdog TIMEOUT latched on {', '.join(notes)} (hil controller clears it in INIT)"
             if notes else "")
    return ok("devices", f"{len(samples.devices)} devices fresh over {samples.ticks} SYNCs, "
              f"no fault, motors damping/off{extra}")


def tilt_of(quat_wxyz) -> float:
    """Angle of the pelvis z axis from the vertical."""
    q = np.asarray(quat_wxyz, dtype=float)
    n = float(np.linalg.norm(q))
    if not math.isfinite(n) or n < 0.5:       # no orientation at all: not upright
        return math.inf
    w, x, y, z = q / n
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def check_ft(m: SensorMeans, mass_kg: float, saturated: list[str]) -> Check:
    weight = mass_kg * G
    tol = FZ_TARE_TOL_FRAC * weight
    fzl, fzr = m.ft_fz
    total = fzl + fzr
    if saturated:
        return fail("force/torque", f"saturated: {', '.join(saturated)}",
                    "unload the sensor; check its range and wiring")
    low = [f"{side} Fz {fz:.1f} N" for side, fz in (("left", fzl), ("right", fzr)) if fz < -tol]
    if low:
        return fail("force/torque", f"{'; '.join(low)} below -{tol:.0f} N (pulled up: not tared "
                    "or a wrong sign)", "tare with the feet unloaded: hil device tare ft_left|ft_right")
    if total > FZ_MAX_WEIGHTS * weight:
        return fail("force/torque", f"sum Fz {total:.0f} N above {FZ_MAX_WEIGHTS:g} x weight "
                    f"({FZ_MAX_WEIGHTS * weight:.0f} N)", "check the sensors' scale and tare")
    return ok("force/torque", f"Fz left {fzl:.1f} N, right {fzr:.1f} N (sum within "
              f"[-{tol:.0f}, {FZ_MAX_WEIGHTS * weight:.0f}] N, weight {weight:.0f} N)")


def check_imu(m: SensorMeans, max_tilt_rad: float, saturated: bool) -> Check:
    a = float(np.linalg.norm(m.accel))
    tilt = tilt_of(m.quat)
    if saturated:
        return fail("imu", "saturated", "check the IMU's mounting and range")
    if not abs(a - G) <= ACCEL_TOL:           # also NaN
        return fail("imu", f"|accel| {a:.2f} m/s^2, expected {G} +- {ACCEL_TOL} (tilt {tilt:.3f} rad)",
                    "hold the robot still; check the IMU's accelerometer scale (m/s^2, not g)")
    if tilt > max_tilt_rad:
        return fail("imu", f"tilt {tilt:.2f} rad above safety.max_tilt_rad = {max_tilt_rad:g}",
                    "stand the robot upright (gantry); check the IMU's mounting frame")
    return ok("imu", f"|accel| {a:.2f} m/s^2, tilt {tilt:.3f} rad")


def check_joints(q, q_lo, q_hi, margin: float, silent: frozenset = frozenset()) -> Check:
    """Within the model's range (the safety's margin) and near a standing pose; the
    joints in ``silent`` (no reply: the devices check names them) are left out."""
    q = np.asarray(q, dtype=float)
    heard = [n not in silent for n in JOINT_NAMES]
    out = [f"{JOINT_NAMES[i]} {q[i]:.3f} outside [{q_lo[i]:.2f}, {q_hi[i]:.2f}]"
           for i in range(len(q)) if heard[i] and not q_lo[i] - margin <= q[i] <= q_hi[i] + margin]
    ix = {n: i for i, n in enumerate(JOINT_NAMES)}
    for side in ("l", "r"):
        k = ix[f"{side}_knee"]
        if heard[k] and not -margin <= q[k] <= KNEE_MAX_RAD:
            out.append(f"{side}_knee {q[k]:.2f} not in [0, {KNEE_MAX_RAD}] (standing)")
        for j in ("hip_yaw", "hip_roll", "ankle_roll"):
            i = ix[f"{side}_{j}"]
            if heard[i] and abs(q[i]) > SIDE_MAX_RAD:
                out.append(f"{side}_{j} {q[i]:.2f} beyond +-{SIDE_MAX_RAD}")
    for j in ("hip_pitch", "knee", "ankle_pitch"):
        il, ir = ix[f"l_{j}"], ix[f"r_{j}"]
        if heard[il] and heard[ir] and abs(q[il] - q[ir]) > SYMMETRY_MAX_RAD:
            out.append(f"{j} left - right {q[il] - q[ir]:.2f} beyond +-{SYMMETRY_MAX_RAD}")
    if out:
        return fail("joints", "; ".join(out), "put the robot in its standing pose on the gantry; "
                    "a joint far off: check its sign and zero offset in the configuration (the protocol has no zero frame)")
    skipped = f" (not checked: {', '.join(sorted(silent & set(JOINT_NAMES)))}: no reply)" \
        if silent & set(JOINT_NAMES) else ""
    return ok("joints", "within the model's ranges, standing pose" + skipped)


def check_sensors(samples: Samples, kin, safety) -> list[Check]:
    """``kin``: ``robot.kinematics.LegKinematics`` (mass, joint ranges);
    ``safety``: ``hil.safety.SafetySpec``."""
    m = samples.sensors
    if m is None:
        return [fail("sensors", "no samples", STATE_FIX)]
    sat = {d.label for d in samples.devices if d.saturated}
    silent = frozenset(d.label for d in samples.devices if not d.ever_fresh)
    out = []
    if silent & {"ft_left", "ft_right"}:
        out.append(ok("force/torque", "not checked: no reply (the devices check names it)"))
    else:
        out.append(check_ft(m, kin.mass, sorted(s for s in sat if s.startswith("ft_"))))
    if "imu" in silent:
        out.append(ok("imu", "not checked: no reply (the devices check names it)"))
    else:
        out.append(check_imu(m, safety.max_tilt_rad, "imu" in sat))
    out.append(check_joints(m.q, kin.q_lo, kin.q_hi, safety.joint_margin_rad, silent))
    return out
