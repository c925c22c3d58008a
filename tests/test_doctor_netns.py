"""``hil doctor`` against the fake robot, across processes in a private network
namespace (``tests/netns_harness.py``: the fake robot only, no controller).

One driver run inside the namespace: the fake robot as ``hil run`` starts it (on the
gantry, lock-step, CAN over udp_multicast), ``python -m hil.doctor --config
config/controller_process.toml --json``; then the fake robot restarted with one
device (``r_knee``) silenced for the whole run (``[[faults.silence]]`` of its
config) and the doctor again.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests import netns_harness as h

_REASON = h.namespace_problem() if __name__ != "__main__" else None
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")

MODULE = "tests.test_doctor_netns"
SILENCED = "r_knee"
GANTRY = True


def _doctor(rig: h.Rig) -> dict:
    r = subprocess.run([sys.executable, "-m", "hil.doctor", "--config",
                        str(rig.transport.process_config), "--json"],
                       cwd=h.ROOT, env=rig.env, capture_output=True, text=True, timeout=120)
    lines = r.stdout.strip().splitlines()
    return {"rc": r.returncode, "report": json.loads(lines[-1]) if lines else None,
            "lines": lines[:-1], "stderr": r.stderr[-2000:]}


def scenario_doctor(work: Path, res: dict) -> None:
    import tomli_w
    rig = h.Rig(work, clock="lockstep", res=res)
    try:
        cfg = tomllib.loads(rig.sim_path.read_text())
        cfg["plant"]["args"]["gantry"] = GANTRY
        rig.sim_path.write_text(tomli_w.dumps(cfg))
        sim = rig.start_sim()
        res["healthy"] = _doctor(rig)
        rig.stop(sim)
        cfg = tomllib.loads(rig.sim_path.read_text())
        cfg.setdefault("faults", {})["silence"] = [{"device": SILENCED, "from_step": 0,
                                                    "to_step": 10 ** 9}]
        rig.sim_path.write_text(tomli_w.dumps(cfg))
        rig.start_sim()
        res["silenced"] = _doctor(rig)
    finally:
        rig.close()


SCENARIOS = {"doctor": scenario_doctor}


@pytest.fixture(scope="module")
def doctor_runs(can_transport, tmp_path_factory):
    return h.run_driver(MODULE, "doctor", tmp_path_factory.mktemp("doctor"), timeout_s=300,
                        transport=can_transport)


def _failed(run: dict) -> dict:
    assert run["report"] is not None, run
    assert "Traceback" not in run["stderr"], run["stderr"]
    return {c["name"]: c for c in run["report"]["checks"] if not c["ok"]}


@pytest.mark.timeout(320)
def test_doctor_passes_every_check_against_the_fake_robot(doctor_runs):
    run = h.phase(doctor_runs, "healthy")
    print("\n".join(run["lines"]))
    names = [c["name"] for c in run["report"]["checks"]]
    assert names == ["config", "can interfaces", "devices", "force/torque", "imu", "joints", "lcm",
                     "realtime", "lcm types"], names
    assert _failed(run) == {} and run["report"]["ok"] is True and run["rc"] == 0


@pytest.mark.timeout(320)
def test_doctor_names_a_silenced_device(doctor_runs):
    run = h.phase(doctor_runs, "silenced")
    print("\n".join(run["lines"]))
    assert run["rc"] == 1, run
    failed = _failed(run)
    assert list(failed) == ["devices"], failed
    assert SILENCED in failed["devices"]["detail"] and "no reply" in failed["devices"]["detail"]
    # only the silenced device is named
    others = [d for d in ("r_hip_pitch", "l_knee", "imu", "ft_left") if d in failed["devices"]["detail"]]
    assert others == [], failed["devices"]
    assert any(ln.startswith("FAIL devices:") and SILENCED in ln for ln in run["lines"])


if __name__ == "__main__":
    sys.exit(h.driver_main(SCENARIOS, sys.argv[1:]))
