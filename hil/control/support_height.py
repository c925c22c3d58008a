"""The COM height's support height (beyond the paper: its LIP walks on flat ground).

The COM is held `com_height` above the support height: the feet's heights weighted as
the ZMP distributor shares the load (eq. 11's alpha; the stance foot in single support),
through a critically damped second-order filter of natural frequency `omega`,

    h'' = omega^2 (z - h) - 2 omega h'     (explicit Euler, rate first)

so landing on a block (or stepping off one) raises the COM smoothly instead of by a step
the stiff legs would turn into a jump: continuous in value and rate.
"""
from __future__ import annotations


def support_height(alpha: float, z_left: float, z_right: float) -> float:
    """The load-weighted height (m) of the feet: alpha = 0 all on the left foot."""
    return (1.0 - alpha) * z_left + alpha * z_right


class SupportHeightFilter:
    def __init__(self, omega: float, dt: float):
        self.omega = omega          # rad/s
        self.dt = dt                # s
        self.height: float | None = None   # m, filtered support height (None: no sample yet)
        self.rate = 0.0             # m/s, its rate

    def reset(self) -> None:
        self.height, self.rate = None, 0.0

    def update(self, z: float) -> float:
        """One tick towards support height `z` (m); the first sample is taken as is."""
        if self.height is None:
            self.height, self.rate = z, 0.0
            return z
        w, dt = self.omega, self.dt
        h, v = self.height, self.rate
        a = w * w * (z - h) - 2.0 * w * v
        v += a * dt
        h += v * dt
        self.height, self.rate = h, v
        return h
