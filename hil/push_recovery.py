"""When a pushed robot has recovered (the push scenario's `steps_to_recover`, in direct
mode and over CAN): the steps from the push until the CP error stays below
`RECOVERED_CP_ERROR` to the end of the run."""
from __future__ import annotations

RECOVERED_CP_ERROR = 0.03   # m


class PushRecovery:
    def __init__(self) -> None:
        self.push_step: int | None = None
        self._since: int | None = None

    def pushed(self, steps_completed: int) -> None:
        self.push_step = steps_completed

    def update(self, cp_error: float, steps_completed: int) -> None:
        """One sample after the push: |xi_m - xi_ref| and the touchdowns so far."""
        if cp_error > RECOVERED_CP_ERROR:
            self._since = None
        elif self._since is None:
            self._since = steps_completed

    @property
    def steps_to_recover(self) -> int | None:
        if self.push_step is None or self._since is None:
            return None
        return self._since - self.push_step
