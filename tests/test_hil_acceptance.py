"""Acceptance of the HIL process room, end to end: ``hil sim`` (MuJoCo behind the
CAN emulator) and ``hil controller`` as separate processes, talking only CAN
(udp_multicast, hop_limit 0; and SocketCAN vcan0..5 where the kernel has vcan: the
``can_transport`` fixture of ``tests.can_transport``, the scenario once per transport)
and LCM (udpm, ttl=0), inside a private network namespace made by ``hil.netns``,
lock-step (deterministic, faster than real time). The 30 Ns push run goes through
``hil run`` and is udp_multicast only.

One scenario run (a module fixture) is observed three ways: over LCM like an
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

The scenario driver is ``python -m tests.hil_acceptance_scenario scenario WORKDIR``
(inside a namespace; its last stdout line is JSON); the CAN listener and the operator
link it observes through are in ``tests/hil_acceptance_observers.py``, the console's
terminals in ``tests/hil_acceptance_terminals.py``.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.hil_acceptance_scenario import DAMPING, SAFE_CMD
from tests.netns_processes import namespace_run

ROOT = Path(__file__).resolve().parents[1]
PERIOD_S = 0.002                      # 500 Hz (config/controller_process.toml)
STALE_TICKS = 10                      # safety.stale_ticks of the same file


# ====================================================================== pytest side
@pytest.fixture(scope="module")
def namespace():
    from hil import netns
    why = netns.unavailable_reason()
    if why:
        pytest.skip(f"private network namespace: {why}")


@pytest.fixture(scope="module")
def scenario(namespace, can_transport, tmp_path_factory):
    work = tmp_path_factory.mktemp("hil_acceptance")
    r = namespace_run([sys.executable, "-m", "tests.hil_acceptance_scenario", "scenario", str(work)],
                      timeout_s=150, transport=can_transport)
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
    r = namespace_run([sys.executable, "-m", "hil.hil_run", "--clock", "lockstep", "--steps", "10",
                       "--impulse", "30", "--direction", "left", "--push-when", "walk",
                       "--quiet", "--json", "--workdir", str(tmp_path / "run"), "--plot", "",
                       "--timeout", "150"], timeout_s=180)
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
