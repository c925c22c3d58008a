"""The ground of a direct-mode run: random blocks on the walking path (the paper's
2-cm-block experiment), from a seed; and the "blind" terrains, a step-down and a hole
the controller is not told about (it plans every footstep on the start level, z = 0).

Blind terrain geometry (the robot starts with its soles at x = 0, on z = 0, and walks
straight ahead along +x; `edge_x` is drawn from the seed, uniform in
[EDGE_X_MIN, EDGE_X_MIN + step_length), so the swing foot meets the edge at a different
point of its sole from seed to seed):

- step-down of `drop` m: the start level is a platform, top at z = 0, from x = BACK_X to
  x = edge_x, |y| <= HALF_WIDTH; beyond edge_x the floor is `drop` m lower (the model's
  floor plane, moved down). The robot steps off the edge and walks on at z = -drop.
- hole: a gap across the whole path, HOLE_WIDTH m long in x from edge_x, HOLE_DEPTH m
  deep; before and after it the ground is at z = 0 (two platforms, the second one
  FAR_LENGTH m long). A sole (0.22 m) is longer than the gap, so a foot that lands on it
  rests on one or both of its edges.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Block:
    x: float
    y: float
    half_x: float
    half_y: float
    height: float
    z0: float = 0.0     # m, the bottom face (blocks on the floor: 0)


@dataclass(frozen=True)
class TerrainParams:
    block_height: float = 0.02
    x_start: float = 0.35          # m, first block beyond the initial stance
    x_end: float = 3.5
    count: int = 14
    half_size: tuple[float, float] = (0.10, 0.09)
    y_range: float = 0.18


def random_blocks(params: TerrainParams, seed: int) -> list[Block]:
    if not 0.0 < params.block_height <= 0.1:
        raise ValueError(f"block height must be in (0, 0.1] m, got {params.block_height}")
    rng = np.random.default_rng(seed)
    xs = np.sort(rng.uniform(params.x_start, params.x_end, params.count))
    blocks = []
    for x in xs:
        y = rng.uniform(-params.y_range, params.y_range)
        blocks.append(Block(float(x), float(y), params.half_size[0], params.half_size[1], params.block_height))
    return blocks


def blocks_mjcf(blocks: list[Block]) -> str:
    out = []
    for i, b in enumerate(blocks):
        out.append(f'<geom name="block{i}" type="box" pos="{b.x:.4f} {b.y:.4f} {b.z0 + b.height / 2:.4f}" '
                   f'size="{b.half_x:.4f} {b.half_y:.4f} {b.height / 2:.4f}" contype="1" conaffinity="1" '
                   f'rgba="0.6 0.4 0.3 1" solref="0.004 1" solimp="0.95 0.99 0.001"/>')
    return "\n".join(out)


# ---------------------------------------------------------------- blind terrain
BLIND_KINDS = ("step-down", "hole")
EDGE_X_MIN = 0.50       # m: a few steps after the start-up, before the robot has stopped
BACK_X = -1.0           # m: the start platform's back end
HALF_WIDTH = 1.0        # m: the platforms' lateral half extent
HOLE_WIDTH = 0.10       # m, along the path
HOLE_DEPTH = 0.20       # m
FAR_LENGTH = 4.0        # m: the platform beyond the hole
MAX_DROP = 0.30         # m: deeper than any leg can reach down at this COM height


@dataclass(frozen=True)
class BlindTerrain:
    kind: str
    drop: float            # m: the floor below the start level (hole: its depth)
    edge_x: float          # m: where the start level ends
    floor_z: float         # m: where the model's floor plane goes
    blocks: tuple[Block, ...]
    gap: float = 0.0       # m: the hole's length along x (step-down: 0)


def _platform(x0: float, x1: float, drop: float) -> Block:
    return Block((x0 + x1) / 2, 0.0, (x1 - x0) / 2, HALF_WIDTH, drop, z0=-drop)


def blind_terrain(kind: str, drop: float, seed: int, step_length: float = 0.15) -> BlindTerrain:
    """The step-down (`drop` m) or the hole (`drop` is ignored: HOLE_DEPTH) of the module
    docstring; `edge_x` from `seed`."""
    if kind not in BLIND_KINDS:
        raise ValueError(f"blind terrain kind must be one of {', '.join(BLIND_KINDS)}, got {kind!r}")
    if kind == "step-down" and not (np.isfinite(drop) and 0.0 < drop <= MAX_DROP):
        raise ValueError(f"step-down height must be in (0, {MAX_DROP}] m, got {drop}")
    if not (np.isfinite(step_length) and 0.0 <= step_length <= 0.5):
        raise ValueError(f"step length must be in [0, 0.5] m, got {step_length}")
    edge = EDGE_X_MIN + float(np.random.default_rng(seed).uniform(0.0, max(step_length, 1e-6)))
    if kind == "step-down":
        return BlindTerrain(kind, drop, edge, -drop, (_platform(BACK_X, edge, drop),))
    far0 = edge + HOLE_WIDTH
    return BlindTerrain(kind, HOLE_DEPTH, edge, -HOLE_DEPTH,
                        (_platform(BACK_X, edge, HOLE_DEPTH), _platform(far0, far0 + FAR_LENGTH, HOLE_DEPTH)),
                        gap=HOLE_WIDTH)


_FLOOR = re.compile(r'<geom name="floor" type="plane"')


def floor_at(xml: str, z: float) -> str:
    """The model's MJCF text with its floor plane at height `z` (MuJoCo fixes the pose of
    the world's geoms when it makes the model's data, so the floor moves in the text)."""
    if len(_FLOOR.findall(xml)) != 1:
        raise ValueError('the robot model must have exactly one <geom name="floor" type="plane" ...>')
    return _FLOOR.sub(f'<geom name="floor" type="plane" pos="0 0 {z:.4f}"', xml)
