"""How ``hil run`` drives the controller once both processes are ready: the script
mode's watch (the controller fires its own script), the LCM mode's live commands (like
an operator, under the lease), and the check of the live LCM command path."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from hil import netns
from hil.hil_run_children import ROOT, Child, RunError


def check_lcm_path(url: str, env: dict, remaining) -> dict:
    """`hil cmd clear` must come back refused with a reason (nothing to clear)."""
    r = subprocess.run([sys.executable, "-m", "hil.operator", "cmd", "--lcm-url", url, "--timeout", "2",
                        "clear"], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=remaining(30.0), preexec_fn=netns.die_with_parent(signal.SIGTERM))
    ok = r.returncode == 1 and "refused" in r.stderr
    return {"command": "hil cmd clear", "rc": r.returncode, "refused_as_expected": ok,
            "reason": (r.stderr or r.stdout).strip()}


def watch(lc, ctl: Child, remaining) -> None:
    """Script mode: wait for the controller to exit; a FAULT that lasts (the robot
    fell) ends the run early with SIGINT (stop cycles, damping, exit)."""
    from lcmtypes.command_channel import MessageCollector
    from lcmtypes import channels
    col = MessageCollector(lc, channels.STATUS, maxlen=4)
    fault_since = None
    try:
        while ctl.proc.poll() is None:
            col.drain()
            lc.handle_timeout(int(1000 * remaining(0.2)))
            if col.messages:
                st = col.messages[-1]
                if st.state == "fault":
                    fault_since = fault_since or time.monotonic()
                    if time.monotonic() - fault_since > 2.0:
                        os.killpg(ctl.proc.pid, signal.SIGINT)
                        ctl.proc.wait(remaining(30.0))
                        return
                else:
                    fault_since = None
    finally:
        col.close()


def drive_over_lcm(lc, entries, ctl: Child, remaining, a) -> None:
    """LCM mode: evaluate the script here on the controller's telemetry and status,
    send each command like an operator (CommandClient, bounded ack wait): the lease is
    taken before the first command and renewed by heartbeats while the run lasts."""
    from lcmtypes.command_channel import CommandClient, MessageCollector
    from hil.operator_script import Observation, Script
    from lcmtypes import channels
    script = Script(entries)
    st_col = MessageCollector(lc, channels.STATUS, maxlen=4)
    tel_col = MessageCollector(lc, channels.TELEMETRY, maxlen=64)
    client = CommandClient(lc, operator="hil run")
    holding = False
    state, state_since, t = "init", 0.0, 0.0
    steps, support, support_since = 0, 0, 0.0
    fault_since = None
    try:
        while ctl.proc.poll() is None:
            lc.handle_timeout(int(1000 * remaining(0.05)))
            for _ in range(2000):
                if lc.handle_timeout(0) <= 0:
                    break
            for m in tel_col.messages:
                tel = m.telemetry
                t = max(t, tel.t)
                steps = tel.steps_completed
                if tel.support != support:
                    support, support_since = tel.support, tel.t
            tel_col.messages.clear()
            for st in st_col.messages:
                t = max(t, st.t)
                if st.state != state:
                    state, state_since = st.state, st.t
            st_col.messages.clear()
            if state == "fault":
                fault_since = fault_since or time.monotonic()
                if time.monotonic() - fault_since > 2.0:
                    os.killpg(ctl.proc.pid, signal.SIGINT)
                    return
                continue
            for e in script.poll(Observation(t, state, steps, support, support_since, state_since)):
                if e.command == "shutdown":
                    os.killpg(ctl.proc.pid, signal.SIGINT)
                    return
                if not holding and e.command != "estop":
                    ack = client.take(timeout_s=min(2.0, remaining(2.0)), retries=1)
                    if not ack.accepted:
                        raise RunError(f"operator lease refused: {ack.reason}")
                    client.start_heartbeat(0.1)
                    holding = True
                ack = client.send(e.operator_command(), timeout_s=min(2.0, remaining(2.0)), retries=1)
                print(f"hil run: {e.describe()}: {'accepted' if ack.accepted else 'REFUSED'}"
                      + (f" ({ack.reason})" if ack.reason else ""), flush=True)
                if not ack.accepted:
                    raise RunError(f"{e.describe()} refused: {ack.reason}")
    finally:
        client.close()
        st_col.close()
        tel_col.close()
