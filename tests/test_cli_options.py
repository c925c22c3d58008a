"""Every option of every ``hil`` subcommand (and of the bench scripts) refuses bad
values: NaN, infinite, negative, huge, the wrong type, empty, a path that does not
exist or is of the wrong kind. Each row expects exit status 2, the message
``error: --option ...`` naming the option (and, for numbers, the allowed range),
and never a traceback.

In-process (``hil.cli.main(argv)`` with capsys), so the sweep takes seconds. What a
tool does once its arguments are accepted (open the CAN buses or LCM, start the
logger, re-execute in a namespace, simulate) is replaced by a guard that raises
``Accepted``: a bad value that gets through fails its row and never starts anything.

``test_every_option_has_rows`` reads each tool's own parser, so an option added
later without rows here fails too.
"""
from __future__ import annotations

import argparse
import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hil import cli

ROOT = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------- bad values
NUM = ("nan", "inf", "-3", "1e99", "abc", "")
INT = ("nan", "-3", "99999999999999999999", "abc", "", "2.5")
CHOICE = ("abc", "")
FILE_IN = ("", "/nonexistent/x.toml", "/")            # "/" is a directory
FILE_OUT = ("", "/nonexistent/dir/out.lcmlog", "/")
IMAGE_OUT = ("", "/nonexistent/dir/out.png", "/", "out.txt")
LOG_OUT = ("", "/nonexistent/dir/out.lcmlog", "/", "out.txt")
DIR = ("", "/etc/passwd", "/nonexistent/a/b")
URL = ("", "bogus://x", "udpm://239.255.76.67:7667?ttl=16", "udpm://239.255.76.67:7667?ttl=abc")
TEXT = ("", "x" * 1000, "a\x00b")
REGEX = ("", "(")
KEY = FILE_IN + ("{SHORTKEY}",)                       # a key file of 4 bytes
NUMERIC = {NUM, INT}

COMMON = [("--seed", INT), ("--payload-kg", NUM), ("--noise-scale", NUM), ("--plot", IMAGE_OUT),
          ("--config", FILE_IN), ("--log", LOG_OUT), ("--latency-ticks", INT + ("21",))]
WALK_REQ = ["--steps", "3"]
PUSH_REQ = ["--direction", "left", "--impulse", "10"]
TERRAIN_REQ = ["--block-height", "0.02", "--steps", "3"]

# tool path -> (argv before the option, argv after it, the tool's required arguments)
TOOLS: dict[tuple[str, ...], tuple[list[str], list[str], list[str]]] = {
    ("scenario", "stand"): (["scenario", "stand"], [], []),
    ("scenario", "walk"): (["scenario", "walk"], [], WALK_REQ),
    ("scenario", "push"): (["scenario", "push"], [], PUSH_REQ),
    ("scenario", "terrain"): (["scenario", "terrain"], [], TERRAIN_REQ),
    ("scenario", "step-down"): (["scenario", "step-down"], [], ["--height", "0.05"]),
    ("scenario", "hole"): (["scenario", "hole"], [], []),
    ("identify", "com-model"): (["identify", "com-model"], [], []),
    ("run",): (["run"], [], []),
    ("sim",): (["sim"], [], []),
    ("check-signs",): (["check-signs"], [], []),
    ("bench", "push"): (["bench", "push"], [], []),
    ("bench", "ablation"): (["bench", "ablation"], [], []),
    ("bench", "report"): (["bench", "report"], [], []),
    ("bench", "terrain"): (["bench", "terrain"], [], []),
    ("bench_tick",): ([], [], []),
    ("controller",): (["controller"], [], []),
    ("cmd",): (["cmd"], ["stand"], []),
    ("cmd", "take"): (["cmd", "take"], [], []),
    ("cmd", "walk"): (["cmd", "walk"], [], []),
    ("cmd", "push"): (["cmd", "push"], [], ["--impulse", "10", "--direction", "left"]),
    ("console",): (["console"], [], []),
    ("log",): (["log"], [], []),
    ("spy",): (["spy"], [], []),
    ("plot",): (["plot", "{LOG}"], [], []),
    ("export",): (["export", "{LOG}"], [], ["--csv", "{DIR}"]),
    ("bus-load",): (["bus-load"], [], []),
    ("bench_core",): ([], [], []),
    ("bench_can",): ([], [], []),
    ("bench_hil",): ([], [], []),
    ("bench_push",): (["max"], [], []),
}

ROWS: list[tuple[tuple[str, ...], str, tuple[str, ...]]] = [
    *[(("scenario", "stand"), o, v) for o, v in [
        ("--duration", NUM), ("--impulse", NUM), ("--direction", CHOICE),
        ("--push-duration", NUM + ("0",)), *COMMON]],
    *[(("scenario", "walk"), o, v) for o, v in [
        ("--steps", INT + ("0",)), ("--step-length", NUM), ("--step-width", NUM),
        ("--step-time", NUM), ("--transport", CHOICE), *COMMON]],
    *[(("scenario", "push"), o, v) for o, v in [
        ("--direction", CHOICE), ("--impulse", NUM + ("0",)), ("--push-duration", NUM),
        ("--phase", NUM), ("--steps", INT), ("--ablation", CHOICE), ("--transport", CHOICE),
        *COMMON]],
    *[(("scenario", "terrain"), o, v) for o, v in [
        ("--block-height", NUM + ("0",)), ("--steps", INT), ("--step-length", NUM),
        ("--ablation", CHOICE), *COMMON]],
    *[(("scenario", "step-down"), o, v) for o, v in [
        ("--height", NUM + ("0", "0.5")), ("--steps", INT), ("--step-length", NUM),
        ("--ablation", CHOICE), *COMMON]],
    *[(("scenario", "hole"), o, v) for o, v in [
        ("--steps", INT), ("--step-length", NUM), ("--ablation", CHOICE), *COMMON]],
    *[(("identify", "com-model"), o, v) for o, v in [
        ("--amplitude", NUM), ("--freqs", NUM + ("0.3,,1", "0.3,x"))]],
    *[(("run",), o, v) for o, v in [
        ("--clock", CHOICE), ("--commands", CHOICE), ("--steps", INT + ("0",)),
        ("--step-length", NUM), ("--stand-s", NUM), ("--impulse", NUM),
        ("--direction", CHOICE), ("--push-duration", NUM + ("0",)), ("--push-when", CHOICE),
        ("--push-after-steps", INT), ("--push-swing-delay", NUM),
        ("--plot", IMAGE_OUT[1:]),                      # '' = no plot
        ("--log", FILE_OUT), ("--workdir", DIR), ("--lcm-url", URL + ("memq://",)),
        ("--noise-scale", NUM), ("--seed", INT), ("--buses", FILE_IN),
        ("--telemetry-rate", NUM), ("--sim-cpu", INT), ("--sim-fifo", INT), ("--timeout", NUM)]],
    *[(("sim",), o, v) for o, v in [
        ("--config", FILE_IN), ("--buses", FILE_IN), ("--plant", CHOICE + ("os:system",)),
        ("--max-steps", INT),
        ("--idle-timeout", NUM), ("--noise-scale", NUM), ("--seed", INT),
        ("--gantry-script", CHOICE), ("--gantry-miswire", TEXT + ("bogus", ",,"))]],
    *[(("controller",), o, v) for o, v in [
        ("--config", FILE_IN), ("--clock", CHOICE), ("--buses", FILE_IN),
        ("--port-base", INT + ("70000",)), ("--lcm-url", URL), ("--script", FILE_IN),
        ("--duration", NUM), ("--max-ticks", INT), ("--telemetry-rate", NUM)]],
    *[(("cmd",), o, v) for o, v in [
        ("--lcm-url", URL), ("--timeout", NUM), ("--retries", INT), ("--lease", INT),
        ("--key", KEY), ("--operator", TEXT)]],
    (("cmd", "take"), "--hold-s", NUM),
    *[(("cmd", "walk"), o, v) for o, v in [
        ("--steps", INT), ("--step-length", NUM), ("--step-width", NUM), ("--step-time", NUM)]],
    *[(("cmd", "push"), o, v) for o, v in [
        ("--impulse", NUM), ("--direction", CHOICE), ("--push-duration", NUM)]],
    *[(("console",), o, v) for o, v in [
        ("--lcm-url", URL), ("--interval", NUM), ("--duration", NUM), ("--key", KEY)]],
    *[(("log",), o, v) for o, v in [
        ("--output", FILE_OUT), ("--lcm-url", URL + ("memq://",)), ("--channel", REGEX),
        ("--duration", NUM), ("--plot", IMAGE_OUT), ("--sync-timeout", NUM)]],
    *[(("spy",), o, v) for o, v in [("--lcm-url", URL), ("--cache-dir", DIR)]],
    *[(("plot",), o, v) for o, v in [
        ("--output", IMAGE_OUT), ("--title", TEXT), ("--channel", TEXT), ("--t0", NUM),
        ("--t1", NUM)]],
    (("export",), "--csv", DIR),
    *[(("bus-load",), o, v) for o, v in [
        ("--config", FILE_IN), ("--rate", NUM), ("--max-load", NUM)]],
    *[(("check-signs",), o, v) for o, v in [
        ("--config", FILE_IN), ("--port-base", INT + ("70000",)), ("--only", CHOICE + ("joints,x",)),
        ("--joints", CHOICE + ("l_knee,x",)), ("--timeout-s", NUM)]],
    *[(("bench", "push"), o, v) for o, v in [
        ("--payload-kg", NUM), ("--noise-scale", NUM), ("--seeds", INT), ("--rate-hz", NUM),
        ("--transport", CHOICE), ("--latency-ticks", INT + ("21",)), ("--resolution-ns", NUM),
        ("--start-ns", NUM), ("--steps", INT), ("--directions", CHOICE + ("forward,x",)), ("--forms", CHOICE),
        ("--single-phases", NUM + ("0.5,x", "1.5")), ("--double-phases", NUM + ("-0.5",)),
        ("--jobs", INT), ("--cluster", URL + ("tcp://",)), ("--output", FILE_OUT + ("out.txt",)),
        ("--csv", FILE_OUT), ("--png", IMAGE_OUT)]],
    *[(("bench", "ablation"), o, v) for o, v in [
        ("--variants", CHOICE + ("cpt-only,x",)), ("--payload-kg", NUM), ("--noise-scale", NUM),
        ("--seeds", INT), ("--rate-hz", NUM), ("--transport", CHOICE), ("--latency-ticks", INT),
        ("--resolution-ns", NUM),
        ("--start-ns", NUM), ("--steps", INT), ("--directions", CHOICE), ("--forms", CHOICE),
        ("--single-phases", NUM), ("--double-phases", NUM), ("--jobs", INT),
        ("--cluster", URL), ("--output", FILE_OUT + ("out.txt",)), ("--csv", FILE_OUT),
        ("--png", IMAGE_OUT)]],
    *[(("bench", "terrain"), o, v) for o, v in [
        ("--seeds", INT), ("--block-heights", NUM + ("0.02,x", "0.2")), ("--step-downs", NUM + ("0.5",)),
        ("--variants", CHOICE + ("adjustors,x",)), ("--noise-scale", NUM), ("--payload-kg", NUM),
        ("--transport", CHOICE), ("--latency-ticks", INT), ("--jobs", INT), ("--cluster", URL), ("--output", FILE_OUT + ("out.txt",)),
        ("--csv", FILE_OUT), ("--png", IMAGE_OUT)]],
    *[(("bench", "report"), o, v) for o, v in [
        ("--results-md", FILE_OUT), ("--figures", DIR)]],
    *[(("bench_tick",), o, v) for o, v in [
        ("--seconds", NUM), ("--rate-hz", NUM), ("--cprofile", FILE_OUT), ("--buses", FILE_IN), ("--rounds", INT)]],
    *[(("bench_core",), o, v) for o, v in [("--ticks", INT), ("--cprofile", FILE_OUT), ("--slow", INT)]],
    *[(("bench_can",), o, v) for o, v in [("--ticks", INT), ("--plant", CHOICE)]],
    *[(("bench_hil",), o, v) for o, v in [
        ("--duration", NUM), ("--rates", NUM + ("250,x",)), ("--sweep-duration", NUM),
        ("--floor-duration", NUM + ("0.5",)), ("--workdir", DIR), ("--spy-log", FILE_IN),
        ("--cache-dir", DIR), ("--buses", FILE_IN)]],
    *[(("bench_push",), o, v) for o, v in [
        ("--impulse-lateral", NUM), ("--impulse-forward", NUM), ("--impulse-inward", NUM),
        ("--step", NUM + ("0",)), ("--height", NUM), ("--seeds", INT), ("--jobs", INT)]],
]
# positional arguments: the value replaces the whole argument
POSITIONAL = [(("plot",), "logfile", ["plot"], FILE_IN),
              (("export",), "logfile", ["export", "--csv", "{DIR}"], FILE_IN),
              (("bench_push",), "what", [], CHOICE),
              (("bench", "report"), "paths", ["bench", "report"], ("/nonexistent/x.json", ""))]
# checks across options (each value alone is in range)
CROSS = [(("run",), ["run", "--steps", "5", "--push-after-steps", "7"], "--push-after-steps"),
         (("plot",), ["plot", "{LOG}", "--t0", "5", "--t1", "1"], "--t1"),
         (("netns",), ["netns", "--bogus"], "--bogus")]

PENDING_TOOLS: dict[str, str] = {}
PASSING_ALREADY: set = set()


class Accepted(Exception):
    """The tool accepted the arguments and went on to run."""


def _accepted(*a, **k):
    raise Accepted()


GUARDS = {
    "scenario": ["hil.scenarios.Run.__init__", "subprocess.run"],
    "identify": ["hil.identify.LegKinematics"],
    "run": ["hil.netns.exec_inside", "hil.hil_run.run"],
    "sim": ["sim_target.hil_sim.run"],
    "controller": ["drivers.robot_bus.RobotBus"],
    "cmd": ["hil.operator_client.open_lcm", "lcm.LCM"],
    "console": ["hil.operator_client.open_lcm", "lcm.LCM"],
    "log": ["hil.monitoring.LcmLogger.start", "lcm.LCM"],
    "spy": ["hil.monitoring.spy_command"],
    "plot": ["hil.plot.series_from_log"],
    "export": ["hil.export.read_log"],
    "bus-load": [],
    "netns": ["hil.netns.exec_inside"],
    "check-signs": ["hil.check_signs._on_bus"],
    "bench": ["hil.bench.push_sweep.run_push_sweep", "hil.bench.ablation_sweep.run_ablation_sweep",
              "hil.bench.terrain.run_terrain_sweep",
              "hil.bench.report.generate"],
    "bench_tick": ["bench_tick.build"],
    "bench_core": ["bench_core.load_controller_params"],
    "bench_can": ["bench_can.bench_virtual", "bench_can.udp_inner"],
    "bench_hil": ["hil.netns.exec_inside", "bench_hil.spy_decode", "bench_hil.floor_probe"],
    "bench_push": ["bench_push.ProcessPoolExecutor"],
}


def _bench(name: str):
    mod = sys.modules.get(name)
    if mod is None:
        spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_options")
    short = d / "short.key"
    short.write_bytes(b"abcd")
    log = d / "not_a_log.lcmlog"
    log.write_bytes(b"not an LCM log")
    return {"{SHORTKEY}": str(short), "{LOG}": str(log), "{DIR}": str(d)}


@pytest.fixture
def guarded(monkeypatch, files):
    monkeypatch.delenv("HIL_NETNS", raising=False)
    monkeypatch.delenv("LCM_DEFAULT_URL", raising=False)

    def install(tool: str) -> None:
        if tool.startswith("bench_"):
            _bench(tool)
        for target in GUARDS[tool]:
            monkeypatch.setattr(target, _accepted)
    return install


def invoke(tool: str, argv: list[str], files: dict, capsys) -> tuple[int, str]:
    argv = [files.get(x, x) for x in argv]
    try:
        if tool.startswith("bench_"):
            rc = _bench(tool).main(argv)
        else:
            rc = cli.main(argv)
    except SystemExit as e:
        rc = e.code
    except Accepted:
        out = capsys.readouterr()
        pytest.fail(f"{argv}: accepted, the tool went on to run\n{out.out}\n{out.err}")
    return rc, capsys.readouterr().err


def _check(rc, err: str, option: str, numeric: bool, argv) -> None:
    assert "Traceback" not in err, err
    assert rc == 2, f"{argv}: exit status {rc}, expected 2\n{err}"
    assert re.search(rf"error: (\S+/)?{re.escape(option)}\b", err), \
        f"{argv}: the message does not start 'error: {option}'\n{err}"
    if numeric:
        assert re.search(r"[\[(][^\]\n]*,[^\]\n]*\]", err), \
            f"{argv}: the message does not state the allowed range\n{err}"


def _params():
    out = []
    for path, option, values in ROWS:
        for v in values:
            pending = None if (path, option, v) in PASSING_ALREADY else PENDING_TOOLS.get(path[0])
            marks = [pytest.mark.xfail(strict=True, reason=pending)] if pending else []
            out.append(pytest.param(path, option, v, values in NUMERIC, marks=marks,
                                    id=f"{' '.join(path)} {option}={v[:20]!r}"))
    return out


@pytest.mark.parametrize("path, option, value, numeric", _params())
def test_bad_option_value_exits_2_naming_the_option(path, option, value, numeric, guarded, files,
                                                     capsys):
    guarded(path[0])
    before, after, required = TOOLS[path]
    req = list(required)
    if option in req:                       # the option under test is a required one
        i = req.index(option)
        del req[i:i + 2]
    argv = [*before, *req, option, value, *after]
    rc, err = invoke(path[0], argv, files, capsys)
    _check(rc, err, option, numeric, argv)


@pytest.mark.parametrize("path, name, before, values", POSITIONAL,
                         ids=[f"{' '.join(p)} {n}" for p, n, _, _ in POSITIONAL])
def test_bad_positional_argument_exits_2_naming_it(path, name, before, values, guarded, files,
                                                    capsys):
    guarded(path[0])
    for v in values:
        rc, err = invoke(path[0], [*before, v], files, capsys)
        _check(rc, err, name, False, [*before, v])


@pytest.mark.parametrize("path, argv, option", CROSS, ids=[" ".join(a) for _, a, _ in CROSS])
def test_checks_across_options_exit_2_naming_the_option(path, argv, option, guarded, files,
                                                         capsys):
    guarded(path[0])
    rc, err = invoke(path[0], argv, files, capsys)
    _check(rc, err, option, False, argv)


# ---------------------------------------------------------------- coverage
class _Captured(Exception):
    def __init__(self, parser):
        self.parser = parser


def _options(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    for act in parser._actions:
        if isinstance(act, argparse._SubParsersAction):
            for name, sub in act.choices.items():
                yield from _options(sub, path + (name,))
        elif (isinstance(act, argparse._HelpAction) or act.nargs == 0
              or act.help == argparse.SUPPRESS or act.nargs == argparse.REMAINDER):
            continue
        else:
            yield path, (max(act.option_strings, key=len) if act.option_strings else act.dest)


def _parser_of(tool: str, argv: list[str], monkeypatch) -> argparse.ArgumentParser:
    def capture(self, *a, **k):
        raise _Captured(self)
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", capture)
    try:
        if tool.startswith("bench_"):
            _bench(tool).main(argv)
        else:
            cli.main(argv)
    except _Captured as c:
        return c.parser
    raise AssertionError(f"{tool}: no parser")


def test_every_option_has_rows(monkeypatch):
    """Every option that takes a value, of every subcommand, is swept above."""
    found = set()
    for path, argv in [(("hil",), ["scenario", "stand"]), (("run",), ["run"]), (("sim",), ["sim"]),
                       (("controller",), ["controller"]), (("cmd",), ["cmd"]),
                       (("console",), ["console"]), (("log",), ["log"]), (("spy",), ["spy"]),
                       (("plot",), ["plot"]), (("export",), ["export"]), (("bus-load",), ["bus-load"]),
                       (("check-signs",), ["check-signs"]), (("bench",), ["bench"]),
                       *[((b,), []) for b in ("bench_core", "bench_can", "bench_hil", "bench_push",
                                              "bench_tick")]]:
        parser = _parser_of(path[0], argv, monkeypatch)
        found |= set(_options(parser, () if path == ("hil",) else path))
    covered = {(p, o) for p, o, _ in ROWS} | {(p, n) for p, n, _, _ in POSITIONAL}
    missing = sorted(found - covered)
    assert not missing, f"options without rows in this sweep: {missing}"
    assert found >= covered - {(p, o) for p, o in covered if p[0] == "netns"}, \
        f"rows for options that do not exist: {sorted(covered - found)}"


def test_the_sweep_reaches_the_tools_through_the_hil_entry_point():
    """One row end to end, as a user types it: no in-process shortcut hides a traceback."""
    r = subprocess.run([sys.executable, "-m", "hil.cli", "run", "--push-duration", "0"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "hil run: error: --push-duration: must be a finite number in (0.0, 1.0] s, got '0'" \
        in r.stderr
