"""robots/: Panda description, Pinocchio vs MuJoCo agreement, scene sampling, first frame."""

import mujoco
import numpy as np
import pytest

from robots import panda
from robots.scene import (BLOCK_SIZE, COMBOS, GRID_N, MIN_BLOCK_DISTANCE, Scene, SceneError,
                          check_combo, grid_centers, mj_model)


def test_joint_vector_convention():
    assert panda.JOINT_NAMES[-1] == "gripper" and len(panda.JOINT_NAMES) == 8
    r = panda.joint_ranges()
    assert r.shape == (8, 2) and np.all(r[:, 0] < r[:, 1])
    assert r[7].tolist() == [0.0, 0.08]
    h = panda.home()
    assert np.all(h >= r[:, 0]) and np.all(h <= r[:, 1]) and h[7] == 0.08
    assert np.allclose(panda.from_finger_q(panda.to_finger_q(h)), h)


def test_vpc_synthetic_data_writes_the_robots_joints():
    """vpc may not import robots, so its synthetic datasets carry a copy; it must agree."""
    from vpc.synthetic import JOINT_NAMES, PANDA_RANGES

    assert tuple(JOINT_NAMES) == panda.JOINT_NAMES
    assert np.allclose(PANDA_RANGES, panda.joint_ranges(), rtol=0, atol=1e-9)


def test_pinocchio_collision_model_has_srdf_pairs_removed():
    p = panda.build_pinocchio()
    n = len(p.collision_model.geometryObjects)
    assert 0 < len(p.collision_model.collisionPairs) < n * (n - 1) // 2


def test_pinocchio_and_mujoco_agree_on_tcp_pose():
    p = panda.build_pinocchio()
    m = mj_model(robot_only=True)
    d = mujoco.MjData(m)
    site = m.site("tcp").id
    rng = np.random.default_rng(0)
    lo, hi = panda.joint_ranges().T
    worst_p, worst_r = 0.0, 0.0
    for _ in range(100):
        q8 = rng.uniform(lo, hi)
        d.qpos[:] = panda.to_finger_q(q8)
        mujoco.mj_kinematics(m, d)
        T = p.tcp_pose(q8)
        worst_p = max(worst_p, np.abs(d.site_xpos[site] - T[:3, 3]).max())
        worst_r = max(worst_r, np.abs(d.site_xmat[site].reshape(3, 3) - T[:3, :3]).max())
    assert worst_p < 1e-6 and worst_r < 1e-6


@pytest.mark.parametrize("split", ["train", "test"])
def test_scene_sampling_grid_distinct_distance(split):
    n = GRID_N[split]
    centers = grid_centers(n)
    for seed in range(200):
        s = Scene.sample(split, seed=seed)
        assert s.split == split and s.cells.shape == (3, 2) and s.blocks.shape == (3, 3)
        assert s.cells.min() >= 0 and s.cells.max() < n
        assert len({tuple(c) for c in s.cells}) == 3
        assert s.min_distance() >= MIN_BLOCK_DISTANCE - 1e-12
        assert np.allclose(s.blocks[:, :2], centers[s.cells[:, 0], s.cells[:, 1]])
        assert np.allclose(s.blocks[:, 2], s.table_top + BLOCK_SIZE / 2)
    assert Scene.sample(split, seed=5) == Scene.sample(split, seed=5)
    assert Scene.sample(split, seed=5) != Scene.sample(split, seed=6)


def test_scene_uses_whole_grid():
    seen = {tuple(c) for seed in range(500) for c in Scene.sample("test", seed=seed).cells}
    assert len(seen) > 0.9 * 64


def test_scene_rejects_bad_input():
    with pytest.raises(SceneError, match="unknown split"):
        Scene.sample("val")
    with pytest.raises(SceneError, match="not distinct"):
        Scene(cells=[[0, 0], [0, 0], [1, 1]])
    with pytest.raises(SceneError, match="outside"):
        Scene(cells=[[0, 0], [9, 9], [8, 8]], split="test")
    with pytest.raises(SceneError, match="unknown goal"):
        check_combo("RRB")
    assert check_combo("gbr") == "GBR"
    assert set(COMBOS["train"]) < set(COMBOS["test"]) and len(COMBOS["test"]) == 6


def colour_pixels(img: np.ndarray) -> dict:
    img = img.astype(int)
    out = {}
    for ch, name in enumerate("RGB"):
        o = [i for i in range(3) if i != ch]
        out[name] = int(((img[..., ch] > 110) & (img[..., o[0]] < 90) & (img[..., o[1]] < 90)).sum())
    return out


def test_first_frame_shows_three_cubes_and_the_robot():
    from executor.sim.env import Env

    env = Env()
    for seed in range(5):
        env.reset(Scene.sample("test", seed=seed))
        img = env.render()
        assert img.shape == (64, 64, 3) and img.dtype == np.uint8
        px = colour_pixels(img)
        assert all(v >= 12 for v in px.values()), px  # a 5 cm cube is ~5x5 px
    # the robot: pixels that change when the robot's geoms are hidden
    m = env.model
    robot = [i for i in range(m.ngeom) if m.body(m.geom_bodyid[i]).name.startswith("panda")]
    rgba = m.geom_rgba.copy()
    m.geom_rgba[robot, 3] = 0
    try:
        hidden = env.render()
    finally:
        m.geom_rgba[:] = rgba
    changed = (np.abs(img.astype(int) - hidden.astype(int)).max(-1) > 30).sum()
    assert changed > 150, changed  # the arm covers a good part of the frame
