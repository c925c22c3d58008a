"""Direct mode's scenarios over the CAN path in one process (hil.can_loop.CanLoop), and
`hil bench ... --transport can` on it: the run goes through the controller process, the
drivers and the fake robot; it is the same every time; a fault on the bus ends it as a
fault naming the device; the options that only direct mode has are refused."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hil.control.controller import ControllerError, WalkingController
from hil.controller_config import load_controller_params
from hil.scenarios import Run, ScenarioOptions
from robot.types import Gait, JointMode, OperatorIntent

ROOT = Path(__file__).resolve().parents[1]


def _walk_over_can(seed: int) -> tuple[Run, object]:
    r = Run("walk", ScenarioOptions(seed=seed, noise_scale=1.0, transport="can", record=True))
    intent = OperatorIntent(Gait.WALK, 2, 0.0)
    r.run(3.5, lambda t: intent)
    return r, r.result(2, time.time())


def test_a_walk_over_can_goes_through_the_controller_process_and_is_the_same_every_time():
    r, res = _walk_over_can(seed=3)
    assert res.survived, res.reason
    proc, emu = r.loop.proc, r.loop.emu
    got = [(t.src.name, t.dst.name) for t in proc.sm.transitions]
    assert got == [("INIT", "READY"), ("READY", "STAND"), ("STAND", "WALK"), ("WALK", "STAND")]
    assert proc.ctrl is r.ctrl and r.ctrl.steps_completed == 2
    assert r.ctrl.plan.live == r.ctrl.k > 0       # the core retires the plan's history every tick
    # every tick's twelve commands went over the bus and were taken by the drivers
    assert emu.stats.steps == proc.tick_index
    assert emu.stats.commands_accepted >= 12 * (proc.tick_index - 50)
    assert r.loop.t_start is not None and r.loop.t_start > 0.2      # the lead-in kept its time
    _, again = _walk_over_can(seed=3)
    assert again.survived and len(again.trace) == len(res.trace) > 500
    for a, b in zip(res.trace, again.trace):
        assert np.array_equal(a.cp, b.cp) and np.array_equal(a.zmp, b.zmp)


def test_a_silent_knee_over_can_ends_the_run_as_a_fault_naming_it_with_the_motors_safe(tmp_path):
    from hil.can_loop import CanLoop
    from sim_target.robot_sim import RobotSim
    cfg = tmp_path / "sim.toml"
    text = (ROOT / "config" / "sim_can.toml").read_text().replace('buses = "buses.toml"',
                                                                  f'buses = "{ROOT / "config" / "buses.toml"}"')
    cfg.write_text(text + '\n[[faults.silence]]\ndevice = "r_knee"\nfrom_step = 600\nto_step = 100000\n')
    p = load_controller_params(None)
    sim = RobotSim(com_height=p.com_height, step_width=p.gait.step_width)
    loop = CanLoop(sim, WalkingController(p), p, seed=0, noise_scale=1.0, sim_config=str(cfg))
    intent = OperatorIntent(Gait.WALK, 4, 0.0)
    with pytest.raises(ControllerError, match="r_knee"):
        loop.run(4.0, lambda t: intent)
    assert loop.proc.sm.state.name == "FAULT"
    assert loop.proc.last_cmd is loop.proc._safe            # the fault tick sent the safe command
    assert np.all(loop.proc.last_cmd.mode == int(JointMode.DAMPING))


@pytest.mark.parametrize("kw, word", [({"latency_ticks": 1}, "--latency-ticks"), ({"log": "x.lcmlog"}, "--log"),
                                      ({"transport": "udp"}, "transport")])
def test_direct_modes_options_over_can_and_unknown_transports_are_refused(kw, word):
    opts = ScenarioOptions(**{"transport": "can", **kw})
    with pytest.raises(ValueError, match=word):
        Run("walk", opts)


def test_bench_push_over_can_measures_a_cell_and_keeps_the_transport_in_its_options():
    from hil.bench.grid import PushCell
    from hil.bench.push_cell import PushOptions, run_push_cell
    assert "transport" not in PushOptions().to_json()         # older results files resume
    o = PushOptions(seeds=1, steps=6, start_ns=30.0, resolution_ns=30.0, cap_ns=60.0, transport="can")
    assert o.to_json()["transport"] == "can"
    r = run_push_cell(PushCell("forward", "single", 0.5, "impulse"), o)
    assert r["trials"][0] == [30.0, True], r["runs"]           # the paper's sagittal 20 Ns and more
    assert r["found_ns"] >= 30.0 and len(r["runs"]) == len(r["trials"])


@pytest.mark.parametrize("what", ["push", "ablation", "terrain"])
def test_bench_over_can_refuses_a_control_loop_latency_naming_the_option(what):
    p = subprocess.run([sys.executable, "-m", "hil.cli", "bench", what, "--transport", "can",
                        "--latency-ticks", "2", "--quick", "--jobs", "1"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2, p.stdout + p.stderr
    assert "--latency-ticks" in p.stderr and "sim_can.toml" in p.stderr and "Traceback" not in p.stderr
