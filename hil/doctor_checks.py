"""The host-side checks of ``hil doctor`` (no bus traffic): CAN interfaces, LCM URL
and multicast route, real-time permissions and settings, LCM types.

Every check is a function returning ``Check`` objects; what it reads from the
system (``ip`` output, ``/sys`` files, rlimits) is a parameter with the real
source as default, so each check runs on synthetic inputs in the tests.
"""
from __future__ import annotations

import ctypes
import json
import os
import resource
import shutil
import subprocess
import threading
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

CAN_UP_FIX = "run deploy/can-up.sh (brings the configured interfaces up at the bus config's bitrate)"
NETWORK_LCM_FIX = "run deploy/network-lcm.sh (adds the multicast route on the robot's LAN interface)"
LIMITS_FIX = "install deploy/limits.conf (rtprio / memlock for the service user) or LimitRTPRIO/LimitMEMLOCK in the unit"
PR_SET_TIMERSLACK, PR_GET_TIMERSLACK = 29, 30     # <linux/prctl.h>
SYS_NET = Path("/sys/class/net")
SYS_CPU = Path("/sys/devices/system/cpu")
CLOCKSOURCE = Path("/sys/devices/system/clocksource/clocksource0/current_clocksource")
BAD_CAN_STATES = ("ERROR-PASSIVE", "BUS-OFF")


@dataclass(frozen=True)
class Check:
    name: str
    ok: bool
    detail: str
    fix: str = ""

    def line(self) -> str:
        if self.ok:
            return f"PASS {self.name}: {self.detail}"
        return f"FAIL {self.name}: {self.detail} -- fix: {self.fix}"

    def as_dict(self) -> dict:
        return asdict(self)


def ok(name: str, detail: str) -> Check:
    return Check(name, True, detail)


def fail(name: str, detail: str, fix: str) -> Check:
    return Check(name, False, detail, fix)


# ------------------------------------------------------------------ CAN interfaces
def link_info(channel: str, sys_net: Path = SYS_NET,
              ip_json: Callable[[str], list | None] | None = None) -> dict | None:
    """What the kernel says about ``channel``: None if there is no such interface, else
    {kind, operstate, bitrate, dbitrate, fd, state} (None where unknown). From ``ip
    -details -json link show`` when ``ip`` exists, else from ``/sys``."""
    if not (sys_net / channel).exists():
        return None
    operstate = _read(sys_net / channel / "operstate")
    info = {"kind": None, "operstate": operstate, "bitrate": None, "dbitrate": None,
            "fd": None, "state": None}
    data = (ip_json or _ip_link_json)(channel)
    if data:
        link = data[0]
        li = link.get("linkinfo", {})
        info["kind"] = li.get("info_kind")
        info["operstate"] = link.get("operstate", operstate)
        if "UP" in link.get("flags", ()) and info["operstate"] == "UNKNOWN":
            info["operstate"] = "up"       # vcan / some adapters report UNKNOWN while up
        d = li.get("info_data", {})
        info["bitrate"] = d.get("bittiming", {}).get("bitrate")
        info["dbitrate"] = d.get("data_bittiming", {}).get("bitrate")
        info["fd"] = "FD" in d.get("ctrlmode", ()) if "ctrlmode" in d else None
        info["state"] = d.get("state")
    else:
        br = _read(sys_net / channel / "can_bittiming" / "bitrate")
        info["bitrate"] = int(br) if br and br.isdigit() else None
    return info


def _ip_link_json(channel: str) -> list | None:
    ip = shutil.which("ip")
    if ip is None:
        return None
    try:
        r = subprocess.run([ip, "-details", "-json", "link", "show", channel],
                           capture_output=True, text=True, timeout=5)
        return json.loads(r.stdout) if r.returncode == 0 else None
    except (OSError, subprocess.TimeoutExpired, ValueError):
        return None


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


def check_can_interface(bus, info: dict | None) -> Check:
    """One socketcan bus (``drivers.bus_config.BusSpec``) against ``link_info``."""
    ch = bus.channel
    name = f"can {ch}"
    if info is None:
        return fail(name, f"no interface {ch} (bus {bus.name}; /sys/class/net/{ch} missing)",
                    CAN_UP_FIX + "; check the adapter's driver is loaded (ip link)")
    if str(info.get("operstate") or "").lower() not in ("up", "unknown"):
        return fail(name, f"{ch} is {info.get('operstate')}, not up", CAN_UP_FIX)
    if info.get("kind") == "vcan":
        return ok(name, f"{ch} up (vcan: no bit timing) for bus {bus.name}")
    if info.get("state") in BAD_CAN_STATES:
        return fail(name, f"{ch} controller state {info['state']}",
                    "check wiring and termination, then restart the interface: " + CAN_UP_FIX)
    br = info.get("bitrate")
    if br is None:
        return fail(name, f"{ch}: bitrate unknown (no bit timing from ip or /sys)", CAN_UP_FIX)
    if br != bus.bitrate:
        return fail(name, f"{ch} bitrate {br}, the bus config says {bus.bitrate}", CAN_UP_FIX)
    if info.get("fd") is not None and bool(info["fd"]) != bus.fd:
        return fail(name, f"{ch} fd {'on' if info['fd'] else 'off'}, the bus config says "
                    f"fd = {str(bus.fd).lower()}", CAN_UP_FIX)
    if bus.fd and bus.data_bitrate and info.get("dbitrate") != bus.data_bitrate:
        return fail(name, f"{ch} data bitrate {info.get('dbitrate')}, the bus config says "
                    f"{bus.data_bitrate}", CAN_UP_FIX)
    return ok(name, f"{ch} up, {br} bit/s{', fd' if bus.fd else ''}, state "
              f"{info.get('state') or 'unknown'} (bus {bus.name})")


def check_can_interfaces(bus_cfg, info_of: Callable[[str], dict | None] = link_info) -> list[Check]:
    socketcan = [b for b in bus_cfg.buses if b.interface == "socketcan"]
    if not socketcan:
        kinds = sorted({b.interface for b in bus_cfg.buses})
        return [ok("can interfaces", f"no socketcan buses ({', '.join(kinds)})")]
    return [check_can_interface(b, info_of(b.channel)) for b in socketcan]


# ------------------------------------------------------------------ LCM
def ip_routes() -> str:
    ip = shutil.which("ip")
    if ip is None:
        return ""
    try:
        return subprocess.run([ip, "route", "show", "table", "all"], capture_output=True,
                              text=True, timeout=5).stdout
    except (OSError, subprocess.TimeoutExpired):
        return ""


def check_lcm(url: str, max_ttl: int, routes: Callable[[], str] = ip_routes) -> Check:
    """The URL is an LCM URL whose ttl is within ``max_ttl``; with ttl > 0 a multicast
    route must exist (else the kernel sends the group out of the default route)."""
    from robot.config import ConfigError, check_lcm_url, url_ttl
    try:
        check_lcm_url(url, max_ttl)
        ttl = url_ttl(url)
    except ConfigError as e:
        return fail("lcm", str(e), "set lcm.url in the process config (deploy/network-lcm.sh "
                    "sets a ttl=1 URL on the LAN interface)")
    if ttl == 0:
        return ok("lcm", f"{url} (ttl 0: nothing leaves this host)")
    words = [ln.split()[1] if ln.split()[:1] in (["multicast"], ["local"]) else ln.split()[0]
             for ln in routes().splitlines() if ln.split()]
    if any(w == "224.0.0.0/4" or w.startswith("239.") for w in words):
        return ok("lcm", f"{url} (ttl {ttl}), multicast route present")
    return fail("lcm", f"{url} has ttl {ttl} but no multicast route (224.0.0.0/4 or 239.x) "
                "in `ip route show`", NETWORK_LCM_FIX)


# ------------------------------------------------------------------ real time
def try_fifo(priority: int) -> str | None:
    """None if a thread may take SCHED_FIFO ``priority`` (tried on a throwaway thread,
    set back to SCHED_OTHER before it ends), else the error."""
    out: list = []

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            out.append(None)
        except OSError as e:
            out.append(e.strerror or str(e))
    t = threading.Thread(target=probe, name="doctor-fifo-probe", daemon=True)
    t.start()
    t.join(5.0)
    return out[0] if out else "the probe thread did not finish"


def timerslack_probe(ns: int) -> int | None:
    """The timer slack read back after setting ``ns`` on a throwaway thread, or None
    where prctl is unavailable."""
    from hil.realtime import libc
    out: list = []

    def probe():
        try:
            c = libc()
            old = c.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
            c.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), ctypes.c_ulong(0),
                    ctypes.c_ulong(0), ctypes.c_ulong(0))
            out.append(c.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0))
            c.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(max(old, 1)), ctypes.c_ulong(0),
                    ctypes.c_ulong(0), ctypes.c_ulong(0))
        except AttributeError:
            out.append(None)
    t = threading.Thread(target=probe, name="doctor-slack-probe", daemon=True)
    t.start()
    t.join(5.0)
    return out[0] if out else None


def governors(sys_cpu: Path = SYS_CPU) -> dict[str, str]:
    """CPU -> scaling governor, for the CPUs that have cpufreq."""
    out = {}
    for f in sorted(sys_cpu.glob("cpu[0-9]*/cpufreq/scaling_governor")):
        v = _read(f)
        if v is not None:
            out[f.parent.parent.name] = v
    return out


def check_realtime(spec, *, fifo: Callable[[int], str | None] = try_fifo,
                   memlock: tuple[int, int] | None = None, is_root: bool | None = None,
                   govs: dict[str, str] | None = None, clocksource: str | None = None,
                   slack: Callable[[int], int | None] = timerslack_probe) -> list[Check]:
    """The real-time set-up ``hil controller`` applies (``hil.realtime``): can it?"""
    out = []
    if spec.fifo_priority > 0:
        err = fifo(spec.fifo_priority)
        out.append(ok("rt sched_fifo", f"SCHED_FIFO {spec.fifo_priority} permitted") if err is None
                   else fail("rt sched_fifo", f"SCHED_FIFO {spec.fifo_priority}: {err}", LIMITS_FIX))
    else:
        out.append(ok("rt sched_fifo", "realtime.fifo_priority = 0 (SCHED_OTHER)"))
    if spec.mlockall:
        soft, _ = resource.getrlimit(resource.RLIMIT_MEMLOCK) if memlock is None else memlock
        root = os.geteuid() == 0 if is_root is None else is_root
        if soft == resource.RLIM_INFINITY or root:
            out.append(ok("rt memlock", "RLIMIT_MEMLOCK unlimited" if soft == resource.RLIM_INFINITY
                          else "root (CAP_IPC_LOCK)"))
        else:
            # mlockall(MCL_FUTURE) locks every later mapping too: only "unlimited" is enough
            out.append(fail("rt memlock", f"RLIMIT_MEMLOCK {soft} bytes: mlockall needs unlimited",
                            LIMITS_FIX + " (memlock unlimited / LimitMEMLOCK=infinity)"))
    else:
        out.append(ok("rt memlock", "realtime.mlockall = false"))
    govs = governors() if govs is None else govs
    slow = {c: g for c, g in govs.items() if g != "performance"}
    if not govs:
        out.append(ok("rt governor", "no cpufreq"))
    elif slow:
        out.append(fail("rt governor", "not performance: " + ", ".join(f"{c}={g}" for c, g in slow.items()),
                        "cpupower frequency-set -g performance (or cpufreq.default_governor="
                        "performance on the kernel command line)"))
    else:
        out.append(ok("rt governor", f"performance on {len(govs)} CPUs"))
    cs = _read(CLOCKSOURCE) if clocksource is None else clocksource
    if cs == "tsc":
        out.append(ok("rt clocksource", "tsc"))
    else:
        out.append(ok("rt clocksource", f"{cs or 'unknown'} (warning: tsc preferred; kernel command "
                      "line tsc=reliable clocksource=tsc where the TSC is stable)"))
    got = slack(spec.timerslack_ns)
    if got is None:
        out.append(ok("rt timerslack", "prctl unavailable: not checked"))
    elif got == spec.timerslack_ns:
        out.append(ok("rt timerslack", f"{got} ns can be set"))
    else:
        out.append(fail("rt timerslack", f"set {spec.timerslack_ns} ns, read back {got} ns",
                        "the kernel refuses the timer slack: check prctl(PR_SET_TIMERSLACK) is "
                        "not restricted (seccomp, container)"))
    return out


# ------------------------------------------------------------------ LCM types
def check_lcmtypes(check: Callable[[], list[str]] | None = None) -> Check:
    """``python -m lcmtypes.regen --check`` in-process; 'not checked' without lcm-gen."""
    from lcmtypes.tools import ToolNotFound, find_tool
    if check is None:
        try:
            find_tool("lcm-gen")
        except ToolNotFound:
            return ok("lcm types", "not checked (lcm-gen is not installed)")
        from lcmtypes.regen import check as check
    try:
        problems = check()
    except (RuntimeError, OSError, subprocess.TimeoutExpired) as e:
        return fail("lcm types", f"lcm-gen failed: {e}", "reinstall the lcm wheel (pip install 'lcm>=1.5.1,<1.6')")
    if problems:
        return fail("lcm types", f"the generated bindings are out of date ({len(problems)} "
                    f"differences: {problems[0].splitlines()[0]})", "python -m lcmtypes.regen")
    return ok("lcm types", "generated bindings up to date")
