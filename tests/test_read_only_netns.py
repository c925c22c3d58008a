"""``hil controller --read-only`` against the fake robot, across processes (issue 15
acceptance): ``hil sim`` and ``hil controller --read-only`` over udp_multicast CAN and
udpm LCM in a private network namespace, for 10 s of controller time.

Asserted from a recording of every bus (``tests.netns_can_tap.CanTap``): no
MOTOR_MODE frame asks for anything but DAMPING, every MOTOR_CMD is the safe command,
and the fake robot's drivers never report IMPEDANCE; from LCM: statuses with
``read_only`` set, telemetry published, stand / walk / push refused with
"read-only mode", an e-stop accepted and latched in the drivers, a clear back to
READY. Run directly, ``python -m tests.test_read_only_netns read_only WORKDIR`` is the
driver (inside a namespace); its last stdout line is JSON.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from tests import netns_harness as h

_REASON = h.namespace_problem() if __name__ != "__main__" else None
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")

MODULE = "tests.test_read_only_netns"
LCM_PORT = 7771
RUN_S = 10.0                     # controller time of the read-only run


# ====================================================================== driver
def _refused(op: h.Operator, kind: str, **kw) -> dict:
    return h.ack_dict(h.command(op, kind, must=False, **kw))


def scenario_read_only(work: Path, res: dict) -> None:
    from lcmtypes import channels
    from lcmtypes.command_channel import MessageCollector
    from lcmtypes.messages import PushParams
    rig = h.Rig(work, clock="lockstep", lcm_port=LCM_PORT, res=res)
    op = tap = None
    try:
        op = h.Operator(rig.url)
        tel = MessageCollector(op.lc, channels.TELEMETRY, raw=True)
        tap = rig.tap()
        rig.start_sim()
        ctl = rig.start_controller(("--read-only",))
        ready = op.wait_state("ready", 60.0)
        res["ready"] = {"status": h.describe(ready), "read_only": ready.read_only,
                        "announce": next((ln for ln in ctl.lines if "ready clock" in ln), "")}
        res["refused"] = {"stand": _refused(op, "stand"),
                          "walk": _refused(op, "walk", steps=2, step_length=0.1),
                          "push": _refused(op, "push", push=PushParams(50.0, "left", 0.1))}
        estop = h.ack_dict(h.command(op, "estop", must=False))
        op.wait_state("estop", 10.0)
        m = tap.mark()
        latched = tap.wait(lambda fr: [f for f in h.motor_feedback(fr)
                                       if f["status"] & h.FB_FAULT], m, 10.0,
                           "a driver reporting its latched e-stop")
        clear = h.ack_dict(h.command(op, "clear"))
        op.wait_state("ready", 30.0)
        end = op.wait(lambda s: s.t >= RUN_S, 120.0, f"{RUN_S:g} s of controller time")
        res["estop"] = {"estop_ack": estop, "clear_ack": clear, "latched_seen": len(latched)}
        rc, summary = rig.stop(ctl)
        op.pump(100)
        frames = tap.frames()
        modes = [f["mode"] for f in frames if f["kind"] == "motor_mode"]
        cmds = [f for f in frames if f["kind"] == "motor_cmd"]
        fb = h.motor_feedback(frames)
        res["run"] = {
            "rc": rc, "t": round(end.t, 3),
            "statuses": len(op.statuses), "read_only_all": all(s.read_only for s in op.statuses),
            "states": sorted({s.state for s in op.statuses}),
            "telemetry": len(tel.messages),
            "motor_mode_frames": len(modes), "modes": sorted(set(modes)),
            "motor_cmd_frames": len(cmds),
            "non_safe_cmds": sum(1 for c in cmds if c["kp"] or c["kd"] or c["torque_ff"]
                                 or c["position"] or c["velocity"]),
            "feedback_frames": len(fb),
            "feedback_modes": sorted({f["status"] & 0x03 for f in fb}),
            "transitions": (summary or {}).get("transitions", []),
            "summary_read_only": (summary or {}).get("read_only"),
        }
    finally:
        for x in (tap, op):
            if x is not None:
                x.close()
        rig.close()


SCENARIOS = {"read_only": scenario_read_only}


# ====================================================================== test
@pytest.mark.timeout(300)
def test_read_only_controller_never_enables_the_fake_robot(tmp_path, can_transport):
    res = h.run_driver(MODULE, "read_only", tmp_path / "read_only", timeout_s=240,
                       transport=can_transport)
    ready = h.phase(res, "ready")
    assert ready["read_only"] and "READ-ONLY" in ready["announce"], ready
    for kind, a in h.phase(res, "refused").items():
        assert not a["accepted"] and "read-only mode" in a["reason"], (kind, a)
    e = h.phase(res, "estop")
    assert e["estop_ack"]["accepted"] and e["clear_ack"]["accepted"] and e["latched_seen"]
    run = h.phase(res, "run")
    assert run["rc"] == 0 and run["t"] >= 10.0
    assert run["read_only_all"] and run["statuses"] > 90
    assert {"ready", "estop"} <= set(run["states"]) and "stand" not in run["states"]
    assert run["telemetry"] > 500
    assert run["motor_mode_frames"] > 0 and run["modes"] == [h.DAMPING], run
    assert run["motor_cmd_frames"] > 5000 and run["non_safe_cmds"] == 0, run
    assert run["feedback_frames"] > 5000 and h.IMPEDANCE not in run["feedback_modes"], run
    assert run["summary_read_only"] == {"observe_errors": 0}
    assert not any("-> STAND" in t or "-> WALK" in t for t in run["transitions"])


if __name__ == "__main__":
    sys.exit(h.driver_main(SCENARIOS, sys.argv[1:]))
