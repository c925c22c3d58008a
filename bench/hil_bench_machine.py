"""The machine under bench/bench_hil.py: its floor (what it does to a real-time thread
that only sleeps), its load (steal time, other processes' CPU, load average) and the
attribution of the loop's overruns to them."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
BENCH_HIL = Path(__file__).resolve().with_name("bench_hil.py")   # runs the probe: --floor-probe


def _steal_now() -> list[float]:
    """Per-CPU steal time in s (/proc/stat: the VM's vCPU runnable but not run by the
    host -- it stopped the whole machine, our real-time threads included)."""
    out = []
    with open("/proc/stat") as fh:
        for ln in fh:
            f = ln.split()
            if f[0].startswith("cpu") and f[0] != "cpu":
                out.append(int(f[8]) / os.sysconf("SC_CLK_TCK") if len(f) > 8 else 0.0)
    return out


class StealSampler:
    """Per-CPU steal time sampled every ``every_s`` (a thread of this process, normal
    priority): with the controller's overrun times it tells which overruns fell in a
    time the host did not run the VM. /proc/stat counts in 10 ms units, so a stall
    shows as a step of 10 ms at most 10 ms off: an overrun within ``window_s`` of a
    step counts as during a stall."""

    def __init__(self, every_s: float = 0.005):
        import threading
        self.every_s = every_s
        self.samples: list[tuple[int, float]] = []   # (monotonic ns, total steal s)
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.samples.append((time.monotonic_ns(), sum(_steal_now())))
            self._stop.wait(self.every_s)

    def start(self) -> "StealSampler":
        self._th.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._th.join(2.0)

    def steps(self) -> list[int]:
        """Times (ns) at which the steal counter went up."""
        s = self.samples
        return [t for (t, v), (_, u) in zip(s[1:], s[:-1]) if v > u]

    def near_steal(self, t: int, window_s: float = 0.015) -> bool:
        import bisect
        steps = self._steps if hasattr(self, "_steps") else self.steps()
        self._steps = steps
        w = int(window_s * 1e9)
        i = bisect.bisect_left(steps, t - w)
        return i < len(steps) and steps[i] <= t + w


def attribute(overrun_at: list, sim_spans: list, period_s: float, sampler: StealSampler) -> dict:
    """Attribution of the kept overruns (controller: (wake ns, flags: 1 = its thread
    not run, 2 = a follow-on: started at once, late, because the tick before ended
    after this one's deadline)). A *root* overrun is one that is not a follow-on; a
    machine root had the controller thread not run, or the fake robot's thread not
    run within one period of the tick (its stall spans: (start ns, end ns, us));
    follow-ons are counted with the root of their chain. Also: near a step of the
    VM's steal time (within 15 ms)."""
    import bisect
    p = int(period_s * 1e9)
    spans = sorted((a, b) for a, b, _ in sim_spans)
    starts = [a for a, _ in spans]
    roots = ctl = sim = machine = machine_chain = followons = steal = 0
    chain_machine = False
    for t, flag in overrun_at:
        i = bisect.bisect_right(starts, t + p)
        s_hit = any(b >= t - p for a, b in spans[max(0, i - 8):i])
        not_run = bool(flag & 1) or s_hit
        steal += sampler.near_steal(t)
        if flag & 2:
            followons += 1
            if chain_machine or not_run:
                machine_chain += 1
                chain_machine = True
            continue
        roots += 1
        ctl += bool(flag & 1)
        sim += s_hit
        machine += not_run
        chain_machine = not_run
    return {"kept": len(overrun_at), "roots": roots, "followons": followons,
            "roots_controller_not_run": ctl, "roots_fake_robot_not_run": sim,
            "roots_machine": machine, "followons_of_machine": machine_chain,
            "own": len(overrun_at) - machine - machine_chain, "near_steal": steal}


# ====================================================================== machine floor
def _process_realtime() -> dict:
    with open(CONFIG / "controller_process.toml", "rb") as fh:
        return tomllib.load(fh)["realtime"]


def floor_probe(period_us: float, duration_s: float) -> dict:
    """The probe itself (run in a child process: its scheduling must not leak into the
    benchmark): the controller's real-time set-up, then absolute-deadline sleeps
    (``clock_nanosleep(TIMER_ABSTIME)``, no spin) for ``duration_s``; a deadline
    missed by more than a period skips the periods it lost, as the loop does."""
    import gc
    from dataclasses import fields

    from hil.loop_clock import AbsoluteSleeper
    from hil.loop_timing import Histogram
    from hil.process_config import RealtimeSpec
    from hil.realtime import setup_realtime
    rt = _process_realtime()
    spec = RealtimeSpec(**{f.name: rt[f.name] for f in fields(RealtimeSpec) if f.name in rt})
    report = setup_realtime(spec)
    sleeper = AbsoluteSleeper(0.0)
    hist = Histogram()
    period = int(round(period_us * 1000))
    now = time.monotonic_ns
    gc.collect()
    gc.disable()
    deadline = now() + period
    end = deadline + int(duration_s * 1e9)
    missed = half = skipped = 0
    while deadline < end:
        sleeper.sleep_until(deadline)
        late = now() - deadline
        hist.add(late * 1e-3)
        deadline += period
        if late > period // 2:
            half += 1
        if late > period:
            missed += 1
            n = late // period
            deadline += n * period
            skipped += n
    gc.enable()
    p50, p99, p999 = hist.percentiles((50, 99, 99.9))
    return {"period_us": period_us, "duration_s": duration_s, "wakeups": hist.n,
            "lateness_us": {"p50": p50, "p99": p99, "p99.9": p999, "max": round(hist.max, 1)},
            "missed": missed, "missed_pct": round(100.0 * missed / max(1, hist.n), 4),
            "late_half_period": half,
            "late_half_period_pct": round(100.0 * half / max(1, hist.n), 4),
            "skipped_periods": skipped, "setup": report,
            "hist": {str(i): int(c) for i, c in enumerate(hist.h) if c},
            "hist_fine_us": hist.fine, "hist_coarse_us": hist.COARSE_US}


def run_floor(period_us: float, duration_s: float) -> dict:
    """``floor_probe`` in a child process (``--floor-probe``); its JSON result."""
    out = {"loadavg_start": _loadavg()}
    r = subprocess.run([sys.executable, str(BENCH_HIL), "--floor-probe",
                        f"{period_us:g},{duration_s:g}"], capture_output=True, text=True,
                       timeout=duration_s + 60, cwd=ROOT)
    if r.returncode != 0:
        raise RuntimeError(f"floor probe failed ({r.returncode}): {r.stderr.strip()[-500:]}")
    out.update(json.loads(r.stdout.strip().splitlines()[-1]))
    out["loadavg_end"] = _loadavg()
    return out


def floor_fraction_above(floor: dict, us: float) -> float:
    """% of the probe's wake-ups later than ``us`` (from its histogram, bin edges)."""
    fine, coarse = floor["hist_fine_us"], floor["hist_coarse_us"]
    n = above = 0
    for k, c in floor["hist"].items():
        i = int(k)
        lo = i if i < fine else fine + (i - fine) * coarse
        n += c
        if lo >= us:
            above += c
    return 100.0 * above / max(1, n)


def describe_floor(f: dict) -> str:
    lt = f["lateness_us"]
    return (f"    {f['period_us'] / 1000:g} ms deadlines, {f['duration_s']:g} s: {f['wakeups']} wake-ups, "
            f"lateness p50 {lt['p50']:.0f} / p99 {lt['p99']:.0f} / p99.9 {lt['p99.9']:.0f} / max "
            f"{lt['max']:.0f} us; missed by > 1 period {f['missed']} ({f['missed_pct']:.3f} %), by > half "
            f"a period {f['late_half_period']} ({f['late_half_period_pct']:.3f} %); load average "
            f"{f['loadavg_start']} .. {f['loadavg_end']}")


def _loadavg() -> str:
    with open("/proc/loadavg") as fh:
        return " ".join(fh.read().split()[:3])


def _cpu_now() -> tuple[float, float]:
    """(CPU-seconds the whole machine has been busy, CPU-seconds of this process and
    its waited-for children): their difference over a run is what others used."""
    import resource
    with open("/proc/stat") as fh:
        f = [int(x) for x in fh.readline().split()[1:]]
    busy = (f[0] + f[1] + f[2] + f[5] + f[6] + (f[7] if len(f) > 7 else 0)) / os.sysconf("SC_CLK_TCK")
    me = resource.getrusage(resource.RUSAGE_SELF)
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return busy, me.ru_utime + me.ru_stime + ch.ru_utime + ch.ru_stime
