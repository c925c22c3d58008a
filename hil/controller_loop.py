"""The controller process's loop state and its tick (DESIGN §1).

One thread runs the loop; ``ControllerProcess.tick`` is four named phases::

    s   = self._sense(t)       # 1-3: robot.read(t): SYNC on every bus, drain the feedback
                               #      of this tick (bounded by the receive deadline), decode;
                               # 6a:  state machine bookkeeping, input safety checks (stale
                               #      devices, latched driver faults, non-finite samples)
    cmd = self._control(s)     # 4-5: in STAND / WALK / STOPPING only WalkingController.step;
                               # 6b:  output safety checks (limits, fall); any fault => FAULT
                               #      and this very tick's command is JointCommands.safe()
    self._write(cmd)           # 7:   the commands of this tick, before the next SYNC
    self._communicate(s, t)    # 8:   telemetry to the publisher thread (decimated, never
                               #      blocks), status at lcm.status_rate_hz, e-stops, the
                               #      lease's dead-man, operator commands drained and acked,
                               #      simulator acks, script entries

Step 9, what starts the next tick, is the clock's (``hil.loop_clock``). The tick
includes the wait for the feedback: SYNC at the start of the tick, so the samples
are as fresh as the devices answer, and the wait is inside the tick the overrun is
measured on. The one INIT tick that warms the core up (first calls are slow) is left
out of the statistics and reported as ``warmup_ms``.

Read-only (``read_only=True``, ``hil controller --read-only``): the state
machine never enables (``hil.state_machine``); in READY the core still steps on
every sample for its estimate and telemetry (eq. 20), its joint commands are
discarded, and ``_write`` sends nothing but ``JointCommands.safe()`` in any state.

SIGINT / SIGTERM (``request_shutdown``) => SHUTDOWN: ``stop_cycles`` safe ticks, then
DAMPING until every driver reports it (bounded, also in wall time), then EXIT. An
exception in the loop: ``stop_cycles`` safe commands, best effort (``run``).
"""
from __future__ import annotations

import dataclasses
import sys
import time
import traceback
from typing import Callable, Sequence

from hil.control.controller import ControllerError, WalkingController
from hil.control.imu_latency import with_imu_carried_forward
from hil.control.params import ControllerParams
from hil.loop_clock import frozen_gc, run_lockstep, run_realtime
from hil.loop_timing import LoopTimer
from hil.operator_script import Observation, Script, ScriptEntry
from hil.operator_commands import OperatorCommands
from hil.operator_lease import LeaseGate
from hil.process_config import CLOCKS, ProcessConfig
from hil.realtime import setup_realtime
from hil.safety import SafetyMonitor
from hil.sim_push import PushForwarder
from hil.state_machine import Decision, Output, State, StateMachine, Transition
from lcmtypes import channels
from lcmtypes.messages import ControllerStatus, LoopTiming, OperatorCommand
from robot.types import JointCommands, SensorData

__all__ = ["ControllerProcess", "EXIT_OK", "EXIT_ERROR", "EXIT_USAGE", "EXIT_FAULT",
           "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_FAULT, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
WARMUP_STEPS = 3                   # core steps on an INIT sample before the first STAND tick
# asked every tick: module constants (an enum member is a class attribute look-up)
_INIT, _READY, _CONTROL = State.INIT, State.READY, Output.CONTROL
_STOP_STATES = (State.SHUTDOWN, State.DAMPING)
_clock_ns = time.perf_counter_ns


class ControllerProcess:
    """The loop's state and one tick (``tick``); ``run`` adds the clock.

    ``robot``: a ``hil.robot_io.RobotIO``; ``lc``: an LCM instance handled by this
    thread only (the publisher thread shares it for ``publish``)."""

    def __init__(self, cfg: ProcessConfig, params: ControllerParams, robot, lc, *,
                 script: Sequence[ScriptEntry] | None = None, clock: str | None = None,
                 controller: WalkingController | None = None,
                 out: Callable[[str], None] | None = None,
                 lease_clock: Callable[[], float] = time.monotonic,
                 hmac_key: bytes | None = None, estop_lc=None, read_only: bool = False):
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
        self.read_only = read_only = read_only or cfg.state_machine.read_only
        self.sm = StateMachine(cfg.state_machine, self.rate_hz, sim_commands=cfg.lcm.sim_commands,
                               read_only=read_only, log=self._on_transition)
        self.safety = SafetyMonitor(cfg.safety, params, self.ctrl.kin.q_lo, self.ctrl.kin.q_hi)
        self.timer = LoopTimer()
        self._open_lcm(hmac_key, estop_lc)
        self.lease = LeaseGate(cfg.operator.lease_timeout_s, lease_clock)
        self.pushes = PushForwarder(lc, cfg.lcm.sim_ack_timeout_s, self.receiver.ack,
                                    self._print, self._where)
        self.commands = OperatorCommands(self.sm, robot, self.lease, self.receiver, self.pushes,
                                         cfg.operator.on_lease_loss, self._print, self._where)
        self.script = Script(script) if script else None
        self._safe = JointCommands.safe()
        self.tick_index = 0
        self.t = 0.0
        self._status_every = max(1, int(round(self.rate_hz / cfg.lcm.status_rate_hz)))
        self._shutdown_reason: str | None = None
        self._shutdown_wall: float | None = None
        sp = cfg.state_machine
        # twice the stop cycles and the damping wait at the nominal rate, and a second
        self._shutdown_wall_limit = 2.0 * (sp.stop_cycles / self.rate_hz + sp.shutdown_timeout_s) + 1.0
        self.last_timing = LoopTiming()   # the last timed tick's (set by the clock)
        self._support = 0
        self._support_since = 0.0
        self.last_cmd: JointCommands = self._safe
        self.last_sensors: SensorData | None = None
        self.ran_control = False
        self.observed = False             # read-only: the core stepped for telemetry only
        self.observe_errors = 0
        self.warmed_up = False
        self.warmup_ms = 0.0
        self.untimed = False              # this tick is not part of the loop statistics
        self.exit_code = 0
        self.fault_count = 0
        self.state_at_shutdown: State | None = None
        self.tick_cost = None             # hil.tick_cost.TickCost when attached (--tick-cost)
        self.imu_latency_s = cfg.sensors.imu_latency_s   # the core gets the IMU carried forward by it

    def _open_lcm(self, hmac_key: bytes | None, estop_lc) -> None:
        """The telemetry publisher (its own thread) and the command receivers."""
        from lcmtypes.command_channel import CommandReceiver
        from hil.lcm_bridge import TelemetryPublisher
        spec, lc = self.cfg.lcm, self.lc
        self.publisher = TelemetryPublisher(
            lc, decimation=TelemetryPublisher.decimation_for(self.rate_hz, spec.telemetry_rate_hz),
            queue_size=spec.queue_size)
        self.receiver = CommandReceiver(lc, auto_ack=False, max_per_poll=spec.max_commands_per_tick,
                                        hmac_key=hmac_key)
        # e-stops on their own channel and LCM instance (lcmtypes.channels.ESTOP), drained
        # before anything else every tick
        self.estop_receiver = None if estop_lc is None else CommandReceiver(
            estop_lc, channel=channels.ESTOP, auto_ack=False, estop_only=True,
            max_per_poll=spec.max_commands_per_tick)

    # ----------------------------------------------------------- logging
    def _where(self) -> str:
        return f"[tick {self.tick_index} t={self.t:.3f}]"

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
        self.sm.begin_tick(self.tick_index, t)
        s = self._sense(t)                                         # 1-3, 6a
        cmd = self._control(s)                                     # 4-5, 6b
        self._write(cmd)                                           # 7
        self._communicate(s, t)                                    # 8
        self.tick_index += 1
        return not self.sm.done

    def _sense(self, t: float) -> SensorData:
        """Read this tick's sample; state bookkeeping and the input checks."""
        sm, robot = self.sm, self.robot
        s = robot.read(t)
        self.last_sensors = s
        if self._shutdown_reason is not None:
            if self.state_at_shutdown is None:
                self.state_at_shutdown = sm.state
            sm.shutdown(self._shutdown_reason)
        if sm.state is _INIT:
            self._init_tick(s)
        elif sm.monitored:
            safety = self.safety
            why = safety.check_devices(robot) or safety.check_sensors(
                s, continuity=sm.output is _CONTROL)
            if why:
                sm.fault(why)
        if sm.state in _STOP_STATES:
            self._shutdown_tick()
        return s

    def _init_tick(self, s: SensorData) -> None:
        sm, robot = self.sm, self.robot
        act = sm.update_init(robot.all_fresh(), robot.latched(fresh_only=True), robot.missing())
        if act.clear:
            self._print(f"hil controller: init: clearing latched watchdog TIMEOUT on "
                        f"{', '.join(act.clear)}")
            robot.clear_faults(act.clear)
        if not self.warmed_up and sm.state is State.INIT and robot.all_fresh():
            self._warm_up(s)

    def _shutdown_tick(self) -> None:
        """SHUTDOWN / DAMPING: wait for the drivers, bounded in wall time too."""
        sm = self.sm
        sm.update_shutdown(self.robot.all_damping())
        if self._shutdown_wall is None:
            self._shutdown_wall = time.monotonic()
        elif sm.state is not State.EXIT and time.monotonic() - self._shutdown_wall > \
                self._shutdown_wall_limit:
            sm.force_exit(f"shutdown took more than {self._shutdown_wall_limit:.1f} s of wall "
                          "time (is the robot answering?)")

    def _control(self, s: SensorData) -> JointCommands:
        """The core's command and the output checks in a control state, else (and on
        any fault) the safe command."""
        sm = self.sm
        self.ran_control = self.observed = False
        if sm.output is not _CONTROL:
            if self.read_only and sm.state is _READY:
                self._observe(s)
            return self._safe
        if sm.controller_reset:
            self.ctrl.reinitialize()           # re-initialise from this sample
            self.safety.reset()
        intent = sm.take_intent()
        cmd = self._safe
        c0 = _clock_ns()
        try:
            c = self.ctrl.step(with_imu_carried_forward(s, self.imu_latency_s), intent)
        except ControllerError as e:
            sm.fault(f"controller: {e}")
        except Exception as e:  # noqa: BLE001 - IK / numerics: fail safe, keep running
            sm.fault(f"controller exception: {type(e).__name__}: {e}")
        else:
            why = self.safety.check_output(s, c, self.ctrl.fall_state)
            if why:
                sm.fault(why)
            else:
                sm.after_control(self.ctrl.walking)
                cmd = c
                self.ran_control = True
        self.timer.compute.add((_clock_ns() - c0) * 1e-3)
        return cmd

    def _observe(self, s: SensorData) -> None:
        """Read-only READY: step the core for its estimate and telemetry; its command
        is discarded, so its failures are reported, not faults."""
        sm = self.sm
        if sm.controller_reset:
            self.ctrl.reinitialize()           # re-initialise from this sample
            sm.controller_reset = False
        c0 = time.perf_counter_ns()
        try:
            self.ctrl.step(with_imu_carried_forward(s, self.imu_latency_s), sm.take_intent())
        except Exception as e:  # noqa: BLE001 - telemetry only: report, retry from scratch
            self.observe_errors += 1
            if self.observe_errors == 1 or self.observe_errors % 500 == 0:
                self._print(f"hil controller: {self._where()} read-only: the core failed on "
                            f"this sample ({type(e).__name__}: {e}); no telemetry until it "
                            f"succeeds ({self.observe_errors} failures)")
            self.ctrl.reinitialize()
        else:
            self.observed = True
        self.timer.compute.add((time.perf_counter_ns() - c0) * 1e-3)

    def _write(self, cmd: JointCommands) -> None:
        if self.read_only:
            cmd = self._safe               # whatever was computed: never enable
        try:
            self.robot.write(cmd)
        except ValueError as e:       # the encoder refuses NaN/inf: nothing half-sent
            self.sm.fault(f"command not encodable: {e}")
            cmd = self._safe
            self.ran_control = False
            self.robot.write(cmd)
        self.last_cmd = cmd

    def _communicate(self, s: SensorData, t: float) -> None:
        """Telemetry, status, commands (e-stops first), simulator acks, script."""
        if self.ran_control or self.observed:
            self._publish_telemetry(s)
            support = self.ctrl.support
            if support != self._support:
                self._support, self._support_since = support, t
        if self.tick_index % self._status_every == 0:
            self.publish_status()
        if self.estop_receiver is not None:
            for oc in self.estop_receiver.poll():
                self.handle_command(oc, source="lcm")
        self.commands.expire_lease()
        for oc in self.receiver.poll():
            self.handle_command(oc, source="lcm")
        if self.pushes.pending:
            self.pushes.expire()
        if self.script is not None and not self.script.done:
            self._run_script()
        if self.cfg.loop.duration_s and t >= self.cfg.loop.duration_s:
            self.request_shutdown(f"duration {self.cfg.loop.duration_s:g} s reached")

    def _publish_telemetry(self, s: SensorData) -> None:
        """This tick's telemetry to the publisher thread; built only for the ticks the
        decimation publishes (building it copies every vector of the tick)."""
        pub = self.publisher
        if pub.due():
            pub.submit(self.ctrl.telemetry, s, self.last_timing, tick=self.tick_index)
        else:
            pub.skip()

    def _warm_up(self, s: SensorData) -> None:
        """First calls of the core are slow (lazy imports, caches): run it on an INIT
        sample so the first STAND tick keeps its deadline; then re-initialise."""
        self.warmed_up = True
        w0 = time.perf_counter()
        try:
            for _ in range(WARMUP_STEPS):
                self.ctrl.step(s, self.sm.take_intent())
        except Exception:  # noqa: BLE001 - only warming caches
            pass
        self.ctrl.reinitialize()
        self.warmup_ms = (time.perf_counter() - w0) * 1e3
        self.untimed = True        # this INIT tick is not part of the loop statistics

    # ----------------------------------------------------------- commands
    def handle_command(self, oc: OperatorCommand, source: str = "lcm") -> Decision:
        return self.commands.handle(oc, source)

    @property
    def commands_refused(self) -> int:
        return self.commands.refused

    @property
    def lease_events(self) -> list[str]:
        return self.commands.lease_events

    def _run_script(self) -> None:
        o = Observation(self.t, self.sm.state.value, self.ctrl.steps_completed, self.ctrl.support,
                        self._support_since, self.sm.entered_t)
        for e in self.script.poll(o):
            if e.command == "shutdown":
                self._print(f"hil controller: {self._where()} script shutdown")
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
                                str(self.sm.transitions[-1]) if self.sm.transitions else "",
                                self.read_only)

    def publish_status(self) -> None:
        self.publisher.submit_status(self.status())

    def summary(self) -> dict:
        out = {"state": self.sm.state.value, "fault_reason": self.sm.fault_reason,
               "faults": self.fault_count, "t": round(self.t, 4), "clock": self.clock,
               "rate_hz": self.rate_hz, "steps_completed": self.ctrl.steps_completed,
               "transitions": [str(tr) for tr in self.sm.transitions[-50:]],
               "loop": self.timer.summary(), "telemetry": dataclasses.asdict(self.publisher.stats),
               "commands": dataclasses.asdict(self.receiver.stats),
               "commands_refused": self.commands_refused, "lease_events": self.lease_events,
               "devices": self._device_summary(), "exit_code": self.exit_code}
        if self.read_only:                 # (the default summary keeps its keys)
            out["read_only"] = {"observe_errors": self.observe_errors}
        return out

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
        with frozen_gc(gc_on):
            try:
                if self.clock == "lockstep":
                    run_lockstep(self, self.timer, max_ticks, rt.gc_every_ticks if gc_on else 0)
                else:
                    run_realtime(self, self.timer, self.rate_hz, rt, max_ticks, gc_on)
            except BaseException as e:  # noqa: BLE001 - any exception => stop commands
                interrupted = isinstance(e, KeyboardInterrupt)
                self.exit_code = EXIT_INTERRUPTED if interrupted else EXIT_ERROR
                self._print(f"hil controller: exception in the loop: {type(e).__name__}: {e}")
                if not interrupted:
                    self._print(traceback.format_exc().rstrip())
                self._emergency_stop()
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

    def close(self) -> None:
        try:
            self.publish_status()
            self.publisher.close(2.0)
        finally:
            self.receiver.close()
            if self.estop_receiver is not None:
                self.estop_receiver.close()
            self.pushes.close()
