"""The ablation ladder of `hil bench ablation`: the push envelope's grid (grid.PushCell)
measured once per controller variant, each variant the shipped parameters with some
parts switched off (`dataclasses.replace`, no other change).

The ladder is cumulative, from the least controller to the shipped one:
  cpt-only             CPT (eq. 5 with the constant dT_CPT) tracking the footstep plan's
                       own CP trajectory: per segment the closed form of eq. 4 towards the
                       backward recursion's xi_eos under the segment's constant ZMP, the
                       COM reference following that CP (eq. 2) - `cps_pattern = false`
                       (hil/control/cp_trajectory.py). Why this is "CPT only": the
                       controller is pattern -> CPT -> ZMP control; without the CPS the
                       plan's CP trajectory is the only reference left to track (a fixed
                       end-of-step target instead would have CPT pull the CP onto xi_eos
                       within dT_CPT, which is no walking reference). No adjustors, none of
                       the rules beyond the paper.
  +cps                 the CPS pattern (eq. 5, 6): the reference re-planned online from
                       the pattern's own LIP state every tick (`cps_pattern`)
  +landing-position    landing position adjustor (eq. 13-15; `use_step_position`)
  +step-time           step time adjustor (eq. 16-19; `use_step_time`), time first (IV-D)
  +liftoff-hold        lift-off hold (`liftoff_hold_max`: 0 = off)
  +roll-lift           swing foot raised by its drop under body roll (`swing_roll_compensation`)
  +late-touchdown-wait a late step waits for its contact (`max_late_touchdown`: 0 = it lands
                       on the clock)
  +touchdown-travel    contact of a swing foot still travelling far is not touchdown
                       (`touchdown_travel_rule`)
  +cps-resync          CPS re-seeded from the measured state at support changes after a
                       large CP error (`cps_resync_error`: 0 = never)
  +swing-reach         step time also chosen so the swing foot can reach its landing point
                       (`adjust.swing_speed`: 0 = off) - this rung is the shipped controller
  position-first       the shipped controller with the other priority of IV-D: landing
                       position first, step time for the rest (`adjust.position_first`)
Kept in every rung: the estimator, the ZMP controller (eq. 7), the COM input model (eq. 8,
9), the ZMP distributor (eq. 10-12), landing orientation control, the touchdown blend, foot
force difference control, the support height, the adjustors' deadband, threshold, freeze
and divergent-only gate. Each rung is compared with the one before it (position-first with
the shipped one); its row is measured, and a rung whose median does not rise is reported
as "does not help".
"""
from __future__ import annotations

import dataclasses
import statistics
from dataclasses import dataclass
from typing import Callable

from hil.bench.grid import DIRECTIONS, FORMS, PushCell
from hil.bench.push_cell import PushOptions, controller_params

KIND = "ablation"


def _adjust(**kw) -> Callable:
    return lambda p: dataclasses.replace(p, adjust=dataclasses.replace(p.adjust, **kw))


def _top(**kw) -> Callable:
    return lambda p: dataclasses.replace(p, **kw)


@dataclass(frozen=True)
class Feature:
    name: str               # the rung that adds it: "+" + name
    what: str               # what it is, for the table
    switch: str             # the parameter that switches it off, and how
    off: Callable           # ControllerParams -> the same with this feature off


# in ladder order: each rung switches on one more (the first rung has them all off)
FEATURES = (
    Feature("cps", "CPS pattern (eq. 5, 6)", "cps_pattern = false", _top(cps_pattern=False)),
    Feature("landing-position", "landing position adjustor (eq. 13-15)", "use_step_position = false",
            _top(use_step_position=False)),
    Feature("step-time", "step time adjustor (eq. 16-19), time first", "use_step_time = false",
            _top(use_step_time=False)),
    Feature("liftoff-hold", "lift-off hold", "liftoff_hold_max = 0", _top(liftoff_hold_max=0.0)),
    Feature("roll-lift", "swing roll lift", "swing_roll_compensation = false", _top(swing_roll_compensation=False)),
    Feature("late-touchdown-wait", "late-touchdown wait", "max_late_touchdown = 0", _top(max_late_touchdown=0.0)),
    Feature("touchdown-travel", "touchdown travel rule", "touchdown_travel_rule = false",
            _top(touchdown_travel_rule=False)),
    Feature("cps-resync", "CPS re-seed at support changes", "cps_resync_error = 0", _top(cps_resync_error=0.0)),
    Feature("swing-reach", "swing-reach step time", "adjust.swing_speed = 0", _adjust(swing_speed=0.0)),
)
POSITION_FIRST = Feature("position-first", "landing position first, then step time (IV-D's other priority)",
                         "adjust.position_first = true", _adjust(position_first=True))


@dataclass(frozen=True)
class Variant:
    name: str
    label: str
    off: tuple[str, ...]          # the switches set (parameter = value)
    compare_to: str | None        # the row this one is compared with


def ladder() -> list[Variant]:
    """The rungs, in order (module docstring)."""
    out = [Variant("cpt-only", "CPT only (the plan's CP trajectory tracked)", tuple(f.switch for f in FEATURES),
                   None)]
    for i, f in enumerate(FEATURES):
        out.append(Variant("+" + f.name, "+ " + f.what, tuple(g.switch for g in FEATURES[i + 1:]), out[-1].name))
    out.append(Variant(POSITION_FIRST.name, POSITION_FIRST.what, (POSITION_FIRST.switch,), out[-1].name))
    return out


VARIANTS = tuple(v.name for v in ladder())
SHIPPED = "+" + FEATURES[-1].name


def variant_params(base, name: str):
    """`base` (ControllerParams) as variant `name`: the features after the rung off."""
    if name == POSITION_FIRST.name:
        return POSITION_FIRST.off(base)
    if name == "cpt-only":
        offs = FEATURES
    elif name.startswith("+") and name[1:] in [f.name for f in FEATURES]:
        i = [f.name for f in FEATURES].index(name[1:])
        offs = FEATURES[i + 1:]
    else:
        raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {name!r}")
    p = base
    for f in offs:
        p = f.off(p)
    return p


@dataclass(frozen=True, order=True)
class AblationCell:
    variant: str
    push: PushCell

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {self.variant!r}")

    @property
    def key(self) -> str:
        return f"ablation/{self.variant}/{self.push.key.removeprefix('push/')}"


def ablation_grid(variants, push_cells: list[PushCell]) -> list[AblationCell]:
    return [AblationCell(v, c) for v in dict.fromkeys(variants) for c in push_cells]


def run_ablation_cell(cell: AblationCell, o: PushOptions) -> dict:
    """One cell in a worker: push_cell.measure_cell with the variant's parameters."""
    from hil.bench.push_cell import measure_cell
    out = measure_cell(cell.push, o, variant_params(controller_params(o), cell.variant), cell.key)
    return {"key": out.pop("key"), "variant": cell.variant, **out}


# -- the ladder's rows --------------------------------------------------------------------
def ladder_rows(doc: dict) -> list[dict]:
    """One row per (variant, form) present: per direction the median over phases of the
    found impulse (Ns), the number of phases, and whether it rose above the compared row."""
    by = {}
    for res in doc["cells"].values():
        c = res["cell"]
        by.setdefault((res["variant"], c["form"], c["direction"]), []).append(res["found_ns"])
    info = {v["name"]: v for v in doc["ladder"]}
    rows = []
    for v in doc["ladder"]:
        for form in FORMS:
            med = {d: statistics.median(by[(v["name"], form, d)]) for d in DIRECTIONS
                   if (v["name"], form, d) in by}
            if not med:
                continue
            n = {d: len(by[(v["name"], form, d)]) for d in med}
            rows.append({"variant": v["name"], "label": v["label"], "form": form, "median_ns": med,
                         "phases": n, "compare_to": v["compare_to"]})
    idx = {(r["variant"], r["form"]): r for r in rows}
    for r in rows:
        ref = idx.get((r["compare_to"], r["form"])) if r["compare_to"] in info else None
        r["delta_ns"] = None if ref is None else {d: r["median_ns"][d] - ref["median_ns"][d]
                                                  for d in r["median_ns"] if d in ref["median_ns"]}
        r["verdict"] = verdict(r["delta_ns"])
    return rows


def verdict(delta: dict | None) -> str:
    """"does not help" when the median rises in no direction, else the directions where it
    rises; "" for a row compared with nothing."""
    if not delta:
        return ""
    up = [d for d in DIRECTIONS if d in delta and delta[d] > 0]
    return "helps: " + ", ".join(up) if up else "does not help"
