"""Random blocks on the walking path (the paper's 2-cm-block experiment), from a seed."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Block:
    x: float
    y: float
    half_x: float
    half_y: float
    height: float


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
        out.append(f'<geom name="block{i}" type="box" pos="{b.x:.4f} {b.y:.4f} {b.height / 2:.4f}" '
                   f'size="{b.half_x:.4f} {b.half_y:.4f} {b.height / 2:.4f}" contype="1" conaffinity="1" '
                   f'rgba="0.6 0.4 0.3 1" solref="0.004 1" solimp="0.95 0.99 0.001"/>')
    return "\n".join(out)
