"""``hil device`` against the fake robot, across processes in a private network
namespace (``tests/netns_harness.py``), structured as ``tests/test_doctor_netns.py``.

One driver run inside the namespace, lock-step: the fake robot alone, ``query l_knee
--json``, ``mode l_knee damping``, ``mode l_knee off`` and a query; then ``hil controller`` standing (every
motor in IMPEDANCE): ``clear l_knee`` is refused naming the controller's pid; the
controller SIGKILLed, the query's own SYNCs (no commands) run the drivers' watchdog out
and latch TIMEOUT; ``clear l_knee`` clears it.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from tests import netns_harness as h

_REASON = h.namespace_problem() if __name__ != "__main__" else None
pytestmark = pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")

MODULE = "tests.test_device_netns"
DEVICE = "l_knee"


def _device(rig: h.Rig, *args: str) -> dict:
    r = subprocess.run([sys.executable, "-m", "hil.device_cli", "--config",
                        str(rig.transport.process_config), *args],
                       cwd=h.ROOT, env=rig.env, capture_output=True, text=True, timeout=120)
    lines = r.stdout.strip().splitlines()
    report = None
    if "--json" in args and lines:
        try:
            report = json.loads(lines[-1])
        except json.JSONDecodeError:
            pass
    return {"rc": r.returncode, "report": report, "lines": lines, "stderr": r.stderr[-2000:]}


def scenario_device(work: Path, res: dict) -> None:
    from tests.faults_scenarios import _stand
    rig = h.Rig(work, clock="lockstep", res=res)
    op = None
    try:
        rig.start_sim()
        res["query"] = _device(rig, "query", DEVICE, "--json")
        res["mode_damping"] = _device(rig, "mode", DEVICE, "damping", "--json")
        res["mode_off"] = _device(rig, "mode", DEVICE, "off", "--json")
        res["query_off"] = _device(rig, "query", DEVICE, "--json")
        op = h.Operator(rig.url)
        ctl = rig.start_controller()
        _stand(op)
        res["controller_pid"] = ctl.proc.pid
        res["held"] = _device(rig, "clear", DEVICE)
        rig.signal(ctl, signal.SIGKILL)
        rig.reap(ctl)
        res["latched"] = _device(rig, "query", DEVICE, "--json")
        res["clear"] = _device(rig, "clear", DEVICE, "--json")
    finally:
        if op is not None:
            op.close()
        rig.close()


SCENARIOS = {"device": scenario_device}


@pytest.fixture(scope="module")
def device_runs(can_transport, tmp_path_factory):
    return h.run_driver(MODULE, "device", tmp_path_factory.mktemp("device"), timeout_s=300,
                        transport=can_transport)


def _report(run: dict, rc: int = 0) -> dict:
    assert "Traceback" not in run["stderr"], run["stderr"]
    assert run["rc"] == rc and run["report"] is not None, run
    return run["report"]


@pytest.mark.timeout(320)
def test_query_answers_with_a_safe_mode_and_fresh_feedback(device_runs):
    r = _report(h.phase(device_runs, "query"))
    assert r["ok"] and r["name"] == DEVICE and r["kind"] == "motor" and r["answered"]
    assert r["mode"] in ("DAMPING", "OFF") and r["fault"] == "NONE"
    assert r["fresh_ticks"] >= r["ticks"] // 2 > 0
    assert r["position_rad"] is not None and r["counters"]["decode_errors"] == 0


@pytest.mark.timeout(320)
def test_mode_damping_then_off_then_query_shows_off(device_runs):
    r = _report(h.phase(device_runs, "mode_damping"))
    assert r["mode"] == "DAMPING" and r["before"]["mode"] in ("DAMPING", "OFF")
    r = _report(h.phase(device_runs, "mode_off"))
    assert r["mode"] == "OFF" and r["before"]["mode"] == "DAMPING"
    assert _report(h.phase(device_runs, "query_off"))["mode"] == "OFF"


@pytest.mark.timeout(320)
def test_clear_refused_while_the_controller_holds_the_buses(device_runs):
    run = h.phase(device_runs, "held")
    pid = h.phase(device_runs, "controller_pid")
    assert run["rc"] == 1 and f"buses held by pid {pid}" in run["stderr"], run
    assert "Traceback" not in run["stderr"]


@pytest.mark.timeout(320)
def test_clear_clears_a_latched_watchdog_timeout(device_runs):
    latched = _report(h.phase(device_runs, "latched"))
    assert latched["fault"] == "TIMEOUT" and latched["mode"] == "DAMPING", latched
    r = _report(h.phase(device_runs, "clear"))
    assert r["before"]["fault"] == "TIMEOUT" and r["fault"] == "NONE" and r["mode"] == "DAMPING"
    assert any(ln.startswith(f"OK {DEVICE}: fault TIMEOUT -> NONE") for ln in h.phase(device_runs, "clear")["lines"])


if __name__ == "__main__":
    sys.exit(h.driver_main(SCENARIOS, sys.argv[1:]))
