"""`hil.hil_run.analyse_log`: the push-recovery figures of a recorded run (the JSON of
`hil scenario push --transport can`) from its telemetry, as direct mode computes them."""
from __future__ import annotations

import lcm

from hil.hil_run import analyse_log
from lcmtypes import channels
from lcmtypes.hubo_lcm import controller_telemetry_t, sim_command_t, sim_ground_truth_t


def _tel(t: float, steps: int, cp_err: float, dp: float, dt: float) -> bytes:
    m = controller_telemetry_t()
    m.t, m.steps_completed = t, steps
    m.cp, m.cp_ref = [cp_err, 0.0], [0.0, 0.0]
    m.dp_czmp, m.delta_t = [dp, 0.0], dt
    return m.encode()


def _truth(t: float, com_x: float = 0.0) -> bytes:
    g = sim_ground_truth_t()
    g.sim_time = t
    g.com = [com_x, 0.0, 0.9]
    return g.encode()


def test_recovery_figures_come_from_the_telemetry_after_the_push(tmp_path):
    path = tmp_path / "run.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    us = 0
    def put(ch, data):
        nonlocal us
        us += 10_000
        log.write_event(us, ch, data)
    put(channels.GROUND_TRUTH, _truth(0.0, com_x=0.02))
    put(channels.TELEMETRY, _tel(1.00, 4, 0.01, 0.0, 0.0))
    put(channels.TELEMETRY, _tel(1.01, 4, 0.01, 0.2, 0.05))   # before the push: not counted as saturation
    put(channels.SIM_COMMAND, sim_command_t().encode())
    put(channels.TELEMETRY, _tel(1.02, 4, 0.10, 0.3, -0.12))  # projected for 0.01 s
    put(channels.TELEMETRY, _tel(1.03, 5, 0.02, 0.3, 0.0))    # projected for 0.01 s; below 3 cm from step 5
    put(channels.TELEMETRY, _tel(1.04, 6, 0.05, 0.0, 0.0))    # above again: recovery restarts
    put(channels.TELEMETRY, _tel(1.05, 7, 0.01, 0.0, 0.0))    # below to the end from step 7
    put(channels.TELEMETRY, _tel(1.06, 8, 0.00, 0.0, 0.0))
    put(channels.GROUND_TRUTH, _truth(1.06, com_x=0.47))
    log.close()
    r = analyse_log(path)
    assert r["sim_commands"] == 1
    assert r["distance_m"] == 0.45          # true COM travel, as direct mode reports it
    assert r["max_delta_t_s"] == -0.12
    assert abs(r["czmp_saturated_s"] - 0.02) < 1e-9
    assert r["steps_to_recover"] == 7 - 4


def test_a_run_without_a_push_has_no_recovery_figures(tmp_path):
    path = tmp_path / "run.lcmlog"
    log = lcm.EventLog(str(path), "w", overwrite=True)
    log.write_event(1, channels.GROUND_TRUTH, _truth(0.0))
    log.write_event(2, channels.TELEMETRY, _tel(1.0, 3, 0.1, 0.2, 0.0))
    log.close()
    r = analyse_log(path)
    assert r["sim_commands"] == 0 and r["steps_to_recover"] is None and r["czmp_saturated_s"] == 0.0
