"""Cross-process HIL over CAN: the controller side (RobotBus) and the fake robot
(``hil_sim.run`` with the fake plant, ``fake_sim_argv``) as separate processes, talking
only CAN, in lock-step, inside a private network namespace (``unshare -rn``; lo up with
multicast, 224.0.0.0/4 routed via lo). Once per transport (``tests.can_transport``):
CAN-over-UDP (``udp_multicast``, hop_limit 0), and SocketCAN vcan0..5 created inside
the namespace where the kernel has vcan. Nothing leaves the namespace. Every subprocess has a timeout and is killed (with
its process group) on expiry: the test fails rather than hangs."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest


ROOT = Path(__file__).resolve().parents[1]
NETNS_SETUP = "ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo"
TICKS = 300

HOST_SCRIPT = textwrap.dedent(r'''
    import json, select, signal, subprocess, sys, time
    import numpy as np
    from drivers.bus_config import load_bus_config
    from drivers.robot_bus import RobotBus
    from robot.types import JointCommands, JointMode

    sim_cfg, buses_cfg, ticks = sys.argv[1], sys.argv[2], int(sys.argv[3])
    from tests.test_can_netns import fake_sim_argv
    emu = subprocess.Popen(fake_sim_argv(sim_cfg, 10.0),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    def fail(why):
        emu.kill()
        out, err = emu.communicate(timeout=10)
        print(json.dumps({"error": why, "emulator_stderr": err[-2000:]}))
        sys.exit(3)
    ready, _, _ = select.select([emu.stdout], [], [], 30.0)
    line = emu.stdout.readline() if ready else ""
    if "ready" not in line:
        fail(f"emulator not ready: {line!r}")
    cmd = JointCommands.safe()
    cmd.mode[:] = JointMode.IMPEDANCE
    cmd.q_des[:] = 0.25
    cmd.kp[:] = 100.0
    cmd.kd[:] = 8.0
    fresh = 0
    t0 = time.monotonic()
    with RobotBus(load_bus_config(buses_cfg)) as host:
        for k in range(ticks):
            s = host.tick(cmd, k * 0.002)
            fresh += s.fresh
        h = host.health()
    elapsed = time.monotonic() - t0
    emu.send_signal(signal.SIGTERM)
    try:
        out, err = emu.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        fail("emulator did not stop on SIGTERM")
    stats = json.loads(out.strip().splitlines()[-1])
    print(json.dumps({
        "fresh": fresh, "elapsed_s": elapsed, "q": s.q.tolist(),
        "fz_left": float(s.ft_left.force[2]), "quat": s.imu.quat_wxyz.tolist(),
        "modes": [int(m.mode) for m in h.motors],
        "echoes": sum(b.echoes_ignored for b in h.buses),
        "kernel_filter": all(b.kernel_filter for b in h.buses),
        "bus_off_ft": h.bus("ft").bus_off_frames, "errors": h.error_frames,
        "stale": sum(d.stale_frames for d in h.devices),
        "emulator": stats, "emulator_rc": emu.returncode}))
''')


def fake_sim_argv(sim_cfg: str, idle_timeout_s: float) -> list[str]:
    """``hil sim`` with the fake plant (``hil sim --plant`` names only the project's
    plants, so the stand-in goes through ``hil_sim.run``'s ``factory``): prints the
    "ready" line, serves until SIGTERM or idle, prints the statistics as JSON."""
    code = ("import sys; from tests.test_can_netns import fake_sim_main; "
            "sys.exit(fake_sim_main(sys.argv[1:]))")
    return [sys.executable, "-c", code, sim_cfg, str(idle_timeout_s)]


def fake_sim_main(argv: list[str]) -> int:
    import dataclasses
    from sim_target import hil_sim
    from tests.test_can_fakeplant import FakePlant
    cfg = hil_sim.load_sim_config(argv[0])
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run,
                                                           idle_timeout_s=float(argv[1])))
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    stats = hil_sim.run(cfg, lambda: bool(stop), factory=FakePlant)
    print(json.dumps(stats, separators=(",", ":")), flush=True)
    return 0


def _netns_available() -> str | None:
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} not installed"
    try:
        r = subprocess.run(["unshare", "-rn", "sh", "-c", NETNS_SETUP], capture_output=True,
                           text=True, timeout=20)
    except subprocess.TimeoutExpired:
        return "unshare -rn timed out"
    if r.returncode != 0:
        return f"unshare -rn not permitted here: {r.stderr.strip() or r.returncode}"
    return None


def _run_in_netns(args: list[str], timeout: float) -> subprocess.CompletedProcess:
    cmd = ["unshare", "-rn", "sh", "-c", f'{NETNS_SETUP} && exec "$0" "$@"', *args]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"cross-process HIL timed out after {timeout} s\n{out}\n{err}")
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def test_lockstep_hil_over_can_in_private_netns(tmp_path, can_transport):
    reason = _netns_available()
    if reason:
        pytest.skip(reason)
    sim = tmp_path / "sim.toml"
    sim.write_text(textwrap.dedent(f'''
        buses = "{can_transport.buses}"
        [clock]
        mode = "lockstep"
        control_rate_hz = 500.0
        [noise]
        seed = 5
        force_n = 0.5
        [[faults.error_frames]]
        bus = "ft"
        kind = "bus_off"
        at_step = 10
    '''))
    script = tmp_path / "host.py"
    script.write_text(HOST_SCRIPT)
    r = _run_in_netns(can_transport.wrap([sys.executable, str(script), str(sim),
                                          str(can_transport.buses), str(TICKS)]), timeout=120)
    assert r.returncode == 0, f"rc={r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"
    res = json.loads(r.stdout.strip().splitlines()[-1])
    print(json.dumps(res))
    # udp_multicast may lose frames: require most ticks fresh, not all
    assert res["fresh"] >= 0.95 * TICKS, res
    assert all(abs(q - 0.25) < 0.01 for q in res["q"]), res["q"]
    assert all(m == 2 for m in res["modes"])
    assert abs(res["fz_left"] - 392.4) < 30.0
    assert abs(sum(x * x for x in res["quat"]) - 1.0) < 1e-6
    if can_transport.name == "udp_multicast":
        # udp echoes our own frames; the socket filter drops them before they reach us
        assert res["kernel_filter"] and res["echoes"] == 0
    else:
        # SocketCAN delivers a socket's own frames only with receive_own_messages (off)
        assert res["echoes"] == 0
    assert res["bus_off_ft"] == 1              # error frames survive the transport
    emu = res["emulator"]
    assert emu["steps"] >= 0.95 * TICKS and emu["commands_accepted"] > 0.9 * 12 * TICKS
    assert res["emulator_rc"] == 0
