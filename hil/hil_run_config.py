"""The files ``hil run`` writes into its work directory before any process starts: the
fake robot's configuration (config/sim_can.toml adapted to the run) and the command
script (hil.operator_script), both written with tomli-w."""
from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import tomli_w

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"


def sim_config(url: str, clock: str, idle_timeout_s: float) -> dict:
    """config/sim_can.toml for a run: the fake robot with its LCM bridge (pushes, ground
    truth) on `url`, hanging on the gantry until the motors are enabled."""
    with open(CONFIG / "sim_can.toml", "rb") as fh:
        sim = tomllib.load(fh)
    sim["buses"] = str(CONFIG / "buses.toml")
    sim["plant"] = {"name": "bridged_robot_sim",
                    "args": {"url": url, "gt_rate_hz": 50.0, "gantry": True}}
    sim.setdefault("clock", {})["mode"] = clock
    sim.setdefault("run", {}).update({"idle_timeout_s": idle_timeout_s, "duration_s": 0.0, "max_steps": 0})
    return sim


def command_sequence(a: argparse.Namespace) -> list[dict]:
    """The command script: stand, walk in place, push (during a swing of the pushed
    side, or ``--push-when stand``: standing after the walk), stop, stand, shutdown."""
    side = "left" if a.direction in ("left", "forward") else "right"
    push = {"command": "push", "impulse_ns": a.impulse, "direction": a.direction,
            "duration_s": a.push_duration}
    seq: list[dict] = [{"command": "stand"},
                       {"command": "walk", "when_state": "stand", "for_s": a.stand_s,
                        "steps": 0, "step_length": a.step_length}]
    if a.impulse > 0 and a.push_when == "walk":
        seq.append({**push, "after_steps": a.push_after_steps, "swing": side,
                    "swing_delay_s": a.push_swing_delay})
    seq.append({"command": "stop", "after_steps": a.steps})
    end = {"command": "shutdown", "when_state": "stand", "for_s": a.stand_s}
    if a.impulse > 0 and a.push_when == "stand":
        seq.append({**push, "when_state": "stand", "for_s": a.stand_s})
        end["after_s"] = max(1.5, a.stand_s)          # watch the recovery from the push
    seq.append(end)
    return seq


def write_toml(path: Path, data: dict) -> Path:
    path.write_text(tomli_w.dumps(data))
    return path


def controller_argv(a: argparse.Namespace, url: str, script: Path | None) -> list[str]:
    """``hil controller`` of the run (``script``: its command script, None: LCM commands)."""
    argv = [sys.executable, "-m", "hil.controller_process", "--config",
            str(CONFIG / "controller_process.toml"), "--clock", a.clock, "--lcm-url", url,
            "--telemetry-rate", str(a.telemetry_rate)]
    if script is not None:
        argv += ["--script", str(script)]
    if a.no_rt:
        argv.append("--no-rt")
    return argv


def fake_robot_argv(a: argparse.Namespace, sim_toml: Path) -> list[str]:
    """``hil sim`` of the run; ``--noise-scale`` / ``--seed`` only when given (else the
    config's noise)."""
    argv = [sys.executable, "-m", "sim_target.hil_sim", "--config", str(sim_toml)]
    for opt, v in (("--noise-scale", a.noise_scale), ("--seed", a.seed)):
        if v is not None:
            argv += [opt, str(v)]
    return argv
