"""Acceptance of the HIL process room, end to end: ``hil sim`` (MuJoCo behind the
CAN emulator) and ``hil controller`` as separate processes, talking only CAN
(udp_multicast, hop_limit 0) and LCM (udpm, ttl=0), inside a private network
namespace made by ``hil.netns``, lock-step (deterministic, faster than real time).

One scenario run (module fixture, ~13 s) is observed three ways: over LCM like an
operator, by a passive CAN listener on every bus (a third member of each
multicast group that sends nothing), and through the controller's stdout. Its
phases, in order:

1. READY: ``walk`` (refused: stand first) -> the ack names the reason; the state,
   the transitions and the frames on the buses stay exactly as they were;
2. the operator console's curses UI in a real terminal (tmux when installed,
   else a bare pty; ``HIL_ACCEPTANCE_TERMINAL=pty`` forces the latter): while
   standing, key ``x`` (stop) changes nothing, ``e`` -> ESTOP, ``c`` -> READY, ``r``
   resets the fake robot (its ack), ``s`` -> STAND, ``q`` quits (status 0);
3. STAND -> WALK in place, then ``hil cmd estop`` (another process, over LCM) ->
   the e-stop frame, then from the very next SYNC damping commands on every motor
   bus; the drivers report DAMPING with the fault latched;
4. clear, fresh robot, STAND; then the fake robot is SIGKILLed -> FAULT "stale
   device" within 20 ms of bus time (SYNCs counted on the wire), the reason in
   ``controller_status_t``; SIGTERM then ends the controller (bounded).

The run is recorded with ``lcm-logger``; ``bench/bench_hil.py --spy-log`` decodes
it with the Java types and lcm-spy's own type lookup (headless: no display here).
A separate run checks stand -> walk in place 10 steps -> 30 Ns lateral push ->
survived, judged from the simulator's ground truth.

Everything is bounded: each child process has a timeout and is killed with its
process group on failure; nothing waits for a guessed time (every wait is for an
event: a line, a status, an ack, frames on the wire, a screen content).

Run directly, ``python -m tests.test_hil_acceptance scenario WORKDIR`` is the
scenario driver itself (inside a namespace); its last stdout line is JSON.
"""
from __future__ import annotations

import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
LCM_PORT = 7731
PERIOD_S = 0.002                      # 500 Hz (config/controller_process.toml)
STALE_TICKS = 10                      # safety.stale_ticks of the same file
SAFE_CMD = {"position": 0.0, "velocity": 0.0, "kp": 0.0, "kd": 0.0, "torque_ff": 0.0}
DAMPING, IMPEDANCE = 1, 2             # JointMode on the wire


class PhaseError(RuntimeError):
    pass


# ====================================================================== CAN listener
class CanSniffer:
    """Passive listener on udp_multicast CAN buses: joins each bus's group and port
    (python-can's own socket set-up: SO_REUSEPORT, hop limit 0) and records every
    datagram with its arrival time, while ``recording``. Sends nothing."""

    def __init__(self, buses):
        from tests.netns_harness import listen_on_buses
        self.names = [b.name for b in buses]
        self._g, self._socks = listen_on_buses(buses)
        self._index = {s.fileno(): i for i, s in enumerate(self._socks)}
        self.frames: list[tuple[int, int, bytes]] = []   # (bus index, monotonic ns, datagram)
        self.counts = [0] * len(self._socks)             # datagrams per bus (always)
        self.recording = False
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        socks = self._socks
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            got = False
            for s in ready:
                i = self._index[s.fileno()]
                while True:
                    try:
                        data = s.recv(4096, socket.MSG_DONTWAIT)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        return
                    got = True
                    self.counts[i] += 1
                    if self.recording:
                        self.frames.append((i, time.monotonic_ns(), data))
            if got:
                with self._cond:
                    self._cond.notify_all()

    def wait(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        with self._cond:
            while not pred():
                rem = end - time.monotonic()
                if rem <= 0:
                    raise PhaseError(f"CAN listener: no {what} within {timeout_s:g} s "
                                     f"(datagrams per bus {self.counts})")
                self._cond.wait(min(rem, 0.1))

    def wait_more(self, n: int, timeout_s: float, what: str) -> None:
        """Until every bus has carried ``n`` more datagrams than now."""
        base = list(self.counts)
        self.wait(lambda: all(c - b >= n for c, b in zip(self.counts, base)), timeout_s, what)

    def start(self) -> None:
        self.frames = []
        self.recording = True

    def stop(self) -> list[tuple[int, int, bytes]]:
        self.recording = False
        out, self.frames = self.frames, []
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        for g in self._g:
            try:
                g.shutdown()
            except Exception:  # noqa: BLE001
                pass


def decode_frames(names: list[str], raw: list[tuple[int, int, bytes]]) -> list[dict]:
    """Datagrams -> protocol frames: {bus, t_ns, kind, node, ...fields}."""
    from can.interfaces.udp_multicast.utils import unpack_message

    from drivers import codec
    out = []
    for i, t_ns, data in raw:
        try:
            msg = unpack_message(data)
            d = codec.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                             msg.is_remote_frame)
        except Exception:  # noqa: BLE001 - not a protocol frame: keep it visible
            out.append({"bus": names[i], "t_ns": t_ns, "kind": "undecodable", "node": -1})
            continue
        f = {"bus": names[i], "t_ns": t_ns, "kind": d.kind, "node": d.node}
        f.update({k: (round(v, 6) if isinstance(v, float) else v)
                  for k, v in d.value._asdict().items()})
        out.append(f)
    return out


# ====================================================================== terminals
class TmuxTerminal:
    """The console in a tmux session (a real terminal emulator): keys in with
    send-keys, the rendered screen out with capture-pane."""

    def __init__(self, argv: list[str], work: Path, env: dict):
        self.sock = str(work / "tmux.sock")
        self.env = dict(env)
        self.env.setdefault("TERM", "xterm")      # the client's; the pane gets tmux's own
        self._tmux("-f", "/dev/null", "new-session", "-d", "-s", "hil", "-x", "110", "-y", "30",
                   "-c", str(ROOT), " ".join(_sh_quote(a) for a in argv))
        self._tmux("set-option", "-t", "hil", "remain-on-exit", "on")

    def _tmux(self, *args: str) -> str:
        r = subprocess.run(["tmux", "-S", self.sock, *args], capture_output=True, text=True,
                           timeout=20, env=self.env, stdin=subprocess.DEVNULL)
        if r.returncode != 0:
            raise PhaseError(f"tmux {' '.join(args[:2])}: {r.stderr.strip()}")
        return r.stdout

    def send(self, key: str) -> None:
        self._tmux("send-keys", "-t", "hil", "-l", key)

    def screen(self) -> str:
        return self._tmux("capture-pane", "-p", "-t", "hil")

    def exited(self) -> int | None:
        """The console's exit status once it has exited (pane dead), else None."""
        out = self._tmux("display-message", "-p", "-t", "hil", "#{pane_dead} #{pane_dead_status}")
        dead, _, status = out.strip().partition(" ")
        return int(status or 0) if dead == "1" else None

    def close(self) -> None:
        try:
            subprocess.run(["tmux", "-S", self.sock, "kill-server"], capture_output=True,
                           timeout=20, env=self.env)
        except (OSError, subprocess.TimeoutExpired):
            pass


class PtyTerminal:
    """The console on a bare pty (when tmux is not installed): keys written to the
    master side; the 'screen' is the output with escape sequences removed (curses
    redraws only what changed, so it is a weaker check than tmux's)."""

    def __init__(self, argv: list[str], work: Path, env: dict):
        import fcntl
        import pty
        import struct
        import termios
        self.master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 110, 0, 0))
        self.proc = subprocess.Popen(argv, stdin=slave, stdout=slave, stderr=slave, cwd=ROOT,
                                     env=dict(env, TERM="xterm"), start_new_session=True)
        os.close(slave)
        self.buf = bytearray()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        while True:
            try:
                b = os.read(self.master, 65536)
            except OSError:
                return
            if not b:
                return
            self.buf += b

    def send(self, key: str) -> None:
        os.write(self.master, key.encode())

    def screen(self) -> str:
        import re
        return re.sub(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][0-9A-Za-z]|\x1b[=>]", "",
                      self.buf.decode(errors="replace"))

    def exited(self) -> int | None:
        return self.proc.poll()

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(5)
        try:
            os.close(self.master)
        except OSError:
            pass


def _sh_quote(s: str) -> str:
    import shlex
    return shlex.quote(s)


def pty_problem() -> str | None:
    try:
        import pty
        m, s = pty.openpty()
        os.close(m)
        os.close(s)
    except (ImportError, OSError) as e:
        return f"no pty available: {e}"
    return None


# ====================================================================== operator link
class Operator:
    """What an operator sees over LCM: every controller status (kept, in order),
    the latest telemetry; commands sent with a bounded ack wait."""

    def __init__(self, url: str):
        import lcm

        from lcmtypes.command_channel import CommandClient, MessageCollector
        from lcmtypes import channels
        self.lc = lcm.LCM(url)
        self._status = MessageCollector(self.lc, channels.STATUS)
        self._tel = MessageCollector(self.lc, channels.TELEMETRY, maxlen=8)
        self.client = CommandClient(self.lc)
        self.sim_client = CommandClient(self.lc, kind="sim")
        self.sim_acks = MessageCollector(self.lc, channels.SIM_ACK)   # anyone's
        self.statuses: list = []          # every ControllerStatus received, in order
        self.holding = False              # this operator holds the lease

    def _collect(self) -> None:
        if self._status.messages:
            self.statuses += self._status.messages
            self._status.messages.clear()

    def pump(self, ms: int = 50) -> None:
        self.lc.handle_timeout(ms)
        for _ in range(1000):
            if self.lc.handle_timeout(0) <= 0:
                break
        self._collect()

    @property
    def last(self):
        return self.statuses[-1] if self.statuses else None

    @property
    def steps(self) -> int:
        tel = self._tel.messages
        return tel[-1].telemetry.steps_completed if tel else 0

    def wait(self, pred: Callable[[Any], bool], timeout_s: float, what: str):
        """The first status from now on for which ``pred`` holds."""
        end = time.monotonic() + timeout_s
        seen = len(self.statuses)
        while True:
            self._collect()
            for st in self.statuses[seen:]:
                if pred(st):
                    return st
            seen = len(self.statuses)
            rem = end - time.monotonic()
            if rem <= 0:
                last = self.last
                raise PhaseError(f"no status with {what} within {timeout_s:g} s (last: "
                                 f"{last.state if last else None} "
                                 f"{last.fault_reason if last else ''!r})")
            self.pump(int(min(rem, 0.1) * 1000) + 1)

    def wait_sim_ack(self, since: int, timeout_s: float = 10.0):
        """The first simulator ack after the first ``since`` ones."""
        end = time.monotonic() + timeout_s
        while len(self.sim_acks.messages) <= since:
            if time.monotonic() > end:
                raise PhaseError(f"no simulator ack within {timeout_s:g} s")
            self.pump(100)
        return self.sim_acks.messages[since]

    def wait_state(self, state: str, timeout_s: float = 20.0):
        return self.wait(lambda s: s.state == state, timeout_s, f"state {state}")

    def send(self, kind: str, **kw):
        """Send like an operator: the lease is taken (and kept alive by heartbeats)
        before the first command that needs it."""
        from lcmtypes.messages import OperatorCommand, OperatorCommandKind
        if kind != "estop" and not self.holding:
            ack = self.client.take(timeout_s=2.0, retries=2)
            if not ack.accepted:
                raise PhaseError(f"take refused: {ack.reason}")
            self.client.start_heartbeat(0.1)
            self.holding = True
        ack = self.client.send(OperatorCommand(OperatorCommandKind(kind), **kw), timeout_s=2.0,
                               retries=2)
        self._collect()
        return ack

    def release(self) -> None:
        """Give the lease back (the console takes it next)."""
        if self.holding:
            self.holding = False
            ack = self.client.release(timeout_s=2.0, retries=2)
            self.client.lease_id = 0
            if not ack.accepted:
                raise PhaseError(f"release refused: {ack.reason}")

    def sim_reset(self):
        from lcmtypes.messages import SimCommand, SimCommandKind
        ack = self.sim_client.send(SimCommand(SimCommandKind.RESET), timeout_s=2.0, retries=2)
        self._collect()
        return ack

    def close(self) -> None:
        self.client.close()
        self.sim_client.close()
        self.sim_acks.close()
        self._status.close()
        self._tel.close()


def _status_dict(st) -> dict:
    return {"state": st.state, "fault_reason": st.fault_reason, "t": round(st.t, 4),
            "tick": st.tick,
            "devices": [{"name": d.name, "age_ticks": d.age_ticks, "missed": d.missed}
                        for d in st.devices]}


def _ack_dict(a) -> dict:
    return {"accepted": a.accepted, "reason": a.reason, "request_id": a.request_id}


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
    if not netns.inside():
        raise RuntimeError("run_scenario must run inside hil.netns (HIL_NETNS=1)")
    work.mkdir(parents=True, exist_ok=True)
    url = channels.udpm_url(LCM_PORT)
    env = child_env(url)
    sim = sim_config(url, "lockstep", idle_timeout_s=30.0)
    (work / "sim.toml").write_text(tomli_w.dumps(sim))
    sim_argv = [sys.executable, "-m", "sim_target.hil_sim", "--config", str(work / "sim.toml")]
    ctl_argv = [sys.executable, "-m", "hil.controller_process", "--config",
                str(CONFIG / "controller_process.toml"), "--clock", "lockstep", "--lcm-url", url]
    buses = load_bus_config(CONFIG / "buses.toml").buses
    log_path = work / "scenario.lcmlog"
    res: dict[str, Any] = {"lcm_url": url, "log": str(log_path), "buses": [b.name for b in buses]}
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


# ====================================================================== pytest side
def _namespace_run(argv: list[str], timeout: float) -> subprocess.CompletedProcess:
    from hil import netns
    proc = subprocess.Popen(netns.wrap(argv), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{argv[:4]} timed out after {timeout} s\n{out[-3000:]}\n{err[-3000:]}")
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


@pytest.fixture(scope="module")
def namespace():
    from hil import netns
    why = netns.unavailable_reason()
    if why:
        pytest.skip(f"private network namespace: {why}")


@pytest.fixture(scope="module")
def scenario(namespace, tmp_path_factory):
    work = tmp_path_factory.mktemp("hil_acceptance")
    r = _namespace_run([sys.executable, "-m", "tests.test_hil_acceptance", "scenario", str(work)],
                       timeout=150)
    assert r.returncode == 0, f"rc={r.returncode}\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["work"] = str(work)
    (work / "scenario.json").write_text(json.dumps(res, indent=1))   # for a post-mortem
    print(json.dumps({k: res.get(k) for k in ("startup_s", "wall_s", "error")}))
    return res


def _phase(res: dict, name: str) -> Any:
    if name not in res:
        pytest.fail(f"the scenario did not reach phase {name!r}: {res.get('error')}\n"
                    f"controller: {res.get('controller_tail')}\nsim: {res.get('sim_tail')}")
    return res[name]


def _by_bus(frames: list[dict]) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for f in frames:
        out.setdefault(f["bus"], []).append(f)
    return out


MOTOR_BUSES = ("leg_l_upper", "leg_l_lower", "leg_r_upper", "leg_r_lower")
FEEDBACK_KINDS = ("motor_fb", "ft_force", "ft_torque", "imu_quat", "imu_gyro", "imu_accel")
FRAMES_PER_TICK = {"leg_l_upper": 3, "leg_l_lower": 3, "leg_r_upper": 3, "leg_r_lower": 3,
                   "ft": 4, "imu": 3}


@pytest.mark.timeout(200)
def test_refused_command_gets_an_ack_with_the_reason_and_changes_nothing(scenario):
    r = _phase(scenario, "refused")
    assert r["ack"]["accepted"] is False
    assert r["ack"]["reason"] == "walk refused in READY: send stand first"
    assert "lcm walk steps=4" in r["line"] and "REFUSED (walk refused in READY" in r["line"]
    # the state did not change: READY before, in the next statuses, until the stand
    assert r["state_before"] == "ready" and r["states_after"] == ["ready"] * 3
    assert r["ticks_after"][-1] - r["ticks_after"][0] >= 100        # >= 0.2 s observed
    assert not [ln for ln in r["lines_between"] if " -> " in ln], r["lines_between"]
    # ... and nothing changed on the wire: the same safe command on every motor, no
    # mode request, no e-stop / clear / tare, until the (accepted) stand
    w = r["frames"]
    assert w["syncs"] >= 6 * 100 and w["motor_cmds"] >= 12 * 100 and w["undecodable"] == 0
    assert [dict(c) for c in w["distinct_cmd_payloads"]] == [SAFE_CMD]
    assert w["mode_requests"] == [] and w["one_shot"] == []
    assert r["stand_ack"]["accepted"]


@pytest.mark.timeout(200)
def test_estop_over_lcm_puts_damping_commands_on_every_motor_bus_within_one_tick(scenario):
    e = _phase(scenario, "estop")
    assert e["walk_ack"]["accepted"] and e["cmd_rc"] == 0 and "estop: accepted" in e["cmd_out"]
    assert "WALK -> ESTOP: operator e-stop" in e["transition"]
    assert e["status"]["state"] == "estop"
    tick = int(e["line"].split("[tick ")[1].split()[0])          # handled in this tick
    frames = _by_bus(e["frames"])
    assert set(MOTOR_BUSES) <= set(frames)
    for bus in MOTOR_BUSES:
        fb = frames[bus]
        k = next(i for i, f in enumerate(fb) if f["kind"] == "estop")
        assert fb[k]["counter"] == (tick + 1) & 0xFF               # sent in tick `tick`
        before = [f for f in fb[:k] if f["kind"] == "motor_cmd"]
        assert before and any(f["kp"] > 0 for f in before[-3:])   # walking: impedance
        rest = fb[k + 1:]
        s = next(i for i, f in enumerate(rest) if f["kind"] == "sync")
        assert not [f for f in rest[:s] if f["kind"] in ("motor_cmd", "motor_mode")]
        assert rest[s]["counter"] == (tick + 2) & 0xFF             # the very next tick
        nxt = next((i for i, f in enumerate(rest) if i > s and f["kind"] == "sync"), len(rest))
        tick1 = [f for f in rest[s:nxt] if f["kind"] in ("motor_cmd", "motor_mode")]
        modes = [f for f in tick1 if f["kind"] == "motor_mode"]
        cmds = [f for f in tick1 if f["kind"] == "motor_cmd"]
        assert len(modes) == 3 and all(f["mode"] == DAMPING for f in modes), tick1
        assert len(cmds) == 3 and all({k_: f[k_] for k_ in SAFE_CMD} == SAFE_CMD for f in cmds)
        assert all(f["counter"] == (tick + 2) & 0xF for f in cmds)
        # every command after the e-stop is the safe one
        later = [f for f in rest if f["kind"] == "motor_cmd"]
        assert later and all({k_: f[k_] for k_ in SAFE_CMD} == SAFE_CMD for f in later)
        # the drivers answer the very next SYNC in DAMPING with the fault latched (the
        # e-stop frame reached them), and stay there
        first = [f for f in rest[s:nxt] if f["kind"] == "motor_fb"]
        assert len(first) == 3 and all(f["counter"] == (tick + 2) & 0xFF for f in first)
        fbk = [f for f in rest[s:] if f["kind"] == "motor_fb"]
        assert all(f["status"] & 0x03 == DAMPING and f["status"] & 0x04 for f in fbk), fbk


@pytest.mark.timeout(200)
def test_killing_the_fake_robot_faults_within_20ms_of_bus_time_with_the_reason_in_status(scenario):
    k = _phase(scenario, "kill")
    st = k["status"]
    assert st["state"] == "fault"
    assert st["fault_reason"].startswith("stale device: ")
    assert f"without a fresh sample (limit {STALE_TICKS} ticks)" in st["fault_reason"]
    assert "STAND -> FAULT: stale device" in k["fault_line"]
    fault_tick = int(k["fault_line"].split("[tick ")[1].split()[0])
    assert max(d["age_ticks"] for d in st["devices"]) > STALE_TICKS
    # on the wire: the first SYNC no device answered, and the SYNC after which the
    # controller's commands are damping, counted per bus
    frames = _by_bus(k["frames"])
    assert set(FRAMES_PER_TICK) <= set(frames)
    first_unanswered, damped_at = {}, {}
    for bus, fb in frames.items():
        sync_at = None
        got: dict[int, int] = {}
        seq = 0
        for f in fb:
            if f["kind"] == "sync":
                seq += 1
                sync_at = (seq, f["counter"])
            elif f["kind"] in FEEDBACK_KINDS and sync_at and f["counter"] == sync_at[1]:
                got[sync_at[0]] = got.get(sync_at[0], 0) + 1
            elif f["kind"] == "motor_mode" and f["mode"] == DAMPING and bus not in damped_at:
                damped_at[bus] = sync_at
        complete = [s for s, n in got.items() if n >= FRAMES_PER_TICK[bus]]
        assert complete, f"{bus}: no complete tick before the kill: {fb}"
        first_unanswered[bus] = max(complete) + 1
        assert not [s for s in got if s > max(complete) + 1], f"{bus}: answers after the kill?"
    assert set(damped_at) == set(MOTOR_BUSES)
    # SYNC counters are the tick numbers + 1 (mod 256): the damping commands follow the
    # fault tick's SYNC on every motor bus
    assert all(c == (fault_tick + 1) & 0xFF for _, c in damped_at.values()), damped_at
    # bus time from the first unanswered SYNC to the SYNC of the damping commands
    # (sequence numbers are per bus and window, counters are mod 256: use the counters)
    first_c = {}
    for bus, fb in frames.items():
        syncs = [f["counter"] for f in fb if f["kind"] == "sync"]
        first_c[bus] = syncs[first_unanswered[bus] - 1]
    ticks = max(((fault_tick + 1) - c) & 0xFF for c in first_c.values())
    print(f"first unanswered SYNC per bus {first_c}; damping after SYNC "
          f"{(fault_tick + 1) & 0xFF}: {ticks} ticks = {ticks * PERIOD_S * 1e3:.0f} ms")
    assert ticks * PERIOD_S <= 0.020 + 1e-9
    # at the limit, not before it (one tick less only if the controller itself had
    # missed a frame the listener saw just before the kill)
    assert STALE_TICKS - 1 <= ticks <= STALE_TICKS
    sd = _phase(scenario, "shutdown")
    # the robot was killed: the controller ended in FAULT, and says so (exit 3)
    assert sd["rc"] == 3 and sd["summary"]["state"] == "exit" and sd["wall_s"] < 10


@pytest.mark.timeout(200)
def test_console_keys_in_a_terminal_change_the_controller_state(scenario):
    c = _phase(scenario, "console")
    if "skipped" in c:
        pytest.skip(c["skipped"])
    print(f"console driven through {c['terminal']}")
    got = [(s["key"], s.get("state"), s.get("states")) for s in c["steps"]]
    # x (stop) while standing: accepted, nothing changes; e: ESTOP; c: INIT -> READY;
    # r: the fake robot is reset (READY stays); s: STAND
    assert got == [("x", None, ["stand"]), ("e", "estop", None), ("c", "ready", None),
                   ("r", None, ["ready"]), ("s", "stand", None)], got
    ack = c["steps"][3]["sim_ack"]
    assert ack["accepted"] and ack["reason"].startswith("reset at sim t="), ack
    if c["terminal"] == "tmux":                             # the rendered screen
        scr = c["steps"][1]["screen"]
        assert "state: ESTOP" in scr and "estop: accepted" in scr
        assert "s stand  w walk" in scr                     # the key help line
        assert "sim reset: accepted - reset at sim t=" in c["steps"][3]["screen"]
        assert "state: STAND" in c["steps"][4]["screen"]
    assert c["exit_status"] == 0                            # q quits cleanly


@pytest.mark.timeout(200)
@pytest.mark.skipif(shutil.which("javac") is None or shutil.which("java") is None,
                    reason="a JDK (javac, java) is needed for lcm-spy's Java types")
def test_spy_decodes_every_channel_of_the_recorded_run_with_the_java_types(scenario, tmp_path):
    from lcmtypes import channels
    log = Path(scenario["log"])
    assert log.is_file() and log.stat().st_size > 10_000
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_hil.py"), "--spy-log", str(log),
                        "--cache-dir", str(tmp_path / "jar")], cwd=ROOT, capture_output=True,
                       text=True, timeout=180)
    assert r.returncode == 0, r.stdout + r.stderr
    print(r.stdout)
    rows = {ln.split()[0]: ln.split() for ln in r.stdout.splitlines()
            if ln.startswith("HUBO_")}
    want = {channels.STATUS: "controller_status_t", channels.TELEMETRY: "controller_telemetry_t",
            channels.OPERATOR_COMMAND: "operator_command_t", channels.OPERATOR_ACK: "command_ack_t",
            channels.SIM_COMMAND: "sim_command_t", channels.SIM_ACK: "command_ack_t",
            channels.GROUND_TRUTH: "sim_ground_truth_t"}
    for ch, typ in want.items():
        assert ch in rows, f"{ch} missing:\n{r.stdout}"
        assert rows[ch][1] == f"hubo_lcm.{typ}", rows[ch]
        assert int(rows[ch][2]) > 0 and rows[ch][-1] == "0"      # decoded, none undecodable
    assert rows[channels.LOG_SYNC][1] == "?"                     # raw sync tokens: no type
    assert "state=" in r.stdout and "fault_reason=" in r.stdout  # fields decoded by Java


@pytest.mark.timeout(200)
def test_stand_walk_10_steps_30ns_lateral_push_survives_by_ground_truth(namespace, tmp_path):
    r = _namespace_run([sys.executable, "-m", "hil.hil_run", "--clock", "lockstep", "--steps", "10",
                        "--impulse", "30", "--direction", "left", "--push-when", "walk",
                        "--quiet", "--json", "--workdir", str(tmp_path / "run"), "--plot", "",
                        "--timeout", "150"], timeout=180)
    assert r.returncode == 0, f"rc={r.returncode}\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    res = json.loads(r.stdout.strip().splitlines()[-1])
    print(json.dumps({k: res.get(k) for k in ("survived", "survived_truth", "fall_time_s", "steps_completed",
                                               "sim_time_s", "max_delta_xi_eos_m", "wall_time_s")}))
    pushes = [ln for ln in res["sim_lines"] if "push 30 Ns left" in ln]
    assert len(pushes) == 1 and res["sim_commands"] == 1          # applied by the simulator
    t_push = float(pushes[0].split("from sim t=")[1].split()[0])
    # survived: the simulator's ground truth never reported a fall (pelvis below 60 %
    # of its height, or a body other than a foot touching the ground), observed until
    # well after the push; the controller walked all 10 steps without any fault
    assert res["survived_truth"], f"fell at sim t={res['fall_time_s']} (push at {t_push})"
    assert res["sim_time_s"] > t_push + 3.0
    assert res["steps_completed"] == 10 and res["final_state"] == "exit" and res["controller"]["faults"] == 0
    assert res["survived"]


# ====================================================================== driver entry
def main(argv: list[str]) -> int:
    if len(argv) != 2 or argv[0] != "scenario":
        print("usage: python -m tests.test_hil_acceptance scenario WORKDIR", file=sys.stderr)
        return 2
    res = run_scenario(Path(argv[1]))
    print(json.dumps(res, separators=(",", ":"), default=str), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
