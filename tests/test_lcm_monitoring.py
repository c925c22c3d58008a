"""Recording a run with `hil log` (the wheel's lcm-logger) over UDP multicast
with ttl=0 inside a private network namespace, then plotting it; and the
`hil spy` launcher (command only: lcm-spy is a GUI)."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hil import monitoring
from hil.plot import plot_fig8, series_from_log
from lcmtypes import channels

ROOT = Path(__file__).resolve().parent.parent
NS_SETUP = "ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo"
N_SAMPLES = 60


def _namespace_problem() -> str | None:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "unshare (util-linux) and ip (iproute2) are needed for a private network namespace"
    try:
        res = subprocess.run(["unshare", "-rn", "sh", "-c", NS_SETUP], capture_output=True,
                             text=True, timeout=10)
    except subprocess.TimeoutExpired:
        return "unshare -rn timed out"
    if res.returncode != 0:
        return f"unshare -rn is not permitted here: {res.stderr.strip() or res.returncode}"
    return None


def run_in_namespace(code: str, timeout: float = 40.0) -> subprocess.CompletedProcess:
    """Run python ``code`` in a fresh user+network namespace (lo only, multicast
    routed via lo), killing the whole process group on timeout."""
    cmd = ["unshare", "-rn", "sh", "-c", f'{NS_SETUP} && exec "$0" -c "$1"', sys.executable, code]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         cwd=ROOT, env=env, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate(timeout=10)
        pytest.fail(f"namespace child timed out after {timeout} s\n{out}\n{err}")
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


CHILD = textwrap.dedent("""
    import os, re, signal, subprocess, sys
    import lcm, numpy as np
    from robot.types import Telemetry
    from hil.lcm_bridge import TelemetryPublisher
    from hil.monitoring import sync_log
    from lcmtypes import codec, channels
    from lcmtypes.messages import PushParams, SimCommand, SimCommandKind

    path, url, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    rec = subprocess.Popen([sys.executable, "-m", "hil.monitoring", "log", "-o", path,
                            "--lcm-url", url], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, start_new_session=True)
    try:
        lc = lcm.LCM(url)
        sync_log(lc, path, timeout_s=15)           # the logger is subscribed and writing
        with TelemetryPublisher(lc) as pub:
            for i in range(n):
                t = 0.01 * i
                push = 0.0 if i < n // 2 else 0.05
                pub.submit(Telemetry(t=t, cp=np.array([0.0, push]),
                                     dp_czmp=np.array([0.0, -push]), delta_t=-push,
                                     foot_l=np.array([0, 0.1, 0]), foot_r=np.array([0, -0.1, 0])))
                # one datagram at a time (as the 100 Hz telemetry is), not a burst of n
                # into the logger's socket buffer
                assert pub.flush(5)
                if i == n // 2:
                    lc.publish(channels.SIM_COMMAND, codec.encode(
                        SimCommand(SimCommandKind.PUSH, 1, push=PushParams(30, "left", 0.1))))
            assert pub.flush(5), pub.stats
        sync_log(lc, path, timeout_s=5)            # barrier: all of it is in the file
        rec.send_signal(signal.SIGINT)             # what Ctrl-C does to `hil log`
        out, err = rec.communicate(timeout=15)
    finally:
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGKILL)
            rec.wait(5)
    print(out)
    print(err, file=sys.stderr)
    pid = int(re.search(r"lcm-logger pid (\\d+)", out).group(1))
    print("LOGGER_ALIVE", os.path.exists(f"/proc/{pid}"))
    sys.exit(rec.returncode)
""")


@pytest.mark.timeout(90)
def test_hil_log_records_telemetry_in_a_namespace_and_plots_it(tmp_path):
    problem = _namespace_problem()
    if problem:
        pytest.skip(problem)
    log = tmp_path / "run.lcmlog"
    url = channels.udpm_url(7711)
    assert "ttl=0" in url
    res = run_in_namespace(CHILD.replace("sys.argv[1], sys.argv[2], int(sys.argv[3])",
                                         f"{str(log)!r}, {url!r}, {N_SAMPLES}"))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "LOGGER_ALIVE False" in res.stdout, res.stdout
    assert "logger exit code 0" in res.stdout
    # udpm over loopback drops datagrams when the logger is descheduled on a loaded
    # machine (DESIGN §3: tests must not depend on it being lossless): most samples,
    # and every one in order
    counts = monitoring.log_summary(log)
    n = counts.get(channels.TELEMETRY, 0)
    assert n >= 0.5 * N_SAMPLES, res.stdout
    s = series_from_log(log)
    assert len(s) == n
    assert np.all(np.diff(s.t) > 0) and s.t[-1] <= 0.01 * (N_SAMPLES - 1) + 1e-9
    assert np.all(np.isclose(np.round(s.t / 0.01), s.t / 0.01))
    late = s.t >= 0.01 * (N_SAMPLES // 2) - 1e-9       # the samples after the "push"
    assert late.any() and np.allclose(s.dp_czmp[late, 1], -0.05)
    assert np.allclose(s.dp_czmp[~late, 1], 0.0)
    if counts.get(channels.SIM_COMMAND, 0):
        assert len(s.push_times) == 1 and 0.25 <= s.push_times[0] <= 0.35
    png = plot_fig8(s, tmp_path / "run.png", title="hil log round trip")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.timeout(60)
def test_lcm_logger_class_stops_its_process_group(tmp_path):
    problem = _namespace_problem()
    if problem:
        pytest.skip(problem)
    code = textwrap.dedent(f"""
        import os, lcm
        from hil.monitoring import LcmLogger, log_summary
        url = "udpm://239.255.76.67:7712?ttl=0"
        with LcmLogger({str(tmp_path / 'a.lcmlog')!r}, url) as lg:
            lc = lcm.LCM(url)
            lg.sync(lc, 15)
            for i in range(5):
                lc.publish("X", bytes([i]))
            lg.sync(lc, 5)
            pid = lg.proc.pid
        print("RC", lg.proc.returncode, "ALIVE", os.path.exists(f"/proc/{{pid}}"))
        print("COUNT", log_summary(lg.path)["X"])
        lg.stop()   # idempotent
    """)
    res = run_in_namespace(code)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "RC 0 ALIVE False" in res.stdout and "COUNT 5" in res.stdout, res.stdout


def test_sync_times_out_when_nothing_records(tmp_path):
    import lcm
    with pytest.raises(TimeoutError, match="did not record a sync token"):
        monitoring.sync_log(lcm.LCM("memq://"), tmp_path / "none.lcmlog", timeout_s=0.05)


def test_log_main_fails_clearly_when_the_file_exists(tmp_path, capsys):
    f = tmp_path / "x.lcmlog"
    f.write_bytes(b"")
    assert monitoring.log_main(["-o", str(f), "--no-force",
                               "--lcm-url", channels.udpm_url(7713)]) == 1
    assert "exists" in capsys.readouterr().err


def test_log_main_refuses_memq(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        monitoring.log_main(["-o", str(tmp_path / "m.lcmlog"), "--lcm-url", "memq://"])
    assert e.value.code == 2
    assert "--lcm-url: 'memq://' is in-process only" in capsys.readouterr().err


@pytest.mark.parametrize("main", [monitoring.log_main, monitoring.spy_main])
def test_the_old_url_option_is_refused_naming_the_new_one(main, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--url", "udpm://239.255.76.67:7799?ttl=0"])
    assert e.value.code == 2
    assert "--url was renamed --lcm-url" in capsys.readouterr().err


def test_log_main_refuses_memq_from_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("LCM_DEFAULT_URL", "memq://")
    with pytest.raises(SystemExit) as e:
        monitoring.log_main(["-o", str(tmp_path / "m.lcmlog")])
    assert e.value.code == 2
    assert "--lcm-url not given, and $LCM_DEFAULT_URL: 'memq://' is in-process only" in \
        capsys.readouterr().err


needs_jdk = pytest.mark.skipif(shutil.which("javac") is None or shutil.which("jar") is None,
                               reason="a JDK (javac, jar) is needed for the lcm-spy types jar")


@needs_jdk
def test_spy_command_puts_the_types_jar_on_classpath(tmp_path, capsys):
    assert monitoring.spy_main(["--print-command", "--cache-dir", str(tmp_path),
                                "--lcm-url", "udpm://239.255.76.67:7799?ttl=0"]) == 0
    out = capsys.readouterr().out.splitlines()
    cp = out[0].removeprefix("CLASSPATH=").split(os.pathsep)[0]
    assert cp.endswith(".jar") and Path(cp).is_file() and Path(cp).parent == tmp_path
    assert out[1].split()[0].endswith("lcm-spy")
    assert out[1].split()[1] == "--lcm-url=udpm://239.255.76.67:7799?ttl=0"


@needs_jdk
def test_spy_without_a_display_explains(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert monitoring.spy_main(["--cache-dir", str(tmp_path)]) == 1
    assert "no display" in capsys.readouterr().err
