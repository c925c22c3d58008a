"""Shared test set-up.

- Markers, given here by module so that a test file states nothing twice: ``hil``
  (processes across a private network namespace, CAN over udp_multicast and LCM
  there) and ``slow`` (the full MuJoCo scenarios, the cross-process runs and the
  larger fuzz runs). ``make test`` runs everything; ``pytest -m "not slow"`` is the
  developer's short loop.
- Fixtures: ``private_netns`` (the reason a private network namespace cannot be made
  skips the test, once per session), ``write_toml`` (a config file from a dict, through
  tomli-w, in the test's temporary directory), ``shipped_params`` (the controller
  parameters of config/controller.toml, for ``dataclasses.replace`` variants),
  ``can_transport`` (``tests.can_transport``: each cross-process HIL test once over
  udp_multicast and once over SocketCAN vcan0..5, which skips naming the missing
  kernel module where the kernel has no vcan).
- Figures a test wants in the run's output whatever the capture mode (the fuzz tests'
  frame counts, the flood's e-stop delay): ``record_figure(text)`` from any test; they
  are printed in pytest's terminal summary under "figures".
"""
from __future__ import annotations

import functools
from pathlib import Path

import pytest

from tests.can_transport import can_transport  # noqa: F401 - the CAN transport fixture

ROOT = Path(__file__).resolve().parents[1]

# modules whose tests start processes in a private network namespace
HIL_MODULES = {
    "test_can_acceptance", "test_can_netns", "test_faults_netns", "test_hil_acceptance", "test_hil_netns",
    "test_second_host", "test_orphans", "test_can_boundary", "test_doctor_netns", "test_deploy", "test_read_only_netns", "test_device_netns",
    "test_check_signs_netns", "test_grouped_netns",
}
# modules whose tests run for seconds each (MuJoCo scenarios, processes, large fuzz runs)
SLOW_MODULES = HIL_MODULES | {
    "test_scenarios", "test_hil_realtime", "test_fuzz_frames", "test_operator_lease", "test_can_impostors",
    "test_hil_loop", "test_lcm_java", "test_lcm_monitoring", "test_cli", "test_plot", "test_hil_run_log",
    "test_operator_auth", "test_operator_flood", "test_export", "test_read_only", "test_tick_cost",
    "test_bench_quick", "test_bench_dask", "test_bench_double_support", "test_bench_ablation_sweep",
    "test_bench_terrain_sim", "test_bench_terrain_geometry", "test_can_loop", "test_imu_latency",
}

FIGURES: list = []


def record_figure(text) -> None:
    """``text``: a string, or any object whose ``str`` is read when the run ends (a
    count that grows over a hypothesis test's examples)."""
    FIGURES.append(text)


def pytest_collection_modifyitems(config, items):
    for item in items:
        mod = Path(str(item.fspath)).stem
        if mod in HIL_MODULES:
            item.add_marker(pytest.mark.hil)
        if mod in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if FIGURES:
        terminalreporter.section("figures")
        for line in FIGURES:
            terminalreporter.write_line(str(line))


@functools.lru_cache(maxsize=1)
def _netns_reason() -> str | None:
    from hil import netns
    return netns.unavailable_reason()


@pytest.fixture
def private_netns() -> None:
    """Skips the test, naming the reason, where no private network namespace can be made."""
    reason = _netns_reason()
    if reason is not None:
        pytest.skip(f"private network namespace: {reason}")


@pytest.fixture
def write_toml(tmp_path):
    """``write_toml(name, data) -> Path``: ``data`` (a dict) as the TOML file ``name``."""
    import tomli_w

    def write(name: str, data: dict) -> Path:
        path = tmp_path / name
        path.write_bytes(tomli_w.dumps(data).encode())
        return path
    return write


@pytest.fixture(scope="session")
def shipped_params():
    """The controller parameters of config/controller.toml (frozen: vary them with
    ``dataclasses.replace``)."""
    from hil.controller_config import load_controller_params
    return load_controller_params(None)
