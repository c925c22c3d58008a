"""deploy/: install.sh, can-up.sh, network-lcm.sh, hil-log-rotate.sh and the systemd units.

The scripts run for real as far as this machine allows: every --dry-run list in full,
network-lcm.sh's route and config edit and can-up.sh's vcan path inside a private
network namespace (``unshare -rn``), the log rotation against a stand-in ``hil``.
"""
from __future__ import annotations

import configparser
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from robot.config import read_toml

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
UNITS = ("hubo-hil-can.service", "hubo-hil.service", "hubo-hil-logger.service")
SCRIPTS = ("install.sh", "can-up.sh", "network-lcm.sh", "hil-log-rotate.sh")
ENV = {**os.environ, "HUBO_HIL_PYTHON": sys.executable}


def sh(*argv: str, env: dict | None = None, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([str(a) for a in argv], capture_output=True, text=True,
                          env=env or ENV, timeout=timeout)


def commands(out: str) -> list[str]:
    return [line[2:] for line in out.splitlines() if line.startswith("+ ")]


# ---------------------------------------------------------------- install.sh
def test_install_dry_run_prints_everything_and_changes_nothing(tmp_path):
    prefix = tmp_path / "opt" / "hubo-hil"
    before = sorted(tmp_path.rglob("*"))
    r = sh(DEPLOY / "install.sh", "--dry-run", "--prefix", prefix)
    assert r.returncode == 0, r.stderr
    cmds = commands(r.stdout)
    text = "\n".join(cmds)
    assert cmds[0] == "apt-get update"
    assert any("apt-get install" in c and all(p in c.split() for p in
               ("can-utils", "iproute2", "python3-venv")) for c in cmds)
    assert "useradd --system" in text and " hubo" in text
    assert f"python3 -m venv {prefix}/.venv" in cmds
    assert f"{prefix}/.venv/bin/pip install -e {prefix}" in cmds
    assert f"install -m 0644 {DEPLOY}/limits.conf /etc/security/limits.d/hubo-hil.conf" in cmds
    for unit in UNITS:
        assert any(c.startswith(f"sed 's|@PREFIX@|{prefix}|g' '{DEPLOY}/{unit}' > "
                                f"/etc/systemd/system/{unit}") for c in cmds)
    assert "systemctl daemon-reload" in cmds
    assert cmds[-1] == "systemctl enable " + " ".join(UNITS)
    assert sorted(tmp_path.rglob("*")) == before       # nothing created, not even PREFIX


@pytest.mark.parametrize("argv, named", [(["--bogus"], "--bogus"),
                                         (["--prefix", "relative/dir"], "--prefix"),
                                         (["--prefix", "/opt/a b"], "--prefix"),
                                         (["--prefix"], "--prefix")])
def test_install_bad_options_exit_2(argv, named):
    r = sh(DEPLOY / "install.sh", "--dry-run", *argv)
    assert r.returncode == 2 and named in r.stderr and r.stdout == ""


# ---------------------------------------------------------------- can-up.sh
def test_can_up_dry_run_robot():
    r = sh(DEPLOY / "can-up.sh", "--dry-run")          # default: config/buses_robot.toml
    assert r.returncode == 0, r.stderr
    cmds = commands(r.stdout)
    assert len(cmds) == 24
    for k in range(6):
        assert cmds[4 * k:4 * k + 4] == [
            f"ip link set dev can{k} down",
            f"ip link set dev can{k} type can bitrate 1000000 sample-point 0.875 fd off "
            "restart-ms 100",
            f"ip link set dev can{k} txqueuelen 1000",
            f"ip link set dev can{k} up"]


def test_can_up_dry_run_fd():
    r = sh(DEPLOY / "can-up.sh", "--config", ROOT / "config" / "buses_fd.toml", "--dry-run")
    assert r.returncode == 0, r.stderr
    types = [c for c in commands(r.stdout) if " type can " in c]
    assert len(types) == 6
    assert all("bitrate 1000000" in c and "dbitrate 5000000" in c and c.count("fd on") == 1
               for c in types)


def test_can_up_vcan_dry_run():
    r = sh(DEPLOY / "can-up.sh", "--vcan", "--dry-run")
    assert r.returncode == 0, r.stderr
    cmds = commands(r.stdout)
    assert cmds == [c for k in range(6) for c in (
        f"ip link show dev vcan{k} >/dev/null 2>&1 || ip link add dev vcan{k} type vcan",
        f"ip link set dev vcan{k} up")]


def test_can_up_config_without_socketcan_exit_2():
    r = sh(DEPLOY / "can-up.sh", "--config", ROOT / "config" / "buses.toml", "--dry-run")
    assert r.returncode == 2 and "no socketcan bus" in r.stderr and commands(r.stdout) == []


@pytest.mark.parametrize("argv, named", [(["--bogus"], "--bogus"), (["--config"], "--config"),
                                         (["--config", "/nonexistent.toml"], "--config")])
def test_can_up_bad_options_exit_2(argv, named):
    r = sh(DEPLOY / "can-up.sh", "--dry-run", *argv)
    assert r.returncode == 2 and named in r.stderr and "Traceback" not in r.stderr


def _in_netns(script: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``script`` (bash) as root of a fresh user + network namespace."""
    return subprocess.run(["unshare", "-rn", "bash", "-c", script], capture_output=True,
                          text=True, env=ENV, timeout=timeout)


def test_can_up_vcan_in_a_namespace(private_netns):
    """For real: vcan0..5 created and up, twice (idempotent) where the kernel has vcan;
    elsewhere the first failing command is named with the hint, exit 1."""
    has_vcan = _in_netns("ip link add dev vcan9 type vcan").returncode == 0
    up = f"{DEPLOY}/can-up.sh --vcan --config {ROOT}/config/buses.toml"
    r = _in_netns(f"{up} && {up} && ip -o link show type vcan")
    if has_vcan:
        assert r.returncode == 0, r.stderr
        listed = [line.split(":")[1].strip() for line in r.stdout.splitlines() if ": vcan" in line]
        assert listed == [f"vcan{k}" for k in range(6)]
        assert all("state UNKNOWN" in line or "UP" in line
                   for line in r.stdout.splitlines() if ": vcan" in line)
    else:
        assert r.returncode == 1
        assert "failed: ip link show dev vcan0 >/dev/null 2>&1 || ip link add dev vcan0" in r.stderr
        assert "modprobe vcan" in r.stderr


# ---------------------------------------------------------------- network-lcm.sh
def test_network_lcm_prints_by_default_and_changes_nothing(tmp_path):
    cfg = tmp_path / "robot.toml"
    shutil.copy(ROOT / "config" / "controller_process_robot.toml", cfg)
    before = cfg.read_bytes()
    r = sh(DEPLOY / "network-lcm.sh", "eth0", "--dry-run", "--config", cfg)
    assert r.returncode == 0, r.stderr
    assert commands(r.stdout) == ["ip route replace 239.255.76.0/24 dev eth0"]
    assert '+url = "udpm://239.255.76.68:7668?ttl=1"' in r.stdout and "--apply" in r.stdout
    assert cfg.read_bytes() == before


def test_network_lcm_route_and_apply_in_a_namespace(private_netns, tmp_path):
    cfg = tmp_path / "robot.toml"
    shutil.copy(ROOT / "config" / "controller_process_robot.toml", cfg)
    lines = cfg.read_text().splitlines()
    r = _in_netns(f"ip link set lo up && {DEPLOY}/network-lcm.sh lo --apply --config {cfg} && "
                  f"{DEPLOY}/network-lcm.sh lo --apply --config {cfg} && ip route show")
    assert r.returncode == 0, r.stderr
    assert "239.255.76.0/24 dev lo" in r.stdout
    assert "lcm.url is already 'udpm://239.255.76.68:7668?ttl=1'" in r.stdout
    doc = read_toml(cfg)
    assert doc["lcm"]["url"] == "udpm://239.255.76.68:7668?ttl=1" and doc["lcm"]["max_ttl"] == 1
    changed = [(a, b) for a, b in zip(lines, cfg.read_text().splitlines()) if a != b]
    assert len(changed) == 1 and changed[0][0].startswith('url = ""')   # comments kept


@pytest.mark.parametrize("argv, named", [([], "IFACE"), (["bad iface", "--dry-run"], "IFACE"),
                                         (["eth0", "--dry-run", "--url", "udpm://1.2.3.4:5?ttl=3"],
                                          "--url"),
                                         (["eth0", "--dry-run", "--config", "/nonexistent"],
                                          "--config"),
                                         (["eth0", "--bogus"], "--bogus")])
def test_network_lcm_bad_arguments_exit_2(argv, named):
    r = sh(DEPLOY / "network-lcm.sh", *argv)
    assert r.returncode == 2 and named in r.stderr and commands(r.stdout) == []


# ---------------------------------------------------------------- hil-log-rotate.sh
FAKE_HIL = """#!/usr/bin/env python3
# stands in for `hil log -o FILE ...`: writes 1.5 MiB, then waits for SIGINT
import signal, sys, time
out = sys.argv[sys.argv.index("-o") + 1]
stop = []
signal.signal(signal.SIGINT, lambda *a: stop.append(1))
with open(out, "wb") as fh:
    fh.write(b"x" * (3 << 19))
    fh.flush()
    while not stop:
        time.sleep(0.05)
with open(out + ".args", "w") as fh:
    fh.write(" ".join(sys.argv[1:]))
"""


def _recording(logs: Path) -> bool:
    """A log written in full whose recorder has not exited yet."""
    return any(f.stat().st_size == 3 << 19 and not Path(f"{f}.args").exists()
               for f in logs.glob("hil-*.lcmlog"))


def test_log_rotation_by_size_keeps_max_files(tmp_path):
    fake = tmp_path / "hil"
    fake.write_text(FAKE_HIL)
    fake.chmod(0o755)
    logs = tmp_path / "logs"
    logs.mkdir()
    env = {**ENV, "HUBO_HIL_HIL": str(fake)}
    p = subprocess.Popen([str(DEPLOY / "hil-log-rotate.sh"), "--dir", str(logs), "--max-mb", "1",
                          "--max-files", "2", "--poll", "1", "--config",
                          str(ROOT / "config" / "controller_process.toml")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 60
        # three files rotated and the fourth recorder running (its file written, so its
        # SIGINT handler is in place): the stop then closes a full fourth file
        while not (len(list(logs.glob("*.args"))) >= 3 and _recording(logs)) \
                and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    # four recorders (a fifth if the wrapper rotated just before the stop: it may have
    # died of the SIGINT before writing anything)
    assert out.count("recording ") >= 4
    kept = sorted(logs.glob("hil-*.lcmlog"))
    assert len(kept) == 2 and kept[0].stat().st_size == 3 << 19
    assert "removed " in out
    args = (logs / (kept[0].name + ".args")).read_text()
    assert args.startswith(f"log -o {kept[0]}")


@pytest.mark.parametrize("argv, named", [(["--max-mb", "0"], "--max-mb"),
                                         (["--max-files", "x"], "--max-files"),
                                         (["--poll"], "--poll"), (["--bogus"], "--bogus"),
                                         (["--dir", "/nonexistent"], "--dir")])
def test_log_rotation_bad_options_exit_2(tmp_path, argv, named):
    r = sh(DEPLOY / "hil-log-rotate.sh", "--dir", tmp_path, *argv)
    assert r.returncode == 2 and named in r.stderr


# ---------------------------------------------------------------- units, scripts
def _unit(name: str) -> configparser.ConfigParser:
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read_string((DEPLOY / name).read_text())
    return cp


def test_units_parse_with_required_keys():
    can, ctl, log = (_unit(u) for u in UNITS)
    for u in (can, ctl, log):
        assert {"Unit", "Service", "Install"} <= set(u.sections())
        assert u["Install"]["WantedBy"] == "multi-user.target"
        assert "@PREFIX@" in u["Service"]["ExecStart"]
    assert can["Service"]["Type"] == "oneshot" and can["Service"]["RemainAfterExit"] == "yes"
    assert "deploy/can-up.sh --config @PREFIX@/config/buses_robot.toml" in can["Service"]["ExecStart"]
    s = ctl["Service"]
    assert s["ExecStart"] == ("@PREFIX@/.venv/bin/hil controller --config "
                              "@PREFIX@/config/controller_process_robot.toml")
    assert s["ExecStartPre"].startswith("@PREFIX@/.venv/bin/hil doctor --quick --config ")
    assert s["User"] == "hubo" and s["Restart"] == "no"
    assert s["LimitRTPRIO"] == "99" and s["LimitMEMLOCK"] == "infinity"
    cpu = read_toml(ROOT / "config" / "controller_process_robot.toml")["realtime"]["cpu"]
    assert s["CPUAffinity"] == str(cpu)
    assert s["StandardOutput"] == "journal"
    assert "hubo-hil-can.service" in ctl["Unit"]["Requires"]
    assert "hubo-hil-can.service" in ctl["Unit"]["After"]
    assert "hil-log-rotate.sh" in log["Service"]["ExecStart"] and log["Service"]["User"] == "hubo"


def test_units_verify_with_systemd_analyze(tmp_path):
    for u in UNITS:     # the prefix as install.sh substitutes it: this checkout
        (tmp_path / u).write_text((DEPLOY / u).read_text().replace("@PREFIX@", str(ROOT)))
    assert "@PREFIX@" not in "".join((tmp_path / u).read_text() for u in UNITS)
    if shutil.which("systemd-analyze"):
        r = sh("systemd-analyze", "verify", *(tmp_path / u for u in UNITS))
        assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


def test_limits_conf():
    rows = [line.split() for line in (DEPLOY / "limits.conf").read_text().splitlines()
            if line.strip() and not line.startswith("#")]
    assert ["hubo", "-", "rtprio", "99"] in rows and ["hubo", "-", "memlock", "unlimited"] in rows


@pytest.mark.parametrize("script", SCRIPTS)
def test_scripts_are_strict_bash(script):
    path = DEPLOY / script
    assert os.access(path, os.X_OK)
    text = path.read_text()
    assert text.startswith("#!/usr/bin/env bash\n") and "set -euo pipefail" in text
    assert sh("bash", "-n", path).returncode == 0
    if shutil.which("shellcheck"):
        r = sh("shellcheck", "-x", path)
        assert r.returncode == 0, r.stdout
