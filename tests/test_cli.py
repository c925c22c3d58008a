"""The `hil` command dispatches to every tool, options included."""
import json
import subprocess
import sys


def run(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, timeout=timeout)


def test_bus_load_json_through_hil():
    p = run("bus-load", "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d["rate_hz"] == 500.0 and d["max_load_pct"] <= 50.0


def test_unknown_subcommand_is_an_error():
    p = run("fly")
    assert p.returncode == 2 and "invalid choice" in p.stderr


def test_identify_rejects_bad_amplitude():
    p = run("identify", "com-model", "--amplitude", "2")
    assert p.returncode == 2 and "--amplitude" in p.stderr


def test_walk_scenario_over_can_end_to_end():
    """`--transport can`: hil sim and hil controller as separate processes over CAN and LCM
    inside a private network namespace (lock-step)."""
    import pytest
    from hil import netns
    why = netns.unavailable_reason()
    if why:
        pytest.skip(why)
    p = run("scenario", "walk", "--steps", "3", "--transport", "can", "--json", timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d["transport"] == "can" and d["survived"] is True and d["steps_completed"] == 3   # as direct mode counts


def test_can_transport_refuses_direct_only_options():
    p = run("scenario", "walk", "--steps", "3", "--transport", "can", "--payload-kg", "5")
    assert p.returncode == 2 and "--payload-kg" in p.stderr
