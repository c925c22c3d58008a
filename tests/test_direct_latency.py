"""Direct mode's control-loop latency (`DirectLoop(latency_ticks=N)`, `--latency-ticks`):
the commands computed from period k's sample act during period k + N; N = 0 is the
loop as it always was."""
from __future__ import annotations

import json

import numpy as np
import pytest

from robot.types import N_JOINTS, Gait, JointCommands, OperatorIntent
from sim_target.direct import DirectLoop


class _Sim:
    def __init__(self):
        self.applied: list[float] = []
        self.t = 0.0

    def sensors(self, t):
        return t

    def set_commands(self, cmd):
        self.applied.append(float(cmd.q_des[0]))

    def advance(self, dt):
        self.t += dt


class _Ctrl:
    """Commands q_des[0] = tick number, reusing one object (the loop must copy)."""
    dt = 0.002

    def __init__(self):
        self.k = 0
        z = np.zeros(N_JOINTS)
        self.cmd = JointCommands(z.astype(int), z.copy(), z.copy(), z.copy(), z.copy(), z.copy())

    def step(self, s, intent):
        self.cmd.q_des[0] = self.k
        self.k += 1
        return self.cmd


class _Noise:
    def apply(self, s):
        return s


INTENT = OperatorIntent(Gait.WALK, 0, 0.0)


@pytest.mark.parametrize("n", [0, 1, 3])
def test_commands_act_n_periods_later(n):
    sim = _Sim()
    loop = DirectLoop(sim, _Ctrl(), _Noise(), latency_ticks=n)
    loop.run(10 * loop.dt, lambda t: INTENT)
    # the first command holds until N commands exist, then command k - N acts in period k
    assert sim.applied == [float(max(0, k - n)) for k in range(10)]


@pytest.mark.parametrize("bad", [-1, 1.5, "2", None])
def test_bad_latency_refused(bad):
    with pytest.raises(ValueError, match="latency_ticks"):
        DirectLoop(_Sim(), _Ctrl(), _Noise(), latency_ticks=bad)


def test_zero_latency_run_is_the_default_run():
    from hil.scenarios import ScenarioOptions, run_walk
    a = run_walk(2, 0.1, opts=ScenarioOptions(seed=1, noise_scale=1.0)).to_json()
    b = run_walk(2, 0.1, opts=ScenarioOptions(seed=1, noise_scale=1.0, latency_ticks=0)).to_json()
    a.pop("wall_time_s"), b.pop("wall_time_s")
    assert a == b


def test_latency_changes_the_run():
    from hil.scenarios import ScenarioOptions, run_walk
    a = run_walk(2, 0.1, opts=ScenarioOptions(seed=1, noise_scale=1.0)).to_json()
    b = run_walk(2, 0.1, opts=ScenarioOptions(seed=1, noise_scale=1.0, latency_ticks=2)).to_json()
    assert a["max_cp_error_m"] != b["max_cp_error_m"]


def test_scenario_cli_takes_latency(capsys):
    from hil import cli
    assert cli.main(["scenario", "walk", "--steps", "2", "--latency-ticks", "1", "--json"]) == 0
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert d["scenario"] == "walk" and d["steps_completed"] >= 2


def test_can_transport_refuses_latency(capsys):
    from hil import cli
    assert cli.main(["scenario", "walk", "--steps", "2", "--transport", "can", "--latency-ticks", "1"]) == 2
    assert "--latency-ticks" in capsys.readouterr().err


def test_results_files_without_latency_resume_at_zero():
    from hil.bench.push_cell import PushOptions
    from hil.bench.terrain import TerrainOptions
    assert "latency_ticks" not in PushOptions().to_json()
    assert PushOptions(latency_ticks=2).to_json()["latency_ticks"] == 2
    assert "latency_ticks" not in TerrainOptions().to_json()
    assert TerrainOptions(latency_ticks=1).to_json()["latency_ticks"] == 1


def test_bench_push_passes_latency_to_the_runs(monkeypatch):
    from hil import bench_cli
    from hil.bench import push_cell
    a = bench_cli.build_parser().parse_args(["push", "--quick", "--latency-ticks", "3"])
    o = bench_cli._options(a, bench_cli.build_parser())
    assert o.latency_ticks == 3
    seen = []

    def fake_run_push(*args, opts, **kw):
        seen.append(opts.latency_ticks)
        raise RuntimeError("stop")
    monkeypatch.setattr("hil.scenarios.run_push", fake_run_push)
    from hil.bench.grid import PushCell
    with pytest.raises(RuntimeError, match="stop"):
        push_cell.measure_cell(PushCell("forward", "single", 0.5, "impulse"), o, None, "k")
    assert seen == [3]
