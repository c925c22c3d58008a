"""The blind terrains of sim_target.terrain in the MuJoCo model: the ground height along
the walking path (a ray cast down) is where the module docstring says, the edge's
position comes from the seed, and the default ground and the block geometry are as before."""
import mujoco
import numpy as np
import pytest

from robot import MODEL_PATH
from sim_target import terrain as T
from sim_target.robot_sim import RobotSim


def ground_z(sim: RobotSim, x: float, y: float = 0.0) -> float:
    """The height of the first static geom below (x, y), from z = 0.5 m (below the pelvis;
    the rays run at y = 0, between the legs, or beyond them)."""
    geomid = np.zeros(1, dtype=np.int32)
    d = mujoco.mj_ray(sim.m, sim.d, np.array([x, y, 0.5]), np.array([0.0, 0.0, -1.0]), None, 1, 1, geomid)
    assert d >= 0, f"no ground under x={x}"
    return 0.5 - d


def sim_of(bt: T.BlindTerrain) -> RobotSim:
    return RobotSim(blocks=list(bt.blocks), floor_z=bt.floor_z)


@pytest.mark.parametrize("drop", [0.02, 0.10])
def test_step_down_is_at_the_edge_and_drop_deep(drop):
    bt = T.blind_terrain("step-down", drop, seed=3)
    assert T.EDGE_X_MIN <= bt.edge_x < T.EDGE_X_MIN + 0.15 and bt.gap == 0.0
    sim = sim_of(bt)
    e = bt.edge_x
    for x in (-0.5, 0.0, 0.3, e - 0.01):
        assert ground_z(sim, x) == pytest.approx(0.0, abs=1e-6)
    for x in (e + 0.01, e + 0.5, 3.0):
        assert ground_z(sim, x) == pytest.approx(-drop, abs=1e-6)
    for y in (-0.9, 0.9):                       # the whole width of the path
        assert ground_z(sim, e - 0.01, y) == pytest.approx(0.0, abs=1e-6)
        assert ground_z(sim, e + 0.01, y) == pytest.approx(-drop, abs=1e-6)


def test_hole_is_a_gap_of_its_width_and_depth():
    bt = T.blind_terrain("hole", 0.0, seed=5)
    sim = sim_of(bt)
    e, w = bt.edge_x, T.HOLE_WIDTH
    assert bt.gap == w and bt.drop == T.HOLE_DEPTH
    assert ground_z(sim, e - 0.01) == pytest.approx(0.0, abs=1e-6)
    for x in (e + 0.01, e + w / 2, e + w - 0.01):
        assert ground_z(sim, x) == pytest.approx(-T.HOLE_DEPTH, abs=1e-6)
    for x in (e + w + 0.01, e + 1.0, e + w + T.FAR_LENGTH - 0.01):
        assert ground_z(sim, x) == pytest.approx(0.0, abs=1e-6)


def test_the_edge_comes_from_the_seed():
    a, b = T.blind_terrain("step-down", 0.05, 0), T.blind_terrain("step-down", 0.05, 0)
    assert a == b and T.blind_terrain("step-down", 0.05, 1).edge_x != a.edge_x
    edges = [T.blind_terrain("hole", 0.0, s, step_length=0.2).edge_x for s in range(50)]
    assert min(edges) >= T.EDGE_X_MIN and max(edges) < T.EDGE_X_MIN + 0.2 and max(edges) - min(edges) > 0.1


def test_bad_blind_terrain_is_refused():
    with pytest.raises(ValueError, match="kind"):
        T.blind_terrain("cliff", 0.05, 0)
    with pytest.raises(ValueError, match="step-down height"):
        T.blind_terrain("step-down", 0.5, 0)
    with pytest.raises(ValueError, match="exactly one"):
        T.floor_at("<mujoco/>", -0.1)


def test_default_ground_and_blocks_unchanged():
    sim = RobotSim()
    for x in (0.0, 0.7, 3.0):
        assert ground_z(sim, x) == pytest.approx(0.0, abs=1e-9)
    # the block geometry text as it was before z0 existed
    assert T.blocks_mjcf([T.Block(1.0, -0.05, 0.1, 0.09, 0.02)]) == (
        '<geom name="block0" type="box" pos="1.0000 -0.0500 0.0100" size="0.1000 0.0900 0.0100" contype="1" '
        'conaffinity="1" rgba="0.6 0.4 0.3 1" solref="0.004 1" solimp="0.95 0.99 0.001"/>')
    blocks = T.random_blocks(T.TerrainParams(), 7)
    sim = RobotSim(blocks=blocks)
    b = blocks[3]
    assert ground_z(sim, b.x, b.y) == pytest.approx(0.02, abs=1e-6)
    with open(MODEL_PATH) as f:
        text = f.read()
    assert T.floor_at(text, 0.0).replace(' pos="0 0 0.0000"', "") == text
