"""The processes of a cross-process fault scenario (part of :mod:`tests.netns_harness`).

- pytest side: :func:`run_driver` runs ``python -m MODULE SCENARIO WORKDIR`` inside a
  fresh private network namespace and returns the JSON object of its last stdout
  line; :func:`phase` fails the test with the scenario's error and the processes'
  last lines when a phase is missing.
- driver side (inside the namespace): :func:`driver_main` is a driver module's entry;
  :class:`Rig` starts, signals, kills and restarts the fake robot and the controller.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
PERIOD_S = 0.002                  # 500 Hz: loop.rate_hz of config/controller_process.toml
SIM_FIFO = 70                     # real time: the fake robot's SCHED_FIFO priority (hil run's)


class HarnessError(RuntimeError):
    """A scenario step that did not happen (within its bound)."""


# ====================================================================== pytest side
def namespace_problem() -> str | None:
    """None if a private network namespace can be made here, else why not."""
    from hil import netns
    return netns.unavailable_reason()


def namespace_run(argv: list[str], timeout_s: float, transport=None) -> subprocess.CompletedProcess:
    """``argv`` in a fresh private namespace with this checkout first on the path; the
    test fails (the process group killed) if it does not finish within ``timeout_s``.
    ``transport`` (a ``tests.can_transport.CanTransport``; None: udp_multicast) sets up
    its CAN interfaces inside the namespace first (vcan0..5 for vcan)."""
    import pytest

    from hil import netns
    inner = list(argv) if transport is None else transport.wrap(list(argv))
    proc = subprocess.Popen(netns.wrap(inner), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"{' '.join(map(str, argv[:5]))} did not finish within {timeout_s:g} s\n"
                    f"{out[-3000:]}\n{err[-3000:]}")
    return subprocess.CompletedProcess(argv, proc.returncode, out, err)


def run_driver(module: str, scenario: str, work: Path, timeout_s: float,
               transport=None) -> dict:
    """Run ``python -m module scenario work`` in a fresh private namespace (on
    ``transport``, see :func:`namespace_run`); its last stdout line (JSON) as a dict."""
    import pytest

    work.mkdir(parents=True, exist_ok=True)
    r = namespace_run([sys.executable, "-m", module, scenario, str(work)], timeout_s, transport)
    lines = r.stdout.strip().splitlines()
    try:
        res = json.loads(lines[-1])
    except (IndexError, ValueError):
        pytest.fail(f"{module} {scenario}: rc={r.returncode}, no JSON result\n"
                    f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    (work / "result.json").write_text(json.dumps(res, indent=1, default=str))
    return res


def phase(res: dict, name: str) -> Any:
    """The scenario's record of phase ``name``; fails the test if it never got there."""
    import pytest
    if name not in res:
        pytest.fail(f"the scenario did not reach {name!r}: {res.get('error')}\n"
                    + "\n".join(f"{k}: {v}" for k, v in res.get("tails", {}).items()))
    return res[name]


def driver_main(scenarios: dict[str, Callable[[Path, dict], None]], argv: list[str]) -> int:
    """Entry of a driver module: run one scenario, print what it recorded as JSON
    (also what it recorded before an error, and the error)."""
    if len(argv) != 2 or argv[0] not in scenarios:
        print(f"usage: python -m MODULE {{{','.join(scenarios)}}} WORKDIR", file=sys.stderr)
        return 2
    from hil import netns
    res: dict[str, Any] = {"scenario": argv[0]}
    t0 = time.monotonic()
    try:
        if not netns.inside():
            raise HarnessError("a driver runs inside hil.netns (HIL_NETNS=1)")
        scenarios[argv[0]](Path(argv[1]), res)
        res["ok"] = True
    except Exception as e:  # noqa: BLE001 - reported to the test, with what was seen
        res["error"] = f"{type(e).__name__}: {e}"
        res["traceback"] = traceback.format_exc()[-3000:]
    res["wall_s"] = round(time.monotonic() - t0, 2)
    print(json.dumps(res, separators=(",", ":"), default=str), flush=True)
    return 0


# ====================================================================== processes
class Rig:
    """The fake robot and the controller of one scenario (same LCM URL, the
    simulation's bus configuration), started, signalled, killed and restarted.

    ``clock``: lockstep or realtime, for both. The fake robot runs the MuJoCo robot
    with its LCM bridge (ground truth, sim commands) on the gantry until the motors
    are enabled, as ``hil run`` does. Real time: with ``rt`` as ``hil run`` sets it
    up (the controller's own real-time set-up; the fake robot on CPU 0 with
    SCHED_FIFO), else ``--no-rt`` and no placement: without that placement a loaded
    machine can make the fake robot miss enough SYNCs for the controller to fault on
    stale devices before any fault is injected.

    ``transport``: the CAN transport (``tests.can_transport``: ``"udp_multicast"``,
    config/buses.toml and controller_process.toml, or ``"vcan"``, buses_vcan.toml and
    controller_process_vcan.toml, whose interfaces the namespace runner created);
    None: the driver's, ``$HIL_CAN_TRANSPORT`` (udp_multicast when unset)."""

    def __init__(self, work: Path, *, clock: str = "lockstep", lcm_port: int = 7667,
                 idle_timeout_s: float = 60.0, res: dict | None = None, rt: bool = False,
                 transport: str | None = None):
        from drivers.bus_config import load_bus_config
        import tomli_w

        from hil.hil_run_children import child_env
        from hil.hil_run_config import sim_config
        from lcmtypes import channels
        from tests import can_transport
        self.work = work
        work.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        self.rt = rt
        self.transport = (can_transport.current() if transport is None
                          else can_transport.TRANSPORTS[transport])
        self.url = channels.udpm_url(lcm_port)
        self.env = child_env(self.url)
        self.bus_cfg = load_bus_config(self.transport.buses)
        self.sim_path = work / "sim.toml"
        sim = self.transport.sim_config(sim_config(self.url, clock, idle_timeout_s))
        self.sim_path.write_text(tomli_w.dumps(sim))
        self.res = res if res is not None else {}
        self.sims: list = []            # every fake robot started (restarts append)
        self.ctl = None
        self.children: list = []

    @property
    def sim(self):
        return self.sims[-1] if self.sims else None

    def _spawn(self, name: str, argv: list[str]):
        from hil.hil_run_children import spawn
        sim_rt = self.rt and name.startswith("sim")     # as hil run places the fake robot
        c = spawn(name, argv, self.env, False, cpu=0 if sim_rt else None,
                   fifo=SIM_FIFO if sim_rt else 0)
        self.res.setdefault("sched", {})[name] = c.notes
        self.children.append(c)
        return c

    def start_sim(self, timeout_s: float = 60.0):
        c = self._spawn(f"sim{len(self.sims) + 1}",
                        [sys.executable, "-m", "sim_target.hil_sim", "--config", str(self.sim_path)])
        self.sims.append(c)
        c.wait_line("hil sim: ready", timeout_s)
        return c

    def start_controller(self, extra: tuple[str, ...] = (), timeout_s: float = 60.0):
        argv = [sys.executable, "-m", "hil.controller_process", "--config",
                str(self.transport.process_config), "--clock", self.clock, "--lcm-url", self.url]
        if self.clock == "realtime" and not self.rt:
            argv.append("--no-rt")
        self.ctl = self._spawn("controller", argv + list(extra))
        self.ctl.wait_line("hil controller: ready", timeout_s)
        return self.ctl

    def tap(self):
        """A recorder of every bus of this rig's transport (``tests.netns_can_tap.CanTap``'s
        interface)."""
        return self.transport.tap(self.bus_cfg.buses)

    @staticmethod
    def signal(child, sig: int) -> None:
        """``sig`` to that child process (only it: SIGSTOP/SIGCONT, SIGKILL)."""
        os.kill(child.proc.pid, sig)

    @staticmethod
    def reap(child, timeout_s: float = 10.0) -> int:
        return child.proc.wait(timeout_s)

    def stop(self, child, timeout_s: float = 15.0) -> tuple[int | None, dict | None]:
        """SIGTERM (SIGKILL after ``timeout_s``); exit status and last JSON line."""
        rc = child.stop(signal.SIGTERM, timeout_s)
        return rc, child.last_json()

    def tails(self) -> dict[str, str]:
        return {c.name: c.tail(12) for c in self.children}

    def close(self) -> None:
        for c in self.children:
            if c.proc.poll() is None:
                try:
                    os.kill(c.proc.pid, signal.SIGCONT)   # a stopped child dies on SIGKILL
                except ProcessLookupError:                # too, but may hold its group
                    pass
                c.kill()
            try:
                (self.work / f"{c.name}.out").write_text("\n".join(c.lines + ["--- stderr"] + c.err)
                                                         + "\n")
            except OSError:
                pass
        self.res["tails"] = self.tails()


def ticks_of(period_s: float, seconds: float) -> int:
    return math.ceil(seconds / period_s - 1e-9)
