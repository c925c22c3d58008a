"""The controller process's cheap per-tick paths report exactly what the exact
checks report (issue 17: the process's own cost).

``SafetyMonitor`` answers the common case with conservative tests
(``_sensors_finite``, ``_joints_still``, ``_output_nominal``, ``_upright``) that can
only say "nothing to report"; ``CanRobotIO.latched`` / ``mode_mismatch`` confirm the
common answer with one pass over the motors; ``Histogram.add`` defers its counts.
Each is checked against the exact path on seeded random inputs with a NaN, an inf,
a limit violation, a jump, a saturation or a tilt at a random place, most of them at
the exact boundary (equal, one float either side): the same message every call, the
same state kept between calls.
"""
from __future__ import annotations

import math
import random
import uuid
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drivers import health
from drivers import protocol as p
from drivers.bus_config import load_bus_config
from drivers.robot_bus import RobotBus
from hil.control.params import ControllerParams
from hil.control.tick import FallState
from hil.loop_timing import Histogram
from hil.robot_io import CanRobotIO
from hil.safety import SafetyMonitor, SafetySpec
from hil.state_machine import State, StateMachine
from hil.process_config import StateMachineSpec
from robot.types import N_JOINTS, ImuData, JointCommands, JointMode, SensorData, Wrench

ROOT = Path(__file__).resolve().parents[1]
RATE = 500.0
SENSOR_FIELDS = ("q", "qd", "tau", "ft_left.force", "ft_left.torque", "ft_right.force",
                 "ft_right.torque", "imu.quat_wxyz", "imu.gyro", "imu.accel")
COMMAND_FIELDS = ("q_des", "qd_des", "kp", "kd", "tau_ff")
FAST = ("_sensors_finite", "_joints_still", "_output_nominal", "_upright")


def monitors(spec: SafetySpec) -> tuple[SafetyMonitor, SafetyMonitor]:
    """(the monitor as it runs, the same with every fast test answering "not known":
    the exact checks alone)."""
    params = ControllerParams(robot_model="robot/hubo.xml", rate_hz=RATE)
    lo, hi = -np.linspace(0.5, 2.0, N_JOINTS), np.linspace(0.3, 2.5, N_JOINTS)
    fast, exact = SafetyMonitor(spec, params, lo, hi), SafetyMonitor(spec, params, lo, hi)
    for name in FAST:
        setattr(exact, name, lambda *a: False)
    return fast, exact


def upright(angle: float) -> np.ndarray:
    return np.array([math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0])


def nominal(rng: np.random.Generator, mon: SafetyMonitor, t: float, q_prev=None):
    """A sample, command and fall state with nothing to report."""
    lo, hi = mon.q_lo + mon.spec.joint_margin_rad, mon.q_hi - mon.spec.joint_margin_rad
    q = rng.uniform(lo, hi) if q_prev is None else np.clip(
        q_prev + rng.uniform(-0.01, 0.01, N_JOINTS), lo, hi)
    s = SensorData(t, q, rng.normal(0, 1, N_JOINTS), rng.uniform(-0.5, 0.5, N_JOINTS) * mon.tau_lim,
                   Wrench(rng.normal(0, 100, 3), rng.normal(0, 5, 3)),
                   Wrench(rng.normal(0, 100, 3), rng.normal(0, 5, 3)),
                   ImuData(upright(rng.uniform(0, 0.3)), rng.normal(0, 0.1, 3), rng.normal(0, 1, 3)))
    cmd = JointCommands(np.full(N_JOINTS, int(JointMode.IMPEDANCE)), rng.uniform(lo, hi),
                        rng.normal(0, 1, N_JOINTS), rng.uniform(0, 300, N_JOINTS),
                        rng.uniform(0, 10, N_JOINTS), rng.uniform(-0.9, 0.9, N_JOINTS) * mon.tau_lim)
    fall = FallState((0.01, 0.0), (0.0, 0.1, 0.0), (0.0, -0.1, 0.0))
    return s, cmd, fall


def _field(obj, name):
    for part in name.split("."):
        obj = getattr(obj, part)
    return obj


def boundary(x: float, rng: random.Random) -> float:
    """x, or the float just below or above it."""
    return rng.choice((x, np.nextafter(x, -np.inf), np.nextafter(x, np.inf)))


def perturb(s: SensorData, cmd: JointCommands, fall, mon: SafetyMonitor, prev_q,
            rng: random.Random):
    """One thing wrong (or at a boundary) at a random place; returns what changed."""
    j = rng.randrange(N_JOINTS)
    kind = rng.choice(("none", "sensor", "sensor", "huge", "command", "command", "tau_ff",
                       "q_limit", "saturation", "saturation", "jump", "jump", "tilt", "cp",
                       "stale", "time"))
    bad = rng.choice((math.nan, math.inf, -math.inf))
    if kind == "sensor":
        v = _field(s, rng.choice(SENSOR_FIELDS))
        v[rng.randrange(len(v))] = bad
    elif kind == "huge":                      # finite, but its square overflows
        v = _field(s, rng.choice(SENSOR_FIELDS))
        v[rng.randrange(len(v))] = rng.choice((1e200, -1e300))
    elif kind == "command":
        getattr(cmd, rng.choice(COMMAND_FIELDS))[j] = bad
    elif kind == "tau_ff":
        cmd.tau_ff[j] = rng.choice((1, -1)) * boundary(float(mon.tau_lim[j]), rng)
    elif kind == "q_limit":
        s.q[j] = boundary(float(rng.choice((mon.q_lo[j], mon.q_hi[j]))), rng)
    elif kind == "saturation":                # a few joints held at the saturation level
        for k in rng.sample(range(N_JOINTS), rng.randint(1, 3)):
            s.tau[k] = rng.choice((1, -1)) * boundary(float(mon._sat_lim[k]), rng)
    elif kind == "jump" and prev_q is not None:
        dt = 1.0 / RATE
        allowed = 2.0 * max(abs(s.qd[j]), abs(mon._prev[2][j]) if mon._prev else 0.0) * dt \
            + mon.spec.joint_jump_rad
        s.q[j] = prev_q[j] + rng.choice((1, -1)) * rng.choice(
            (allowed, boundary(allowed, rng), mon.spec.joint_jump_rad,
             boundary(mon.spec.joint_jump_rad, rng), rng.uniform(0, 2 * allowed)))
    elif kind == "tilt":
        a = boundary(mon.spec.max_tilt_rad, rng) + rng.choice((0.0, 1e-12, -1e-12, 1e-10))
        s.imu.quat_wxyz[:] = upright(a) * rng.choice((1.0, 2.0, 0.5))
    elif kind == "cp":
        fall = FallState((0.0, rng.choice((1, -1)) * (0.1 + mon.cp_limit * rng.uniform(0.9, 1.1))),
                         fall[1], fall[2])
    elif kind == "stale":
        s = replace(s, fresh=False)
    elif kind == "time":
        s = replace(s, t=s.t + rng.choice((-1.0 / RATE, -s.t, 1.0, 0.0)))
    return s, cmd, fall, kind


def state(mon: SafetyMonitor):
    prev = None if mon._prev is None else (mon._prev[0], mon._prev[1].tolist(),
                                           mon._prev[2].tolist())
    return mon._sat.tolist(), prev, mon.checks


@pytest.mark.filterwarnings("ignore:overflow encountered")   # tilt_rad of a 1e200 quaternion
@pytest.mark.parametrize("seed", range(6))
def test_safety_fast_paths_report_what_the_exact_checks_report(seed):
    """Random ticks, each with one thing wrong or at a limit's boundary: the running
    monitor and the exact-only monitor give the same message (or None) and keep the
    same saturation counters and continuity record, tick after tick."""
    rng, nrng = random.Random(seed), np.random.default_rng(seed)
    spec = SafetySpec(torque_saturation_ticks=rng.choice((1, 2, 3)),
                      max_tilt_rad=rng.choice((0.6, 0.3, 1e-3)),
                      joint_jump_rad=rng.choice((0.05, 0.01)))
    fast, exact = monitors(spec)
    reports = {}
    prev_q, t = None, 0.0
    for _ in range(1500):
        t += 1.0 / RATE
        s, cmd, fall = nominal(nrng, fast, t, prev_q)
        s, cmd, fall, kind = perturb(s, cmd, fall, fast, prev_q, rng)
        continuity = rng.random() < 0.8
        for check in ("check_devices_skipped", "check_sensors", "check_output"):
            if check == "check_sensors":
                a = fast.check_sensors(s, continuity)
                b = exact.check_sensors(s, continuity)
            elif check == "check_output":
                a = fast.check_output(s, cmd, fall)
                b = exact.check_output(s, cmd, fall)
            else:
                continue
            assert a == b, (kind, check)
            assert state(fast) == state(exact), (kind, check)
            if a:
                reports[a.split(":")[0]] = reports.get(a.split(":")[0], 0) + 1
        if rng.random() < 0.02:
            fast.reset()
            exact.reset()
        prev_q = s.q.copy()
    # every kind of report happened (the test reaches each exact branch)
    assert {"non-finite sensor value", "non-finite command", "torque limit", "joint limit",
            "joint jump", "fall"} <= set(reports), reports


def test_fast_paths_answer_the_nominal_tick():
    """On a tick with nothing wrong each fast test says so (the exact checks are not
    what runs every tick)."""
    fast, _ = monitors(SafetySpec())
    nrng = np.random.default_rng(1)
    s0, _, _ = nominal(nrng, fast, 0.002)
    s, cmd, fall = nominal(nrng, fast, 0.004, s0.q)
    assert fast._sensors_finite(s) and fast._output_nominal(s, cmd)
    assert fast._upright(s.imu.quat_wxyz)
    assert fast._joints_still(s.q, s0.q)
    assert fast.check_sensors(s0) is None and fast.check_sensors(s) is None
    assert fast.check_output(s, cmd, fall) is None


def test_output_fast_path_refuses_an_infinite_command_under_an_infinite_limit():
    """A limit of inf still lets the fast test see a non-finite tau_ff."""
    spec = SafetySpec(torque_limit_nm=(math.inf,) * N_JOINTS)
    fast, exact = monitors(spec)
    s, cmd, fall = nominal(np.random.default_rng(2), fast, 0.002)
    s.tau[:] = 1.0
    cmd.tau_ff[3] = math.inf
    assert not fast._output_nominal(s, cmd)
    assert fast.check_output(s, cmd, fall) == exact.check_output(s, cmd, fall)
    assert fast.check_output(s, cmd, fall).startswith("non-finite command: tau_ff")


def test_saturation_counters_restart_after_the_fast_path():
    """Saturated for n - 1 ticks, one nominal tick (fast path), saturated again: the
    count starts over, as the exact check counts."""
    fast, exact = monitors(SafetySpec(torque_saturation_ticks=3))
    nrng = np.random.default_rng(3)
    out = []
    for k, saturated in enumerate((1, 1, 0, 1, 1, 1)):
        s, cmd, fall = nominal(nrng, fast, 0.002 * (k + 1))
        if saturated:
            s.tau[5] = fast._sat_lim[5]
        out.append(fast.check_output(s, cmd, fall))
        assert out[-1] == exact.check_output(s, cmd, fall)
        assert fast._sat.tolist() == exact._sat.tolist()
    assert out[:5] == [None] * 5 and out[5].startswith("torque limit: l_ankle_roll saturated")


def test_odd_shapes_and_lists_go_to_the_exact_checks():
    fast, exact = monitors(SafetySpec())
    s, cmd, fall = nominal(np.random.default_rng(4), fast, 0.002)
    odd = replace(s, imu=ImuData([1.0, 0.0, 0.0, 0.0], [0.0] * 3, [0.0, 0.0, 9.8]),
                  q=list(s.q))
    for m in (fast, exact):
        m.reset()
    assert fast.check_sensors(odd) == exact.check_sensors(odd)
    assert fast.check_output(odd, cmd, fall) == exact.check_output(odd, cmd, fall)
    short = replace(s, qd=s.qd[:5])
    assert fast.check_sensors(short, continuity=False) == exact.check_sensors(short, continuity=False)
    # lengths that add up but misplace the fields: the exact checks (here: they raise)
    skew = replace(cmd, q_des=np.zeros(N_JOINTS + 1), tau_ff=np.zeros(N_JOINTS - 1))
    assert not fast._output_nominal(s, skew)
    for m in (fast, exact):
        with pytest.raises(ValueError):
            m.check_output(s, skew, fall)


def test_scalar_joint_ranges_use_the_same_bounds():
    """Joint ranges given as one scalar (broadcast, as the exact check does; naming
    the joint then fails in both alike)."""
    params = ControllerParams(robot_model="robot/hubo.xml", rate_hz=RATE)
    fast = SafetyMonitor(SafetySpec(), params, -1.0, 1.0)
    exact = SafetyMonitor(SafetySpec(), params, -1.0, 1.0)
    for name in FAST:
        setattr(exact, name, lambda *a: False)
    nrng = np.random.default_rng(5)
    for k in range(200):
        s, cmd, fall = nominal(nrng, fast, 0.002 * (k + 1))
        s = replace(s, q=nrng.uniform(-1.1, 1.1, N_JOINTS))
        cmd = replace(cmd, q_des=nrng.uniform(-1.0, 1.0, N_JOINTS))
        assert fast._output_nominal(s, cmd) == (np.abs(s.q) <= 1.05).all()
        assert outcome(fast.check_output, s, cmd, fall) == outcome(exact.check_output, s, cmd, fall)


def outcome(fn, *args):
    try:
        return fn(*args)
    except Exception as e:  # noqa: BLE001 - compared, not hidden
        return type(e).__name__


# ------------------------------------------------------------------- RobotIO
def exact_latched(robot: CanRobotIO, fresh_only: bool) -> dict[str, str]:
    """``CanRobotIO.latched`` without its common-answer pass: the full scan."""
    return robot.latched_scan(fresh_only)


@pytest.fixture
def bus():
    cfg = load_bus_config(ROOT / "config" / "buses.toml").as_virtual(f"pc-{uuid.uuid4().hex}")
    b = RobotBus(cfg)
    try:
        yield b
    finally:
        b.close()


def test_robot_io_fault_queries_match_the_exact_scans(bus):
    """Random driver states (a fault bit here, a mode off the request there, a
    driver never heard from, a conflict latched): ``latched`` and ``mode_mismatch``
    answer what the full scans answer."""
    robot = CanRobotIO(bus)
    rng = random.Random(7)
    modes = [int(m) for m in JointMode]
    faults = list(p.Fault)
    seen = {"latched": 0, "mismatch": 0, "clean": 0}
    for _ in range(3000):
        bus.tick_count = rng.randrange(0, 400)
        common = rng.random() < 0.5                     # mostly nominal drivers
        for m in robot.motors:
            want = rng.choice(modes)
            m.requested_mode = None if rng.random() < 0.05 else want
            mode = want if common or rng.random() < 0.8 else rng.choice(modes)
            bits = 0
            if not common and rng.random() < 0.1:
                bits |= int(p.FbStatus.FAULT)
            if not common and rng.random() < 0.05:
                bits |= int(p.FbStatus.TIMEOUT)
            m.fb_status = mode | bits
            m.ever_fresh = common or rng.random() < 0.95
            m.age_ticks = 0 if common or rng.random() < 0.9 else rng.randrange(1, 9)
            m.status_flags = rng.choice((0, int(p.StatusFlags.FAULT_LATCHED)))
            m.fault = rng.choice(faults)
            m.mode_confirmed = rng.random() < 0.5
            m.mode_request_tick = rng.randrange(-50, 400)
        for d in bus.devices:
            d.conflict_latched = False
        bus.conflicts_latched = 0
        if not common and rng.random() < 0.05:
            d = rng.choice(bus.devices)
            d.conflict_latched, d.conflict_id, d.conflict_senders = True, 0x123, 2
            bus.conflicts_latched = 1
        for fresh_only in (False, True):
            assert robot.latched(fresh_only) == exact_latched(robot, fresh_only)
        want = health.mode_mismatch(bus.motors, bus.tick_count, bus.cfg.host.mode_retry_ticks)
        assert robot.mode_mismatch() == want
        seen["latched"] += bool(robot.latched())
        seen["mismatch"] += bool(want)
        seen["clean"] += not robot.latched() and not want
    assert min(seen.values()) > 100, seen


# ------------------------------------------------------------------- loop bookkeeping
def test_histogram_deferred_counts_equal_counting_each_sample():
    rng = random.Random(11)
    h = Histogram(fine_us=100, max_us=1000)
    ref = np.zeros(h.nbins, dtype=np.int64)
    for k in range(3 * Histogram.PENDING + 17):
        us = rng.choice((rng.uniform(-5, 120), rng.uniform(100, 2000), 0.0, 99.999, 100.0))
        h.add(us)
        ref[h._bin(us)] += 1
        if k % 500 == 0:                        # reads in between flush the pending bins
            assert h.percentiles((50, 99)) == h.percentiles((50, 99))
            assert h.h.sum() == h.n
    assert h.h.tolist() == ref.tolist() and h.n == int(ref.sum())


def test_state_machine_done_follows_the_state():
    sm = StateMachine(StateMachineSpec(), RATE)
    assert not sm.done
    for s in State:
        sm.state = s
        assert sm.done is (s is State.EXIT)
