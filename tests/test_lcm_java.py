"""The Java types jar for lcm-spy: built with the wheel's lcm-gen and lcm.jar,
found by lcm-spy's own type database, and wire-compatible with Python."""
from __future__ import annotations

import os
import shutil
import subprocess
import textwrap

import pytest

from lcmtypes import java_jar, tools
from lcmtypes import hubo_lcm

pytestmark = pytest.mark.skipif(
    shutil.which("javac") is None or shutil.which("jar") is None or shutil.which("java") is None,
    reason="a JDK (javac, jar, java) is needed to build the lcm-spy types jar")

TYPES = ["command_ack_t", "controller_status_t", "controller_telemetry_t",
         "operator_command_t", "sim_command_t", "sim_ground_truth_t"]

CHECK_JAVA = textwrap.dedent("""
    import lcm.spy.LCMTypeDatabase;
    public class Check {
        public static void main(String[] args) throws Exception {
            LCMTypeDatabase db = new LCMTypeDatabase();
            for (int i = 0; i < args.length; i += 2) {
                long fp = Long.parseUnsignedLong(args[i + 1], 16);
                Class c = db.getClassByFingerprint(fp);
                System.out.println("TYPE " + args[i] + " " + (c == null ? "MISSING" : c.getName()));
            }
            hubo_lcm.controller_telemetry_t m = new hubo_lcm.controller_telemetry_t();
            m.utime = 123456789L; m.seq = 7; m.t = 1.25; m.support = 2;
            m.cp[1] = -0.05; m.dp_czmp[0] = 0.01; m.delta_t = -0.03; m.q[11] = 0.5;
            m.overruns = 3;
            java.io.ByteArrayOutputStream bos = new java.io.ByteArrayOutputStream();
            m.encode(new java.io.DataOutputStream(bos));
            byte[] b = bos.toByteArray();
            StringBuilder sb = new StringBuilder();
            for (byte x : b) sb.append(String.format("%02x", x));
            System.out.println("TEL " + sb);
        }
    }
""")


@pytest.fixture(scope="module")
def jar(tmp_path_factory):
    return java_jar.build_jar(tmp_path_factory.mktemp("jarcache"))


def test_jar_contains_every_type(jar):
    res = subprocess.run(["jar", "tf", str(jar)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    names = set(res.stdout.split())
    for t in TYPES:
        assert f"hubo_lcm/{t}.class" in names


def test_jar_is_cached_by_content(jar):
    mtime = jar.stat().st_mtime_ns
    again = java_jar.build_jar(jar.parent)
    assert again == jar and again.stat().st_mtime_ns == mtime
    assert jar.name.startswith("hubo_lcm_types-") and java_jar.jar_key() in jar.name


def test_lcm_spy_type_database_finds_the_types_and_java_matches_python(jar, tmp_path):
    src = tmp_path / "Check.java"
    src.write_text(CHECK_JAVA)
    args = []
    for t in TYPES:
        args += [t, getattr(hubo_lcm, t)._get_packed_fingerprint().hex()]
    env = dict(os.environ, CLASSPATH=str(jar))   # as hil spy sets it
    cp = os.pathsep.join([tools.find_jar("lcm.jar"), str(jar)])
    res = subprocess.run(["java", "-Djava.awt.headless=true", "-cp", cp, str(src), *args],
                         capture_output=True, text=True, timeout=60, env=env, cwd=tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    for t in TYPES:
        assert f"TYPE {t} hubo_lcm.{t}" in lines, res.stdout
    hexdata = next(l for l in lines if l.startswith("TEL ")).split()[1]
    m = hubo_lcm.controller_telemetry_t.decode(bytes.fromhex(hexdata))
    assert (m.utime, m.seq, m.t, m.support, m.overruns) == (123456789, 7, 1.25, 2, 3)
    assert m.cp[1] == -0.05 and m.dp_czmp[0] == 0.01 and m.delta_t == -0.03 and m.q[11] == 0.5


def test_cli_prints_the_jar_path(tmp_path, capsys):
    assert java_jar.main(["--cache-dir", str(tmp_path)]) == 0
    path = capsys.readouterr().out.strip()
    assert path.endswith(".jar") and os.path.isfile(path)
