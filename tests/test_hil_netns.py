"""``hil netns`` and the cross-process HIL run: ``hil sim`` (MuJoCo behind the CAN
emulator, LCM bridge) and ``hil controller`` as separate processes over
udp_multicast CAN and udpm LCM (ttl=0) in a private network namespace, lock-step.
Skipped, with the reason, where ``unshare`` is not permitted. Every subprocess has
a timeout and is killed with its process group when it expires."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hil import netns

ROOT = Path(__file__).resolve().parents[1]
_REASON = netns.unavailable_reason()


def _run(argv: list[str], timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{argv[:4]} timed out after {timeout} s\n{out[-3000:]}\n{err[-3000:]}")
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


def test_wrap_sets_up_lo_multicast_and_marks_the_namespace():
    w = netns.wrap(["python", "-m", "x"], user_ns=True)
    assert w[:2] == ["unshare", "-rn"] and w[-3:] == ["python", "-m", "x"]
    assert "ip link set lo up multicast on" in w[4] and "ip route add 224.0.0.0/4 dev lo" in w[4]
    assert "HIL_NETNS=1" in w[4]
    assert netns.wrap(["true"], user_ns=False)[:2] == ["unshare", "-n"]
    with pytest.raises(ValueError):
        netns.wrap([])


def test_netns_reports_a_missing_unshare_clearly(tmp_path):
    env = dict(os.environ, PATH=str(tmp_path))       # neither unshare nor ip
    code = "import sys; from hil.netns import main; sys.exit(main(['--', 'true']))"
    r = _run([sys.executable, "-c", code], 60, env)
    assert r.returncode == netns.EXIT_UNAVAILABLE
    assert "hil netns: error: unshare is not installed (package util-linux)" in r.stderr


@pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")
def test_netns_runs_the_command_in_a_private_namespace():
    code = "import sys; from hil.netns import main; sys.exit(main(sys.argv[1:]))"
    r = _run([sys.executable, "-c", code, "--", "sh", "-c",
              'echo "flag=$HIL_NETNS"; ip route; ip -o link; exit 7'], 60)
    assert r.returncode == 7, r.stderr           # the command's own status
    assert "flag=1" in r.stdout
    assert "224.0.0.0/4 dev lo" in r.stdout
    links = [ln for ln in r.stdout.splitlines() if ": " in ln and "link/" in ln]
    assert len(links) == 1 and " lo: " in links[0] and "MULTICAST" in links[0] and "UP" in links[0]


@pytest.mark.skipif(_REASON is not None, reason=f"private network namespace: {_REASON}")
@pytest.mark.timeout(240)
def test_cross_process_hil_lockstep_stand_walk_stop_push(tmp_path):
    """Stand, 3 steps in place, stop, a 10 Ns push while standing (through the
    controller to the fake robot), shutdown. The push is made standing so the test
    checks the HIL machinery, not the walking controller's push tolerance."""
    plot = tmp_path / "fig8.png"
    r = _run([sys.executable, "-m", "hil.hil_run", "--clock", "lockstep", "--steps", "3",
              "--impulse", "10", "--push-when", "stand", "--stand-s", "0.4",
              "--quiet", "--json", "--workdir", str(tmp_path / "run"), "--plot", str(plot),
              "--timeout", "150"], 200)
    assert r.returncode == 0, f"rc={r.returncode}\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    res = json.loads(r.stdout.strip().splitlines()[-1])
    print(json.dumps({k: res[k] for k in ("survived", "steps_completed", "wall_time_s", "sim_time_s", "loop")}))
    assert res["ok"] and res["survived"], res
    assert res["steps_completed"] == 3 and res["final_state"] == "exit" and res["fault_reason"] == ""
    assert res["controller"]["steps_completed"] >= 3          # the touchdowns, the stop's step too
    assert res["survived_truth"] and res["messages"]["truth"] > 10
    assert res["messages"]["tel"] > 100 and res["messages"]["status"] > 10
    assert res["sim_commands"] == 1                       # the push, forwarded by the controller
    assert any("push 10 Ns left" in ln for ln in res["sim_lines"])
    assert res["lcm_check"]["refused_as_expected"], res["lcm_check"]
    assert "nothing to clear" in res["lcm_check"]["reason"]
    loop = res["loop"]
    assert loop["ticks"] > 1000 and loop["overruns"] == 0
    assert loop["busy_us"]["p50"] > 0 and loop["compute_us"]["p99"] > 0
    assert res["sim"]["steps"] >= loop["ticks"] and res["sim"]["commands_accepted"] > 0
    assert plot.is_file() and plot.stat().st_size > 10_000
    tr = res["controller"]["transitions"]
    assert [t.split("] ")[1].split(":")[0] for t in tr] == [
        "INIT -> READY", "READY -> STAND", "STAND -> WALK", "WALK -> STOPPING",
        "STOPPING -> STAND", "STAND -> SHUTDOWN", "SHUTDOWN -> DAMPING", "DAMPING -> EXIT"]
    assert res["max_cp_error_m"] < 0.2
