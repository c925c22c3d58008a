"""No orphans: the children of ``hil log`` (lcm-logger), ``hil run`` (fake robot,
controller, lcm-logger) and the jar build die with their parent, also when it is
killed with SIGKILL, and a recording cut short reads back to its last complete event.

The supervising process of each test makes itself a child subreaper
(``PR_SET_CHILD_SUBREAPER``): a killed tool's children become its children, so it
can wait for them (a bounded wait on the condition "exited") and reap them, and the
test sees how each one ended. Where LCM traffic is involved it runs inside a private
network namespace (``hil netns``), skipped with the reason where that is not
permitted."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil import monitoring, netns

ROOT = Path(__file__).resolve().parents[1]
_NS = netns.unavailable_reason()
needs_ns = pytest.mark.skipif(_NS is not None, reason=f"private network namespace: {_NS}")

# the supervisor's helpers, prepended to each script
PRELUDE = textwrap.dedent("""
    import ctypes, os, re, select, signal, subprocess, sys, time
    PR_SET_CHILD_SUBREAPER = 36   # <linux/prctl.h> (the stdlib has no prctl)
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)

    def read_until(proc, needle, timeout_s):
        '''Lines of proc.stdout until one contains needle (bounded).'''
        end, buf = time.monotonic() + timeout_s, ""
        while needle not in buf:
            rem = end - time.monotonic()
            if rem <= 0 or proc.poll() is not None and not select.select([proc.stdout], [], [], 0)[0]:
                raise SystemExit(f"no {needle!r} within {timeout_s} s: {buf[-2000:]}")
            if select.select([proc.stdout], [], [], min(rem, 0.5))[0]:
                chunk = os.read(proc.stdout.fileno(), 65536).decode(errors="replace")
                if not chunk and proc.poll() is not None:
                    continue
                buf += chunk
        return buf

    def descendants(pid):
        out, todo = [], [pid]
        while todo:
            p = todo.pop()
            try:
                tids = os.listdir(f"/proc/{p}/task")
            except FileNotFoundError:
                continue
            for t in tids:
                try:
                    kids = open(f"/proc/{p}/task/{t}/children").read().split()
                except FileNotFoundError:
                    continue
                for k in map(int, kids):
                    out.append(k)
                    todo.append(k)
        return out

    def reap(pids, timeout_s):
        '''Wait (bounded) until every pid, now our child, has exited; how each ended.'''
        left, how, end = set(pids), {}, time.monotonic() + timeout_s
        while left and time.monotonic() < end:
            for p in list(left):
                try:
                    wp, st = os.waitpid(p, os.WNOHANG)
                except ChildProcessError:      # not ours: already reaped by its parent
                    left.discard(p); how[p] = "reaped by its parent"; continue
                if wp == p:
                    left.discard(p)
                    how[p] = (f"signal {signal.Signals(os.WTERMSIG(st)).name}"
                              if os.WIFSIGNALED(st) else f"exit {os.WEXITSTATUS(st)}")
            if left:
                select.select([], [], [], 0.01)
        for p in left:                          # the test fails; leave nothing behind
            os.kill(p, signal.SIGKILL)
        return how, sorted(left)
""")


def run_supervisor(code: str, timeout: float, in_namespace: bool) -> subprocess.CompletedProcess:
    script = PRELUDE + textwrap.dedent(code)
    argv = [sys.executable, "-c", script]
    if in_namespace:
        argv = netns.wrap(argv)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate(timeout=10)
        pytest.fail(f"supervisor timed out after {timeout} s\n{out[-3000:]}\n{err[-3000:]}")
    return subprocess.CompletedProcess(argv, p.returncode, out, err)


@needs_ns
@pytest.mark.timeout(60)
def test_killed_hil_log_leaves_no_logger_and_a_complete_log(tmp_path):
    log = tmp_path / "run.lcmlog"
    res = run_supervisor(f"""
        import lcm
        from hil.monitoring import sync_log
        path, url = {str(log)!r}, "udpm://239.255.76.67:7721?ttl=0"
        rec = subprocess.Popen([sys.executable, "-m", "hil.monitoring", "log", "-o", path,
                                "--lcm-url", url], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        pid = int(re.search(r"lcm-logger pid (\\d+)", read_until(rec, "lcm-logger pid", 20)).group(1))
        lc = lcm.LCM(url)
        for i in range(20):
            lc.publish("ORPHAN_TEST", bytes([i]) * 64)
        sync_log(lc, path, timeout_s=10)       # all 20 are in the file
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait(10)
        how, alive = reap([pid], 10)
        print("LOGGER", how.get(pid), "ALIVE", alive)
    """, 50, in_namespace=True)
    assert res.returncode == 0, res.stdout + res.stderr
    # the logger got its parent-death SIGTERM and exited by itself (closing the file)
    assert "ALIVE []" in res.stdout, res.stdout
    assert "LOGGER exit 0" in res.stdout or "LOGGER signal SIGTERM" in res.stdout, res.stdout
    assert monitoring.log_summary(log)["ORPHAN_TEST"] == 20


@needs_ns
@pytest.mark.timeout(60)
def test_recorder_killed_with_sigkill_reads_back_to_its_last_complete_event(tmp_path):
    log = tmp_path / "cut.lcmlog"
    res = run_supervisor(f"""
        import lcm
        from hil.monitoring import LcmLogger
        url = "udpm://239.255.76.67:7722?ttl=0"
        lg = LcmLogger({str(log)!r}, url).start()
        lc = lcm.LCM(url)
        lg.sync(lc, 15)
        for i in range(30):
            lc.publish("CUT_TEST", bytes([i]) * 200)
        lg.sync(lc, 10)                         # the 30 are written
        os.kill(lg.proc.pid, signal.SIGKILL)    # no chance to close the file
        lg.proc.wait(10)
        print("RC", lg.proc.returncode)
    """, 50, in_namespace=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert f"RC {-signal.SIGKILL}" in res.stdout, res.stdout
    assert monitoring.log_summary(log)["CUT_TEST"] == 30
    # a write cut in the middle of an event: the log reads back to the one before it
    data = log.read_bytes()
    last = data.rfind(bytes([29]) * 200)
    assert last > 0
    cut = tmp_path / "cut_mid_event.lcmlog"
    cut.write_bytes(data[:last + 100])
    counts = monitoring.log_summary(cut)
    assert counts["CUT_TEST"] == 29, counts
    import lcm
    ev = list(lcm.EventLog(str(cut), "r"))
    assert [e.data for e in ev if e.channel == "CUT_TEST"][-1] == bytes([28]) * 200


@needs_ns
@pytest.mark.timeout(90)
def test_killed_hil_run_leaves_no_fake_robot_controller_or_logger(tmp_path):
    """SIGKILL ``hil run`` once its controller is up: the fake robot, the controller and
    the lcm-logger get SIGTERM from the kernel (the controller shuts down: stop cycles,
    damping) and exit."""
    res = run_supervisor(f"""
        run = subprocess.Popen([sys.executable, "-m", "hil.hil_run", "--clock", "lockstep",
                                "--steps", "2", "--impulse", "0", "--plot", "",
                                "--timeout", "60", "--lcm-url", "udpm://239.255.76.67:7723?ttl=0",
                                "--workdir", {str(tmp_path / 'run')!r}],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        read_until(run, "hil controller: ready", 60)
        kids = descendants(run.pid)
        names = {{k: open(f"/proc/{{k}}/cmdline").read().replace(chr(0), " ")[:120]
                 for k in kids if os.path.exists(f"/proc/{{k}}/cmdline")}}
        os.kill(run.pid, signal.SIGKILL)
        run.wait(10)
        how, alive = reap(kids, 30)
        for k in kids:
            print("CHILD", k, names.get(k, "?"), "->", how.get(k))
        print("ALIVE", alive)
    """, 85, in_namespace=True)
    assert res.returncode == 0, res.stdout + res.stderr
    out = res.stdout
    assert "ALIVE []" in out, out
    children = [ln for ln in out.splitlines() if ln.startswith("CHILD")]
    print("\n".join(children))
    for what in ("sim_target.hil_sim", "hil.controller_process", "lcm-logger"):
        assert any(what in ln for ln in children), (what, out)
    for ln in children:                           # each ended on the parent-death SIGTERM
        assert "signal SIGKILL" not in ln, out
    # the fake robot stops cleanly although nobody reads its output any more
    assert any("sim_target.hil_sim" in ln and ln.endswith("-> exit 0") for ln in children), out


@needs_ns
@pytest.mark.timeout(90)
def test_sigterm_to_hil_run_stops_its_children_and_exits_130(tmp_path):
    """A requested stop (SIGTERM, as from a service manager) unwinds ``hil run``: every
    child is stopped and reaped by it, exit status 130."""
    res = run_supervisor(f"""
        run = subprocess.Popen([sys.executable, "-m", "hil.hil_run", "--clock", "lockstep",
                                "--steps", "2", "--impulse", "0", "--plot", "",
                                "--timeout", "60", "--lcm-url", "udpm://239.255.76.67:7724?ttl=0",
                                "--workdir", {str(tmp_path / 'run')!r}],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        # after its one-shot `hil cmd clear` (that child has no parent-death signal of
        # its own: a SIGTERM landing while it is being started would leave it running)
        read_until(run, "lcm clear: REFUSED", 60)
        kids = descendants(run.pid)
        os.kill(run.pid, signal.SIGTERM)
        rest = run.communicate(timeout=40)[0].decode(errors="replace")
        print("RC", run.returncode)
        left = [k for k in kids if os.path.exists(f"/proc/{{k}}")]
        print("LEFT", left)
        for k in left:
            print("  ", k, open(f"/proc/{{k}}/stat").read()[:80],
                  open(f"/proc/{{k}}/cmdline").read().replace(chr(0), " ")[:150])
        print(rest[-600:])
    """, 85, in_namespace=True)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "RC 130" in res.stdout and "LEFT []" in res.stdout, res.stdout
    assert "hil run: interrupted (SIGTERM); the children were stopped" in res.stdout, res.stdout


# a parent that starts one child the way a launcher does, prints its pid, and waits
LAUNCHER = textwrap.dedent("""
    import os, signal, subprocess, sys, threading, time
    which = sys.argv[1]
    if which == "run":
        from hil.hil_run_children import spawn
        print(spawn("x", ["sleep", "60"], dict(os.environ), False).proc.pid, flush=True)
    elif which == "log":
        from hil.netns import die_with_parent
        print(subprocess.Popen(["sleep", "60"], preexec_fn=die_with_parent(signal.SIGTERM)).pid,
              flush=True)
    else:                       # a jar build step: its shell prints its pid, then is sleep
        from lcmtypes import java_jar
        threading.Thread(target=java_jar._run, args=(["sh", "-c", "echo $$ >&2; exec sleep 60"],
                                                     "x"), daemon=True).start()
    time.sleep(60)
""")


def test_children_of_the_launchers_die_with_a_sigkilled_parent(tmp_path):
    """The same parent-death signal on every launcher's code path, without a network:
    ``hil run``'s spawn (SIGTERM), ``hil log``'s logger start (SIGTERM) and the jar
    build's steps (SIGKILL)."""
    res = run_supervisor(f"""
        for which in ("run", "log", "jar"):
            parent = subprocess.Popen([sys.executable, "-c", {LAUNCHER!r}, which],
                                      stdout=subprocess.PIPE)
            if which == "jar":          # the step's output is captured: find it in /proc
                kids, end = [], time.monotonic() + 20
                while not kids and time.monotonic() < end:
                    kids = [k for k in descendants(parent.pid)
                            if "sleep" in open(f"/proc/{{k}}/cmdline").read()]
                    select.select([], [], [], 0.01)
                pid = kids[0]
            else:
                pid = int(read_until(parent, chr(10), 20).split()[0])
            os.kill(parent.pid, signal.SIGKILL)
            parent.wait(10)
            how, alive = reap([pid], 10)
            print(which, how.get(pid), "ALIVE", alive)
    """, 60, in_namespace=False)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "run signal SIGTERM ALIVE []" in res.stdout, res.stdout
    assert "log signal SIGTERM ALIVE []" in res.stdout, res.stdout
    assert "jar signal SIGKILL ALIVE []" in res.stdout, res.stdout


def test_hil_log_duration_nan_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        monitoring.log_main(["--duration", "nan"])
    assert e.value.code == 2
    assert "hil log: error: --duration: must be a finite number in (0.0, 10000000.0] s, got 'nan'" \
        in capsys.readouterr().err
