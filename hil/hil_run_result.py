"""What a ``hil run`` reports: the figures of its LCM log (ground truth, telemetry,
status) and of the controller's exit summary, in the keys and definitions of the
scenario JSON (``hil scenario ... --json``), and the printed summary."""
from __future__ import annotations

import math
from pathlib import Path

from hil.hil_run_children import RunError
from hil.push_recovery import PushRecovery


def steps_completed(touchdowns: int, steps_commanded: int) -> int:
    """The commanded steps whose swing foot landed: the controller's touchdowns, at most
    ``steps_commanded``. ``hil run`` stops its walk after that many touchdowns; the step
    the stop request adds to bring the feet together is not a commanded one (direct mode
    plans exactly the commanded steps, so both transports count the same)."""
    return min(int(touchdowns), int(steps_commanded))


def add_controller_summary(info: dict, steps_commanded: int) -> None:
    """The controller's exit summary folded into the result (``info["controller"]``
    keeps its raw touchdown count, ``steps_completed``)."""
    c = info["controller"]
    touchdowns = c.get("steps_completed", 0)
    info["steps_completed"] = steps_completed(touchdowns, steps_commanded)
    info["final_state"] = c.get("state")
    info["fault_reason"] = c.get("fault_reason", "")
    info["loop"] = c.get("loop")
    info["survived"] = bool(info["survived_truth"] and c.get("state") == "exit"
                            and c.get("faults", 1) == 0 and touchdowns >= steps_commanded)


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
            "fall_time_s": fallen_t, "sim_time_s": round(truth_t, 3),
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
    print(f"  ground truth: fallen={'no' if r['survived_truth'] else 'YES at %.2f s' % r['fall_time_s']}"
          f", sim time {r['sim_time_s']:.2f} s, wall {r['wall_time_s']:.1f} s")
    print(f"  controller: final state {r['final_state']}, steps {r['steps_completed']}"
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
