"""The driver of the cross-process fault scenarios of ``tests/test_faults_netns.py``
(run inside a private network namespace, one scenario per fresh namespace):
``python -m tests.faults_scenarios SCENARIO WORKDIR``; its last stdout line is JSON,
what the scenario recorded (and its error, if any), which the tests judge.

Each scenario starts the fake robot and the controller (:class:`tests.netns_harness.Rig`),
an operator on LCM and a tap on every CAN bus, injects its fault, and records what
the fake robot shows: its drivers' feedback frames, its ground truth, its stdout.
"""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from tests import netns_harness as h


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
        tap = rig.tap()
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
        tap = rig.tap()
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
        tap = rig.tap()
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
    blind = nonzero_after = after = late = cmds = 0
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
            cmds += 1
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
            "cmds_after_damping_request": after, "nonzero_cmds_after_damping_request": nonzero_after,
            "motor_cmds": cmds}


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


if __name__ == "__main__":
    sys.exit(h.driver_main(SCENARIOS, sys.argv[1:]))
