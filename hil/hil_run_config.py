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


UDP_BUSES = CONFIG / "buses.toml"     # the udp_multicast groups and ports of a run's buses
# a bus's kernel link settings: meaningless on udp_multicast (and refused there)
SOCKETCAN_ONLY = ("sample_point", "data_sample_point", "restart_ms", "txqueuelen")


def sim_config(url: str, clock: str, idle_timeout_s: float) -> dict:
    """config/sim_can.toml for a run: the fake robot with its LCM bridge (pushes, ground
    truth) on `url`, hanging on the gantry until the motors are enabled (on
    config/buses.toml unless ``hil sim --buses`` says otherwise)."""
    with open(CONFIG / "sim_can.toml", "rb") as fh:
        sim = tomllib.load(fh)
    sim["buses"] = str(UDP_BUSES)
    sim["plant"] = {"name": "bridged_robot_sim",
                    "args": {"url": url, "gt_rate_hz": 50.0, "gantry": True}}
    sim.setdefault("clock", {})["mode"] = clock
    sim.setdefault("run", {}).update({"idle_timeout_s": idle_timeout_s, "duration_s": 0.0, "max_steps": 0})
    return sim


def buses_on_udp_multicast(src: Path, dest: Path) -> Path:
    """The bus config ``src`` as a run inside a private namespace can use it: each bus's
    interface, group and port those of config/buses.toml's bus of the same place
    (udp_multicast, hop limit 0), its socketcan link settings left out, its lock-step
    feedback deadline (``host.rx_deadline_ms``) at least config/buses.toml's, everything
    else (devices, layout, FD, protocol and host settings) ``src``'s. ``src`` itself when all
    its buses already are udp_multicast; else the copy, written to ``dest`` (either as
    an absolute path). A bad file or one with more buses than config/buses.toml:
    ConfigError naming the file."""
    from drivers.bus_config import load_bus_config
    from robot.config import ConfigError, read_toml
    cfg = load_bus_config(src)
    if all(b.interface == "udp_multicast" for b in cfg.buses):
        return Path(src).resolve()          # the children run in the repository
    sim = load_bus_config(UDP_BUSES)
    udp = sim.buses
    if len(cfg.buses) > len(udp):
        raise ConfigError(f"{src}: {len(cfg.buses)} buses: a run over udp_multicast has "
                          f"{len(udp)} ({UDP_BUSES.name}'s groups)")
    data = read_toml(src)
    # a fake robot steps its physics before it replies: the lock-step feedback deadline
    # of the simulation's buses (a real-time run uses the controller's own deadline)
    host = data.setdefault("host", {})
    host["rx_deadline_ms"] = max(host.get("rx_deadline_ms", 0.0),
                                 sim.host.rx_deadline_ms)
    for b, u in zip(data["bus"], udp):
        for key in SOCKETCAN_ONLY:
            b.pop(key, None)
        b.update(interface="udp_multicast", channel=u.channel, port=u.port, hop_limit=0)
    dest = Path(dest).resolve()
    write_toml(dest, data)
    load_bus_config(dest)                  # the copy is a valid config too
    return dest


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


def controller_argv(a: argparse.Namespace, url: str, script: Path | None,
                    buses: Path | None = None) -> list[str]:
    """``hil controller`` of the run (``script``: its command script, None: LCM commands;
    ``buses``: its bus config, None: controller_process.toml's)."""
    argv = [sys.executable, "-m", "hil.controller_process", "--config",
            str(CONFIG / "controller_process.toml"), "--clock", a.clock, "--lcm-url", url,
            "--telemetry-rate", str(a.telemetry_rate)]
    if buses is not None:
        argv += ["--buses", str(buses)]
    if script is not None:
        argv += ["--script", str(script)]
    if a.no_rt:
        argv.append("--no-rt")
    return argv


def fake_robot_argv(a: argparse.Namespace, sim_toml: Path, buses: Path | None = None) -> list[str]:
    """``hil sim`` of the run; ``--noise-scale`` / ``--seed`` only when given (else the
    config's noise); ``buses``: its bus config (None: the sim config's)."""
    argv = [sys.executable, "-m", "sim_target.hil_sim", "--config", str(sim_toml)]
    if buses is not None:
        argv += ["--buses", str(buses)]
    for opt, v in (("--noise-scale", a.noise_scale), ("--seed", a.seed)):
        if v is not None:
            argv += [opt, str(v)]
    return argv
