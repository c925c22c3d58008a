"""End-to-end HIL run: the fake robot and the controller as separate processes,
talking only CAN (udp_multicast, hop_limit 0) and LCM (udpm, ttl=0), inside a
private network namespace (``hil netns``; re-executed there automatically).

    python -m hil.hil_run [--clock lockstep|realtime] [--steps N] [--push-impulse NS]
                          [--push-direction left] [--push-when walk|stand]
                          [--commands script|lcm] [--plot FILE.png] [--json]

Sequence: stand -> walk in place -> a lateral push (30 Ns by default) during a
swing of the pushed side, forwarded by the controller to the fake robot as a
``sim_command_t`` -> stop -> stand -> controller shutdown (stop cycles, damping).
Then: a summary (survived from the simulator's ground truth, steps, max
delta_xi_eos, loop timing) and a Fig. 8 plot from the LCM log recorded by
``lcm-logger`` during the run.

- ``--clock lockstep`` (default): the fake robot advances one control period per
  SYNC, the controller does not sleep: deterministic, faster than real time. The
  commands are a controller-side script (``hil controller --script``), fired at
  exact ticks. A refused ``hil cmd clear`` checks the live LCM command path.
- ``--clock realtime``: physics at wall-clock pace, the controller on absolute
  500 Hz deadlines (SCHED_FIFO etc. when permitted); the same sequence is sent live
  over LCM like an operator (``--commands lcm``, the default there).

Every wait is bounded (``--timeout`` overall); on any error or timeout every child
process group is killed. The children (fake robot, controller, lcm-logger) also die
with this process if it is killed outright (parent-death signal, ``hil.netns.
die_with_parent``: SIGTERM, so the controller still damps the motors and the
logger closes its file), and are reaped.

Exit status: 0 the run completed (survived or not, the controller ended cleanly or in
FAULT: see the summary), 1 the run failed (a process died, timeout), 2 bad arguments
(every option's range is in its error message), 126 no private namespace here,
130 interrupted (SIGINT / SIGTERM; the children were stopped).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from hil import netns
from robot.options import IMAGE_SUFFIXES, ArgParser, dir_arg, float_arg, int_arg, out_path_arg
from hil.push_recovery import PushRecovery

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"


EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
# the controller's own exit codes a completed run may end with: 0 clean stop, 3 it
# ended in FAULT (the robot fell: the summary says so), 130 stopped by our SIGINT
# (the lasting FAULT, or the shutdown in LCM mode)
CONTROLLER_DONE = (0, 3, 130)


class RunError(RuntimeError):
    pass


# ---------------------------------------------------------------- TOML out
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"cannot write {v} to TOML")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def toml_dumps(d: dict, inline: set[str] = frozenset()) -> str:
    """A small TOML writer (scalars, arrays, tables, arrays of tables; keys in
    ``inline`` written as inline tables)."""
    out: list[str] = []

    def table(prefix: str, t: dict) -> None:
        scalars = {k: v for k, v in t.items() if not _is_table(k, v, inline)
                   and not _is_table_array(v)}
        for k, v in scalars.items():
            out.append(f"{k} = {_toml_value(v)}")
        for k, v in t.items():
            name = f"{prefix}.{k}" if prefix else k
            if _is_table(k, v, inline):
                out.append("")
                out.append(f"[{name}]")
                table(name, v)
            elif _is_table_array(v):
                for item in v:
                    out.append("")
                    out.append(f"[[{name}]]")
                    table(name, item)

    table("", d)
    return "\n".join(out).lstrip("\n") + "\n"


def _is_table(k: str, v: Any, inline: set[str]) -> bool:
    return isinstance(v, dict) and k not in inline


def _is_table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


# ---------------------------------------------------------------- children
@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    lines: list[str] = field(default_factory=list)
    err: list[str] = field(default_factory=list)
    echo: bool = False
    notes: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._cond = threading.Condition()
        self._threads = [threading.Thread(target=self._pump, args=(self.proc.stdout, self.lines, True),
                                          daemon=True),
                         threading.Thread(target=self._pump, args=(self.proc.stderr, self.err, False),
                                          daemon=True)]
        for t in self._threads:
            t.start()

    def _pump(self, stream, sink: list[str], is_out: bool) -> None:
        for line in iter(stream.readline, ""):
            with self._cond:
                sink.append(line.rstrip("\n"))
                self._cond.notify_all()
            if self.echo and is_out and not line.startswith("{"):
                print(f"  [{self.name}] {line.rstrip()}", flush=True)
        stream.close()

    def wait_line(self, needle: str, timeout_s: float) -> str:
        end = time.monotonic() + timeout_s
        with self._cond:
            i = 0
            while True:
                while i < len(self.lines):
                    if needle in self.lines[i]:
                        return self.lines[i]
                    i += 1
                if self.proc.poll() is not None:
                    self._cond.wait(0.2)       # let the pumps finish
                    if not any(needle in ln for ln in self.lines[i:]):
                        raise RunError(f"{self.name} exited ({self.proc.returncode}) before "
                                       f"{needle!r}: {self.tail()}")
                    continue
                rem = end - time.monotonic()
                if rem <= 0:
                    raise RunError(f"{self.name}: no {needle!r} within {timeout_s:g} s: {self.tail()}")
                self._cond.wait(min(rem, 0.5))

    def tail(self, n: int = 8) -> str:
        return " | ".join((self.lines + self.err)[-n:])

    def last_json(self) -> dict | None:
        for ln in reversed(self.lines):
            if ln.startswith("{"):
                try:
                    return json.loads(ln)
                except ValueError:
                    return None
        return None

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int | None:
        """Signal the child's process group, SIGKILL after ``timeout_s``."""
        p = self.proc
        if p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.kill()
        for t in self._threads:
            t.join(2.0)
        return p.returncode

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            pass


def _spawn(name: str, argv: list[str], env: dict, echo: bool, cpu: int | None = None,
           fifo: int = 0) -> Child:
    p = subprocess.Popen(argv, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=netns.die_with_parent(signal.SIGTERM))
    c = Child(name, p, echo=echo)
    if cpu is not None:
        try:
            os.sched_setaffinity(p.pid, {cpu})
            c.notes.append(f"cpu {cpu}")
        except OSError as e:
            c.notes.append(f"cpu {cpu}: {e.strerror}")
    if fifo:
        try:
            os.sched_setscheduler(p.pid, os.SCHED_FIFO, os.sched_param(fifo))
            c.notes.append(f"SCHED_FIFO {fifo}")
        except OSError as e:
            c.notes.append(f"SCHED_FIFO {fifo}: not permitted ({e.strerror})")
    return c


# ---------------------------------------------------------------- the run
def _sequence(a: argparse.Namespace) -> list[dict]:
    """The command script: stand, walk in place, push (during a swing of the pushed
    side, or ``--push-when stand``: standing after the walk), stop, stand, shutdown."""
    side = "left" if a.push_direction in ("left", "forward") else "right"
    push = {"command": "push", "impulse_ns": a.push_impulse, "direction": a.push_direction,
            "duration_s": a.push_duration}
    seq: list[dict] = [{"command": "stand"},
                       {"command": "walk", "when_state": "stand", "for_s": a.stand_s,
                        "steps": 0, "step_length": a.step_length}]
    if a.push_impulse > 0 and a.push_when == "walk":
        seq.append({**push, "after_steps": a.push_after_steps, "swing": side,
                    "swing_delay_s": a.push_swing_delay})
    seq.append({"command": "stop", "after_steps": a.steps})
    end = {"command": "shutdown", "when_state": "stand", "for_s": a.stand_s}
    if a.push_impulse > 0 and a.push_when == "stand":
        seq.append({**push, "when_state": "stand", "for_s": a.stand_s})
        end["after_s"] = max(1.5, a.stand_s)          # watch the recovery from the push
    seq.append(end)
    return seq


def build_parser() -> argparse.ArgumentParser:
    ap = ArgParser(prog="hil run", description=__doc__.split("\n\n")[0])
    ap.add_argument("--clock", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--commands", choices=("script", "lcm"), default=None,
                    help="controller-side script (default lockstep) or live LCM commands "
                    "(default realtime)")
    ap.add_argument("--steps", type=int_arg(1, 200), default=10, help="steps before stop (default 10)")
    ap.add_argument("--step-length", type=float_arg(-0.6, 0.6, "m"), default=0.0)
    ap.add_argument("--stand-s", type=float_arg(0.0, 600.0, "s"), default=1.0,
                    help="standing time before the walk and before the shutdown (s)")
    ap.add_argument("--push-impulse", type=float_arg(0.0, 200.0, "Ns"), default=30.0,
                    help="N*s (0 = no push)")
    ap.add_argument("--push-direction", choices=("left", "right", "forward", "backward"),
                    default="left")
    ap.add_argument("--push-duration", type=float_arg(0.0, 1.0, "s", lo_open=True), default=0.1)
    ap.add_argument("--push-when", choices=("walk", "stand"), default="walk",
                    help="push during the walk (default) or standing after it")
    ap.add_argument("--push-after-steps", type=int_arg(0, 199), default=4,
                    help="steps walked before the push (< --steps)")
    ap.add_argument("--push-swing-delay", type=float_arg(0.0, 3.0, "s"), default=0.3,
                    help="s into the single support of the pushed side")
    ap.add_argument("--plot", type=out_path_arg(IMAGE_SUFFIXES, allow_empty=True),
                    default="hil_run_fig8.png", help="Fig. 8 output ('' = none)")
    ap.add_argument("--log", type=out_path_arg(), default=None,
                    help="LCM log file (default in the work dir)")
    ap.add_argument("--workdir", type=dir_arg(), default=None, help="keep configs and logs here")
    ap.add_argument("--lcm-port", type=int_arg(1024, 65535), default=7667)
    ap.add_argument("--telemetry-rate", type=float_arg(0.1, 2000.0, "Hz"), default=100.0)
    ap.add_argument("--no-rt", action="store_true", help="realtime: skip SCHED_FIFO etc.")
    ap.add_argument("--sim-cpu", type=int_arg(-1, 4095), default=0,
                    help="realtime: pin the fake robot (-1 = no)")
    ap.add_argument("--sim-fifo", type=int_arg(0, 99), default=70,
                    help="realtime: SCHED_FIFO priority of the fake robot (0 = no; the "
                    "controller runs at 80)")
    ap.add_argument("--timeout", type=float_arg(1.0, 3600.0, "s"), default=300.0,
                    help="overall bound (s)")
    ap.add_argument("--quiet", action="store_true", help="do not echo the children's lines")
    ap.add_argument("--json", action="store_true", help="last stdout line is one JSON object")
    return ap


def _check(ap: argparse.ArgumentParser, a: argparse.Namespace) -> None:
    """Checks across options (each option's own range is its argparse type); exit 2."""
    if a.push_impulse and a.push_when == "walk" and not a.push_after_steps < a.steps:
        ap.error(f"--push-after-steps: must be < --steps ({a.steps}), got {a.push_after_steps}")


class Interrupted(Exception):
    """SIGTERM while running: unwinds like Ctrl-C so every child is stopped and reaped."""


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    a = ap.parse_args(argv)
    _check(ap, a)
    if not netns.inside():
        # re-execute inside a private namespace (exec: signals and status pass through)
        return netns.exec_inside([sys.executable, "-m", "hil.hil_run", *argv], "hil run")

    def on_term(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        res = run(a)
    except RunError as e:
        print(f"hil run: error: {e}", file=sys.stderr)
        if a.json:
            print(json.dumps({"ok": False, "error": str(e)}))
        return EXIT_FAILED
    except (KeyboardInterrupt, Interrupted) as e:
        print(f"hil run: interrupted ({e or 'SIGINT'}); the children were stopped", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, old)
    print_summary(res)
    if a.json:
        print(json.dumps(res, separators=(",", ":")))
    return EXIT_OK


def child_env(url: str) -> dict:
    """Environment of the child processes: the LCM URL, single-threaded BLAS, the project
    on PYTHONPATH."""
    return dict(os.environ, LCM_DEFAULT_URL=url, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
                PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))


def sim_config(url: str, clock: str, idle_timeout_s: float) -> dict:
    """config/sim_can.toml for a run: the fake robot with its LCM bridge (pushes, ground
    truth) on `url`, hanging on the gantry until the motors are enabled."""
    with open(CONFIG / "sim_can.toml", "rb") as fh:
        sim = tomllib.load(fh)
    sim["buses"] = str(CONFIG / "buses.toml")
    sim["plant"] = {"name": "bridged_robot_sim",
                    "args": {"url": url, "gt_rate_hz": 50.0, "gantry": True}}
    sim.setdefault("clock", {})["mode"] = clock
    sim.setdefault("run", {}).update({"idle_timeout_s": idle_timeout_s, "duration_s": 0.0, "max_steps": 0})
    return sim


def run(a: argparse.Namespace) -> dict:
    import lcm

    from hil.monitoring import LcmLogger
    from lcmtypes import channels
    t_start = time.monotonic()
    deadline = t_start + a.timeout

    def remaining(cap: float) -> float:
        rem = deadline - time.monotonic()
        if rem <= 0:
            raise RunError(f"overall timeout of {a.timeout:g} s reached")
        return min(cap, rem)

    commands = a.commands or ("script" if a.clock == "lockstep" else "lcm")
    work = Path(a.workdir) if a.workdir else Path(tempfile.mkdtemp(prefix="hil_run_"))
    work.mkdir(parents=True, exist_ok=True)
    url = channels.udpm_url(a.lcm_port)
    log_path = Path(a.log) if a.log else work / "run.lcmlog"
    env = child_env(url)
    # ---- configs
    sim = sim_config(url, a.clock, idle_timeout_s=10.0)
    (work / "sim.toml").write_text(toml_dumps(sim, inline={"args"}))
    seq = _sequence(a)
    script_path = work / "script.toml"
    script_path.write_text(toml_dumps({"command": seq}))
    from hil.operator import load_script
    entries = load_script(script_path)                       # validated before any start
    ctrl_argv = [sys.executable, "-m", "hil.controller_process", "--config",
                 str(CONFIG / "controller_process.toml"), "--clock", a.clock, "--lcm-url", url,
                 "--telemetry-rate", str(a.telemetry_rate)]
    if commands == "script":
        ctrl_argv += ["--script", str(script_path)]
    if a.no_rt:
        ctrl_argv.append("--no-rt")
    sim_argv = [sys.executable, "-m", "sim_target.hil_sim", "--config", str(work / "sim.toml")]

    children: list[Child] = []
    logger = LcmLogger(log_path, url)
    lc = lcm.LCM(url)
    echo = not a.quiet
    info: dict[str, Any] = {"clock": a.clock, "commands": commands, "workdir": str(work),
                            "log": str(log_path), "lcm_url": url}
    try:
        # a stale file of the same name would confuse the logger's sync barrier (it
        # scans from the old size while lcm-logger truncates): remove it first
        log_path.unlink(missing_ok=True)
        logger.start()
        logger.sync(lc, remaining(10.0))
        rt = a.clock == "realtime"
        sim_c = _spawn("sim", sim_argv, env, echo, a.sim_cpu if rt and a.sim_cpu >= 0 else None,
                       a.sim_fifo if rt and not a.no_rt else 0)
        children.append(sim_c)
        if sim_c.notes:
            info["sim_sched"] = sim_c.notes
            print(f"hil run: fake robot: {'; '.join(sim_c.notes)}", flush=True)
        sim_c.wait_line("hil sim: ready", remaining(60.0))
        ctl = _spawn("controller", ctrl_argv, env, echo)
        children.append(ctl)
        ctl.wait_line("hil controller: ready", remaining(60.0))
        info["lcm_check"] = _check_lcm_path(url, env, remaining)
        if commands == "lcm":
            _drive_over_lcm(lc, entries, ctl, remaining, a)
        else:
            _watch(lc, ctl, remaining)
        rc = ctl.proc.wait(remaining(30.0))
        ctl.stop()
        info["controller_rc"] = rc
        info["controller"] = ctl.last_json()
        if rc not in CONTROLLER_DONE or info["controller"] is None:
            raise RunError(f"controller exited with {rc}: {ctl.tail(12)}")
        sim_c.stop(signal.SIGTERM, remaining(20.0))
        info["sim"] = sim_c.last_json()
        info["sim_lines"] = [ln for ln in sim_c.lines if ln.startswith("hil sim:")][-10:]
        try:
            logger.sync(lc, remaining(5.0))
        except (TimeoutError, RuntimeError) as e:
            info["log_warning"] = f"final sync: {e}"
    finally:
        for c in children:
            if c.proc.poll() is None:
                c.kill()
            try:
                (work / f"{c.name}.out").write_text("\n".join(c.lines + ["--- stderr"] + c.err) + "\n")
            except OSError:
                pass
        logger.stop()
    info.update(analyse_log(log_path))
    c = info["controller"]
    info["steps"] = c.get("steps_completed", 0)
    info["final_state"] = c.get("state")
    info["fault_reason"] = c.get("fault_reason", "")
    info["loop"] = c.get("loop")
    info["survived"] = bool(info["survived_truth"] and c.get("state") == "exit"
                            and c.get("faults", 1) == 0 and info["steps"] >= a.steps)
    if a.plot:
        from hil.plot import plot_fig8, series_from_log
        s = series_from_log(log_path)
        title = (f"HIL {a.clock}: walk in place, {a.push_impulse:g} Ns {a.push_direction} push "
                 f"({'walking' if a.push_when == 'walk' else 'standing'}); "
                 f"survived={info['survived']}")
        info["plot"] = str(plot_fig8(s, a.plot, title=title))
    info["wall_s"] = round(time.monotonic() - t_start, 2)
    info["ok"] = True
    return info


def _check_lcm_path(url: str, env: dict, remaining) -> dict:
    """`hil cmd clear` must come back refused with a reason (nothing to clear)."""
    r = subprocess.run([sys.executable, "-m", "hil.operator", "cmd", "--url", url, "--timeout", "2",
                        "clear"], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=remaining(30.0), preexec_fn=netns.die_with_parent(signal.SIGTERM))
    ok = r.returncode == 1 and "refused" in r.stderr
    return {"command": "hil cmd clear", "rc": r.returncode, "refused_as_expected": ok,
            "reason": (r.stderr or r.stdout).strip()}


def _watch(lc, ctl: Child, remaining) -> None:
    """Script mode: wait for the controller to exit; a FAULT that lasts (the robot
    fell) ends the run early with SIGINT (stop cycles, damping, exit)."""
    from lcmtypes.command_channel import MessageCollector
    from lcmtypes import channels
    col = MessageCollector(lc, channels.STATUS, maxlen=4)
    fault_since = None
    try:
        while ctl.proc.poll() is None:
            col.drain()
            lc.handle_timeout(int(1000 * remaining(0.2)))
            if col.messages:
                st = col.messages[-1]
                if st.state == "fault":
                    fault_since = fault_since or time.monotonic()
                    if time.monotonic() - fault_since > 2.0:
                        os.killpg(ctl.proc.pid, signal.SIGINT)
                        ctl.proc.wait(remaining(30.0))
                        return
                else:
                    fault_since = None
    finally:
        col.close()


def _drive_over_lcm(lc, entries, ctl: Child, remaining, a) -> None:
    """LCM mode: evaluate the script here on the controller's telemetry and status,
    send each command like an operator (CommandClient, bounded ack wait): the lease is
    taken before the first command and renewed by heartbeats while the run lasts."""
    from lcmtypes.command_channel import CommandClient, MessageCollector
    from hil.operator import Observation, Script
    from lcmtypes import channels
    script = Script(entries)
    st_col = MessageCollector(lc, channels.STATUS, maxlen=4)
    tel_col = MessageCollector(lc, channels.TELEMETRY, maxlen=64)
    client = CommandClient(lc, operator="hil run")
    holding = False
    state, state_since, t = "init", 0.0, 0.0
    steps, support, support_since = 0, 0, 0.0
    fault_since = None
    try:
        while ctl.proc.poll() is None:
            lc.handle_timeout(int(1000 * remaining(0.05)))
            for _ in range(2000):
                if lc.handle_timeout(0) <= 0:
                    break
            for m in tel_col.messages:
                tel = m.telemetry
                t = max(t, tel.t)
                steps = tel.steps_completed
                if tel.support != support:
                    support, support_since = tel.support, tel.t
            tel_col.messages.clear()
            for st in st_col.messages:
                t = max(t, st.t)
                if st.state != state:
                    state, state_since = st.state, st.t
            st_col.messages.clear()
            if state == "fault":
                fault_since = fault_since or time.monotonic()
                if time.monotonic() - fault_since > 2.0:
                    os.killpg(ctl.proc.pid, signal.SIGINT)
                    return
                continue
            for e in script.poll(Observation(t, state, steps, support, support_since, state_since)):
                if e.command == "shutdown":
                    os.killpg(ctl.proc.pid, signal.SIGINT)
                    return
                if not holding and e.command != "estop":
                    ack = client.take(timeout_s=min(2.0, remaining(2.0)), retries=1)
                    if not ack.accepted:
                        raise RunError(f"operator lease refused: {ack.reason}")
                    client.start_heartbeat(0.1)
                    holding = True
                ack = client.send(e.operator_command(), timeout_s=min(2.0, remaining(2.0)), retries=1)
                print(f"hil run: {e.describe()}: {'accepted' if ack.accepted else 'REFUSED'}"
                      + (f" ({ack.reason})" if ack.reason else ""), flush=True)
                if not ack.accepted:
                    raise RunError(f"{e.describe()} refused: {ack.reason}")
    finally:
        client.close()
        st_col.close()
        tel_col.close()


def analyse_log(path: Path) -> dict:
    """Ground truth, telemetry and status numbers from the LCM log."""
    import lcm

    from lcmtypes.hubo_lcm import controller_status_t, controller_telemetry_t, sim_ground_truth_t
    fp = {controller_telemetry_t._get_packed_fingerprint(): "tel",
          controller_status_t._get_packed_fingerprint(): "status",
          sim_ground_truth_t._get_packed_fingerprint(): "truth"}
    n = {"tel": 0, "status": 0, "truth": 0}
    fallen_t = None
    max_dxi = [0.0, 0.0]
    max_cp_err = 0.0
    truth_t = 0.0
    com_x0 = com_x = None        # true COM x at the first and last ground truth: distance walked
    pushes = 0
    # push-recovery figures as direct mode gives them (hil.scenarios.run_push), from the
    # telemetry after the first simulation command: the time the cZMP was projected and
    # the steps to recover
    max_dt = 0.0
    sat_s = 0.0
    recovery = PushRecovery()
    t_prev = None
    log = lcm.EventLog(str(path), "r")
    try:
        for ev in log:
            kind = fp.get(bytes(ev.data[:8]))
            if ev.channel == "HUBO_SIM_CMD":
                pushes += 1
            if kind is None:
                continue
            n[kind] += 1
            if kind == "truth":
                g = sim_ground_truth_t.decode(ev.data)
                truth_t = max(truth_t, g.sim_time)
                if com_x0 is None:
                    com_x0 = g.com[0]
                com_x = g.com[0]
                if g.fallen and fallen_t is None:
                    fallen_t = g.sim_time
            elif kind == "tel":
                m = controller_telemetry_t.decode(ev.data)
                for k in (0, 1):
                    if abs(m.delta_xi_eos[k]) > abs(max_dxi[k]):
                        max_dxi[k] = m.delta_xi_eos[k]
                err = math.hypot(m.cp[0] - m.cp_ref[0], m.cp[1] - m.cp_ref[1])
                max_cp_err = max(max_cp_err, err)
                if abs(m.delta_t) > abs(max_dt):
                    max_dt = m.delta_t
                if pushes == 0:
                    recovery.pushed(m.steps_completed)
                else:
                    if t_prev is not None and abs(m.dp_czmp[0]) + abs(m.dp_czmp[1]) > 1e-6:
                        sat_s += m.t - t_prev
                    recovery.update(err, m.steps_completed)
                t_prev = m.t
    finally:
        log.close()
    if n["truth"] == 0:
        raise RunError(f"{path}: no ground truth from the simulator in the log")
    return {"messages": n, "sim_commands": pushes, "survived_truth": fallen_t is None,
            "fallen_at_s": fallen_t, "sim_time_s": round(truth_t, 3),
            "distance_m": round(com_x - com_x0, 4),
            "max_delta_xi_eos_m": [round(v, 4) for v in max_dxi],
            "max_delta_t_s": round(max_dt, 4), "czmp_saturated_s": round(sat_s, 3) if pushes else 0.0,
            "steps_to_recover": recovery.steps_to_recover if pushes else None,
            "max_cp_error_m": round(max_cp_err, 4)}


def print_summary(r: dict) -> None:
    lp = r.get("loop") or {}
    b, c, lt = lp.get("busy_us", {}), lp.get("compute_us", {}), lp.get("lateness_us", {})
    word = "SURVIVED" if r["survived"] else "FELL / FAILED"
    print(f"hil run ({r['clock']}, commands: {r['commands']}): {word}")
    print(f"  ground truth: fallen={'no' if r['survived_truth'] else 'YES at %.2f s' % r['fallen_at_s']}"
          f", sim time {r['sim_time_s']:.2f} s, wall {r['wall_s']:.1f} s")
    print(f"  controller: final state {r['final_state']}, steps {r['steps']}"
          + (f", fault: {r['fault_reason']}" if r.get("fault_reason") else ""))
    print(f"  max delta_xi_eos (x, y): {r['max_delta_xi_eos_m']} m; max CP error "
          f"{r['max_cp_error_m']:.3f} m; sim commands {r['sim_commands']}")
    print(f"  loop: {lp.get('ticks', 0)} ticks; tick busy p50/p99/max {b.get('p50')}/{b.get('p99')}/"
          f"{b.get('max')} us; core compute p50/p99/max {c.get('p50')}/{c.get('p99')}/{c.get('max')} us;"
          f" lateness p50/p99/max {lt.get('p50')}/{lt.get('p99')}/{lt.get('max')} us; overruns "
          f"{lp.get('overruns')} ({lp.get('overrun_pct')} %)")
    chk = r.get("lcm_check", {})
    print(f"  LCM command path: {chk.get('command')} -> rc {chk.get('rc')} "
          f"({'refused as expected' if chk.get('refused_as_expected') else 'UNEXPECTED'}: "
          f"{chk.get('reason')})")
    if r.get("plot"):
        print(f"  Fig. 8 plot: {r['plot']} (log {r['log']})")


if __name__ == "__main__":
    sys.exit(main())
