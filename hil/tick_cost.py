"""The cost model of one tick: where the loop's busy time goes, part by part.

``TickCost.attach(process)`` wraps, on the instances only (the classes are not
touched, so nothing is paid when it is not attached), the calls a tick is made of,
and adds each call's duration to its part::

    sync_send       RobotBus.sync: SYNC on every bus
    commands_send   RobotBus.write: mode requests + one impedance command per motor
    feedback_wait   RobotBus.drain minus decode: polling / waiting for the replies
    decode          RobotBus._handle: per received frame, decode and bookkeeping
    sensors         RobotBus.sensors: the tick's SensorData from the devices
    fk              LegKinematics.measure (pinocchio forward kinematics, eq. 20 input)
    estimator       StateEstimator.update (eq. 20, Kalman, CP)
    estimate_rest   the rest of the core's estimate phase (roll filter, checks)
    bookkeeping     the core's step bookkeeping (intent, segment, touchdown)
    pattern         CPS (eq. 5, 6) and CPT (eq. 5)
    projection      support polygon projection + landing/step-time adjustors (eq. 13-19)
    ik              LegKinematics.ik (pinocchio Jacobians, one Newton step)
    targets         COM input (eq. 7-9), foot targets, swing trajectory (the rest of
                    the feet-and-IK phase)
    distributor     ZMP distributor and ankle torque control (eq. 10-12)
    core_rest       the core's record and everything between its phases
    safety          SafetyMonitor checks (devices, sensors, output)
    telemetry       the core's telemetry (built only for the published ticks) and
                    TelemetryPublisher.submit
    status          the status message (1 tick in N)
    commands_drain  e-stop and operator command receivers' poll
    other           the rest of the tick (state machine, lease, script, bookkeeping)
    fake_robot      an in-process fake robot answering inside the drain (the in-process
                    benchmark only; 0 in the controller process): not part of ``busy``

Parts nest (``drain`` contains ``decode``; the core's phases contain ``fk``,
``estimator``, ``ik``): a part's time excludes the parts inside it, so the parts of a
tick add up to its busy time exactly (``other`` is the difference). Each wrapped call
costs two clock reads: the model's own overhead is measured (``overhead_ns`` per call,
calibrated at attach) and reported, not hidden.

Machines differ by several times (the same commit's core p50 120 us on one, 400 us on
another): each part is reported in microseconds, as a fraction of the period, and as a
ratio to ``reference_workload_us`` measured in the same process at the start and the
end of the run (a fixed mix of pure-Python and small numpy operations like the core's),
so that figures from different machines compare.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from hil.loop_timing import Histogram

PARTS = ("sync_send", "commands_send", "feedback_wait", "decode", "sensors", "fk", "estimator",
         "estimate_rest", "bookkeeping", "pattern", "projection", "ik", "targets", "distributor",
         "core_rest", "safety", "telemetry", "status", "commands_drain", "other", "fake_robot")
GROUPS = {
    "CAN I/O": ("sync_send", "commands_send", "feedback_wait", "decode", "sensors"),
    "control core": ("fk", "estimator", "estimate_rest", "bookkeeping", "pattern", "projection",
                     "ik", "targets", "distributor", "core_rest"),
    "process": ("safety", "telemetry", "status", "commands_drain", "other"),
}
NOT_BUSY = ("fake_robot",)


def reference_workload_us(repeats: int = 15) -> float:
    """Median time of a fixed workload shaped like the core's (scalar Python
    arithmetic over lists, attribute access, 3x3 numpy products and small allocations),
    in microseconds: the unit that makes part costs comparable across machines."""
    a = np.eye(3) * 0.5 + 0.1
    v = np.arange(3.0)
    rows = [[0.1 * (i + j) for j in range(3)] for i in range(3)]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        acc = 0.0
        for k in range(200):
            x = [k * 0.5, 1.0, 2.0]
            acc += sum(rows[i][j] * x[j] for i in range(3) for j in range(3))
            acc += float((a @ v)[1]) + float(np.clip(v + k, 0.0, 10.0)[0])
        times.append(time.perf_counter_ns() - t0)
        if acc < 0:                      # keeps the loop's result alive
            raise AssertionError
    return float(np.median(times)) * 1e-3


@dataclass
class _Frame:
    part: str
    start: int
    inner: int = 0                       # ns spent in nested parts


@dataclass
class TickCost:
    """Per-tick part durations (histograms) of an attached ``ControllerProcess``."""

    period_s: float
    hist: dict[str, Histogram] = field(default_factory=dict)
    calls: int = 0
    ticks: int = 0
    overhead_ns: float = 0.0
    reference_us: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.hist = {p: Histogram() for p in PARTS + ("busy",)}
        self._acc = dict.fromkeys(PARTS, 0)
        self._stack: list[_Frame] = []
        self._clock = time.perf_counter_ns

    # --------------------------------------------------------------- wrapping
    def _timed(self, part: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        clock, stack, acc = self._clock, self._stack, self._acc

        def timed(*args, **kw):
            f = _Frame(part, clock())
            stack.append(f)
            try:
                return fn(*args, **kw)
            finally:
                dt = clock() - f.start
                stack.pop()
                acc[part] += dt - f.inner
                if stack:
                    stack[-1].inner += dt
                self.calls += 1
        return timed

    def wrap(self, obj: Any, name: str, part: str) -> None:
        """Time ``obj.name`` (a bound method, wrapped on the instance) as ``part``."""
        setattr(obj, name, self._timed(part, getattr(obj, name)))

    def attach(self, proc: Any) -> "TickCost":
        """Wrap the tick's calls on ``proc`` (a ``ControllerProcess`` over a
        ``CanRobotIO``); ``proc.tick`` itself closes each tick's record."""
        bus = getattr(proc.robot, "bus", None)
        if bus is not None:
            for name, part in (("sync", "sync_send"), ("write", "commands_send"),
                               ("drain", "feedback_wait"), ("_handle", "decode"),
                               ("sensors", "sensors")):
                self.wrap(bus, name, part)
        c = proc.ctrl
        self.wrap(c.kin, "measure", "fk")
        self.wrap(c.kin, "ik", "ik")
        self._wrap_estimator(c)
        for name, part in (("_estimate", "estimate_rest"), ("_step_bookkeeping", "bookkeeping"),
                           ("_pattern", "pattern"), ("_projection_and_adjustors", "projection"),
                           ("_feet_and_ik", "targets"), ("_ankles", "distributor"),
                           ("step", "core_rest")):
            self.wrap(c, name, part)
        for name in ("check_devices", "check_sensors", "check_output"):
            self.wrap(proc.safety, name, "safety")
        self.wrap(proc, "_publish_telemetry", "telemetry")
        self.wrap(proc, "publish_status", "status")
        self.wrap(proc.receiver, "poll", "commands_drain")
        if proc.estop_receiver is not None:
            self.wrap(proc.estop_receiver, "poll", "commands_drain")
        self._wrap_tick(proc)
        self.overhead_ns = self._calibrate()
        self.reference_us.append(reference_workload_us())
        return self

    def _wrap_estimator(self, c: Any) -> None:
        """The core makes a new estimator on every reset: wrap each one."""
        reset = c.reset

        def reset_and_wrap(*args, **kw):
            r = reset(*args, **kw)
            self.wrap(c.estimator, "update", "estimator")
            return r
        c.reset = reset_and_wrap
        if c.estimator is not None:
            self.wrap(c.estimator, "update", "estimator")

    def _wrap_tick(self, proc: Any) -> None:
        tick = proc.tick
        clock, acc = self._clock, self._acc

        def timed_tick():
            for k in acc:
                acc[k] = 0
            t0 = clock()
            try:
                return tick()
            finally:
                busy = clock() - t0
                if not proc.untimed:
                    self._close(busy)
        proc.tick = timed_tick

    def _close(self, busy_ns: int) -> None:
        acc = self._acc
        acc["other"] = max(0, busy_ns - sum(v for k, v in acc.items() if k != "other"))
        for k, v in acc.items():
            self.hist[k].add(v * 1e-3)
        self.hist["busy"].add((busy_ns - sum(acc[k] for k in NOT_BUSY)) * 1e-3)
        self.ticks += 1

    def _calibrate(self, n: int = 2000) -> float:
        """ns one wrapped call adds (two clock reads, the frame, the bookkeeping)."""
        probe = self._timed("other", lambda: None)
        t0 = self._clock()
        for _ in range(n):
            probe()
        wrapped = self._clock() - t0
        bare = lambda: None   # noqa: E731
        t0 = self._clock()
        for _ in range(n):
            bare()
        self._acc["other"] = 0
        self.calls -= n
        return max(0.0, (wrapped - (self._clock() - t0)) / n)

    # --------------------------------------------------------------- report
    def finish(self) -> None:
        """The reference workload again, at the end of the run."""
        self.reference_us.append(reference_workload_us())

    def summary(self) -> dict:
        ref = float(np.median(self.reference_us)) if self.reference_us else 0.0
        period_us = self.period_s * 1e6
        parts = {}
        for k in PARTS + ("busy",):
            h = self.hist[k]
            p50, p99 = h.percentiles((50, 99))
            mean = h.total / h.n if h.n else 0.0
            parts[k] = {"p50_us": p50, "p99_us": p99, "mean_us": round(mean, 2),
                        "mean_pct_of_period": round(100.0 * mean / period_us, 3),
                        "p99_pct_of_period": round(100.0 * p99 / period_us, 3),
                        "mean_per_reference": round(mean / ref, 4) if ref else None}
        groups = {g: round(sum(parts[p]["mean_us"] for p in ps), 2) for g, ps in GROUPS.items()}
        calls_per_tick = self.calls / self.ticks if self.ticks else 0.0
        return {"ticks": self.ticks, "period_us": period_us, "reference_workload_us": ref,
                "reference_runs_us": [round(r, 1) for r in self.reference_us],
                "overhead_ns_per_call": round(self.overhead_ns, 1),
                "calls_per_tick": round(calls_per_tick, 1),
                "overhead_us_per_tick": round(calls_per_tick * self.overhead_ns * 1e-3, 2),
                "group_mean_us": groups, "parts": parts}


def format_table(s: dict) -> str:
    """The summary as a table: part, p50, p99, mean, % of period, x reference."""
    ref = s["reference_workload_us"]
    lines = [f"tick cost over {s['ticks']} ticks, period {s['period_us']:.0f} us; reference "
             f"workload {ref:.1f} us (runs {s['reference_runs_us']}); the model's own overhead "
             f"{s['overhead_us_per_tick']:.1f} us/tick ({s['calls_per_tick']:.0f} timed calls)",
             f"{'part':16s} {'p50 us':>8s} {'p99 us':>8s} {'mean us':>8s} {'% period':>9s} "
             f"{'x ref':>7s}"]
    for g, ps in GROUPS.items():
        lines.append(f"-- {g}: mean {s['group_mean_us'][g]:.1f} us")
        for k in ps:
            r = s["parts"][k]
            lines.append(f"{k:16s} {r['p50_us']:8.0f} {r['p99_us']:8.0f} {r['mean_us']:8.1f} "
                         f"{r['mean_pct_of_period']:9.2f} {r['mean_per_reference'] or 0:7.3f}")
    f = s["parts"]["fake_robot"]
    if f["mean_us"]:
        lines.append(f"{'fake_robot':16s} {f['p50_us']:8.0f} {f['p99_us']:8.0f} {f['mean_us']:8.1f} "
                     "(in-process fake robot: not in busy)")
    b = s["parts"]["busy"]
    lines.append(f"{'busy (tick)':16s} {b['p50_us']:8.0f} {b['p99_us']:8.0f} {b['mean_us']:8.1f} "
                 f"{b['mean_pct_of_period']:9.2f} {b['mean_per_reference'] or 0:7.3f}")
    return "\n".join(lines)
