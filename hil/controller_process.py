"""``hil controller --config config/controller_process.toml``: the fixed-rate
controller process (DESIGN §1).

One thread runs the loop; per tick, in this order:

1-3. ``robot.read(t)``: SYNC on every bus, drain the feedback of this tick (non-
     blocking, bounded by the receive deadline), decode into ``SensorData``;
6a.  state machine bookkeeping and the input safety checks (stale devices, latched
     driver faults, non-finite samples);
4-5. in STAND / WALK / STOPPING only: ``WalkingController.step(sensors, intent)``;
6b.  output safety checks (limits, fall); any fault => FAULT and this very tick's
     command is ``JointCommands.safe()``;
7.   ``robot.write(cmd)``: the commands of this tick, before the next SYNC;
8.   telemetry handed to the publisher thread (decimated, never blocks), status at
     ``lcm.status_rate_hz``, operator commands drained with ``handle_timeout(0)`` and
     acked (accepted / refused with the reason), script entries fired;
9.   real time: sleep to the absolute deadline (``deadline += period``,
     ``clock_nanosleep(TIMER_ABSTIME)``); lock-step: no sleep, the next tick starts
     as soon as this one is done (the fake robot steps its physics on each SYNC).
Lateness (wake-up after the deadline), busy time (wake-up .. end of step 8) and
the core's compute time are measured every tick into 1-us histograms (p50 / p99 /
max since start, published in the status); an overrun is a tick that ends after
the next deadline (real time only; whole missed periods are skipped, counted).
The tick includes the wait for the feedback (steps 1-3): the order above is kept
for real time too (SYNC at the start of the tick, so the samples are as fresh as
the devices answer -- ~0.1 ms on SocketCAN, ~0.25 ms from the fake robot here --
and the wait is inside the tick the overrun is measured on). For attribution only,
the summary also counts the wake-ups more than ``LATE_WAKEUP_US`` late after a real
sleep (the SCHED_FIFO loop thread on its own CPU was not run: on this VM, the host)
and the overruns among them, and keeps the wake-up times of the first overruns.
The one INIT tick that warms the core up (first calls are slow) is left out of the
statistics and reported as ``warmup_ms``; the clock is re-anchored after it.

Real-time set-up when ``realtime.enabled`` (and permitted; one report line either
way): ``prctl(PR_SET_TIMERSLACK)``, CPU affinity, the process's other threads
(telemetry publisher) pinned to the loop's CPU (``realtime.helper_cpu``: they run
while the loop sleeps, and never hold the GIL while preempted by a real-time task
elsewhere), ``mlockall``, ``SCHED_FIFO`` for the loop thread only (the other threads
keep the normal policy), ``sys.setswitchinterval`` short so the loop gets the GIL
back quickly, ``gc.freeze()`` + ``gc.disable()`` after start-up with a generation-0
collection only when the tick has ``gc_slack_us`` of slack left; busy-waiting the
last ``spin_us`` before each deadline and busy-polling the feedback drain for
``rx_spin_us`` (``host.rx_spin_ms``) instead of sleeping in ``select``: a wake-up
costs ~100 us on this VM and leaves the caches cold; a PM QoS CPU latency request
(``cpu_latency_us``, ``/dev/cpu_dma_latency`` held open, as cyclictest does) so an
idle CPU polls instead of halting. On this VM (KVM, cpuidle ``haltpoll``) a halted
vCPU gives its physical CPU back to the host: after a 1 ms sleep the control core's
step took 2.5x as long (p50 ~330 us against ~130 us back to back: cold caches and
branch predictors), and a wake-up from the halt was late by up to ~1 ms at p99; with
the request the same step after a 1 ms sleep is ~160 us and the wake-ups ~5 us late.

Pushes are forwarded to the fake robot as ``sim_command_t`` (published from the loop
thread, so in lock-step they precede the next SYNC); the operator's push is acked
when the simulator acks (or refused after ``lcm.sim_ack_timeout_s``).

Operator commands pass the lease first (``hil.operator_lease``): anyone may e-stop;
stand, walk, stop, clear and push only from the operator holding the lease, which
its heartbeats keep alive. When it expires while the robot walks, the robot stops
and stands (``operator.on_lease_loss = "stop"``) or goes to FAULT ("damping"); the
transition's reason says so. With ``lcm.hmac_key_file`` every command but an e-stop
must carry the key's HMAC tag. The LCM URL's ttl may not exceed ``lcm.max_ttl``.
Commands of the ``--script`` (a file on this machine) bypass the lease.

SIGINT / SIGTERM => SHUTDOWN: ``stop_cycles`` safe ticks, then DAMPING until every
driver reports it (bounded), then exit. Exit codes: 0 clean stop, 1 error (start-up
or an exception in the loop: safe commands first, best effort), 2 bad arguments or
configuration, 3 the process ended in FAULT (the state when the shutdown began),
130 interrupted (a KeyboardInterrupt that got past the handler). The last stdout
line is a JSON summary (with per-device health).
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")   # tiny matrices: BLAS threads only add jitter

import argparse  # noqa: E402
import ctypes  # noqa: E402
import ctypes.util  # noqa: E402
import dataclasses  # noqa: E402
import gc  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable, Sequence  # noqa: E402

import numpy as np  # noqa: E402

from robot.config import ConfigError  # noqa: E402
from hil.control.controller import ControllerError, WalkingController  # noqa: E402
from hil.control.params import ControllerParams  # noqa: E402
from robot.types import JointCommands, SensorData  # noqa: E402
from hil.process_config import (CLOCKS, LIMITS, LcmSpec, LoadedConfig, LoopSpec,  # noqa: E402,F401
                                ProcessConfig, RealtimeSpec, check_lcm_url,
                                effective_rx_deadline_ms, load_process_config, read_hmac_key,
                                url_ttl)
from hil.operator_lease import LeaseGate  # noqa: E402
from hil.operator import Observation, Script, ScriptEntry, ScriptError, load_script  # noqa: E402
from hil.safety import SafetyMonitor  # noqa: E402
from hil.state_machine import (Decision, Output, State, StateMachine,  # noqa: E402
                               Transition)
from lcmtypes import channels, codec  # noqa: E402
from lcmtypes.hubo_lcm import command_ack_t  # noqa: E402
from lcmtypes.messages import (LEASE_COMMANDS, ControllerStatus, LoopStats,  # noqa: E402
                               LoopTiming, OperatorCommand, OperatorCommandKind, SimCommand,
                               SimCommandKind)





# =====================================================================  timing
class Histogram:
    """Durations in microseconds: 1-us bins up to ``fine_us``, 100-us bins up to
    ``max_us`` (above: the last bin; the maximum is kept exactly). O(1) per sample;
    percentiles on demand from one cumulative sum (~6000 bins: ~10 us)."""

    COARSE_US = 100

    def __init__(self, fine_us: int = 5000, max_us: int = 100_000):
        self.fine = fine_us
        self.nbins = fine_us + (max_us - fine_us) // self.COARSE_US + 1
        self.h = np.zeros(self.nbins, dtype=np.int64)
        self.n = 0
        self.max = 0.0
        self.total = 0.0

    def _bin(self, us: float) -> int:
        if us < self.fine:
            return int(us) if us > 0 else 0
        i = self.fine + int((us - self.fine) // self.COARSE_US)
        return i if i < self.nbins else self.nbins - 1

    def _value(self, i: int) -> float:
        return float(i if i < self.fine else self.fine + (i - self.fine) * self.COARSE_US)

    def add(self, us: float) -> None:
        self.h[self._bin(us)] += 1
        self.n += 1
        self.total += us
        if us > self.max:
            self.max = us

    def percentiles(self, qs: Sequence[float]) -> list[float]:
        """Lower bin edges of the q-th percentiles (capped at the exact maximum)."""
        if self.n == 0:
            return [0.0 for _ in qs]
        c = np.cumsum(self.h)
        out = []
        for q in qs:
            i = int(np.searchsorted(c, max(1, math.ceil(q / 100.0 * self.n))))
            out.append(min(self._value(i), self.max))
        return out

    def percentile(self, q: float) -> float:
        return self.percentiles((q,))[0]

    def summary(self) -> dict:
        p50, p99 = self.percentiles((50, 99))
        return {"p50": p50, "p99": p99, "max": round(self.max, 1),
                "mean": round(self.total / self.n, 1) if self.n else 0.0}


LATE_WAKEUP_US = 500.0   # a wake-up this late: the CPU was not given to the loop in time
DESCHEDULED_US = 300.0   # a tick whose wall time exceeds its thread's CPU time by more: the
#                          thread was not run in between (it does not block in real time)
OVERRUN_TIMES = 1000     # wake-up times of the first overruns, in the summary (benchmarks
#                          line them up with the machine's steal time)


class LoopTimer:
    """Per-tick statistics. ``late_wakeups`` / ``overruns_after_late_wakeup`` and
    ``descheduled`` / ``overruns_while_descheduled`` only attribute: an overrun of a
    tick that started more than ``LATE_WAKEUP_US`` late after a real sleep, or whose
    thread got more than ``DESCHEDULED_US`` less CPU time than wall time (the loop
    thread does not block in real time: it busy-polls the drain and takes the GIL
    back within the switch interval), was caused by the machine not running a
    SCHED_FIFO thread on its own CPU -- on a VM, the host -- and is still an
    overrun."""

    def __init__(self):
        self.busy = Histogram()        # wake-up .. end of the tick's work
        self.compute = Histogram()     # control core + safety (only when it runs)
        self.lateness = Histogram()    # wake-up after the absolute deadline (real time)
        self.overruns = 0
        self.skipped = 0               # whole periods skipped after an overrun
        self.late_wakeups = 0          # slept, and woke more than LATE_WAKEUP_US after the deadline
        self.late_overruns = 0         # overruns of those ticks (counted in overruns too)
        self.descheduled = 0           # ticks whose thread was not run for > DESCHEDULED_US
        self.descheduled_overruns = 0  # overruns of those ticks (counted in overruns too)
        self.not_run_overruns = 0      # overruns of ticks late or descheduled (either, once)
        self.preempted = 0             # ticks in which the guest kernel preempted the thread
        #                                (involuntary switches: RT throttling, a higher
        #                                priority); a host stall does not show here
        self.overrun_at: list[tuple[int, int]] = []   # first OVERRUN_TIMES: (CLOCK_MONOTONIC
        #   ns of the wake-up, flags: 1 = thread not run, 2 = started at once because the
        #   tick before ended after this one's deadline: a follow-on of that overrun)
        self.gc_runs = 0
        self.ticks = 0
        self.worst: list[tuple[float, int]] = []   # (busy us, tick) of the slowest ticks

    def note(self, busy_us: float, tick: int) -> None:
        """Keep the 5 slowest ticks (cheap: only when a tick beats the fifth)."""
        w = self.worst
        if len(w) < 5 or busy_us > w[-1][0]:
            w.append((round(busy_us, 1), tick))
            w.sort(reverse=True)
            del w[5:]

    def loop_stats(self) -> LoopStats:
        b, lt = self.busy, self.lateness
        b50, b99 = b.percentiles((50, 99))
        return LoopStats(self.ticks, b50, b99, b.max, lt.percentile(99), lt.max, self.overruns)

    def summary(self) -> dict:
        return {"ticks": self.ticks, "busy_us": self.busy.summary(),
                "compute_us": self.compute.summary(), "lateness_us": self.lateness.summary(),
                "overruns": self.overruns,
                "overrun_pct": round(100.0 * self.overruns / self.ticks, 4) if self.ticks else 0.0,
                "late_wakeups": self.late_wakeups, "late_wakeup_us": LATE_WAKEUP_US,
                "overruns_after_late_wakeup": self.late_overruns,
                "descheduled_ticks": self.descheduled, "descheduled_us": DESCHEDULED_US,
                "overruns_while_descheduled": self.descheduled_overruns,
                "overruns_thread_not_run": self.not_run_overruns,
                "ticks_preempted_in_guest": self.preempted,
                "overrun_at_ns": self.overrun_at,
                "skipped_periods": self.skipped, "gc_runs": self.gc_runs,
                "slowest_ticks": [{"tick": k, "busy_us": b} for b, k in self.worst]}


_libc = None


def _libc_handle():
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    return _libc


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


CLOCK_MONOTONIC, TIMER_ABSTIME = 1, 1
LATE_WAKEUP_NS = int(LATE_WAKEUP_US * 1000)
DESCHEDULED_NS = int(DESCHEDULED_US * 1000)


class AbsoluteSleeper:
    """Sleep until an absolute CLOCK_MONOTONIC time (``time.monotonic_ns`` base):
    ``clock_nanosleep(TIMER_ABSTIME)`` via ctypes (GIL released), ``time.sleep`` if
    that is unavailable; optional busy-wait for the last ``spin_us``."""

    def __init__(self, spin_us: float = 0.0):
        self.spin_ns = int(spin_us * 1000)
        self._ts = _Timespec()
        try:
            self._fn = _libc_handle().clock_nanosleep
            self._fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec),
                                 ctypes.c_void_p]
            self._fn.restype = ctypes.c_int
        except (AttributeError, OSError):
            self._fn = None

    def sleep_until(self, deadline_ns: int) -> None:
        target = deadline_ns - self.spin_ns
        if self._fn is not None:
            ts = self._ts
            ts.tv_sec, ts.tv_nsec = divmod(target, 1_000_000_000)
            while self._fn(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == 4:  # EINTR
                if time.monotonic_ns() >= target:
                    break
        else:
            rem = (target - time.monotonic_ns()) / 1e9
            if rem > 0:
                time.sleep(rem)
        if self.spin_ns:
            while time.monotonic_ns() < deadline_ns:
                pass


def pin_helper_threads(cpu: int) -> str:
    """Pin every thread of this process but the calling one (the telemetry publisher,
    library threads) to ``cpu``. On the loop's CPU they run only while the loop
    sleeps or waits, and a helper holding the GIL is never preempted for long by a
    real-time task on another CPU (here the fake robot's, SCHED_FIFO): that would
    keep the loop from the GIL until the other task yields (priority inversion).
    Threads started later inherit the loop thread's affinity."""
    me = threading.get_native_id()
    done, failed = 0, []
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as e:
        return f"helper threads -> cpu {cpu}: cannot list threads ({e.strerror})"
    for tid in tids:
        if tid == me:
            continue
        try:
            os.sched_setaffinity(tid, {cpu})
            done += 1
        except OSError as e:
            failed.append(f"{tid}: {e.strerror}")
    return (f"helper threads -> cpu {cpu}: {done} ok" +
            (f", failed {'; '.join(failed)}" if failed else ""))


_cpu_latency_fd: int | None = None


def request_cpu_latency(us: int, path: str = "/dev/cpu_dma_latency") -> str:
    """Hold a PM QoS CPU latency request of ``us`` microseconds for the rest of the
    process (the kernel drops it when the file is closed, i.e. at exit, however the
    process ends). With 0 the cpuidle governor only picks the polling idle state: an
    idle CPU spins in the kernel's idle loop (any runnable task still runs at once)
    instead of halting, so on a VM the host does not take the physical CPU away
    between ticks and the loop wakes without an IPI. Costs CPU power, not latency.
    One report line: 'ok' or why not."""
    global _cpu_latency_fd
    import struct
    what = f"cpu latency {us} us"
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError as e:
        hint = " (needs root)" if e.errno in (1, 13) else ""
        return f"{what}: not permitted ({e.strerror}{hint}; {path})"
    try:
        os.write(fd, struct.pack("i", int(us)))
    except OSError as e:
        os.close(fd)
        return f"{what}: failed ({e.strerror}; {path})"
    if _cpu_latency_fd is not None:
        os.close(_cpu_latency_fd)      # the newer request replaces the older one
    _cpu_latency_fd = fd
    return f"{what}: ok ({path} held)"


def release_cpu_latency() -> None:
    """Drop the request of ``request_cpu_latency`` (exit does it too)."""
    global _cpu_latency_fd
    if _cpu_latency_fd is not None:
        os.close(_cpu_latency_fd)
        _cpu_latency_fd = None


def setup_realtime(spec: RealtimeSpec) -> list[str]:
    """Apply the real-time settings of ``spec`` to the calling thread / process;
    one report item per setting ('ok' or why not)."""
    out = []
    libc = _libc_handle()
    try:
        r = libc.prctl(29, ctypes.c_ulong(spec.timerslack_ns), ctypes.c_ulong(0),
                       ctypes.c_ulong(0), ctypes.c_ulong(0))  # PR_SET_TIMERSLACK
        out.append(f"timerslack {spec.timerslack_ns} ns: " + ("ok" if r == 0 else
                   f"failed ({os.strerror(ctypes.get_errno())})"))
    except AttributeError:
        out.append("timerslack: prctl unavailable")
    if spec.cpu >= 0:
        try:
            os.sched_setaffinity(0, {spec.cpu})
            out.append(f"cpu {spec.cpu}: ok")
        except OSError as e:
            out.append(f"cpu {spec.cpu}: failed ({e.strerror}; allowed: "
                       f"{sorted(os.sched_getaffinity(0))})")
    if spec.helper_cpu >= 0:
        out.append(pin_helper_threads(spec.helper_cpu))
    if spec.mlockall:
        r = libc.mlockall(1 | 2)   # MCL_CURRENT | MCL_FUTURE
        if r == 0:
            out.append("mlockall: ok")
        else:
            err = ctypes.get_errno()
            hint = " (needs CAP_IPC_LOCK or `ulimit -l unlimited`)" if err in (1, 12) else ""
            out.append(f"mlockall: not permitted ({os.strerror(err)}{hint})")
    if spec.fifo_priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(spec.fifo_priority))
            out.append(f"SCHED_FIFO {spec.fifo_priority}: ok")
        except PermissionError:
            out.append(f"SCHED_FIFO {spec.fifo_priority}: not permitted (needs CAP_SYS_NICE or "
                       "an rtprio limit in /etc/security/limits.conf); running SCHED_OTHER")
        except OSError as e:
            out.append(f"SCHED_FIFO {spec.fifo_priority}: failed ({e.strerror})")
    if spec.cpu_latency_us >= 0:
        out.append(request_cpu_latency(spec.cpu_latency_us))
    sys.setswitchinterval(spec.switch_interval_us * 1e-6)
    out.append(f"switchinterval {spec.switch_interval_us:g} us")
    return out


# =====================================================================  process
class ControllerProcess:
    """The loop's state and one tick (``tick``); ``run`` adds the clock.

    ``robot``: a ``hil.robot_io.RobotIO``; ``lc``: an LCM instance handled by this
    thread only (the publisher thread shares it for ``publish``)."""

    def __init__(self, cfg: ProcessConfig, params: ControllerParams, robot, lc, *,
                 script: Sequence[ScriptEntry] | None = None, clock: str | None = None,
                 controller: WalkingController | None = None,
                 out: Callable[[str], None] | None = None,
                 lease_clock: Callable[[], float] = time.monotonic,
                 hmac_key: bytes | None = None, estop_lc=None):
        from lcmtypes.command_channel import CommandReceiver
        from hil.lcm_bridge import TelemetryPublisher
        self.cfg = cfg
        self.clock = clock or cfg.loop.clock
        if self.clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, got {self.clock!r}")
        self.params = params
        self.rate_hz = cfg.loop.rate_hz
        self.dt = 1.0 / self.rate_hz
        self.robot = robot
        self.lc = lc
        self._print = out or (lambda s: print(s, flush=True))
        self.ctrl = controller or WalkingController(params)
        self.sm = StateMachine(cfg.state_machine, self.rate_hz,
                               sim_commands=cfg.lcm.sim_commands, log=self._on_transition)
        self.safety = SafetyMonitor(cfg.safety, params, self.ctrl.kin.q_lo, self.ctrl.kin.q_hi)
        self.timer = LoopTimer()
        self.publisher = TelemetryPublisher(
            lc, decimation=TelemetryPublisher.decimation_for(self.rate_hz,
                                                             cfg.lcm.telemetry_rate_hz),
            queue_size=cfg.lcm.queue_size)
        self.receiver = CommandReceiver(lc, auto_ack=False,
                                        max_per_poll=cfg.lcm.max_commands_per_tick,
                                        hmac_key=hmac_key)
        # e-stops on their own channel and LCM instance (lcmtypes.channels.ESTOP), drained
        # before anything else every tick
        self.estop_receiver = None if estop_lc is None else CommandReceiver(
            estop_lc, channel=channels.ESTOP, auto_ack=False, estop_only=True,
            max_per_poll=cfg.lcm.max_commands_per_tick)
        self.lease = LeaseGate(cfg.operator.lease_timeout_s, lease_clock)
        self.lease_events: list[str] = []
        self._walk_lease = 0              # the lease the current walk was commanded under
        self.commands_refused = 0
        self._sim_ack_sub = lc.subscribe(channels.SIM_ACK, self._on_sim_ack)
        self.script = Script(script) if script else None
        self._safe = JointCommands.safe()
        self.tick_index = 0
        self.t = 0.0
        self._status_every = max(1, int(round(self.rate_hz / cfg.lcm.status_rate_hz)))
        self._shutdown_reason: str | None = None
        self._shutdown_wall: float | None = None
        sp = cfg.state_machine
        self._shutdown_wall_limit = 2.0 * (sp.stop_cycles / self.rate_hz + sp.shutdown_timeout_s) + 1.0
        self._sim_seq = 0
        self._sim_ids = (time.time_ns() // 1000) & 0x3FFFFFFFFFFF
        self._pending_push: dict[int, tuple[int, float, str]] = {}
        self._last_timing = LoopTiming()
        self._support = 0
        self._support_since = 0.0
        self.last_cmd: JointCommands = self._safe
        self.last_sensors: SensorData | None = None
        self.ran_control = False
        self.commands_handled = 0
        self.warmed_up = False
        self.warmup_ms = 0.0
        self._untimed = False
        self.exit_code = 0
        self.fault_count = 0
        self.state_at_shutdown: State | None = None

    # ----------------------------------------------------------- logging
    def _on_transition(self, tr: Transition) -> None:
        self._print(f"hil controller: {tr}")
        if tr.dst is State.FAULT:
            self.fault_count += 1

    def request_shutdown(self, reason: str) -> None:
        if self._shutdown_reason is None:
            self._shutdown_reason = reason

    # ----------------------------------------------------------- one tick
    def tick(self) -> bool:
        """Run one tick at controller time ``tick_index * dt``; False once the state
        machine has reached EXIT (this tick's safe command was still sent)."""
        t = self.t = self.tick_index * self.dt
        sm, robot = self.sm, self.robot
        sm.begin_tick(self.tick_index, t)
        s = robot.read(t)                                          # 1-3
        self.last_sensors = s
        if self._shutdown_reason is not None:
            if self.state_at_shutdown is None:
                self.state_at_shutdown = sm.state
            sm.shutdown(self._shutdown_reason)
        # 6a: state bookkeeping and input checks
        state = sm.state
        if state is State.INIT:
            act = sm.update_init(robot.all_fresh(), robot.latched(fresh_only=True),
                                 robot.missing())
            if act.clear:
                self._print(f"hil controller: init: clearing latched watchdog TIMEOUT on "
                            f"{', '.join(act.clear)}")
                robot.clear_faults(act.clear)
            if not self.warmed_up and sm.state is State.INIT and robot.all_fresh():
                self._warm_up(s)
        elif sm.monitored:
            why = self.safety.check_devices(robot) or self.safety.check_sensors(
                s, continuity=sm.output is Output.CONTROL)
            if why:
                sm.fault(why)
        if sm.state in (State.SHUTDOWN, State.DAMPING):
            sm.update_shutdown(robot.all_damping())
            if self._shutdown_wall is None:
                self._shutdown_wall = time.monotonic()
            elif sm.state is not State.EXIT and time.monotonic() - self._shutdown_wall > \
                    self._shutdown_wall_limit:
                sm.force_exit(f"shutdown took more than {self._shutdown_wall_limit:.1f} s of wall "
                              "time (is the robot answering?)")
        cmd = self._safe
        self.ran_control = False
        if sm.output is Output.CONTROL:                            # 4-5, 6b
            if sm.controller_reset:
                self.ctrl.reinitialize()           # re-initialise from this sample
                self.safety.reset()
            intent = sm.take_intent()
            c0 = time.perf_counter_ns()
            try:
                c = self.ctrl.step(s, intent)
            except ControllerError as e:
                sm.fault(f"controller: {e}")
            except Exception as e:  # noqa: BLE001 - IK / numerics: fail safe, keep running
                sm.fault(f"controller exception: {type(e).__name__}: {e}")
            else:
                why = self.safety.check_output(s, c, self.ctrl.telemetry)
                if why:
                    sm.fault(why)
                else:
                    sm.after_control(self.ctrl.walking)
                    cmd = c
                    self.ran_control = True
            self.timer.compute.add((time.perf_counter_ns() - c0) * 1e-3)
        try:                                                       # 7
            robot.write(cmd)
        except ValueError as e:       # the encoder refuses NaN/inf: nothing half-sent
            sm.fault(f"command not encodable: {e}")
            cmd = self._safe
            self.ran_control = False
            robot.write(cmd)
        self.last_cmd = cmd
        # 8: telemetry, status, commands, script
        if self.ran_control:
            tel = self.ctrl.telemetry
            self.publisher.submit(tel, s, self._last_timing, tick=self.tick_index)
            if tel.support != self._support:
                self._support, self._support_since = tel.support, t
        if self.tick_index % self._status_every == 0:
            self.publish_status()
        if self.estop_receiver is not None:
            for oc in self.estop_receiver.poll():
                self.handle_command(oc, source="lcm")
        lost = self.lease.expire()
        if lost is not None:
            self._on_lease_lost(lost.lease_id,
                                f"operator lease lost: no heartbeat from "
                                f"{lost.operator or 'the operator'} (lease {lost.lease_id}) for "
                                f"{self.lease.timeout_s:g} s")
        for oc in self.receiver.poll():
            self.handle_command(oc, source="lcm")
        if self._pending_push:
            self._expire_pushes()
        if self.script is not None and not self.script.done:
            self._run_script()
        if self.cfg.loop.duration_s and t >= self.cfg.loop.duration_s:
            self.request_shutdown(f"duration {self.cfg.loop.duration_s:g} s reached")
        self.tick_index += 1
        return not sm.done

    def _warm_up(self, s: SensorData) -> None:
        """First calls of the core are slow (lazy imports, caches): run it once on an
        INIT sample so the first STAND tick keeps its deadline; then re-initialise."""
        self.warmed_up = True
        w0 = time.perf_counter()
        try:
            for _ in range(3):
                self.ctrl.step(s, self.sm.take_intent())
        except Exception:  # noqa: BLE001 - only warming caches
            pass
        self.ctrl.reinitialize()
        self.warmup_ms = (time.perf_counter() - w0) * 1e3
        self._untimed = True       # this INIT tick is not part of the loop statistics

    # ----------------------------------------------------------- commands
    def _on_lease_lost(self, lease_id: int, why: str) -> None:
        """The dead-man: a walk commanded under the lost lease stops (a walk of the
        ``--script``, a file on this machine, is not the operator's to stop)."""
        action = self.cfg.operator.on_lease_loss
        mine = lease_id != 0 and lease_id == self._walk_lease
        changed = self.sm.lease_lost(why, action) if mine else False
        what = ("stopping" if action == "stop" else "FAULT") if changed else \
            f"no change ({self.sm.state.value})"
        msg = f"[tick {self.tick_index} t={self.t:.3f}] {why}: {what}"
        if len(self.lease_events) < 64:
            self.lease_events.append(msg)
        self._print(f"hil controller: {msg}")

    def _lease_command(self, oc: OperatorCommand, source: str) -> Decision | None:
        """The lease's verdict on an LCM command: a refusal (acked here), the answer
        to take / release / heartbeat, or None to go on to the state machine."""
        v = self.lease.admit(oc)
        k = oc.command
        if not v.ok:
            self.commands_refused += 1
            if k is not OperatorCommandKind.HEARTBEAT or self.lease.refused % 50 == 1:
                self._print(f"hil controller: [tick {self.tick_index} t={self.t:.3f}] {source} "
                            f"{k.value} from {oc.operator or '?'}: REFUSED ({v.reason})")
            self.receiver.ack(oc, False, v.reason)
            return Decision(False, v.reason)
        if k in LEASE_COMMANDS:
            if k is OperatorCommandKind.TAKE and v.reason.endswith("taken"):
                self._print(f"hil controller: [tick {self.tick_index} t={self.t:.3f}] operator "
                            f"{oc.operator or '?'} took the lease ({oc.lease_id})")
            if k is OperatorCommandKind.RELEASE:
                self._print(f"hil controller: [tick {self.tick_index} t={self.t:.3f}] operator "
                            f"{oc.operator or '?'} released the lease")
                self._on_lease_lost(oc.lease_id,
                                    f"operator lease released by {oc.operator or 'the operator'}")
            if k is not OperatorCommandKind.HEARTBEAT:   # heartbeats: answered only if refused
                self.receiver.ack(oc, True, v.reason)
            return Decision(True, v.reason)
        return None

    def handle_command(self, oc: OperatorCommand, source: str = "lcm") -> Decision:
        if source == "lcm":
            gated = self._lease_command(oc, source)
            if gated is not None:
                return gated
        d = self.sm.command(oc)
        self.commands_handled += 1
        if d.accepted and oc.command is OperatorCommandKind.WALK:
            self._walk_lease = oc.lease_id if source == "lcm" else 0
        if d.estop_frame:
            self.robot.estop()
        if d.clear_faults:
            self.robot.clear_faults()
        what = oc.command.value
        if oc.command is OperatorCommandKind.WALK:
            what += f" steps={oc.steps} step_length={oc.step_length:g}"
        elif oc.push is not None:
            what += f" {oc.push.impulse_ns:g} Ns {oc.push.direction} {oc.push.duration_s:g} s"
        if d.forward_push and d.accepted:
            rid = self._forward_push(oc, source)
            self._print(f"hil controller: [tick {self.tick_index} t={self.t:.3f}] {source} {what}: "
                        f"forwarded to the simulator (sim request {rid})")
            return d
        self._print(f"hil controller: [tick {self.tick_index} t={self.t:.3f}] {source} {what}: "
                    + ("accepted" if d.accepted else "REFUSED") + (f" ({d.reason})" if d.reason else ""))
        if source == "lcm":
            self.receiver.ack(oc, d.accepted, d.reason)   # (one ack channel for both receivers)
            if not d.accepted:
                self.commands_refused += 1
        return d

    def _forward_push(self, oc: OperatorCommand, source: str) -> int:
        self._sim_ids += 1
        rid = self._sim_ids
        sc = SimCommand(SimCommandKind.PUSH, rid, oc.push)
        self._sim_seq += 1
        # from the loop thread: in lock-step it precedes the next SYNC on the wire
        self.lc.publish(channels.SIM_COMMAND, codec.sim_command_to_lcm(sc, seq=self._sim_seq).encode())
        self._pending_push[rid] = (oc.request_id, time.monotonic() + self.cfg.lcm.sim_ack_timeout_s,
                                   source)
        return rid

    def _on_sim_ack(self, channel: str, data: bytes) -> None:
        try:
            a = codec.ack_from_lcm(command_ack_t.decode(data))
        except Exception:  # noqa: BLE001
            return
        p = self._pending_push.pop(a.request_id, None)
        if p is None:
            return
        op_rid, _, source = p
        why = a.reason or "applied by the simulator"
        self._print(f"hil controller: [tick {self.tick_index} t={self.t:.3f}] push: simulator "
                    + ("accepted" if a.accepted else "REFUSED") + f" ({why})")
        if source == "lcm":
            self.receiver.ack(op_rid, a.accepted, why)

    def _expire_pushes(self) -> None:
        now = time.monotonic()
        for rid, (op_rid, deadline, source) in list(self._pending_push.items()):
            if now > deadline:
                del self._pending_push[rid]
                why = (f"push refused: no simulator answered on {channels.SIM_ACK} within "
                       f"{self.cfg.lcm.sim_ack_timeout_s:g} s")
                self._print(f"hil controller: {why}")
                if source == "lcm":
                    self.receiver.ack(op_rid, False, why)

    def _run_script(self) -> None:
        tel = self.ctrl.telemetry
        o = Observation(self.t, self.sm.state.value, self.ctrl.steps_completed, tel.support,
                        self._support_since, self.sm.entered_t)
        for e in self.script.poll(o):
            if e.command == "shutdown":
                self._print(f"hil controller: [tick {self.tick_index} t={self.t:.3f}] script shutdown")
                self.request_shutdown("script: shutdown")
                continue
            self.handle_command(e.operator_command(), source="script")

    # ----------------------------------------------------------- status
    def status(self) -> ControllerStatus:
        h = self.lease.live()
        malformed = getattr(self.robot, "frames_malformed", None)
        return ControllerStatus(self.sm.state.value, self.sm.state_code, self.sm.fault_reason,
                                self.robot.status_devices(), self.timer.loop_stats(), self.t,
                                self.tick_index, self.publisher.stats.dropped,
                                malformed() if malformed is not None else 0,
                                h.lease_id if h else 0, h.operator if h else "",
                                self.lease.age_s() if h else 0.0, self.commands_refused,
                                self.receiver.stats.auth_failures,
                                str(self.sm.transitions[-1]) if self.sm.transitions else "")

    def publish_status(self) -> None:
        self.publisher.submit_status(self.status())

    def summary(self) -> dict:
        return {"state": self.sm.state.value, "fault_reason": self.sm.fault_reason,
                "faults": self.fault_count, "t": round(self.t, 4), "clock": self.clock,
                "rate_hz": self.rate_hz, "steps_completed": self.ctrl.steps_completed,
                "transitions": [str(tr) for tr in self.sm.transitions[-50:]],
                "loop": self.timer.summary(), "telemetry": dataclasses.asdict(self.publisher.stats),
                "commands": dataclasses.asdict(self.receiver.stats),
                "commands_refused": self.commands_refused, "lease_events": self.lease_events,
                "devices": self._device_summary(), "exit_code": self.exit_code}

    def _device_summary(self) -> list[dict]:
        """Per device: age, missed samples, decode errors, conflicts, the latched fault."""
        health = getattr(self.robot, "health", None)
        if health is None:
            return []
        try:
            h = health()
        except Exception as e:  # noqa: BLE001 - the summary must still be printed
            return [{"error": f"{type(e).__name__}: {e}"}]
        latched = {m.joint: m for m in h.motors}
        out = []
        for d in h.devices:
            row = {"device": d.label, "bus": d.bus, "age_ticks": d.age_ticks,
                   "missed_ticks": d.missed_ticks, "stale_frames": d.stale_frames,
                   "duplicate_frames": d.duplicate_frames, "decode_errors": d.decode_errors,
                   "conflicts": getattr(d, "conflicts", 0)}
            m = latched.get(d.label)
            if m is not None:
                row["mode"] = m.mode.name
                row["last_fault"] = m.fault.name if m.latched else "NONE"
            out.append(row)
        return out

    # ----------------------------------------------------------- the loop
    def run(self, max_ticks: int = 0, rt_report: Callable[[list[str]], None] | None = None) -> int:
        """Tick until EXIT (or ``max_ticks``); returns the exit code."""
        rt = self.cfg.realtime
        gc_on = rt.gc_freeze and rt.enabled
        if self.clock == "realtime" and rt.enabled:
            report = setup_realtime(rt)
            if rt_report:
                rt_report(report)
        elif rt.enabled:   # lock-step: only the GIL hand-back (the publisher thread)
            sys.setswitchinterval(rt.switch_interval_us * 1e-6)
        if gc_on:
            gc.collect()
            gc.freeze()
            gc.disable()
        timer = self.timer
        try:
            if self.clock == "lockstep":
                self._run_lockstep(max_ticks, gc_on)
            else:
                self._run_realtime(max_ticks, gc_on)
        except BaseException as e:  # noqa: BLE001 - any exception => stop commands
            self.exit_code = EXIT_ERROR if not isinstance(e, KeyboardInterrupt) else EXIT_INTERRUPTED
            self._print(f"hil controller: exception in the loop: {type(e).__name__}: {e}")
            if not isinstance(e, KeyboardInterrupt):
                self._print(traceback.format_exc().rstrip())
            self._emergency_stop()
        finally:
            if gc_on:
                gc.enable()
                gc.unfreeze()
        del timer
        ended = self.state_at_shutdown or self.sm.state
        if self.exit_code == 0 and ended is State.FAULT:
            self.exit_code = EXIT_FAULT
        return self.exit_code

    def _emergency_stop(self) -> None:
        n = self.cfg.state_machine.stop_cycles
        for _ in range(n):
            try:
                self.robot.read(self.t)
                self.robot.write(self._safe)
            except Exception:  # noqa: BLE001 - best effort
                try:
                    self.robot.write(self._safe)
                except Exception:  # noqa: BLE001
                    break
        self._print(f"hil controller: {n} stop cycles sent after the exception")

    def _run_lockstep(self, max_ticks: int, gc_on: bool) -> None:
        timer = self.timer
        every = self.cfg.realtime.gc_every_ticks
        clock = time.perf_counter_ns
        last = clock()
        running = True
        while running:
            running = self.tick()
            now = clock()
            if self._untimed:
                self._untimed = False
                last = now
                continue
            timer.busy.add((now - last) * 1e-3)
            timer.note((now - last) * 1e-3, self.tick_index - 1)
            timer.lateness.add(0.0)
            timer.ticks += 1
            self._last_timing = LoopTiming(0.0, (now - last) * 1e-3, 0)
            if gc_on and timer.ticks % every == 0:
                gc.collect(0)
                timer.gc_runs += 1
                now = clock()
            last = now
            if max_ticks and timer.ticks >= max_ticks:
                break

    def _run_realtime(self, max_ticks: int, gc_on: bool) -> None:
        timer = self.timer
        rt = self.cfg.realtime
        sleeper = AbsoluteSleeper(rt.spin_us)
        period = int(round(1e9 / self.rate_hz))
        gc_slack = int(rt.gc_slack_us * 1000)
        every = rt.gc_every_ticks
        now_ns = time.monotonic_ns
        cpu_ns = time.thread_time_ns
        import resource
        rusage, RUSAGE_THREAD = resource.getrusage, resource.RUSAGE_THREAD
        last_nivcsw = rusage(RUSAGE_THREAD).ru_nivcsw
        t0 = now_ns() + period
        deadline = t0
        running = True
        since_gc = 0
        while running:
            slept = deadline > now_ns()       # (else the last tick ended after this deadline)
            sleeper.sleep_until(deadline)
            wake = now_ns()
            cpu0 = cpu_ns()
            late = wake - deadline
            # controller time is the deadline's, so skipped periods advance it too
            self.tick_index = (deadline - t0) // period
            running = self.tick()
            end = now_ns()
            busy = end - wake
            off_cpu = busy - (cpu_ns() - cpu0)
            nivcsw = rusage(RUSAGE_THREAD).ru_nivcsw
            if nivcsw != last_nivcsw:
                timer.preempted += 1
                last_nivcsw = nivcsw
            deadline += period
            if self._untimed:                           # the warm-up tick: re-anchor
                self._untimed = False
                n = max(0, (end - deadline) // period + 1)
                deadline += n * period
                continue
            timer.busy.add(busy * 1e-3)
            timer.note(busy * 1e-3, self.tick_index - 1)
            timer.lateness.add(late * 1e-3)
            timer.ticks += 1
            late_start = slept and late > LATE_WAKEUP_NS
            if late_start:
                timer.late_wakeups += 1
            descheduled = off_cpu > DESCHEDULED_NS
            if descheduled:
                timer.descheduled += 1
            if end > deadline:
                timer.overruns += 1
                if len(timer.overrun_at) < OVERRUN_TIMES:
                    timer.overrun_at.append((wake, int(late_start or descheduled)
                                             | (2 if not slept else 0)))
                if late_start:
                    timer.late_overruns += 1
                if descheduled:
                    timer.descheduled_overruns += 1
                if late_start or descheduled:
                    timer.not_run_overruns += 1
                if end > deadline + period:             # whole periods lost: skip them
                    n = (end - deadline) // period
                    deadline += n * period
                    timer.skipped += n
            self._last_timing = LoopTiming(late * 1e-3, busy * 1e-3, timer.overruns)
            since_gc += 1
            if gc_on and since_gc >= every and deadline - now_ns() > gc_slack:
                gc.collect(0)
                timer.gc_runs += 1
                since_gc = 0
            if max_ticks and timer.ticks >= max_ticks:
                break

    def close(self) -> None:
        try:
            self.publish_status()
            self.publisher.close(2.0)
        finally:
            self.receiver.close()
            if self.estop_receiver is not None:
                self.estop_receiver.close()
            if self._sim_ack_sub is not None:
                self.lc.unsubscribe(self._sim_ack_sub)
                self._sim_ack_sub = None


# =====================================================================  main
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_FAULT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller_process.toml"


def build_parser() -> argparse.ArgumentParser:
    from robot.options import ArgParser, float_arg, int_arg, lcm_url_arg, path_arg
    ap = ArgParser(prog="hil controller", description="fixed-rate controller process "
                                 "over the CAN buses (read, estimate, control, safety, write, LCM); "
                                 "exit 0 clean stop, 1 error, 2 bad arguments/config, 3 ended in "
                                 "FAULT, 130 interrupted")
    ap.add_argument("--config", type=path_arg("file"), default=DEFAULT_CONFIG)
    ap.add_argument("--clock", choices=CLOCKS, default=None, help="override loop.clock")
    ap.add_argument("--buses", type=path_arg("file"), default=None,
                    help="override the bus config file")
    ap.add_argument("--port-base", type=int_arg(1024, 65000), default=None,
                    help="udp_multicast buses on ports BASE, BASE+1, ... (unique per run)")
    ap.add_argument("--lcm-url", type=lcm_url_arg(255), default=None,
                    help="override lcm.url (its ttl at most lcm.max_ttl)")
    ap.add_argument("--script", type=path_arg("file"), default=None,
                    help="TOML command script (see hil.operator)")
    ap.add_argument("--duration", type=float_arg(0.0, 1e7, "s"), default=None,
                    help="override loop.duration_s")
    ap.add_argument("--max-ticks", type=int_arg(0, 10**12), default=0)
    ap.add_argument("--telemetry-rate", type=float_arg(0.1, 2000.0, "Hz"),
                    default=None, help="override lcm.telemetry_rate_hz")
    ap.add_argument("--no-rt", action="store_true", help="skip the real-time set-up")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))

    def say(line: str) -> None:
        """stdout, which may be closed under us (a killed `hil run`): the shutdown and
        its stop cycles must go on without it."""
        try:
            print(line, flush=True)
        except (BrokenPipeError, ValueError):
            try:
                sys.stdout = open(os.devnull, "w")
            except OSError:
                pass
    try:
        lc_cfg = load_process_config(a.config, clock=a.clock,
                                     buses=None if a.buses is None else str(a.buses))
        cfg = lc_cfg.process
        lcm_spec = cfg.lcm
        if a.lcm_url is not None:
            lcm_spec = dataclasses.replace(lcm_spec, url=a.lcm_url)
        if a.telemetry_rate is not None:
            lcm_spec = dataclasses.replace(lcm_spec, telemetry_rate_hz=a.telemetry_rate)
        loop = cfg.loop
        if a.duration is not None:
            loop = dataclasses.replace(loop, duration_s=a.duration)
        rt = cfg.realtime
        if a.no_rt:
            rt = dataclasses.replace(rt, enabled=False)
        cfg = dataclasses.replace(cfg, lcm=lcm_spec, loop=loop, realtime=rt)
        url = check_lcm_url(channels.resolve_url(cfg.lcm.url or None), cfg.lcm.max_ttl,
                            "--lcm-url" if a.lcm_url is not None else "lcm.url")
        hmac_key = (read_hmac_key(cfg.lcm.hmac_key_file, "lcm.hmac_key_file")
                    if cfg.lcm.hmac_key_file else None)
        script = load_script(a.script) if a.script else None
        buses = lc_cfg.buses
        if a.port_base is not None:
            buses = buses.with_ports(a.port_base)
        deadline = effective_rx_deadline_ms(cfg, buses.host.rx_deadline_ms)
        host = dataclasses.replace(buses.host, rx_deadline_ms=deadline)
        if cfg.loop.clock == "realtime" and cfg.realtime.enabled:
            host = dataclasses.replace(host, rx_spin_ms=cfg.realtime.rx_spin_us * 1e-3)
        buses = dataclasses.replace(buses, host=host)
    except (ConfigError, ScriptError, ValueError) as e:
        print(f"hil controller: error: {e}", file=sys.stderr)
        return EXIT_USAGE

    import can
    import lcm

    from drivers.robot_bus import RobotBus
    from hil.robot_io import CanRobotIO
    try:
        bus = RobotBus(buses)
    except (can.CanError, OSError) as e:
        print(f"hil controller: error: {e}", file=sys.stderr)
        return EXIT_ERROR
    robot = CanRobotIO(bus)
    proc = None
    try:
        try:
            lc, estop_lc = lcm.LCM(url), lcm.LCM(url)
        except (RuntimeError, OSError) as e:
            print(f"hil controller: error: cannot open LCM on {url!r}: {e}", file=sys.stderr)
            return EXIT_ERROR
        proc = ControllerProcess(cfg, lc_cfg.params, robot, lc, script=script, out=say,
                                 hmac_key=hmac_key, estop_lc=estop_lc)
        from robot.multicast import confine_process_sockets
        # after the subscriptions and the buses exist; a ttl-0 URL: nothing may come in
        # from another interface either
        confined = confine_process_sockets(loopback_only=url_ttl(url) == 0)
        say(f"hil controller: ready clock={proc.clock} rate={cfg.loop.rate_hz:g}Hz "
            f"buses={','.join(b.name for b in buses.buses)} rx_deadline={deadline:g}ms lcm={url} "
            f"d_inf={proc.safety.d_inf:.3f}m cp_fall={proc.safety.cp_limit:.3f}m "
            f"lease_timeout={cfg.operator.lease_timeout_s:g}s "
            f"auth={'hmac-sha256' if hmac_key else 'off'} multicast_all=off({confined} sockets)"
            + (f" script={len(script)} entries" if script else ""))
        if proc.clock == "lockstep":
            say("hil controller: real-time set-up skipped (lock-step clock)")
        elif not cfg.realtime.enabled:
            say("hil controller: real-time set-up skipped (--no-rt / realtime.enabled = false)")

        def on_signal(signum, frame):
            proc.request_shutdown(f"signal {signal.Signals(signum).name}")

        for sg in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sg, on_signal)
        rc = proc.run(a.max_ticks, rt_report=lambda r: say("hil controller: real-time: " + "; ".join(r)))
    finally:
        if proc is not None:
            proc.close()
        robot.close()
    say(json.dumps(proc.summary(), separators=(",", ":")))
    return rc


if __name__ == "__main__":   # run the importable module (typed config needs its globals)
    from hil.controller_process import main as _main
    sys.exit(_main())
