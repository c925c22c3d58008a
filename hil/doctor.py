"""``hil doctor [--config PROCESS_CONFIG] [--json] [--quick]``: the robot PC's
preflight, one line per check (``PASS name: detail`` or ``FAIL name: detail -- fix:
...``), in this order:

1. config: ``hil.process_config.load_process_config`` accepts the file;
2. CAN interfaces (socketcan buses only): present, up, the configured bitrate and FD
   settings, not error-passive / bus-off (``hil.doctor_checks``);
3. devices: 100 ticks of SYNC with only damping commands; every configured device
   answered with fresh, fault-free feedback, motors in DAMPING / OFF;
4. sensors, from the same samples: F/T tared and within range, IMU gravity and
   upright, joints within the model's ranges and in a standing pose
   (``hil.doctor_checks_devices``);
5. lcm: the URL within ``lcm.max_ttl``; with ttl > 0 a multicast route;
6. real time (``loop.clock = realtime`` only): SCHED_FIFO, RLIMIT_MEMLOCK, CPU
   governor, clock source, timer slack;
7. LCM types: the committed bindings match ``lcmtypes/lcm`` (``lcmtypes.regen``).

The device checks are not run when an interface is not ready. ``--quick``: 1, 2, 5
and 6 only (no bus traffic; systemd's ``ExecStartPre``). ``--json``: one JSON object
as the last line, ``{"ok", "checks": [{"name", "ok", "detail", "fix"}]}``.

Exit status: 0 every check passed, 1 a check failed, 2 bad options or an invalid
config (reported as the FAIL of "config" too). The robot PC's path imports no MuJoCo.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Sequence

from hil.doctor_checks import (Check, check_can_interfaces, check_lcm, check_lcmtypes,
                               check_realtime, fail, ok)

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "config" / "controller_process.toml"
SAMPLE_TICKS = 100          # 0.2 s at 500 Hz
EXIT_OK, EXIT_FAIL, EXIT_USAGE = 0, 1, 2


def build_parser():
    from robot.options import ArgParser, path_arg
    ap = ArgParser(prog="hil doctor", description="preflight of the robot PC: config, CAN "
                   "interfaces, devices, sensors, LCM, real time, LCM types; exit 0 all pass, "
                   "1 a check failed, 2 bad options or config")
    ap.add_argument("--config", type=path_arg("file"), default=DEFAULT_CONFIG,
                    help="the controller's process config")
    ap.add_argument("--json", action="store_true", help="a JSON object as the last line")
    ap.add_argument("--quick", action="store_true",
                    help="no bus traffic: config, CAN interfaces, LCM, real time")
    return ap


def run_checks(config: Path, quick: bool, emit=print) -> tuple[list[Check], bool]:
    """Run the checks in order, ``emit`` each line; (checks, config valid)."""
    from robot.config import ConfigError
    from hil.process_config import load_process_config
    checks: list[Check] = []

    def add(*cs: Check) -> None:
        for c in cs:
            checks.append(c)
            emit(c.line())
    try:
        loaded = load_process_config(config)
    except ConfigError as e:
        add(fail("config", str(e), f"correct {config} (limits: hil/process_config.py LIMITS)"))
        return checks, False
    add(ok("config", f"{config} (buses {loaded.process.buses}, clock {loaded.process.loop.clock})"))
    can = check_can_interfaces(loaded.buses)
    add(*can)
    if not quick:
        if all(c.ok for c in can):
            add(*_bus_checks(loaded))
        else:
            add(fail("devices", "not checked: a CAN interface is not ready (above)",
                     "bring the interfaces up first: deploy/can-up.sh"))
    add(_lcm_check(loaded))
    if loaded.process.loop.clock == "realtime":
        add(*check_realtime(loaded.process.realtime))
    else:
        add(ok("realtime", f"not checked (loop.clock = {loaded.process.loop.clock})"))
    if not quick:
        add(check_lcmtypes())
    return checks, True


def _lcm_check(loaded) -> Check:
    from lcmtypes import channels
    lcm = loaded.process.lcm
    return check_lcm(channels.resolve_url(lcm.url or None), lcm.max_ttl)


def _bus_checks(loaded) -> list[Check]:
    import can

    from hil.doctor_checks_devices import check_devices, check_sensors, sample
    from robot.kinematics import LegKinematics
    from hil import device_lock
    # a second host sending SYNC on the buses of a running controller is a bus conflict
    # (its drivers latch BUS_CONFLICT): the device checks run only on free buses
    try:
        lock = device_lock.acquire(loaded.buses.source)
    except device_lock.BusesHeld as e:
        return [fail("devices", f"not checked: {e}", "hil controller is running: stop it "
                     "(systemctl stop hubo-hil) or read its status with hil console")]
    except OSError as e:
        return [fail("devices", f"not checked: cannot take the buses' lock: {e}",
                     "check $XDG_RUNTIME_DIR (or /tmp/hubo-hil-$UID) is this user's, mode 0700")]
    try:
        samples = sample(loaded, SAMPLE_TICKS)
    except (can.CanError, OSError) as e:
        return [fail("devices", f"cannot open the buses: {e}", "deploy/can-up.sh; check the "
                     "bus config's interfaces and channels")]
    finally:
        device_lock.release(lock)
    safety = loaded.process.safety
    out = [check_devices(samples, safety.stale_ticks)]
    out += check_sensors(samples, LegKinematics(loaded.params.robot_model), safety)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        checks, valid = run_checks(a.config, a.quick)
    except KeyboardInterrupt:
        print("hil doctor: interrupted", file=sys.stderr)
        return 130
    all_ok = valid and all(c.ok for c in checks)
    if a.json:
        print(json.dumps({"ok": all_ok, "checks": [c.as_dict() for c in checks]}), flush=True)
    if not valid:
        return EXIT_USAGE
    return EXIT_OK if all_ok else EXIT_FAIL


if __name__ == "__main__":
    sys.exit(main())
