"""Faults of whole processes, across processes (issue 14, "Faults not yet covered"):
``hil sim`` (the fake robot) and ``hil controller`` over udp_multicast CAN and udpm
LCM inside a private network namespace; each scenario runs in a fresh one.

- the fake robot SIGKILLed mid-walk and restarted: FAULT (stale devices), then an
  operator ``clear`` brings the same controller back to READY and STAND;
- the controller SIGKILLed, and SIGSTOPped: every driver of the fake robot goes to
  DAMPING with TIMEOUT latched within its watchdog time; after SIGCONT the drivers
  stay there until an operator ``clear`` (the latch), then stand again;
- a real-time stall of the fake robot (SIGSTOP for 0.2 s, both processes on the
  wall clock, the fake robot placed as ``hil run`` places it: CPU 0, SCHED_FIFO):
  the controller faults on the stale devices within its stale limit and commands
  damping, nothing else, from then on;
- a plant reset (sim command RESET) under a controller walking the robot in
  place: detected, FAULT with a reason.

The outcome is read from the fake robot: its drivers' own feedback frames (a tap on
every bus; after the controller is gone the tap sends the SYNCs the drivers answer,
and in lock-step each of them is one control period of the fake robot's clock, so
the watchdog is measured in bus ticks, deterministically), its ground truth on LCM
and its stdout. (The drivers' modes and latched faults are in neither the ground
truth nor the fake robot's JSON summary: the feedback frames are where it says
them.) The controller's status is used to know when to act and is reported, not
trusted for the outcome.

Run directly, ``python -m tests.test_faults_netns SCENARIO WORKDIR`` is the driver of
one scenario (inside a namespace); its last stdout line is JSON.
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

from tests import netns_harness as h

_REASON = h.namespace_problem() if __name__ != "__main__" else None
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")

MODULE = "tests.test_faults_netns"
STALE_TICKS = 10                  # safety.stale_ticks of config/controller_process.toml


# ====================================================================== helpers (driver)
def _stand(op: h.Operator, hold_s: float = 0.4):
    """READY -> STAND, then standing for ``hold_s`` of controller time."""
    op.wait_state("ready", 60.0)
    a = h.command(op, "stand")
    st = op.wait_state("stand", 20.0)
    end = op.wait(lambda s: s.state != "stand" or s.t >= st.t + hold_s, 30.0,
                  f"{hold_s} s standing")
    if end.state != "stand":
        raise h.HarnessError(f"left STAND after {end.t - st.t:.3f} s: {end.state} "
                             f"({end.fault_reason})")
    return a


def _wait_stopped(pid: int, timeout_s: float = 5.0) -> None:
    """Until the kernel reports ``pid`` stopped (state T)."""
    end = time.monotonic() + timeout_s
    while True:
        with open(f"/proc/{pid}/stat") as fh:
            state = fh.read().rsplit(")", 1)[1].split()[0]
        if state in ("T", "t"):
            return
        if time.monotonic() > end:
            raise h.HarnessError(f"process {pid} not stopped after SIGSTOP (state {state})")
        time.sleep(0.001)          # polling the kernel's state, not a synchronisation guess


def _drivers_answering(tap: h.CanTap, start: int, pred, what: str, timeout_s: float = 10.0):
    """The first SYNC after ``start`` answered by every driver, with ``pred(modes)``
    true for its answers: (counter, {node: (mode, fault, timeout)})."""
    nodes = set(tap.motor_nodes)

    def find(frames):
        by_counter: dict[int, dict[int, int]] = {}
        for f in frames:
            if f["kind"] == "motor_fb":
                d = by_counter.setdefault(f["counter"], {})
                d[f["node"]] = f["status"]
                if nodes <= set(d):
                    m = h.driver_modes(d)
                    if pred(m):
                        return f["counter"], m
                    del by_counter[f["counter"]]
        return None
    return tap.wait(find, start, timeout_s, what)


def _all(modes: dict, mode: int, fault: bool | None = None, timeout: bool | None = None) -> bool:
    return all(m == mode and (fault is None or f == fault) and (timeout is None or t == timeout)
               for m, f, t in modes.values())


def _probe_until_damping(tap: h.CanTap, counter0: int, limit: int) -> list[dict]:
    """Tap SYNCs counter0+1, +2, ... until every driver reports DAMPING (at most
    ``limit``); per SYNC the drivers' (mode, fault, timeout)."""
    out = []
    for k in range(1, limit + 1):
        modes = h.driver_modes(tap.probe(counter0 + k))
        out.append({"k": k, "modes": {str(n): list(v) for n, v in modes.items()}})
        if _all(modes, h.DAMPING):
            break
    return out


def _first_all_damping(probes: list[dict]) -> int | None:
    for p in probes:
        if all(v[0] == h.DAMPING for v in p["modes"].values()):
            return p["k"]
    return None


def _watchdog_ticks(rig: h.Rig) -> int:
    return h.ticks_of(h.PERIOD_S, rig.bus_cfg.protocol.watchdog_ms * 1e-3)


# ====================================================================== scenarios (driver)
def scenario_sim_kill_restart(work: Path, res: dict) -> None:
    """Walking; the fake robot SIGKILLed -> FAULT; a new fake robot; clear -> READY;
    stand -> STAND on the new robot, by the same controller process."""
    rig = h.Rig(work, clock="lockstep", lcm_port=7751, res=res)
    op = tap = None
    try:
        op = h.Operator(rig.url)
        tap = h.CanTap(rig.bus_cfg.buses)
        rig.start_sim()
        ctl = rig.start_controller()
        _stand(op)
        walk = h.command(op, "walk", steps=0)
        op.wait_state("walk", 10.0)
        op.wait(lambda s: op.steps >= 2, 60.0, "2 steps walked")
        truth_before = op.wait_truth(lambda g: True, 10.0, "a ground truth")
        n = len(ctl.lines)
        rig.sim.kill()
        res["walking"] = {"walk_ack": h.ack_dict(walk), "steps": op.steps,
                          "truth": h.describe(truth_before), "sim_rc": rig.sims[0].proc.returncode}
        st = op.wait_state("fault", 30.0)
        res["fault"] = {"status": h.describe(st),
                        "line": next((ln for ln in ctl.lines[n:] if "-> FAULT" in ln), "")}
        # a new fake robot on the same buses; the fault stays latched until a clear
        rig.start_sim()
        n_truth = len(op.truths)
        after = op.statuses_for(100)
        res["restarted"] = {"states": sorted({s.state for s in after}),
                            "max_age_ticks_last": h.describe(after[-1])["max_age_ticks"]}
        m = tap.mark()
        clear = h.command(op, "clear")
        ready = op.wait_state("ready", 30.0)
        stand = h.command(op, "stand")
        st = op.wait_state("stand", 20.0)
        enabled = rig.sim.wait_line("off the gantry", 10.0)
        t_on = float(enabled.split("sim t=")[1].split()[0])
        truth = op.wait_truth(lambda g: g.sim_time >= t_on + 1.0, 60.0, "1 s after the stand")
        truths = [g for g in op.truths[n_truth:] if g.sim_time >= t_on]
        counter, _ = _drivers_answering(
            tap, m, lambda md: _all(md, h.IMPEDANCE, fault=False), "every driver in IMPEDANCE")
        res["recovered"] = {
            "clear_ack": h.ack_dict(clear), "ready": h.describe(ready),
            "stand_ack": h.ack_dict(stand), "stand": h.describe(st), "enabled_line": enabled,
            "truth": h.describe(truth), "fallen_any": any(g.fallen for g in truths),
            "min_com_z": round(min(float(g.com[2]) for g in truths), 4),
            "impedance_at_sync": counter,
            "controller_alive": ctl.proc.poll() is None, "controller_pid": ctl.proc.pid,
            "controllers_started": sum(c.name == "controller" for c in rig.children),
        }
    finally:
        for x in (tap, op):
            if x is not None:
                x.close()
        rig.close()


def _controller_gone(work: Path, res: dict, how: str) -> None:
    rig = h.Rig(work, clock="lockstep", lcm_port=7752 if how == "kill" else 7753, res=res)
    op = tap = None
    try:
        op = h.Operator(rig.url)
        tap = h.CanTap(rig.bus_cfg.buses)
        rig.start_sim()
        ctl = rig.start_controller()
        _stand(op)
        m = tap.mark()
        _drivers_answering(tap, m, lambda md: _all(md, h.IMPEDANCE, fault=False),
                           "every driver in IMPEDANCE before")
        wd = _watchdog_ticks(rig)
        if how == "kill":
            rig.signal(ctl, signal.SIGKILL)
            res["controller_rc"] = rig.reap(ctl)
        else:
            rig.signal(ctl, signal.SIGSTOP)
            _wait_stopped(ctl.proc.pid)
        c0 = tap.last_sync_counter()
        # the tap is the host now: its SYNCs are the fake robot's clock (lock-step)
        probes = _probe_until_damping(tap, c0, wd + 10)
        k = _first_all_damping(probes)
        res["gone"] = {"how": how, "last_controller_sync": c0, "watchdog_ticks": wd,
                       "probes": probes, "first_all_damping": k,
                       "latched_timeout": bool(k) and all(
                           v[1] and v[2] for v in probes[k - 1]["modes"].values())}
        if how == "kill":
            return
        # SIGCONT: the controller runs on; the drivers must not be driven again
        # without a clear (their TIMEOUT is latched)
        m = tap.mark()
        n = len(ctl.lines)
        rig.signal(ctl, signal.SIGCONT)
        first = tap.wait(lambda fr: [f for f in fr if f["kind"] == "sync"][:1], m, 10.0,
                         "a SYNC of the resumed controller")[0]
        st = op.wait(lambda s: s.tick > 0, 10.0, "a status after SIGCONT")
        # 250 ticks of the resumed controller (its SYNCs on the wire)
        tap.wait(lambda fr: sum(f["kind"] == "sync" and f["bus"] == "imu" for f in fr) >= 250,
                 m, 60.0, "250 SYNCs of the resumed controller")
        seen = tap.frames(m)
        fb = h.motor_feedback(seen)
        modes = [h.driver_modes({f["node"]: f["status"]}) for f in fb]
        requests = sorted({f["mode"] for f in seen if f["kind"] == "motor_mode"})
        fault_st = op.wait_state("fault", 10.0) if op.last.state != "fault" else op.last
        res["resumed"] = {
            "first_sync": first["counter"], "status": h.describe(st),
            "fault_status": h.describe(fault_st),
            "feedback_frames": len(fb),
            "impedance_frames": sum(1 for md in modes for v in md.values() if v[0] == h.IMPEDANCE),
            "unlatched_frames": sum(1 for md in modes for v in md.values() if not v[1]),
            "mode_requests": requests,
            "lines": [ln for ln in ctl.lines[n:] if " -> " in ln][:6],
        }
        # a fresh clear, a fresh robot (it lay in damping), stand: driven again
        m = tap.mark()
        clear = h.command(op, "clear")
        op.wait_state("ready", 30.0)
        reset = op.sim_reset()
        stand = h.command(op, "stand")
        op.wait_state("stand", 20.0)
        counter, _ = _drivers_answering(
            tap, m, lambda x: _all(x, h.IMPEDANCE, fault=False), "every driver in IMPEDANCE after")
        res["cleared"] = {"clear_ack": h.ack_dict(clear), "reset_ack": h.ack_dict(reset),
                          "stand_ack": h.ack_dict(stand), "impedance_at_sync": counter}
    finally:
        for x in (tap, op):
            if x is not None:
                x.close()
        rig.close()


def scenario_controller_kill(work: Path, res: dict) -> None:
    _controller_gone(work, res, "kill")


def scenario_controller_stop(work: Path, res: dict) -> None:
    _controller_gone(work, res, "stop")


STALL_S = 0.2


def scenario_sim_stall(work: Path, res: dict) -> None:
    """Real time: standing, the fake robot SIGSTOPped for STALL_S, then SIGCONT."""
    rig = h.Rig(work, clock="realtime", lcm_port=7754, res=res, rt=True)
    op = tap = None
    try:
        op = h.Operator(rig.url)
        tap = h.CanTap(rig.bus_cfg.buses)
        rig.start_sim()
        ctl = rig.start_controller()
        _stand(op, hold_s=0.5)
        pre = op.last
        m = tap.mark()
        n = len(ctl.lines)
        sim = rig.sim
        rig.signal(sim, signal.SIGSTOP)
        _wait_stopped(sim.proc.pid)
        t0 = time.monotonic()
        while time.monotonic() - t0 < STALL_S:      # the stall itself (the injected fault)
            op.pump(int((STALL_S - (time.monotonic() - t0)) * 1000) + 1)
        rig.signal(sim, signal.SIGCONT)
        stall_s = time.monotonic() - t0
        st = op.wait_state("fault", 10.0)
        counter, modes = _drivers_answering(tap, m, lambda md: _all(md, h.DAMPING),
                                            "every driver in DAMPING after the stall")
        seen = tap.frames(m)
        res["stall"] = {
            "before": h.describe(pre), "stall_s": round(stall_s, 3), "status": h.describe(st),
            "lines": [ln for ln in ctl.lines[n:] if " -> " in ln][:6],
            "damping_at_sync": counter,
            "modes": {str(k): list(v) for k, v in modes.items()},
            "wire": _commands_after_stall(seen),
        }
        res["truth_after"] = h.describe(op.wait_truth(lambda g: True, 10.0, "a ground truth"))
    finally:
        for x in (tap, op):
            if x is not None:
                x.close()
        rig.close()


def _commands_after_stall(frames: list[dict], bus: str = "leg_l_lower") -> dict:
    """What one motor bus carried from just before the stall on, SYNC by SYNC: the
    first SYNC the fake robot did not answer before the next one, the controller's
    first damping request (ticks after that SYNC), the commands it sent to the
    joints in between (blind: on stale feedback) and after, and the feedback frames
    that came late (answers to an older SYNC: the fake robot working off its
    backlog after SIGCONT)."""
    seq = -1
    counter = None
    answered: dict[int, bool] = {}
    first_unanswered = damping_at = None
    blind = nonzero_after = after = late = 0
    for f in (f for f in frames if f["bus"] == bus):
        k = f["kind"]
        if k == "sync":
            if seq >= 0 and not answered[seq] and first_unanswered is None:
                first_unanswered = seq
            seq += 1
            counter = f["counter"]
            answered[seq] = False
        elif k == "motor_fb" and seq >= 0:
            if f["counter"] == counter:
                answered[seq] = True
            else:
                late += 1
        elif k == "motor_mode" and f["mode"] == h.DAMPING and damping_at is None:
            damping_at = seq
        elif k == "motor_cmd":
            if damping_at is None and first_unanswered is not None and f["kp"] > 0:
                blind += 1
            elif damping_at is not None:
                after += 1
                nonzero_after += bool(f["kp"] or f["kd"] or f["torque_ff"])
    return {"bus": bus, "syncs": seq + 1, "first_unanswered_sync": first_unanswered,
            "damping_request_after_sync": damping_at,
            "detection_ticks": None if None in (damping_at, first_unanswered)
            else damping_at - first_unanswered,
            "unanswered_syncs": sum(1 for v in answered.values() if not v),
            "late_feedback_frames": late,
            "impedance_cmds_on_stale_feedback": blind,
            "cmds_after_damping_request": after, "nonzero_cmds_after_damping_request": nonzero_after}


def scenario_plant_reset(work: Path, res: dict) -> None:
    """Standing; the fake robot's plant reset (sim command RESET) under the running
    controller: it must notice (FAULT with a reason)."""
    rig = h.Rig(work, clock="lockstep", lcm_port=7755, res=res)
    op = None
    try:
        op = h.Operator(rig.url)
        rig.start_sim()
        ctl = rig.start_controller()
        _stand(op, hold_s=0.5)
        h.command(op, "walk", steps=0)
        op.wait(lambda s: s.state == "walk" and op.steps >= 2, 60.0, "2 steps walked")
        before = op.last
        n = len(ctl.lines)
        n_truth = len(op.truths)
        ack = op.sim_reset()
        after = op.statuses_for(1000)                  # 2 s of controller time
        truths = op.truths[n_truth:]
        faults = [s for s in after if s.state == "fault"]
        res["reset"] = {
            "ack": h.ack_dict(ack), "before": h.describe(before),
            "states": [s.state for s in after][::10],
            "first_fault": h.describe(faults[0]) if faults else None,
            "lines": [ln for ln in ctl.lines[n:] if " -> " in ln][:6],
            "sim_lines": [ln for ln in rig.sim.lines if ln.startswith("hil sim:")][-4:],
            "truth_fallen": any(g.fallen for g in truths),
            "truth_last": h.describe(truths[-1]) if truths else None,
        }
    finally:
        if op is not None:
            op.close()
        rig.close()


SCENARIOS = {"sim_kill_restart": scenario_sim_kill_restart,
             "controller_kill": scenario_controller_kill,
             "controller_stop": scenario_controller_stop,
             "sim_stall": scenario_sim_stall,
             "plant_reset": scenario_plant_reset}


# ====================================================================== tests
def _run(name: str, tmp_path: Path) -> dict:
    return h.run_driver(MODULE, name, tmp_path / name, timeout_s=150)


@pytest.mark.timeout(200)
def test_fake_robot_killed_mid_walk_faults_and_clear_recovers_after_restart(tmp_path):
    res = _run("sim_kill_restart", tmp_path)
    w = h.phase(res, "walking")
    assert w["walk_ack"]["accepted"] and w["steps"] >= 2 and not w["truth"]["fallen"]
    f = h.phase(res, "fault")
    assert f["status"]["state"] == "fault"
    assert f["status"]["fault_reason"].startswith("stale device: "), f
    assert "WALK -> FAULT: stale device" in f["line"] or "STOPPING -> FAULT: stale device" \
        in f["line"], f
    # a new fake robot answers, but the fault stays latched until the operator clears
    r = h.phase(res, "restarted")
    assert r["states"] == ["fault"] and r["max_age_ticks_last"] <= STALE_TICKS, r
    c = h.phase(res, "recovered")
    assert c["clear_ack"]["accepted"] and c["ready"]["state"] == "ready", c
    assert c["stand_ack"]["accepted"] and c["stand"]["state"] == "stand", c
    # from the new fake robot: every driver in IMPEDANCE, off the gantry, standing a second
    assert c["impedance_at_sync"] is not None
    assert not c["fallen_any"] and c["min_com_z"] > 0.75, c
    assert c["controller_alive"] and c["controllers_started"] == 1


def _check_watchdog(res: dict) -> dict:
    """Every driver answered the tap's first SYNC in IMPEDANCE, and went to DAMPING
    with TIMEOUT latched at the tap's SYNC ``watchdog_ticks`` or one later: its last
    valid command was the controller's last or the one before (a kill can land
    between a tick's SYNC and its commands)."""
    g = h.phase(res, "gone")
    wd = g["watchdog_ticks"]
    first = g["probes"][0]["modes"]
    assert len(first) == 12 and all(v[0] == h.IMPEDANCE and not v[1] for v in first.values()), \
        f"the drivers were not in IMPEDANCE right after the controller stopped: {first}"
    damped: dict[str, int] = {}
    for p in g["probes"]:
        for node, (mode, _, _) in p["modes"].items():
            if mode == h.DAMPING:
                damped.setdefault(node, p["k"])
    print(f"{g['how']}: drivers in DAMPING at the tap's SYNC {sorted(set(damped.values()))} "
          f"after the controller's last (watchdog {wd} ticks = "
          f"{wd * h.PERIOD_S * 1e3:g} ms of bus time)")
    assert sorted(damped, key=int) == sorted(first, key=int), \
        f"drivers never in DAMPING: {sorted(set(first) - set(damped))}: {g['probes'][-1]}"
    assert all(wd <= k <= wd + 1 for k in damped.values()), damped
    assert g["latched_timeout"], g["probes"][-1]
    return g


@pytest.mark.timeout(200)
def test_controller_killed_drivers_damp_within_their_watchdog_time(tmp_path):
    res = _run("controller_kill", tmp_path)
    assert res.get("controller_rc") == -signal.SIGKILL, res.get("controller_rc")
    _check_watchdog(res)
    assert res.get("ok"), res.get("error")


@pytest.mark.timeout(200)
def test_controller_stopped_drivers_damp_and_stay_latched_until_clear(tmp_path):
    res = _run("controller_stop", tmp_path)
    _check_watchdog(res)
    r = h.phase(res, "resumed")
    print(f"resumed: {r}")
    # from the fake robot: after SIGCONT, no driver in IMPEDANCE, every one latched
    assert r["feedback_frames"] >= 12 * 200, r
    assert r["impedance_frames"] == 0 and r["unlatched_frames"] == 0, r
    assert h.IMPEDANCE not in r["mode_requests"], r
    assert r["fault_status"]["state"] == "fault", r
    c = h.phase(res, "cleared")
    assert c["clear_ack"]["accepted"] and c["stand_ack"]["accepted"], c
    assert c["impedance_at_sync"] is not None


@pytest.mark.timeout(800)
def test_realtime_stall_of_the_fake_robot_faults_and_damps(tmp_path):
    # The precondition -- standing in real time before the stall is injected --
    # needs both CPUs of a 2-core machine for the two real-time processes; on a loaded
    # or stolen-from VM the pair sometimes faults before it (a watchdog TIMEOUT or a
    # stale device, while standing or before it: what the system must do then). Such a
    # run says nothing about the stall, so it is run again, at most five times; the
    # assertions below hold for the run that reached the stall, and every attempt is
    # printed.
    for attempt in range(5):
        res = _run("sim_stall", tmp_path / f"attempt{attempt}")
        if "stall" in res or "HarnessError" not in str(res.get("error", "")):
            break                          # reached the stall, or failed otherwise
        print(f"stall attempt {attempt}: no stall injected: {str(res.get('error'))[:300]}")
    s = h.phase(res, "stall")
    print(f"stall: {s}")
    assert s["before"]["state"] == "stand"
    assert s["status"]["state"] == "fault"
    assert s["status"]["fault_reason"].startswith("stale device: "), s["status"]
    w = s["wire"]
    # it stopped commanding the joints: damping requested within the stale limit of
    # the first SYNC left unanswered (bus ticks), then only zero commands
    assert w["first_unanswered_sync"] is not None and w["detection_ticks"] is not None, w
    assert w["detection_ticks"] <= STALE_TICKS + 1, w
    assert w["cmds_after_damping_request"] > 0 and w["nonzero_cmds_after_damping_request"] == 0, w
    # the fake robot's drivers followed (their own feedback after the stall)
    assert s["damping_at_sync"] is not None


@pytest.mark.timeout(200)
def test_plant_reset_under_a_running_controller_is_detected(tmp_path):
    res = _run("plant_reset", tmp_path)
    r = h.phase(res, "reset")
    print(f"reset: {r}")
    assert r["ack"]["accepted"], r
    assert r["before"]["state"] == "walk"
    assert r["first_fault"] is not None, (
        f"the controller did not notice the plant reset within 2 s of controller time: states "
        f"{sorted(set(r['states']))}, fake robot fallen={r['truth_fallen']}, last truth "
        f"{r['truth_last']}")
    assert r["first_fault"]["fault_reason"], r


if __name__ == "__main__":
    sys.exit(h.driver_main(SCENARIOS, sys.argv[1:]))
