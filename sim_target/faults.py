"""Fault injection of the fake robot: what a config may ask the emulated devices to do
wrong, and the filter their frames pass through.

- drop a fraction of the device -> host frames (seeded: ``default_rng([seed, 1])``);
- silence a device (it sends nothing) in a window of steps;
- delay a device's frames by a number of ticks (they arrive with old counters);
- saturate a sensor (its values at the range limit, with the saturation flags; applied
  where the sample is taken, ``sim_target.plant``);
- error frames (SocketCAN style) on a bus, once or periodically.

Steps are the SYNCs handled by the emulator, from 1.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from drivers.errors import ERROR_KINDS, make_error_frame

from .sensor_model import FAULT_STREAM


@dataclass(frozen=True)
class Window:
    """Steps (SYNCs handled by the emulator, from 1) in which a fault is active."""

    from_step: int = 0
    to_step: int | None = None      # inclusive; None = forever

    def active(self, step: int) -> bool:
        return step >= self.from_step and (self.to_step is None or step <= self.to_step)


@dataclass(frozen=True)
class DeviceFault:
    device: str                     # joint name, ft_left, ft_right, imu
    window: Window = Window()
    ticks: int = 0                  # delay only


@dataclass(frozen=True)
class ErrorFrameFault:
    bus: str
    kind: str                       # drivers.errors.ERROR_KINDS
    at_step: int = 1
    every_steps: int = 0            # 0 = once
    count: int = 1                  # frames per injection

    def due(self, step: int) -> bool:
        return step == self.at_step or (self.every_steps > 0 and step > self.at_step
                                        and (step - self.at_step) % self.every_steps == 0)


@dataclass(frozen=True)
class FaultSpec:
    drop_fraction: float = 0.0      # of the device -> host frames
    silence: tuple[DeviceFault, ...] = ()
    delay: tuple[DeviceFault, ...] = ()
    saturate: tuple[DeviceFault, ...] = ()
    error_frames: tuple[ErrorFrameFault, ...] = ()

    @property
    def on_frames(self) -> bool:
        """Some fault acts on the frames (not only on the samples: saturate)."""
        return bool(self.drop_fraction > 0.0 or self.silence or self.delay or self.error_frames)


def active(group: tuple[DeviceFault, ...], label: str, step: int) -> bool:
    """A fault of ``group`` is active on device ``label`` at ``step``."""
    return any(e.device == label and e.window.active(step) for e in group)


def check_fault_labels(faults: FaultSpec, labels: set[str], buses: set[str]) -> None:
    """ValueError unless every fault names a device / bus that is emulated."""
    for group in (faults.silence, faults.delay, faults.saturate):
        for e in group:
            if e.device not in labels:
                raise ValueError(f"fault injection: unknown device {e.device!r} "
                                 f"(one of {', '.join(sorted(labels))})")
    for e in faults.saturate:
        if not (e.device.startswith("ft_") or e.device == "imu"):
            raise ValueError(f"fault saturate: {e.device!r} is not a sensor (ft_*, imu)")
    for e in faults.error_frames:
        if e.bus not in buses:
            raise ValueError(f"fault error_frames: unknown bus {e.bus!r}")
        if e.kind not in ERROR_KINDS:
            raise ValueError(f"fault error_frames: kind {e.kind!r} not one of "
                             f"{', '.join(ERROR_KINDS)}")


class FaultInjector:
    """The frames of one reply through the configured faults (``stats``: the
    emulator's, whose frames_silenced / frames_dropped / frames_delayed it counts)."""

    def __init__(self, faults: FaultSpec, seed: int, stats: Any):
        self.f = faults
        self.stats = stats
        self.rng = np.random.default_rng([seed, FAULT_STREAM])
        self.delayed: list[tuple[int, Any, int, bytes]] = []   # (due step, bus, id, data)

    def filter(self, side: Any, step: int,
               frames: list[tuple[str, int, bytes]]) -> list[tuple[int, bytes]]:
        """The (id, data) to send now on ``side`` of the labelled ``frames`` of ``step``:
        silenced and dropped ones removed, delayed ones kept back, due ones added."""
        f, stats = self.f, self.stats
        out: list[tuple[int, bytes]] = []
        for label, arb, data in frames:
            # a grouped frame (a board's) is labelled with all its devices: a fault on
            # one of them acts on the one frame they share
            labels = label if label.__class__ is tuple else (label,)
            if any(active(f.silence, lb, step) for lb in labels):
                stats.frames_silenced += 1
                continue
            if f.drop_fraction > 0.0 and self.rng.random() < f.drop_fraction:
                stats.frames_dropped += 1
                continue
            delay = next((e.ticks for e in f.delay
                          if e.device in labels and e.window.active(step)), 0)
            if delay > 0:
                self.delayed.append((step + delay, side, arb, data))
                stats.frames_delayed += 1
                continue
            out.append((arb, data))
        due = [d for d in self.delayed if d[0] <= step and d[1] is side]
        if due:
            self.delayed = [d for d in self.delayed if not (d[0] <= step and d[1] is side)]
            out += [(arb, data) for _, _, arb, data in due]
        return out

    def error_frames(self, bus: str, step: int,
                     send: Callable[[int, bytes], None]) -> None:
        """Send the error frames due on ``bus`` at ``step``."""
        for e in self.f.error_frames:
            if e.bus == bus and e.due(step):
                arb, data = make_error_frame(e.kind)
                for _ in range(e.count):
                    send(arb, data)
