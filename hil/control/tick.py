"""One control tick's quantities (the Fig. 8 set and the intermediate results the
phases of `WalkingController.step` hand on), and the telemetry built from them."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from robot.types import SUPPORT_DOUBLE, Telemetry

from .cps import CpsOutput
from .estimator import Estimate
from .footsteps import Segment

Point = tuple[float, float]


class FallState(NamedTuple):
    """What the process's fall check reads of a tick (the telemetry's ``cp``, ``foot_l``,
    ``foot_r``, same values): m, world frame."""

    cp: Point
    foot_l: tuple[float, float, float]
    foot_r: tuple[float, float, float]


@dataclass(slots=True)
class Tick:
    t: float                        # s, robot time of the sample
    est: Estimate                   # the state estimate (eq. 20, Kalman COM velocity, CP)
    roll: float                     # rad, filtered pelvis roll (swing_roll.RollFilter)
    k: int = 0                      # plan segment index
    seg: Segment | None = None      # that segment (after this tick's bookkeeping and adjustments)
    in_ssp: bool = False            # single support: the swing foot has not landed yet
    ref: CpsOutput | None = None    # CPS output dT_CPT old: the COM reference (m, m/s, m/s^2)
    czmp_raw: Point = (0.0, 0.0)    # m, CPT's cZMP (eq. 5)
    czmp: Point = (0.0, 0.0)        # m, projected on the support polygon
    dP: Point = (0.0, 0.0)          # m, projection amount dP_cZMP = czmp - czmp_raw
    support: int = SUPPORT_DOUBLE   # SUPPORT_DOUBLE / _LEFT / _RIGHT (stance foot)
    alpha: float = 0.5              # eq. 11 distribution ratio (0 = left foot, 1 = right)
    z_sup: float = 0.0              # m, load-weighted support height (unfiltered)
    ankle_tau: list = field(default_factory=list)   # N*m, (pitch, roll) x (left, right) commanded
    foot_cmd: tuple = ()            # m, (left, right) commanded sole centres
    # the segment as it ended the tick (captured: the plan changes on later ticks)
    phase: int = 0                  # footsteps.Phase
    delta_xi: Point = (0.0, 0.0)    # m, landing change applied to the step (eq. 15)
    delta_t: float = 0.0            # s, step time change applied to the step (eq. 19)
    xi_eos: Point = (0.0, 0.0)      # m, the segment's CP end-of-step
    steps_completed: int = 0        # steps landed since the walk started


def fill_telemetry(tm: Telemetry, tick: Tick) -> None:
    """The telemetry of a tick (copies: the tick's values are never aliased)."""
    est = tick.est
    tm.t = tick.t
    tm.phase = int(tick.phase)
    tm.support = tick.support
    tm.step_index = tick.k
    tm.com = np.array(est.com)
    tm.com_vel = np.array(est.com_vel)
    tm.cp = np.array(est.cp)
    tm.cp_ref = np.array(tick.ref.cp)
    tm.czmp_raw = np.array(tick.czmp_raw)
    tm.czmp = np.array(tick.czmp)
    tm.zmp = np.array(est.zmp)
    tm.dp_czmp = np.array(tick.dP)
    tm.delta_xi_eos = np.array(tick.delta_xi)
    tm.delta_t = tick.delta_t
    tm.xi_eos = np.array(tick.xi_eos)
    tm.foot_l = np.array(est.feet[0])
    tm.foot_r = np.array(est.feet[1])
    tm.foot_l_des = np.array(tick.foot_cmd[0])
    tm.foot_r_des = np.array(tick.foot_cmd[1])
    tm.ankle_tau_des = np.array(tick.ankle_tau)
    tm.zmp_alpha = tick.alpha
    tm.steps_completed = tick.steps_completed
