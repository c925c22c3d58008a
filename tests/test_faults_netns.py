"""Faults of whole processes, across processes (issue 14, "Faults not yet covered"):
``hil sim`` (the fake robot) and ``hil controller`` over udp_multicast CAN (and over
SocketCAN vcan0..5 where the kernel has vcan: the ``can_transport`` fixture,
``tests.can_transport``) and udpm LCM inside a private network namespace; each scenario
runs in a fresh one.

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

Run directly, ``python -m tests.faults_scenarios SCENARIO WORKDIR`` is the driver of
one scenario (inside a namespace); its last stdout line is JSON.
"""
from __future__ import annotations

import signal
from pathlib import Path

import pytest

from tests import netns_harness as h

_REASON = h.namespace_problem()
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")

MODULE = "tests.faults_scenarios"
STALE_TICKS = 10                  # safety.stale_ticks of config/controller_process.toml


# ====================================================================== tests
def _run(name: str, tmp_path: Path, transport) -> dict:
    return h.run_driver(MODULE, name, tmp_path / name, timeout_s=150, transport=transport)


@pytest.mark.timeout(200)
def test_fake_robot_killed_mid_walk_faults_and_clear_recovers_after_restart(tmp_path, can_transport):
    res = _run("sim_kill_restart", tmp_path, can_transport)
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
def test_controller_killed_drivers_damp_within_their_watchdog_time(tmp_path, can_transport):
    res = _run("controller_kill", tmp_path, can_transport)
    assert res.get("controller_rc") == -signal.SIGKILL, res.get("controller_rc")
    _check_watchdog(res)
    assert res.get("ok"), res.get("error")


@pytest.mark.timeout(200)
def test_controller_stopped_drivers_damp_and_stay_latched_until_clear(tmp_path, can_transport):
    res = _run("controller_stop", tmp_path, can_transport)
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
def test_realtime_stall_of_the_fake_robot_faults_and_damps(tmp_path, can_transport):
    # The precondition -- standing in real time before the stall is injected --
    # needs both CPUs of a 2-core machine for the two real-time processes; on a loaded
    # or stolen-from VM the pair sometimes faults before it (a watchdog TIMEOUT or a
    # stale device, while standing or before it: what the system must do then). Such a
    # run says nothing about the stall, so it is run again, at most five times; the
    # assertions below hold for the run that reached the stall, and every attempt is
    # printed. So is a run whose tap (a thread of this test process, on a CPU the two
    # real-time processes leave it) lost the bus's traffic: the controller commands each
    # of the bus's 3 motors on every tick, so a record with fewer commands than SYNCs is
    # the tap's loss, and says nothing about what the controller sent.
    for attempt in range(5):
        res = _run("sim_stall", tmp_path / f"attempt{attempt}", can_transport)
        w = res.get("stall", {}).get("wire")
        if w is not None and w["motor_cmds"] < w["syncs"]:
            print(f"stall attempt {attempt}: the tap lost the bus's traffic: {w}")
            continue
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
def test_plant_reset_under_a_running_controller_is_detected(tmp_path, can_transport):
    res = _run("plant_reset", tmp_path, can_transport)
    r = h.phase(res, "reset")
    print(f"reset: {r}")
    assert r["ack"]["accepted"], r
    assert r["before"]["state"] == "walk"
    assert r["first_fault"] is not None, (
        f"the controller did not notice the plant reset within 2 s of controller time: states "
        f"{sorted(set(r['states']))}, fake robot fallen={r['truth_fallen']}, last truth "
        f"{r['truth_last']}")
    assert r["first_fault"]["fault_reason"], r
