"""The scenario driver of ``tests/test_hil_acceptance.py``, run inside a private network
namespace: ``python -m tests.hil_acceptance_scenario scenario WORKDIR``; its last
stdout line is JSON, what every phase saw (the tests judge it). The phases and how
they are observed are described in ``tests/test_hil_acceptance.py``.

Everything is bounded: each child process has a timeout and is killed with its
process group on failure; nothing waits for a guessed time (every wait is for an
event: a line, a status, an ack, frames on the wire, a screen content).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from tests.hil_acceptance_observers import (CanSniffer, Operator, PhaseError, _ack_dict, _status_dict,
                                            decode_frames)
from tests.hil_acceptance_terminals import PtyTerminal, TmuxTerminal, pty_problem

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
LCM_PORT = 7731
SAFE_CMD = {"position": 0.0, "velocity": 0.0, "kp": 0.0, "kd": 0.0, "torque_ff": 0.0}
DAMPING, IMPEDANCE = 1, 2             # JointMode on the wire


# ====================================================================== the scenario
def run_scenario(work: Path) -> dict:
    """The lock-step scenario (inside a private namespace); returns what was seen."""
    from drivers.bus_config import load_bus_config
    from hil import netns
    import tomli_w
    from hil.hil_run_children import RunError, child_env, spawn as _spawn
    from hil.hil_run_config import sim_config
    from hil.monitoring import LcmLogger
    from lcmtypes import channels
    from tests import can_transport
    if not netns.inside():
        raise RuntimeError("run_scenario must run inside hil.netns (HIL_NETNS=1)")
    work.mkdir(parents=True, exist_ok=True)
    url = channels.udpm_url(LCM_PORT)
    env = child_env(url)
    transport = can_transport.current()           # $HIL_CAN_TRANSPORT: udp_multicast unless vcan
    sim = transport.sim_config(sim_config(url, "lockstep", idle_timeout_s=30.0))
    (work / "sim.toml").write_text(tomli_w.dumps(sim))
    sim_argv = [sys.executable, "-m", "sim_target.hil_sim", "--config", str(work / "sim.toml")]
    ctl_argv = [sys.executable, "-m", "hil.controller_process", "--config",
                str(transport.process_config), "--clock", "lockstep", "--lcm-url", url]
    buses = load_bus_config(transport.buses).buses
    log_path = work / "scenario.lcmlog"
    res: dict[str, Any] = {"lcm_url": url, "log": str(log_path), "buses": [b.name for b in buses],
                           "transport": transport.name}
    children = []
    sniffer = None
    op = None
    logger = LcmLogger(log_path, url)
    phase = "start"
    t0 = time.monotonic()
    try:
        logger.start()
        op = Operator(url)
        logger.sync(op.lc, 15.0)
        sniffer = CanSniffer(buses)
        sim_c = _spawn("sim", sim_argv, env, False)
        children.append(sim_c)
        sim_c.wait_line("hil sim: ready", 60.0)
        ctl = _spawn("controller", ctl_argv, env, False)
        children.append(ctl)
        ctl.wait_line("hil controller: ready", 60.0)
        res["startup_s"] = round(time.monotonic() - t0, 2)

        # ---------------------------------------------------------- 1. refused
        phase = "refused"
        op.wait_state("ready", 30.0)
        sniffer.wait_more(50, 10.0, "traffic")
        sniffer.start()
        n = len(ctl.lines)
        before = op.last
        ack = op.send("walk", steps=4)
        refused_line = wait_line(ctl, "lcm walk", n, 10.0)
        # three more statuses (>= 0.2 s of controller time), then stand
        after = [op.wait(lambda s: True, 10.0, "any status") for _ in range(3)]
        t_stand = time.monotonic_ns()      # frames seen before this were sent before it
        ack_stand = op.send("stand")
        wait_line(ctl, "READY -> STAND", n, 10.0)
        raw = sniffer.stop()
        lines = ctl.lines[n:]
        i_ref = next(i for i, ln in enumerate(lines) if "lcm walk" in ln)
        i_stand = next(i for i, ln in enumerate(lines) if "READY -> STAND" in ln)
        res["refused"] = {
            "ack": _ack_dict(ack), "line": refused_line, "stand_ack": _ack_dict(ack_stand),
            "state_before": before.state, "states_after": [s.state for s in after],
            "ticks_after": [s.tick for s in after], "lines_between": lines[i_ref + 1:i_stand],
            "frames": _summarise_window(decode_frames(sniffer.names, raw), t_to=t_stand),
        }
        op.wait_state("stand", 10.0)

        # ---------------------------------------------------------- 2. console
        phase = "console"
        pty_why = pty_problem()
        if pty_why:
            res["console"] = {"skipped": pty_why}
        else:
            op.release()                  # the console takes the lease when it starts
            res["console"] = _console_phase(op, work, env, url)
        # the console leaves the robot standing (a fresh one: 'r' reset the fake robot)

        # ---------------------------------------------------------- 3. e-stop
        phase = "estop"
        op.wait_state("stand", 10.0)
        a_walk = op.send("walk", steps=0)
        op.wait_state("walk", 10.0)
        op.wait(lambda s: op.steps >= 2, 30.0, "2 steps walked")
        sniffer.start()
        sniffer.wait_more(30, 10.0, "traffic before the e-stop")
        n = len(ctl.lines)
        r = subprocess.run([sys.executable, "-m", "hil.operator", "cmd", "--lcm-url", url, "estop"],
                           cwd=ROOT, env=env, capture_output=True, text=True, timeout=30)
        line = wait_line(ctl, "lcm estop", n, 10.0)
        st = op.wait_state("estop", 10.0)
        sniffer.wait_more(40, 10.0, "frames after the e-stop")
        raw = sniffer.stop()
        res["estop"] = {
            "walk_ack": _ack_dict(a_walk), "steps_before": op.steps,
            "cmd_rc": r.returncode, "cmd_out": (r.stdout + r.stderr).strip(), "line": line,
            "transition": next((ln for ln in ctl.lines[n:] if "-> ESTOP" in ln), ""),
            "status": _status_dict(st),
            "frames": _trim_around(decode_frames(sniffer.names, raw), "estop", before=6, after=6),
        }

        # ---------------------------------------------------------- 4. kill the robot
        phase = "kill"
        op.send("clear")
        op.wait_state("ready", 30.0)
        res["sim_reset_ack"] = _ack_dict(op.sim_reset())   # the robot collapsed in ESTOP
        op.send("stand")
        st0 = op.wait_state("stand", 10.0)
        op.wait(lambda s: s.state == "stand" and s.t >= st0.t + 0.4, 20.0, "0.4 s standing")
        sniffer.start()
        sniffer.wait_more(30, 10.0, "traffic before the kill")
        n = len(ctl.lines)
        sim_c.kill()                        # SIGKILL to the fake robot's process group
        res["sim_rc"] = sim_c.proc.returncode
        st = op.wait_state("fault", 30.0)
        fault_line = wait_line(ctl, "-> FAULT", n, 10.0)
        sniffer.wait_more(8, 10.0, "frames after the fault")
        raw = sniffer.stop()
        res["kill"] = {
            "status": _status_dict(st), "fault_line": fault_line,
            "lines": [ln for ln in ctl.lines[n:] if "hil controller:" in ln][:10],
            "frames": _trim_kill(decode_frames(sniffer.names, raw)),
        }

        # ---------------------------------------------------------- shutdown
        phase = "shutdown"
        t_term = time.monotonic()
        os.killpg(ctl.proc.pid, signal.SIGTERM)
        rc = ctl.proc.wait(30.0)
        ctl.stop()
        res["shutdown"] = {"rc": rc, "wall_s": round(time.monotonic() - t_term, 2),
                           "summary": ctl.last_json()}
        res["ok"] = True
    except (PhaseError, RunError, subprocess.TimeoutExpired, StopIteration, TimeoutError,
            OSError) as e:
        res["error"] = f"{phase}: {type(e).__name__}: {e}"
        res["controller_tail"] = children[1].tail(20) if len(children) > 1 else ""
        res["sim_tail"] = children[0].tail(10) if children else ""
    finally:
        if op is not None:
            try:
                logger.sync(op.lc, 5.0)
            except (TimeoutError, RuntimeError):
                pass
        for c in children:
            if c.proc.poll() is None:
                c.kill()
            (work / f"{c.name}.out").write_text("\n".join(c.lines + ["--- stderr"] + c.err) + "\n")
        logger.stop()
        if sniffer is not None:
            sniffer.close()
        if op is not None:
            op.close()
    res["wall_s"] = round(time.monotonic() - t0, 2)
    return res


def wait_line(c, needle: str, start: int, timeout_s: float) -> str:
    """The first line of child ``c`` from index ``start`` on containing ``needle``."""
    end = time.monotonic() + timeout_s
    with c._cond:
        i = start
        while True:
            while i < len(c.lines):
                if needle in c.lines[i]:
                    return c.lines[i]
                i += 1
            if c.proc.poll() is not None:
                raise PhaseError(f"{c.name} exited ({c.proc.returncode}) before {needle!r}: "
                                 f"{c.tail()}")
            rem = end - time.monotonic()
            if rem <= 0:
                raise PhaseError(f"{c.name}: no {needle!r} within {timeout_s:g} s: {c.tail()}")
            c._cond.wait(min(rem, 0.5))


def _summarise_window(frames: list[dict], t_to: int) -> dict:
    """What was on the buses up to ``t_to``: distinct motor command payloads, mode
    requests, one-shot frames, SYNCs."""
    w = [f for f in frames if f["t_ns"] <= t_to]
    cmds = {tuple(sorted((k, f[k]) for k in SAFE_CMD)) for f in w if f["kind"] == "motor_cmd"}
    return {"frames": len(w), "syncs": sum(f["kind"] == "sync" for f in w),
            "motor_cmds": sum(f["kind"] == "motor_cmd" for f in w),
            "distinct_cmd_payloads": [dict(c) for c in cmds],
            "mode_requests": [f for f in w if f["kind"] == "motor_mode"],
            "one_shot": [f for f in w if f["kind"] in ("estop", "clear_fault", "ft_tare")],
            "undecodable": sum(f["kind"] == "undecodable" for f in w)}


def _trim_around(frames: list[dict], kind: str, before: int, after: int) -> list[dict]:
    """Per bus: the frames from ``before`` SYNCs before the first ``kind`` frame to
    ``after`` SYNCs after it (all frames of the bus if there is none)."""
    out = []
    for bus in dict.fromkeys(f["bus"] for f in frames):
        fb = [f for f in frames if f["bus"] == bus]
        k = next((i for i, f in enumerate(fb) if f["kind"] == kind), None)
        if k is None:
            out += fb
            continue
        syncs = [i for i, f in enumerate(fb) if f["kind"] == "sync"]
        lo = ([i for i in syncs if i < k][-before:] or [0])[0]
        hi_list = [i for i in syncs if i > k][:after + 1]
        hi = hi_list[-1] if len(hi_list) > after else len(fb)
        out += fb[lo:hi]
    return out


def _trim_kill(frames: list[dict]) -> list[dict]:
    """Per bus: from 5 SYNCs before the last feedback frame to 3 SYNCs after the
    first damping mode request (the fault's commands)."""
    out = []
    for bus in dict.fromkeys(f["bus"] for f in frames):
        fb = [f for f in frames if f["bus"] == bus]
        last_fb = max((i for i, f in enumerate(fb) if f["kind"] not in
                       ("sync", "estop", "motor_cmd", "motor_mode", "clear_fault", "ft_tare")),
                      default=0)
        syncs = [i for i, f in enumerate(fb) if f["kind"] == "sync"]
        lo = ([i for i in syncs if i < last_fb][-5:] or [0])[0]
        damp = next((i for i, f in enumerate(fb) if f["kind"] == "motor_mode"
                     and f["mode"] == DAMPING and i > last_fb), None)
        if damp is None:
            hi = min(len(fb), last_fb + 400)
        else:
            after = [i for i in syncs if i > damp][:4]
            hi = after[-1] if len(after) == 4 else len(fb)
        out += fb[lo:hi]
    return out


def _console_phase(op: Operator, work: Path, env: dict, url: str) -> dict:
    argv = [sys.executable, "-m", "hil.operator", "console", "--lcm-url", url, "--duration", "90"]
    kind = os.environ.get("HIL_ACCEPTANCE_TERMINAL") or ("tmux" if shutil.which("tmux") else "pty")
    term = (TmuxTerminal if kind == "tmux" else PtyTerminal)(argv, work, env)
    out: dict[str, Any] = {"terminal": kind, "steps": []}

    def screen_shows(text: str, timeout_s: float = 15.0) -> str:
        end = time.monotonic() + timeout_s
        while True:
            s = term.screen()
            if text in s:
                return s
            if time.monotonic() > end:
                raise PhaseError(f"console screen never showed {text!r}:\n{s}")
            op.pump(100)          # between looks: handle LCM (bounded), no bare sleep

    try:
        if kind == "tmux":
            out["first_screen"] = screen_shows("state: STAND")    # it follows the status
        else:
            out["first_screen"] = screen_shows("state:")
        for key, want, shows in (("x", None, "stop: accepted - already standing"),
                                 ("e", "estop", "state: ESTOP"), ("c", "ready", "state: READY"),
                                 ("r", None, "sim reset: accepted"),
                                 ("s", "stand", "state: STAND")):
            n0, a0 = len(op.statuses), len(op.sim_acks.messages)
            term.send(key)
            step: dict[str, Any] = {"key": key}
            if key == "r":                # the fake robot answers the console directly
                a = op.wait_sim_ack(a0)
                step["sim_ack"] = _ack_dict(a)
            if want is None:              # no state change expected
                op.wait(lambda s: True, 10.0, "a status")
                step["states"] = sorted({s.state for s in op.statuses[n0:]})
            else:
                step["state"] = op.wait_state(want, 30.0).state
            # the rendered screen (tmux); a bare pty shows only fragments of redraws
            step["screen"] = screen_shows(shows) if kind == "tmux" else term.screen()[-2000:]
            out["steps"].append(step)
        term.send("q")
        end = time.monotonic() + 15.0
        while term.exited() is None:
            if time.monotonic() > end:
                raise PhaseError("the console did not exit on q")
            op.pump(100)
        out["exit_status"] = term.exited()
    finally:
        term.close()
    return out


# ====================================================================== driver entry
def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] != "scenario":
        print("usage: python -m tests.hil_acceptance_scenario scenario WORKDIR", file=sys.stderr)
        return 2
    res = run_scenario(Path(argv[1]))
    print(json.dumps(res, separators=(",", ":"), default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
