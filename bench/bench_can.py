"""Benchmark of the CAN path (not a test).

    python bench/bench_can.py [--ticks N] [--plant hold|robot] [--no-udp] [--json]

1. Lock-step round trip of one control tick, host ``RobotBus`` against the fake robot
   (``CanEmulator``): ``tick()`` = SYNC + all commands => all feedback, and the
   DESIGN-order split ``read()`` (SYNC => all feedback) + ``write()`` (commands):
   - python-can ``virtual``, one process (the emulator runs inside the host's drain);
   - ``udp_multicast``, ``hil sim``'s emulator in a second process, inside a private
     network namespace (the script re-executes itself under ``unshare -rn``; lo up with
     multicast, 224.0.0.0/4 via lo, hop_limit 0: nothing leaves the machine).
   p50 / p99 / max in microseconds and frames per tick (host -> devices, devices ->
   host, own echoes seen back). The default plant is a zero-cost stand-in so the
   numbers are the CAN path's; ``--plant robot`` puts MuJoCo (RobotSim) behind it.
2. Encode / decode cost per frame, the struct codec (``drivers.codec``) against
   cantools on the DBC (``drivers/hubo.dbc``): p50 in microseconds per frame kind.
3. A few frames of a virtual run captured with ``can.Logger`` (candump format) and
   decoded by the ``cantools decode`` CLI.

GC is disabled while timing (as in the controller process). Runs in well under two
minutes with the defaults.
"""
from __future__ import annotations

import argparse
import gc
import json
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

import can  # noqa: E402

from drivers import codec, dbc  # noqa: E402
from drivers.bus_config import load_bus_config  # noqa: E402
from drivers.factory import close_buses, open_buses  # noqa: E402
from drivers.robot_bus import RobotBus  # noqa: E402
from robot.types import (N_JOINTS, ImuData, JointCommands, JointMode,  # noqa: E402
                               SensorData, Wrench)
from sim_target.can_emulator import CanEmulator, EmulatorConfig  # noqa: E402

DT = 0.002
NETNS_SETUP = "ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo"
BUSES = ROOT / "config" / "buses.toml"


class HoldPlant:
    """Zero-cost plant for timing the CAN path: joints sit at their position command,
    the feet carry the weight, the IMU is upright. ``bench_can.py --sim-child`` runs it behind hil sim."""

    def __init__(self, weight_n: float = 784.8):
        self.time = 0.0
        self.q = np.zeros(N_JOINTS)
        half = 0.5 * weight_n
        self._left = Wrench(np.array([0.0, 0.0, half]), np.zeros(3))
        self._right = Wrench(np.array([0.0, 0.0, half]), np.zeros(3))
        self._imu = ImuData(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3),
                            np.array([0.0, 0.0, 9.81]))
        self._zero = np.zeros(N_JOINTS)

    def set_commands(self, cmd: JointCommands) -> None:
        imp = np.asarray(cmd.mode) == JointMode.IMPEDANCE
        self.q = np.where(imp, cmd.q_des, self.q)

    def advance(self, duration_s: float) -> None:
        self.time += duration_s

    def sensors(self, t: float) -> SensorData:
        return SensorData(t=t, q=self.q.copy(), qd=self._zero, tau=self._zero,
                          ft_left=self._left, ft_right=self._right, imu=self._imu)


def make_plant(kind: str):
    if kind == "robot":
        from sim_target.robot_sim import RobotSim
        return RobotSim()
    return HoldPlant()


def hold_command(q: np.ndarray) -> JointCommands:
    c = JointCommands.safe()
    c.mode[:] = JointMode.IMPEDANCE
    c.q_des[:] = q
    c.kp[:] = 5000.0
    c.kd[:] = 40.0
    return c


def stats_us(samples: list[float] | np.ndarray) -> dict:
    us = np.asarray(samples) * 1e6
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max()), "n": int(us.size)}


def time_ticks(host: RobotBus, ticks: int, warmup: int = 100, block: int = 500) -> dict:
    """tick() rounds and read()+write() rounds, in alternating blocks (so a change of
    machine load hits both alike); per-round wall times (s) after a warm-up."""
    s = host.read(0.0)
    cmd = hold_command(s.q)
    clock = time.perf_counter
    for _ in range(warmup):
        host.tick(cmd, host.tick_count * DT)
    tick_t, read_t, write_t = [], [], []
    fresh = 0
    gc.collect()
    gc.disable()
    try:
        while len(tick_t) < ticks:
            for _ in range(min(block, ticks - len(tick_t))):
                t0 = clock()
                s = host.tick(cmd, host.tick_count * DT)
                tick_t.append(clock() - t0)
                fresh += s.fresh
            # the split: commands of tick k at its end, before SYNC k+1 (DESIGN order)
            host.read(host.tick_count * DT)
            host.write(cmd)
            for _ in range(min(block, ticks - len(read_t))):
                t0 = clock()
                s = host.read(host.tick_count * DT)
                t1 = clock()
                host.write(cmd)
                read_t.append(t1 - t0)
                write_t.append(clock() - t1)
                fresh += s.fresh
    finally:
        gc.enable()
    h = host.health()
    rt, wt = np.array(read_t), np.array(write_t)
    return {"tick": stats_us(tick_t), "read": stats_us(rt), "write": stats_us(wt),
            "read_write": stats_us(rt + wt), "fresh": fresh, "timed_ticks": 2 * ticks,
            "echoes": sum(b.echoes_ignored for b in h.buses),
            "missed_ticks": sum(d.missed_ticks for d in h.devices),
            "stale_frames": sum(d.stale_frames for d in h.devices),
            "host_ticks": h.tick}


def frames_per_tick(res: dict, emu_stats: dict) -> dict:
    n = res["host_ticks"]
    return {"host_to_devices": emu_stats["frames_in"] / n,
            "devices_to_host": emu_stats["frames_sent"] / n,
            "echoes_seen_by_host": res["echoes"] / n}


# ------------------------------------------------------------ virtual
def bench_virtual(ticks: int, plant_kind: str, capture: str | None = None) -> dict:
    cfg = load_bus_config(BUSES).as_virtual(f"bench-{uuid.uuid4().hex}")
    emu_buses = open_buses(cfg)
    emu = CanEmulator(make_plant(plant_kind), cfg, EmulatorConfig(), buses=emu_buses)
    host = RobotBus(cfg, poll=emu.poll)
    try:
        res = time_ticks(host, ticks)
        res["frames_per_tick"] = frames_per_tick(res, emu.stats.__dict__)
        if capture:
            res["capture"] = capture_virtual(cfg, host, capture)
    finally:
        host.close()
        close_buses(emu_buses)
    return res


def capture_virtual(cfg, host: RobotBus, path: str, ticks: int = 3) -> int:
    """A few ticks seen by a sniffer on the leg_l_lower bus, into a candump log."""
    spec = cfg.bus("leg_l_lower")
    sniff = can.Bus(interface="virtual", channel=spec.channel, ignore_config=True)
    logger = can.Logger(path)
    n = 0
    try:
        cmd = hold_command(host.sensors(0.0).q)
        cmd.kp[5] = cmd.kd[5] = 0.0
        cmd.tau_ff[5] = -12.5                  # l_ankle_roll under torque control
        for _ in range(ticks):
            host.tick(cmd, host.tick_count * DT)
            while (msg := sniff.recv(0)) is not None:
                msg.channel = "can1"
                logger.on_message_received(msg)
                n += 1
    finally:
        logger.stop()
        sniff.shutdown()
    return n


# ------------------------------------------------------- udp_multicast
def _bench_files(tmp: Path, port_base: int) -> Path:
    ports = iter(range(port_base, port_base + 100))
    text = re.sub(r"(?m)^port = \d+", lambda _: f"port = {next(ports)}", BUSES.read_text())
    (tmp / "buses.toml").write_text(text)
    sim = tmp / "sim.toml"
    sim.write_text(f'buses = "{tmp / "buses.toml"}"\n[clock]\nmode = "lockstep"\n'
                   'control_rate_hz = 500.0\n[run]\nidle_timeout_s = 10.0\n')
    return sim


def sim_child(sim_cfg: str) -> int:
    """The fake robot around the HoldPlant (hil sim's run(), as `hil sim` does)."""
    from sim_target import hil_sim
    cfg = hil_sim.load_sim_config(sim_cfg)
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    stats = hil_sim.run(cfg, lambda: bool(stop), factory=HoldPlant)
    print(json.dumps(stats, separators=(",", ":")), flush=True)
    return 0


def udp_inner(ticks: int, plant_kind: str) -> int:
    """Inside the namespace: hil sim in a second process, RobotBus here."""
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        sim = _bench_files(tmp, 45101)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE)]))
        err = (tmp / "sim.stderr").open("w+")       # a file: no pipe to fill up
        # hil sim chooses among the project's plants only: the bench's own HoldPlant
        # is handed to its run() by this script's --sim-child
        argv = ([sys.executable, "-m", "sim_target.hil_sim", "--config", str(sim), "--plant",
                 "robot_sim", "--idle-timeout", "10"] if plant_kind == "robot" else
                [sys.executable, str(Path(__file__).resolve()), "--sim-child", str(sim)])
        emu = subprocess.Popen(argv,
                               stdout=subprocess.PIPE, stderr=err, text=True,
                               env=env, cwd=ROOT)
        try:
            ready, _, _ = select.select([emu.stdout], [], [], 60.0)
            line = emu.stdout.readline() if ready else ""
            if "ready" not in line:
                raise RuntimeError(f"hil sim not ready: {line!r}")
            with RobotBus(load_bus_config(tmp / "buses.toml")) as host:
                res = time_ticks(host, ticks)
            emu.send_signal(signal.SIGTERM)
            out, _ = emu.communicate(timeout=20)
            stats = json.loads(out.strip().splitlines()[-1])
        except BaseException:
            emu.kill()
            emu.communicate(timeout=10)
            err.seek(0)
            print(err.read()[-2000:], file=sys.stderr)
            raise
        finally:
            err.close()
    res["frames_per_tick"] = frames_per_tick(res, stats)
    res["emulator"] = stats
    print(json.dumps(res))
    return 0


def bench_udp(ticks: int, plant_kind: str) -> dict:
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return {"skipped": f"{tool} not installed"}
    cmd = ["unshare", "-rn", "sh", "-c", f'{NETNS_SETUP} && exec "$0" "$@"', sys.executable,
           str(Path(__file__).resolve()), "--udp-inner", "--ticks", str(ticks),
           "--plant", plant_kind]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=90)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        return {"skipped": "timed out after 90 s"}
    if proc.returncode != 0:
        return {"skipped": f"rc {proc.returncode}: {err.strip()[-400:]}"}
    return json.loads(out.strip().splitlines()[-1])


# --------------------------------------------------------------- codec
def codec_cases() -> list[tuple]:
    """(kind, DBC name, frame id, encode(), decode(data), signals, cantools message)."""
    db = dbc.load()
    cases = [
        ("sync", "SYNC", lambda: codec.encode_sync(7), codec.decode_sync, {"counter": 7}),
        ("motor_cmd", "MOTOR_CMD_L_KNEE",
         lambda: codec.encode_motor_cmd(1.075, 0.1, 5000.0, 40.0, -2.5, 7),
         codec.decode_motor_cmd,
         {"position": 1.075, "velocity": 0.1, "kp": 5000.0, "kd": 40.0, "torque_ff": -2.5,
          "counter": 7}),
        ("motor_fb", "MOTOR_FB_L_KNEE",
         lambda: codec.encode_motor_fb(1.075, -0.2, -61.8, 2, 7), codec.decode_motor_fb,
         {"position": 1.075, "velocity": -0.2, "torque": -61.8, "status": 2, "counter": 7}),
        ("motor_status", "MOTOR_STATUS_L_KNEE",
         lambda: codec.encode_motor_status(2, 0, 35.0, 48.0, 0, 7), codec.decode_motor_status,
         {"state": 2, "flags": 0, "fault": 0, "temperature": 35.0, "bus_voltage": 48.0,
          "counter": 7}),
        ("ft_force", "FT_FORCE_LEFT",
         lambda: codec.encode_ft_force(-0.9, 0.1, 377.6, 0, 7), codec.decode_ft_force,
         {"fx": -0.9, "fy": 0.1, "fz": 377.6, "saturation": 0, "counter": 7}),
        ("ft_torque", "FT_TORQUE_LEFT",
         lambda: codec.encode_ft_torque(0.1, -6.1, 0.0, 0, 7), codec.decode_ft_torque,
         {"tx": 0.1, "ty": -6.1, "tz": 0.0, "saturation": 0, "counter": 7}),
        ("imu_quat", "IMU_QUAT_PELVIS",
         lambda: codec.encode_imu_quat(0.9998, 0.0, -0.0059, 0.0, 7), codec.decode_imu_quat,
         {"w": 0.9998, "x": 0.0, "y": -0.0059, "z": 0.0, "counter": 7}),
        ("imu_gyro", "IMU_GYRO_PELVIS",
         lambda: codec.encode_imu_gyro(0.0, 0.036, 0.0, 0, 7), codec.decode_imu_gyro,
         {"gx": 0.0, "gy": 0.036, "gz": 0.0, "saturation": 0, "counter": 7}),
        ("imu_accel", "IMU_ACCEL_PELVIS",
         lambda: codec.encode_imu_accel(0.098, 0.0, 9.808, 0, 7), codec.decode_imu_accel,
         {"ax": 0.098, "ay": 0.0, "az": 9.808, "saturation": 0, "counter": 7}),
    ]
    out = []
    for kind, name, enc, dec, sig in cases:
        msg = db.get_message_by_name(name)
        out.append((kind, name, msg.frame_id, enc, dec, sig, msg))
    return out


def per_call_p50(fn, batches: int = 25, per_batch: int = 400) -> float:
    for _ in range(50):
        fn()
    clock = time.perf_counter
    gc.collect()
    gc.disable()
    try:
        t = np.empty(batches)
        for b in range(batches):
            t0 = clock()
            for _ in range(per_batch):
                fn()
            t[b] = (clock() - t0) / per_batch
    finally:
        gc.enable()
    return float(np.percentile(t, 50) * 1e6)


def bench_codec() -> list[dict]:
    db = dbc.load()
    rows = []
    for kind, name, fid, enc, dec, sig, msg in codec_cases():
        data = enc()
        # the two agree on the bytes (the tests prove it in general)
        assert bytes(db.encode_message(name, sig)) == data, kind
        rows.append({
            "kind": kind,
            "struct_encode_us": per_call_p50(enc),
            "struct_decode_us": per_call_p50(lambda: dec(data)),
            "cantools_encode_us": per_call_p50(lambda: msg.encode(sig)),
            "cantools_decode_us": per_call_p50(lambda: msg.decode(data)),
        })
    return rows


# ---------------------------------------------------------------- main
def _fmt_rt(name: str, r: dict) -> list[str]:
    if "skipped" in r:
        return [f"{name}: skipped ({r['skipped']})"]
    f = r["frames_per_tick"]
    lines = [f"{name}:"]
    for key, label in (("tick", "tick()  SYNC+commands => feedback"),
                       ("read", "read()  SYNC => feedback"), ("write", "write() commands"),
                       ("read_write", "read()+write()")):
        s = r[key]
        lines.append(f"  {label:<36} p50 {s['p50']:8.1f} us   p99 {s['p99']:8.1f} us   "
                     f"max {s['max']:8.1f} us   (n={s['n']})")
    lines.append(f"  frames per tick: host->devices {f['host_to_devices']:.2f}, "
                 f"devices->host {f['devices_to_host']:.2f}, own echoes seen "
                 f"{f['echoes_seen_by_host']:.2f}; fresh {r['fresh']}/{r['timed_ticks']}, "
                 f"missed device-ticks {r['missed_ticks']}, stale frames {r['stale_frames']}")
    return lines


def main(argv: list[str] | None = None) -> int:
    from robot.options import ArgParser, int_arg
    ap = ArgParser(prog="bench_can.py", description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int_arg(10, 10_000_000, "ticks"), default=5000,
                    help="timed ticks per variant")
    ap.add_argument("--plant", choices=("hold", "robot"), default="hold")
    ap.add_argument("--no-udp", action="store_true")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--udp-inner", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--sim-child", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.udp_inner:
        return udp_inner(a.ticks, a.plant)
    if a.sim_child:
        return sim_child(a.sim_child)
    t_start = time.monotonic()
    res: dict = {"ticks": a.ticks, "plant": a.plant, "load_avg": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as d:
        log = str(Path(d) / "virtual.log")
        res["virtual"] = bench_virtual(a.ticks, a.plant, capture=log)
        r = subprocess.run([sys.executable, "-m", "cantools", "decode", "-s",
                            str(ROOT / "drivers" / "hubo.dbc")], stdin=open(log),
                           capture_output=True, text=True, timeout=60)
        decoded = r.stdout.splitlines()
    res["udp_multicast"] = {"skipped": "--no-udp"} if a.no_udp else bench_udp(a.ticks, a.plant)
    res["codec"] = bench_codec()
    res["wall_s"] = time.monotonic() - t_start

    plant = ("zero-cost HoldPlant (CAN path only)" if a.plant == "hold"
             else "MuJoCo RobotSim (physics included)")
    print(f"CAN lock-step round trip, 6 buses (config/buses.toml), 12 motors + 2 F/T + IMU, "
          f"plant: {plant}, {a.ticks} ticks per variant, load average {res['load_avg']:.2f}")
    for line in _fmt_rt("python-can virtual (one process)", res["virtual"]):
        print(line)
    for line in _fmt_rt("udp_multicast (hil sim in a 2nd process, private netns)",
                        res["udp_multicast"]):
        print(line)
    print("encode/decode per frame, p50 us:  struct codec          cantools (DBC)")
    print(f"  {'frame':<14}{'encode':>10}{'decode':>10}{'encode':>14}{'decode':>10}")
    for row in res["codec"]:
        print(f"  {row['kind']:<14}{row['struct_encode_us']:>10.2f}{row['struct_decode_us']:>10.2f}"
              f"{row['cantools_encode_us']:>14.2f}{row['cantools_decode_us']:>10.2f}")
    enc = np.mean([r["cantools_encode_us"] / r["struct_encode_us"] for r in res["codec"]])
    dec = np.mean([r["cantools_decode_us"] / r["struct_decode_us"] for r in res["codec"]])
    print(f"  cantools / struct: encode {enc:.1f}x, decode {dec:.1f}x (mean over frame kinds)")
    print(f"a virtual-bus capture (leg_l_lower, can.Logger candump log) through "
          f"`cantools decode -s drivers/hubo.dbc`, {len(decoded)} frames:")
    for line in decoded[:12]:
        print("  " + line)
    print(f"wall time {res['wall_s']:.1f} s")
    if a.json:
        print(json.dumps(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
