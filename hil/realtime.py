"""Real-time set-up of the controller process (``realtime.*`` of the process config).

``setup_realtime`` applies, to the calling (loop) thread or the whole process, and
reports each as one line ('ok' or why not; nothing here is fatal):

* ``prctl(PR_SET_TIMERSLACK)``: the kernel may not defer the loop's timer wake-ups;
* CPU affinity of the loop thread (``realtime.cpu``) and of the process's other
  threads (``realtime.helper_cpu``, see ``pin_helper_threads``);
* ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault in the loop;
* ``SCHED_FIFO`` for the loop thread only (the other threads keep the normal policy);
* a PM QoS CPU latency request (``request_cpu_latency``): an idle CPU polls instead
  of halting, so the loop wakes without the halt's latency and cold caches;
* ``sys.setswitchinterval`` short, so the loop gets the GIL back quickly.

The garbage collector policy (freeze after start-up, generation-0 collections in the
tick's slack) and ``spin_us`` (busy-wait the last part of each sleep) are the loop
clock's (``hil.loop_clock``); ``rx_spin_us`` busy-polls the feedback drain
(``host.rx_spin_ms`` of the buses) instead of sleeping in ``select``. Both for the
same reason as the latency request: a wake-up from a sleep costs time (on a VM, much)
and leaves the caches cold.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import errno
import os
import struct
import sys
import threading

from hil.process_config import RealtimeSpec

__all__ = ["setup_realtime", "pin_helper_threads", "request_cpu_latency", "release_cpu_latency",
           "libc", "PR_SET_TIMERSLACK", "MCL_CURRENT", "MCL_FUTURE", "CPU_DMA_LATENCY"]

PR_SET_TIMERSLACK = 29            # <linux/prctl.h> (the stdlib has no prctl)
MCL_CURRENT, MCL_FUTURE = 1, 2    # <sys/mman.h> (the stdlib has no mlockall)
CPU_DMA_LATENCY = "/dev/cpu_dma_latency"   # the PM QoS CPU latency request file

_libc = None


def libc() -> ctypes.CDLL:
    """The C library, loaded once, with ``errno`` saved after each call."""
    global _libc
    if _libc is None:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
    return _libc


def pin_helper_threads(cpu: int) -> str:
    """Pin every thread of this process but the calling one (the telemetry publisher,
    library threads) to ``cpu``. On the loop's CPU they run only while the loop
    sleeps or waits, and a helper holding the GIL is never preempted for long by a
    real-time task on another CPU (here the fake robot's, SCHED_FIFO): that would
    keep the loop from the GIL until the other task yields (priority inversion).
    Threads started later inherit the loop thread's affinity."""
    me = threading.get_native_id()
    done, failed = 0, []
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as e:
        return f"helper threads -> cpu {cpu}: cannot list threads ({e.strerror})"
    for tid in tids:
        if tid == me:
            continue
        try:
            os.sched_setaffinity(tid, {cpu})
            done += 1
        except OSError as e:
            failed.append(f"{tid}: {e.strerror}")
    return (f"helper threads -> cpu {cpu}: {done} ok" +
            (f", failed {'; '.join(failed)}" if failed else ""))


_cpu_latency_fd: int | None = None


def request_cpu_latency(us: int, path: str = CPU_DMA_LATENCY) -> str:
    """Hold a PM QoS CPU latency request of ``us`` microseconds for the rest of the
    process (the kernel drops it when the file is closed, i.e. at exit, however the
    process ends; cyclictest does the same). With 0 the cpuidle governor only picks
    the polling idle state: an idle CPU spins in the kernel's idle loop (any runnable
    task still runs at once) instead of halting, so on a VM the host does not take the
    physical CPU away between ticks and the loop wakes without an IPI. Costs CPU
    power, not latency. One report line: 'ok' or why not."""
    global _cpu_latency_fd
    what = f"cpu latency {us} us"
    try:
        fd = os.open(path, os.O_WRONLY)
    except OSError as e:
        hint = " (needs root)" if e.errno in (errno.EPERM, errno.EACCES) else ""
        return f"{what}: not permitted ({e.strerror}{hint}; {path})"
    try:
        os.write(fd, struct.pack("i", int(us)))     # the request is a native s32
    except OSError as e:
        os.close(fd)
        return f"{what}: failed ({e.strerror}; {path})"
    if _cpu_latency_fd is not None:
        os.close(_cpu_latency_fd)      # the newer request replaces the older one
    _cpu_latency_fd = fd
    return f"{what}: ok ({path} held)"


def release_cpu_latency() -> None:
    """Drop the request of ``request_cpu_latency`` (exit does it too)."""
    global _cpu_latency_fd
    if _cpu_latency_fd is not None:
        os.close(_cpu_latency_fd)
        _cpu_latency_fd = None


def _timerslack(ns: int) -> str:
    try:
        r = libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(ns), ctypes.c_ulong(0),
                         ctypes.c_ulong(0), ctypes.c_ulong(0))
    except AttributeError:
        return "timerslack: prctl unavailable"
    return f"timerslack {ns} ns: " + ("ok" if r == 0 else f"failed ({os.strerror(ctypes.get_errno())})")


def _affinity(cpu: int) -> str:
    try:
        os.sched_setaffinity(0, {cpu})
        return f"cpu {cpu}: ok"
    except OSError as e:
        return f"cpu {cpu}: failed ({e.strerror}; allowed: {sorted(os.sched_getaffinity(0))})"


def _mlockall() -> str:
    if libc().mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
        return "mlockall: ok"
    err = ctypes.get_errno()
    hint = (" (needs CAP_IPC_LOCK or `ulimit -l unlimited`)"
            if err in (errno.EPERM, errno.ENOMEM) else "")
    return f"mlockall: not permitted ({os.strerror(err)}{hint})"


def _fifo(priority: int) -> str:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"SCHED_FIFO {priority}: ok"
    except PermissionError:
        return (f"SCHED_FIFO {priority}: not permitted (needs CAP_SYS_NICE or "
                "an rtprio limit in /etc/security/limits.conf); running SCHED_OTHER")
    except OSError as e:
        return f"SCHED_FIFO {priority}: failed ({e.strerror})"


def setup_realtime(spec: RealtimeSpec) -> list[str]:
    """Apply the real-time settings of ``spec`` to the calling thread / process;
    one report item per setting ('ok' or why not)."""
    out = [_timerslack(spec.timerslack_ns)]
    if spec.cpu >= 0:
        out.append(_affinity(spec.cpu))
    if spec.helper_cpu >= 0:
        out.append(pin_helper_threads(spec.helper_cpu))
    if spec.mlockall:
        out.append(_mlockall())
    if spec.fifo_priority > 0:
        out.append(_fifo(spec.fifo_priority))
    if spec.cpu_latency_us >= 0:
        out.append(request_cpu_latency(spec.cpu_latency_us))
    sys.setswitchinterval(spec.switch_interval_us * 1e-6)
    out.append(f"switchinterval {spec.switch_interval_us:g} us")
    return out
