"""The hypothesis renderer: analysis by synthesis of one cube's pose in a camera image.

Where a colour centroid (:mod:`executor.perception.localise`) is pulled off by the hand and the
fingers, rendering the scene model with the robot at its measured joints and the cube at a
hypothesised pose, and counting the pixels where that rendering's colour mask and the image's
differ, handles the occlusion exactly. The closed loop (:mod:`executor.execution.closed_loop`)
searches the pose that minimises that count.
"""

from __future__ import annotations

import numpy as np

from executor.perception.localise import colour_masks
from executor.sim.env import Env
from robots.scene import Scene


class HypothesisRenderer:
    """Analysis by synthesis: the scene *model* rendered with the robot at its measured joints
    and one cube at a hypothesised pose (the other cubes out of view), compared pixel by pixel
    with a camera image. Handles occlusion by the hand and fingers exactly, which a colour
    centroid cannot. Reads no simulator state: only the model, the camera and the joints."""

    def __init__(self, image_size: int = 64):
        self.env = Env(image_size=image_size)
        self.env.reset(_park_scene(), settle=0.0)

    def mismatch(self, mask: np.ndarray, block: int, q8: np.ndarray, centre: np.ndarray,
                 yaw: float) -> int:
        """Pixels where the rendered cube ``block`` at ``centre``/``yaw`` and ``mask`` differ."""
        poses = np.zeros((3, 7))
        poses[:, :3] = [[5.0 + i, 5.0, -1.0] for i in range(3)]  # out of view
        poses[:, 3] = 1.0
        poses[block, :3] = centre
        poses[block, 3:] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.env.set_robot(q8)
        self.env.set_blocks(poses)
        hyp = colour_masks(self.env.render())[block]
        return int(np.count_nonzero(hyp != mask))

    def search(self, image: np.ndarray, block: int, q8: np.ndarray, origin: np.ndarray,
               axes: np.ndarray, yaw: float = 0.0, span=0.03, coarse: float = 0.005,
               fine: float = 0.001) -> tuple[np.ndarray, int, int]:
        """Best cube centre ``origin + axes.T @ s`` over a coarse then a fine grid of ``s``
        (|s_i| <= span, per axis or one for all); returns (centre, its mismatch, the worst coarse mismatch)."""
        mask = colour_masks(np.asarray(image))[block]
        axes = np.atleast_2d(np.asarray(axes, float))

        spans = np.broadcast_to(np.asarray(span, float), (len(axes),))

        def grid(centre_s, halves, step):
            mesh = np.meshgrid(*[centre_s[i] + np.arange(-h, h + 1e-9, step)
                                 for i, h in enumerate(halves)], indexing="ij")
            return np.stack([m.ravel() for m in mesh], 1)

        best_s, worst, best = np.zeros(len(axes)), 0, 0
        for half, step, around in ((spans, coarse, False), (np.minimum(spans, coarse), fine, True)):
            ss = grid(best_s, half, step)
            ms = np.array([self.mismatch(mask, block, q8, origin + s @ axes, yaw) for s in ss])
            if not around:
                worst = int(ms.max())
            best = int(ms.min())
            best_s = ss[ms == best].mean(axis=0)  # the middle of an equally good plateau
        return origin + best_s @ axes, best, worst


def _park_scene() -> Scene:
    """A scene to reset the renderer's simulation with (its cubes are moved before any render)."""
    return Scene.sample("test", seed=0)
