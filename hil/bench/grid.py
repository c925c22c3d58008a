"""The push grid: directions x phases x push forms, one `PushCell` each, and the IHMC
regression-test levels the envelope is compared with.

Directions are named as IHMC's push tests name them, relative to the swing foot:
"outward" = towards the swing foot's side, "inward" = towards the stance foot's side;
both are pushes to the left (run_push's `inward` picks the single support: a left swing
for outward, a right one for inward), the robot being symmetric. In double support the
swing foot is the one about to lift off.
"""
from __future__ import annotations

from dataclasses import dataclass

DIRECTIONS = ("forward", "backward", "outward", "inward")
DIRECTION_NOTE = ('"outward" = towards the swing foot\'s side (IHMC\'s naming), "inward" = towards the stance '
                  'foot\'s side; in double support the swing foot is the one about to lift off')
# bench direction -> run_push (direction, inward)
RUN_PUSH_ARGS = {"forward": ("forward", False), "backward": ("backward", False),
                 "outward": ("left", False), "inward": ("left", True)}
# push form -> push duration (s): an impulse over 0.1 s, IHMC's velocity change over 50 ms
FORMS = {"impulse": 0.1, "velocity": 0.05}
SUPPORTS = ("single", "double")
SINGLE_PHASES = tuple(round(0.05 + 0.1 * i, 2) for i in range(10))
DOUBLE_PHASES = (0.5,)
QUICK_SINGLE_PHASES = (0.5,)


@dataclass(frozen=True, order=True)
class PushCell:
    direction: str
    support: str
    phase: float
    form: str

    def __post_init__(self) -> None:
        if self.direction not in DIRECTIONS:
            raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {self.direction!r}")
        if self.support not in SUPPORTS:
            raise ValueError(f"support must be one of {', '.join(SUPPORTS)}, got {self.support!r}")
        if self.form not in FORMS:
            raise ValueError(f"form must be one of {', '.join(FORMS)}, got {self.form!r}")
        if not 0.0 <= self.phase <= 1.0:
            raise ValueError(f"phase must be in [0, 1], got {self.phase}")

    @property
    def key(self) -> str:
        return f"push/{self.direction}/{self.support}/{self.phase:.2f}/{self.form}"

    @property
    def column(self) -> str:
        """The heat map's column label."""
        return f"{'SS' if self.support == 'single' else 'DS'} {self.phase:.2f}"


def push_grid(quick: bool = False, directions=DIRECTIONS, forms=tuple(FORMS)) -> list[PushCell]:
    """Every (direction, phase, form); `quick`: mid single support and mid double support."""
    single = QUICK_SINGLE_PHASES if quick else SINGLE_PHASES
    phases = [("single", f) for f in single] + [("double", f) for f in DOUBLE_PHASES]
    return [PushCell(d, s, f, form) for d in directions for s, f in phases for form in forms]


# IHMC Atlas push-recovery regression tests (simulation, 50 ms pushes): velocity change
# in m/s over (support, phase range of the swing); backward's test points are 20/45/70 %
# of swing, widened here to the grid points within 0.05 of them
IHMC_LEVELS = {
    "forward": [("single", 0.1, 0.5, 0.8)],
    "backward": [("single", 0.15, 0.25, 0.8), ("single", 0.4, 0.5, 0.8), ("single", 0.65, 0.75, 0.8)],
    "outward": [("single", 0.2, 0.45, 0.6), ("double", 0.0, 1.0, 0.4)],
    "inward": [("single", 0.0, 1.0, 0.3)],
}


def ihmc_level_mps(cell: PushCell) -> float | None:
    """The IHMC controllers' tested velocity change for this cell (m/s), or None."""
    for support, lo, hi, dv in IHMC_LEVELS[cell.direction]:
        if cell.support == support and lo - 1e-9 <= cell.phase <= hi + 1e-9:
            return dv
    return None
