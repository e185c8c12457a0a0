"""Goal images: render a goal order (e.g. "GBR") into the image a demonstration ends with.

The goal stack is built directly in the simulator — the base block stays on its cell, the
other two are stacked on it in order, aligned, at rest — with the robot at its final posture
(home, as every demonstration ends). Running the expert offline would give the same picture up
to the few millimetres by which the expert's tower is off its cell, at many times the cost;
the test ``test_goal_image_matches_demonstration`` checks the two agree.

The goal image is the task's specification, what a user shows the robot: it is made from the
goal order and the base block's start cell (the tower stands where the base block starts, as
in the demonstrations), so rendering it reads the scene's true poses. That is the one use of
the truth before execution that is not the robot's: the robot sees only the image.
"""

from __future__ import annotations

import numpy as np

from executor.sim.env import Env
from robots import panda
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, Scene, check_combo


def goal_poses(scene: Scene, goal: str) -> np.ndarray:
    """(3, 7) R, G, B poses of the goal tower on the base block's cell."""
    goal = check_combo(goal)
    base = scene.blocks[BLOCK_NAMES.index(goal[0])]
    poses = np.zeros((3, 7))
    for level, c in enumerate(goal):
        poses[BLOCK_NAMES.index(c)] = [base[0], base[1], base[2] + level * BLOCK_SIZE, 1, 0, 0, 0]
    return poses


def render_goal_image(scene: Scene, goal: str, env: Env | None = None) -> np.ndarray:
    """(64, 64, 3) uint8 image of the goal tower with the robot at home: the task's
    specification, rendered from ``goal`` on ``scene``'s true base cell (module docstring);
    the robot's stages see only the image."""
    env = env or Env()
    env.reset(scene, settle=0.0)
    env.set_blocks(goal_poses(scene, goal))
    env.set_robot(panda.home())
    env.set_target(panda.home())
    env.step(n=10)  # let the contacts settle (0.2 s)
    return env.render()
