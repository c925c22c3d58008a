"""``hil check-signs`` against the fake robot playing its gantry script, across
processes in a private network namespace (``tests/netns_harness.py``), lock-step.

One driver run: the fake robot with ``gantry_script = "check-signs"`` -> every row
PASS, exit 0; a fresh fake robot also miswired (``l_knee``, ``ft_left.fx``,
``imu.gyro_y``) -> exit 1 and exactly those rows FAIL, "sign inverted", naming them.
Both times the fake robot's drivers end in DAMPING (never enabled), fault-free.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests import netns_harness as h

_REASON = h.namespace_problem() if __name__ != "__main__" else None
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")

MODULE = "tests.test_check_signs_netns"
MISWIRED = {"l_knee": "l_knee", "ft_left.fx": "ft_left.fx", "imu.gyro_y": "imu.nose_down.gyro"}


def _check_signs(rig: h.Rig) -> dict:
    r = subprocess.run([sys.executable, "-m", "hil.check_signs", "--config",
                        str(rig.transport.process_config), "--json", "--timeout-s", "5"],
                       cwd=h.ROOT, env=rig.env, capture_output=True, text=True, timeout=240)
    lines = r.stdout.strip().splitlines()
    try:
        report = json.loads(lines[-1]) if lines else None
    except json.JSONDecodeError:
        report = None
    return {"rc": r.returncode, "report": report, "stderr": r.stderr[-4000:]}


def _scripted(rig: h.Rig, miswire: list[str]) -> None:
    """The rig's sim config with the gantry script (and the miswired channels)."""
    import tomllib

    import tomli_w
    sim = tomllib.loads(rig.sim_path.read_text())
    sim["plant"]["args"].update(gantry_script="check-signs", gantry_miswire=miswire)
    rig.sim_path.write_text(tomli_w.dumps(sim))


def _one(work: Path, res: dict, key: str, miswire: list[str]) -> None:
    rig = h.Rig(work / key, clock="lockstep", res=res)
    try:
        _scripted(rig, miswire)
        sim = rig.start_sim()
        res[key] = _check_signs(rig)
        rc, last = rig.stop(sim)
        res[key + "_drivers"] = None if last is None else last.get("drivers")
    finally:
        rig.close()


def scenario_signs(work: Path, res: dict) -> None:
    _one(work, res, "wired", [])
    _one(work, res, "miswired", list(MISWIRED))


SCENARIOS = {"signs": scenario_signs}


@pytest.fixture(scope="module")
def signs_runs(can_transport, tmp_path_factory):
    return h.run_driver(MODULE, "signs", tmp_path_factory.mktemp("signs"), timeout_s=600,
                        transport=can_transport)


def _report(run: dict, rc: int) -> dict:
    assert "Traceback" not in run["stderr"], run["stderr"]
    assert run["rc"] == rc and run["report"] is not None, run
    return run["report"]


@pytest.mark.timeout(620)
def test_a_correctly_wired_robot_passes_every_row(signs_runs):
    from robot import sign_check as sc
    r = _report(h.phase(signs_runs, "wired"), 0)
    assert r["ok"] and [x["row"] for x in r["rows"]] == list(sc.rows())
    assert all(x["result"] == "PASS" for x in r["rows"]), [x for x in r["rows"] if x["result"] != "PASS"]


@pytest.mark.timeout(620)
def test_no_motor_was_enabled(signs_runs):
    for key in ("wired", "miswired"):
        drivers = h.phase(signs_runs, key + "_drivers")
        assert drivers and {d["mode"] for d in drivers.values()} == {"DAMPING"}, drivers
        assert {d["fault"] for d in drivers.values()} == {"NONE"}


@pytest.mark.timeout(620)
def test_a_miswired_robot_fails_exactly_the_miswired_rows(signs_runs):
    r = _report(h.phase(signs_runs, "miswired"), 1)
    failed = {x["row"]: x for x in r["rows"] if x["result"] != "PASS"}
    assert set(failed) == set(MISWIRED.values()), failed
    for channel, name in MISWIRED.items():
        assert failed[name]["fix"].startswith("sign inverted") and channel in failed[name]["fix"]
    assert "per-joint sign" in failed["l_knee"]["fix"] and failed["l_knee"]["peak"] < 0


if __name__ == "__main__":
    sys.exit(h.driver_main(SCENARIOS, sys.argv[1:]))
