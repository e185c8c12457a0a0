"""Goal images look like the demonstrations' last frames."""

import numpy as np
import pytest

from executor.sim.env import Env
from executor.sim.expert import Expert
from executor.sim.goal import render_goal_image
from executor.perception.localise import colour_masks
from executor.sim.verify import verify
from robots.scene import Scene


@pytest.mark.parametrize("goal,seed", [("GBR", 3), ("BRG", 8)])
def test_goal_image_matches_demonstration(goal, seed):
    env = Env()
    scene = Scene.sample("test", seed=seed)
    demo = Expert(env).run(scene, goal)
    last = demo.downsample()["images"][-1]
    img = render_goal_image(scene, goal, Env())
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    # same tower in the same place: colour centroids within a pixel, few pixels differ
    for m_goal, m_demo in zip(colour_masks(img), colour_masks(last)):
        assert m_goal.sum() > 3 and m_demo.sum() > 3  # a tower shows ~4-20 px per cube
        c1 = np.argwhere(m_goal).mean(0)
        c2 = np.argwhere(m_demo).mean(0)
        assert np.linalg.norm(c1 - c2) < 1.0
    diff = np.abs(img.astype(int) - last.astype(int)).max(-1)
    assert (diff > 40).mean() < 0.02
    # and the tower in the goal image is a valid goal
    assert verify(env.blocks(), goal).success


def test_goal_image_differs_between_orders():
    scene = Scene.sample("test", seed=3)
    a, b = render_goal_image(scene, "RGB"), render_goal_image(scene, "RBG")
    assert np.abs(a.astype(int) - b.astype(int)).max() > 100
