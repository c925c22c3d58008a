"""Figures a test wants in the run's output whatever the capture mode (the fuzz tests'
frame counts, the flood's e-stop delay): ``record_figure(text)`` from any test; they
are printed in pytest's terminal summary under "figures"."""
from __future__ import annotations

FIGURES: list = []


def record_figure(text) -> None:
    """``text``: a string, or any object whose ``str`` is read when the run ends (a
    count that grows over a hypothesis test's examples)."""
    FIGURES.append(text)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if FIGURES:
        terminalreporter.section("figures")
        for line in FIGURES:
            terminalreporter.write_line(str(line))
