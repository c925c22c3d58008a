"""The scripted controller-side client of the cross-process tests of
``tests/test_can_acceptance.py``, run by them inside a private network namespace
(``python -c "from tests.can_acceptance_client import client_main; ..."``): starts
``hil sim`` (RobotSim, lock-step), runs a scenario over ``RobotBus`` -- enable, stand,
ankle torque seen by the F/T, IMU, a silenced device, the watchdog latch; or a run
with injected frame loss -- and prints one JSON line of what it saw, which the tests
judge. The traffic of two buses is captured with a sniffer socket into a python-can
``can.Logger`` candump log. No sleeps synchronise anything (``select`` on the
simulator's "ready" line).
"""
from __future__ import annotations

import argparse
import json
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from robot.types import JOINT_NAMES, JointCommands, JointMode

DT = 0.002
ANKLE = JOINT_NAMES.index("l_ankle_pitch")
ANKLE_TAU = 20.0              # N*m, commanded on l_ankle_pitch in the cross-process run


def _hold(q: np.ndarray, kp: float = 5000.0, kd: float = 40.0) -> JointCommands:
    """Position mode on every joint (the standing servo gains of RobotSim)."""
    c = JointCommands.safe()
    c.mode[:] = JointMode.IMPEDANCE
    c.q_des[:] = q
    c.kp[:] = kp
    c.kd[:] = kd
    return c


# ====================================================== cross-process client
def _hil_sim_argv() -> list[str]:
    exe = Path(sys.executable).with_name("hil")
    return [str(exe), "sim"] if exe.exists() else [sys.executable, "-m", "hil.cli", "sim"]


class _Capture:
    """Sniffer sockets on some udp_multicast buses (multicast delivers every frame to
    every member), written to a candump-format ``can.Logger``; the channel is renamed
    ``can<bus index>`` (candump channel names are alphanumeric)."""

    def __init__(self, cfg, names: list[str], path: str):
        import can
        from drivers.factory import open_bus
        self.buses = [(f"can{[b.name for b in cfg.buses].index(n)}", open_bus(cfg.bus(n)))
                      for n in names]
        self.logger = can.Logger(path)
        self.frames = 0

    def drain(self) -> None:
        for channel, bus in self.buses:
            while (msg := bus.recv(0)) is not None:
                msg.channel = channel
                self.logger.on_message_received(msg)
                self.frames += 1

    def close(self) -> None:
        self.drain()
        self.logger.stop()
        for _, bus in self.buses:
            bus.shutdown()


def _start_sim(sim_cfg: str) -> subprocess.Popen:
    """``hil sim`` in lock-step; returns once it prints "ready" (its buses are open).
    stderr goes to a file, not a pipe nobody drains."""
    err = tempfile.TemporaryFile("w+")
    emu = subprocess.Popen([*_hil_sim_argv(), "--config", sim_cfg, "--idle-timeout", "10"],
                           stdout=subprocess.PIPE, stderr=err, text=True)
    emu.stderr_file = err  # type: ignore[attr-defined]
    ready, _, _ = select.select([emu.stdout], [], [], 60.0)
    line = emu.stdout.readline() if ready else ""
    if "ready" not in line:
        emu.kill()
        emu.communicate(timeout=10)
        raise RuntimeError(f"hil sim not ready: {line!r}\n{_stderr(emu)}")
    return emu


def _stderr(emu: subprocess.Popen) -> str:
    f = emu.stderr_file
    f.seek(0)
    return f.read()[-2000:]


def _stop_sim(emu: subprocess.Popen) -> tuple[dict, int]:
    emu.send_signal(signal.SIGTERM)
    try:
        out, _ = emu.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        emu.kill()
        emu.communicate(timeout=10)
        raise RuntimeError(f"hil sim did not stop on SIGTERM\n{_stderr(emu)}") from None
    if emu.returncode != 0 or not out.strip():
        raise RuntimeError(f"hil sim rc={emu.returncode}\n{_stderr(emu)}")
    return json.loads(out.strip().splitlines()[-1]), emu.returncode


def _mean(xs) -> list[float]:
    return np.mean(np.asarray(xs, dtype=float), axis=0).tolist()


def _summary(samples) -> dict:
    """Averages over a window of SensorData (the sim adds seeded noise)."""
    return {"fl": _mean([s.ft_left.force for s in samples]),
            "tl": _mean([s.ft_left.torque for s in samples]),
            "fr": _mean([s.ft_right.force for s in samples]),
            "tr": _mean([s.ft_right.torque for s in samples]),
            "quat": _mean([s.imu.quat_wxyz for s in samples]),
            "gyro": _mean([s.imu.gyro for s in samples]),
            "accel": _mean([s.imu.accel for s in samples]),
            "tau": _mean([s.tau for s in samples]), "q": _mean([s.q for s in samples])}


def _first_pose(host, cap=None):
    """SYNC until every device answered once (motors still OFF): the standing pose.
    udp may lose a frame, and the loss run drops 1 % on purpose."""
    for _ in range(10):
        s = host.read(host.tick_count * DT)
        if cap is not None:
            cap.drain()
        if s.fresh:
            return s
    raise RuntimeError("no complete first sample in 10 ticks")


def _scenario_acceptance(host, cap, res: dict, silenced: str, silence_from: int) -> None:
    def tick(cmd):
        s = host.tick(cmd, host.tick_count * DT)
        cap.drain()
        return s

    s = _first_pose(host, cap)                       # tick 1 (normally): motors still OFF
    res["modes_before"] = [int(m.mode) for m in host.health().motors]
    q0 = s.q.copy()
    hold = _hold(q0)
    fz_sum, window, seen = [], [], {}
    for k in range(1000):                            # 2 s of sim time in position mode
        s = tick(hold)
        fz_sum.append(s.ft_left.force[2] + s.ft_right.force[2])
        if silence_from - 5 <= host.tick_count <= silence_from + 30:
            seen[host.tick_count] = host.health().device(silenced).fresh
        if k >= 950:
            window.append(s)
    h = host.health()
    res["hold"] = _summary(window)
    res["hold"]["q0"] = q0.tolist()
    res["hold"]["fz_sum_min_after_settle"] = float(min(fz_sum[250:]))
    res["hold"]["fz_sum_max_after_settle"] = float(max(fz_sum[250:]))
    res["hold"]["modes"] = [int(m.mode) for m in h.motors]
    res["hold"]["latched"] = sorted(h.latched_faults)
    res["stale"] = {"silenced": silenced, "from_step": silence_from, "fresh": seen,
                    "missed": h.device(silenced).missed_ticks,
                    "others_missed": sum(x.missed_ticks for x in h.devices
                                         if x.label != silenced)}
    ankle = _hold(q0)
    ankle.kp[ANKLE] = ankle.kd[ANKLE] = 0.0
    ankle.tau_ff[ANKLE] = ANKLE_TAU                  # torque mode on l_ankle_pitch
    window = []
    for k in range(250):
        s = tick(ankle)
        if k >= 200:
            window.append(s)
    res["ankle"] = _summary(window)
    for _ in range(100):
        tick(hold)
    # the controller goes silent: SYNC only, no commands
    first_latched: dict[str, int] = {}               # joint -> silent ticks until reported
    for k in range(40):
        host.read(host.tick_count * DT)
        cap.drain()
        for m in host.health().motors:
            if m.latched:
                first_latched.setdefault(m.joint, k + 1)
        if len(first_latched) == 12:
            break
    host.read(host.tick_count * DT)                  # the state-change status frames are in
    cap.drain()
    h = host.health()
    res["watchdog"] = {"first_latched": first_latched,
                       "watchdog_ms": host.cfg.protocol.watchdog_ms,
                       "modes": [int(m.mode) for m in h.motors],
                       "timeout": [m.timeout for m in h.motors],
                       "faults": [int(m.fault) for m in h.motors]}
    for _ in range(50):                               # commands again: still latched
        tick(hold)
    h = host.health()
    res["watchdog"]["after_resume_modes"] = [int(m.mode) for m in h.motors]
    res["watchdog"]["after_resume_latched"] = len(h.latched_faults)
    res["watchdog"]["after_resume_faults"] = [int(m.fault) for m in h.motors]
    host.clear_faults()
    fresh = 0
    for _ in range(10):
        fresh += tick(hold).fresh
    h = host.health()
    res["watchdog"]["after_clear_modes"] = [int(m.mode) for m in h.motors]
    res["watchdog"]["after_clear_latched"] = len(h.latched_faults)
    res["watchdog"]["after_clear_fresh_ticks"] = fresh


def _scenario_loss(host, res: dict, ticks: int) -> None:
    s = _first_pose(host)
    hold = _hold(s.q.copy())
    fresh, window = 0, []
    for k in range(ticks):
        s = host.tick(hold, host.tick_count * DT)
        fresh += s.fresh
        if k >= ticks - 50:
            window.append(s)
    res["loss"] = _summary(window)
    res["loss"]["fresh_ticks"] = fresh
    res["loss"]["ticks"] = ticks
    res["loss"]["modes"] = [int(m.mode) for m in host.health().motors]


def client_main(argv: list[str]) -> int:
    """The scripted controller-side client (run inside the namespace by the tests):
    starts ``hil sim``, runs a scenario over ``RobotBus``, prints one JSON line."""
    from drivers.bus_config import load_bus_config
    from drivers.robot_bus import RobotBus

    ap = argparse.ArgumentParser()
    ap.add_argument("scenario", choices=("acceptance", "loss"))
    ap.add_argument("--sim-config", required=True)
    ap.add_argument("--buses", required=True)
    ap.add_argument("--capture", default=None)
    ap.add_argument("--silenced", default="r_knee")
    ap.add_argument("--silence-from", type=int, default=600)
    ap.add_argument("--ticks", type=int, default=500)
    a = ap.parse_args(argv)
    cfg = load_bus_config(a.buses)
    res: dict = {"scenario": a.scenario}
    cap = _Capture(cfg, ["leg_l_lower", "ft"], a.capture) if a.capture else None
    emu = _start_sim(a.sim_config)
    t0 = time.monotonic()
    try:
        with RobotBus(cfg) as host:
            if a.scenario == "acceptance":
                _scenario_acceptance(host, cap, res, a.silenced, a.silence_from)
            else:
                _scenario_loss(host, res, a.ticks)
            h = host.health()
            res["ticks"] = h.tick
            res["missed_ticks"] = sum(d.missed_ticks for d in h.devices)
            res["stale_frames"] = sum(d.stale_frames for d in h.devices)
            res["duplicate_frames"] = sum(d.duplicate_frames for d in h.devices)
            res["status_missed"] = sum(m.status_missed for m in h.motors)
            res["incomplete_ticks"] = sum(b.incomplete_ticks for b in h.buses)
            res["echoes"] = sum(b.echoes_ignored for b in h.buses)
            res["kernel_filter"] = all(b.kernel_filter for b in h.buses)
    except BaseException:
        emu.kill()
        emu.communicate(timeout=10)
        raise
    finally:
        if cap is not None:
            cap.close()
            res["captured_frames"] = cap.frames
    res["elapsed_s"] = time.monotonic() - t0
    res["emulator"], res["emulator_rc"] = _stop_sim(emu)
    print(json.dumps(res))
    return 0
