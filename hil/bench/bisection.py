"""The largest survived magnitude of one cell: bracket, then bisect, and the robust rule.

Bracket: start at a level; while it survives double it (up to a cap), when it fails halve
it until one survives. Bisect between the largest survivor and the smallest failure until
they are one resolution apart. Every magnitude is a multiple of the resolution.

Robust rule (`robust_max`): a magnitude counts only if every smaller magnitude tested in
the cell also survived - a survivor above a failure (the boundary of a chaotic system is
not monotone) does not raise the result. Over replicas a magnitude survives only if every
replica survived (`survives` decides that; see push_cell).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable


@dataclass
class Search:
    """The magnitudes tested in one cell, in order, and what the robust rule makes of them."""
    trials: list[tuple[float, bool]] = field(default_factory=list)
    capped: bool = False        # the cap itself survived: the result is a lower bound

    @property
    def found(self) -> float:
        return robust_max(self.trials)

    @property
    def first_failure(self) -> float | None:
        fails = [m for m, ok in self.trials if not ok]
        return min(fails) if fails else None


def robust_max(trials: list[tuple[float, bool]]) -> float:
    """The largest tested magnitude below which (inclusive) every tested one survived; 0 if
    the smallest tested failed."""
    best = 0.0
    for m, ok in sorted(trials):
        if not ok:
            break
        best = m
    return best


def _snap(x: float, resolution: float) -> float:
    return round(round(x / resolution) * resolution, 9)


def find_largest(survives: Callable[[float], bool], start: float, resolution: float, cap: float) -> Search:
    """Bracket from `start`, bisect to `resolution` (all in the magnitude's unit)."""
    if not (resolution > 0 and math.isfinite(resolution)):
        raise ValueError(f"resolution must be > 0, got {resolution}")
    if not (resolution <= start <= cap):
        raise ValueError(f"start must be in [resolution, cap] = [{resolution}, {cap}], got {start}")
    s = Search()
    tested: dict[float, bool] = {}

    def test(m: float) -> bool:
        if m not in tested:
            tested[m] = bool(survives(m))
            s.trials.append((m, tested[m]))
        return tested[m]

    m = _snap(start, resolution)
    top = round(math.floor(cap / resolution + 1e-9) * resolution, 9)   # the largest multiple <= cap
    lo, hi = 0.0, None
    if test(m):
        lo = m
        while hi is None and lo < cap:
            m = min(_snap(2 * lo, resolution), top)
            if m <= lo:
                break
            if test(m):
                lo = m
            else:
                hi = m
        s.capped = hi is None
    else:
        hi = m
        while True:
            m = _snap(hi / 2, resolution)
            if m < resolution or m >= hi:
                break
            if test(m):
                lo = m
                break
            hi = m
    while hi is not None and hi - lo > resolution + 1e-9:
        mid = _snap((lo + hi) / 2, resolution)
        if mid <= lo or mid >= hi:
            break
        if test(mid):
            lo = mid
        else:
            hi = mid
    return s
