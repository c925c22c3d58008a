"""The real-time clock of the controller process (absolute deadlines, lateness,
overruns, skipped periods), its statistics, the real-time set-up report, and the
typed configuration. The loop runs against a trivial in-memory robot (no CAN), so
the timing under test is the loop's own."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import lcm
import numpy as np
import pytest

from robot.config import ConfigError, read_toml
from robot.types import ImuData, JointCommands, SensorData, Wrench
from hil.controller_loop import ControllerProcess
from hil.loop_clock import AbsoluteSleeper
from hil.loop_timing import Histogram
from hil.process_config import effective_rx_deadline_ms, load_process_config
from hil.state_machine import State
from lcmtypes.messages import DeviceHealth

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "controller_process.toml"


class MemoryRobot:
    """A RobotIO that answers at once with a constant sample (optionally slow on some
    ticks): the loop's timing without any transport."""

    def __init__(self, slow_ticks=(), slow_s=0.0):
        self.k = 0
        self.slow_ticks, self.slow_s = set(slow_ticks), slow_s
        self.writes = 0
        z = np.zeros(12)
        self.s = SensorData(0.0, z, z, z, Wrench.zero(), Wrench.zero(),
                            ImuData(np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3)))

    def read(self, t):
        if self.k in self.slow_ticks:
            end = time.perf_counter() + self.slow_s
            while time.perf_counter() < end:     # a slow transport, busy
                pass
        self.k += 1
        return self.s

    def write(self, cmd: JointCommands):
        self.writes += 1

    def estop(self): pass
    def clear_faults(self, joints=None): pass
    def all_fresh(self): return True
    def missing(self): return ()
    def stale(self, k): return []
    def latched(self, fresh_only=False): return {}
    def conflict_reason(self): return None
    def mode_mismatch(self): return []
    def all_damping(self): return True
    def status_devices(self): return [DeviceHealth("imu")]
    def close(self): pass


def make(robot, clock="realtime", sm=None, **loop):
    L = load_process_config(CONFIG)
    cfg = dataclasses.replace(
        L.process, loop=dataclasses.replace(L.process.loop, clock=clock, **loop),
        realtime=dataclasses.replace(L.process.realtime, enabled=False),
        state_machine=dataclasses.replace(L.process.state_machine, **(sm or {})))
    return ControllerProcess(cfg, L.params, robot, lcm.LCM("memq://"), out=lambda s: None)


def test_histogram_percentiles_and_max():
    h = Histogram(fine_us=100, max_us=1000)
    for v in list(range(1, 101)) + [5000.0]:
        h.add(float(v))
    assert h.n == 101
    assert h.percentiles((50, 99)) == [51.0, 100.0]
    assert h.max == 5000.0 and h.percentile(100) == 1000.0   # clipped bin, exact max kept
    c = Histogram()                                           # 1 us to 5 ms, then 100 us
    for v in (10.0, 2350.7, 7350.0, 7399.0):
        c.add(v)
    assert c.percentiles((25, 50, 75, 100)) == [10.0, 2350.0, 7300.0, 7300.0]
    assert Histogram().percentile(50) == 0.0


def test_absolute_deadlines_do_not_drift():
    robot = MemoryRobot()
    proc = make(robot)
    t0 = time.monotonic()
    proc.run(max_ticks=250)               # 0.5 s at 500 Hz
    elapsed = time.monotonic() - t0
    proc.close()
    tm = proc.timer
    assert tm.ticks == 250 and robot.writes >= 250
    # absolute deadlines: 250 periods (+ the first period, + start-up), no accumulation
    assert 0.49 < elapsed < 0.8, elapsed
    assert tm.lateness.n == 250 and tm.lateness.percentile(50) < 1000
    assert proc.tick_index >= 250
    s = proc.summary()["loop"]
    assert set(s) >= {"busy_us", "compute_us", "lateness_us", "overruns", "overrun_pct",
                      "skipped_periods", "slowest_ticks"}


def test_overruns_are_counted_and_whole_periods_skipped():
    robot = MemoryRobot(slow_ticks=range(40, 45), slow_s=0.0055)   # 2.75 periods each
    proc = make(robot)
    proc.run(max_ticks=100)
    proc.close()
    tm = proc.timer
    assert tm.overruns >= 5
    assert tm.skipped >= 5                 # 5 x at least one whole period lost
    assert tm.busy.max >= 5500
    slow = [w["tick"] for w in proc.summary()["loop"]["slowest_ticks"]]
    assert any(40 <= k <= 60 for k in slow)
    # controller time follows the deadlines: skipped periods advance it
    assert proc.tick_index > 100


def test_lockstep_never_sleeps_and_has_no_lateness():
    proc = make(MemoryRobot(), clock="lockstep")
    t0 = time.monotonic()
    proc.run(max_ticks=500)
    proc.close()
    assert time.monotonic() - t0 < 0.5 * 500 / 500.0 + 0.5
    assert proc.timer.lateness.max == 0.0 and proc.timer.overruns == 0
    assert proc.sm.state is State.READY      # INIT done with the memory robot


def test_sleeper_wakes_at_the_absolute_time():
    s = AbsoluteSleeper()
    late = []
    for _ in range(20):
        target = time.monotonic_ns() + 1_000_000
        s.sleep_until(target)
        late.append(time.monotonic_ns() - target)
    assert min(late) >= 0
    assert float(np.median(late)) < 2_000_000
    spin = AbsoluteSleeper(spin_us=200)
    target = time.monotonic_ns() + 500_000
    spin.sleep_until(target)
    assert time.monotonic_ns() >= target


def test_realtime_setup_reports_each_setting_in_one_line():
    code = textwrap.dedent("""
        import json
        from hil.process_config import RealtimeSpec
        from hil.realtime import setup_realtime
        print(json.dumps(setup_realtime(RealtimeSpec(fifo_priority=10, cpu=0, mlockall=True,
                                                     cpu_latency_us=0))))
    """)
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    items = json.loads(r.stdout.strip().splitlines()[-1])
    joined = "; ".join(items)
    assert "timerslack 1 ns: ok" in joined
    assert any(i.startswith("cpu 0: ") for i in items)
    assert any(i.startswith("mlockall: ") for i in items)
    fifo = next(i for i in items if i.startswith("SCHED_FIFO 10: "))
    assert fifo.endswith(": ok") or "not permitted" in fifo
    assert any(i.startswith("switchinterval") for i in items)
    qos = next(i for i in items if i.startswith("cpu latency 0 us: "))
    assert "ok" in qos or "not permitted" in qos or "failed" in qos


def test_cpu_latency_request_writes_the_value_and_is_held_until_released(tmp_path):
    import struct

    from hil.realtime import release_cpu_latency, request_cpu_latency
    f = tmp_path / "cpu_dma_latency"
    f.write_bytes(b"")
    try:
        assert request_cpu_latency(0, str(f)) == f"cpu latency 0 us: ok ({f} held)"
        assert f.read_bytes() == struct.pack("i", 0)
        import hil.realtime as cp
        fd = cp._cpu_latency_fd
        assert fd is not None
        assert request_cpu_latency(20, str(f)).endswith("held)")   # replaces the first
        assert cp._cpu_latency_fd is not None
        with pytest.raises(OSError):
            import os
            os.fstat(fd)                                          # the first one closed
    finally:
        release_cpu_latency()
    missing = request_cpu_latency(0, str(tmp_path / "nope" / "cpu_dma_latency"))
    assert missing.startswith("cpu latency 0 us: not permitted") and "nope" in missing


# ---------------------------------------------------------------- config
def test_both_process_configs_load_and_differ_only_where_the_hardware_does():
    sim = load_process_config(CONFIG)
    robot = load_process_config(ROOT / "config" / "controller_process_robot.toml")
    assert sim.process.loop.rate_hz == sim.params.rate_hz == 500.0
    assert robot.process.loop.clock == "realtime" and not robot.process.lcm.sim_commands
    assert robot.buses.buses[0].interface == "socketcan"
    assert sim.buses.buses[0].interface == "udp_multicast"
    same = ("state_machine",)
    for name in same:
        assert getattr(sim.process, name) == getattr(robot.process, name)
    assert effective_rx_deadline_ms(robot.process, robot.buses.host.rx_deadline_ms) == 1.0
    assert effective_rx_deadline_ms(sim.process, sim.buses.host.rx_deadline_ms) == 20.0
    rt = dataclasses.replace(sim.process, loop=dataclasses.replace(sim.process.loop, clock="realtime"))
    assert effective_rx_deadline_ms(rt, 20.0) == 1.0


_DELETE = object()


def _set(key: str, value):
    """An edit of the parsed config: ``key`` (dotted, ``name[i]`` for a list item) set to
    ``value``, or removed with ``_DELETE``."""
    def edit(d: dict) -> None:
        *path, last = key.split(".")
        for k in path:
            d = d[k]
        if last.endswith("]"):
            name, i = last[:-1].split("[")
            d[name][int(i)] = value
        elif value is _DELETE:
            del d[last]
        else:
            d[last] = value
    return edit


@pytest.mark.parametrize("edit,words", [
    (_set("loop.rate_hz", 5000.0), "loop.rate_hz = 5000.0 is outside [50.0, 2000.0]"),
    (_set("loop.clock", "fast"), "loop.clock = 'fast' must be one of"),
    (_set("safety.stale_ticks", 0), "safety.stale_ticks = 0 is outside"),
    (_set("state_machine.stop_cycles", 1.5), "state_machine.stop_cycles must be an integer"),
    (_set("safety.max_tilt_rad", float("nan")), "safety.max_tilt_rad must be a finite number"),
    (_set("realtime.fifo_priority", 120), "realtime.fifo_priority = 120 is outside [0, 99]"),
    (_set("realtime.mlockall", 1), "realtime.mlockall must be true or false"),
    (_set("lcm.speed", 3), "unknown field(s) lcm.speed"),
    (_set("safety.cp_fall_factor", _DELETE), "missing field safety.cp_fall_factor"),
    (_set("safety.torque_limit_nm", [150.0]), "torque_limit_nm must have 12 values"),
    (_set("safety.torque_limit_nm[5]", -100.0), "safety.torque_limit_nm = -100.0 is outside"),
    (_set("controller", "nope.toml"), "not found"),
])
def test_config_errors_name_the_field_and_the_limit(write_toml, edit, words):
    d = read_toml(CONFIG)
    edit(d)
    p = write_toml("c.toml", d)
    controller = read_toml(ROOT / "config" / "controller.toml")
    controller["robot_model"] = str(ROOT / "robot" / "hubo.xml")
    write_toml("controller.toml", controller)
    write_toml("buses.toml", read_toml(ROOT / "config" / "buses.toml"))
    with pytest.raises(ConfigError) as e:
        load_process_config(p)
    assert words in str(e.value)


def test_core_rate_must_match_the_loop_rate(write_toml):
    d = read_toml(CONFIG)
    d["loop"]["rate_hz"] = 250.0
    d["controller"] = str(ROOT / "config" / "controller.toml")
    d["buses"] = str(ROOT / "config" / "buses.toml")
    p = write_toml("c.toml", d)
    with pytest.raises(ConfigError, match="loop.rate_hz = 250 differs from rate_hz = 500"):
        load_process_config(p)


def test_controller_cli_reports_config_errors_with_status_2(write_toml):
    d = read_toml(CONFIG)
    d["loop"]["rate_hz"] = 5000.0
    p = write_toml("c.toml", d)
    r = subprocess.run([sys.executable, "-m", "hil.controller_process", "--config", str(p)], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "hil controller: error:" in r.stderr and "loop.rate_hz" in r.stderr


class DeadRobot(MemoryRobot):
    """Stops answering: every read takes the full receive deadline, nothing damps."""

    def read(self, t):
        time.sleep(0.02)
        return self.s

    def all_damping(self):
        return False


def test_shutdown_is_bounded_in_wall_time_when_the_robot_is_gone():
    proc = make(DeadRobot(), clock="lockstep", sm={"shutdown_timeout_s": 0.5})
    proc.request_shutdown("signal SIGTERM")
    t0 = time.monotonic()
    assert proc.run(max_ticks=10_000) == 0
    proc.close()
    took = time.monotonic() - t0
    assert proc.sm.state is State.EXIT
    assert "wall time" in proc.sm.transitions[-1].reason
    assert took < proc._shutdown_wall_limit + 1.0


class BlockingRobot(MemoryRobot):
    """Slow ticks that block (off the CPU) instead of busy-waiting: what the loop
    thread looks like when the machine does not run it."""

    def read(self, t):
        if self.k in self.slow_ticks:
            time.sleep(self.slow_s)
        self.k += 1
        return self.s


def test_overruns_of_ticks_whose_thread_was_not_run_are_attributed_not_hidden():
    proc = make(BlockingRobot(slow_ticks=range(40, 45), slow_s=0.0055))
    proc.run(max_ticks=100)
    proc.close()
    s = proc.summary()["loop"]
    assert s["overruns"] >= 5                          # still overruns
    assert s["descheduled_ticks"] >= 5 and s["overruns_while_descheduled"] >= 5
    assert s["overruns_thread_not_run"] >= 5
    flagged = [f for _, f in s["overrun_at_ns"]]
    assert len(flagged) == s["overruns"] and sum(f & 1 for f in flagged) >= 5
    assert s["overruns_thread_not_run"] <= s["overruns"]
