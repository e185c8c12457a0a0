"""The hypothesis renderer: analysis by synthesis of one cube's pose in a camera image.

Where a colour centroid (:mod:`executor.perception.localise`) is pulled off by the hand and the
fingers, rendering the scene model with the robot at its measured joints and the cube at a
hypothesised pose, and counting the pixels where that rendering's colour mask and the image's
differ, handles the occlusion exactly. The closed loop (:mod:`executor.execution.closed_loop`)
searches the pose that minimises that count.

Cost. A software OpenGL render of this scene is cheap to issue and expensive to read back (the
read waits for the rasteriser). So the search evaluates fewer hypotheses than two full grids
would (about 45 % as many in a closed-loop execution): a coarse grid over the span (its worst
hypothesis says whether the image tells the place at all), a pattern search that halves its
step down to ``2 * fine``, and a grid of step ``fine`` around the result whose equally good
hypotheses are averaged (the mismatch is a pixel count: it has plateaus). The hypotheses of one
step are rendered side by side, each into its own tile (viewport) of one offscreen buffer, and
read back together (:meth:`HypothesisRenderer.render`). A tile's pixels can differ from a
full-frame render of the same pose in 0-2 edge pixels (the rasteriser's fixed-point edges).
"""

from __future__ import annotations

import mujoco
import numpy as np

from executor.perception.localise import colour_masks
from executor.sim.env import Env
from robots.scene import Scene

#: tiles per side of the offscreen buffer: up to TILES**2 hypotheses per read
TILES = 7


class HypothesisRenderer:
    """Analysis by synthesis: the scene *model* rendered with the robot at its measured joints
    and one cube at a hypothesised pose (the other cubes out of view), compared pixel by pixel
    with a camera image. Handles occlusion by the hand and fingers exactly, which a colour
    centroid cannot. Reads no simulator state: only the model, the camera and the joints."""

    def __init__(self, image_size: int = 64):
        self.env = Env(image_size=image_size)
        self.env.reset(_park_scene(), settle=0.0)
        self.size = image_size
        m = self.env.model
        side = TILES * image_size
        m.vis.global_.offwidth, m.vis.global_.offheight = max(m.vis.global_.offwidth, side), max(
            m.vis.global_.offheight, side)
        self._gl = mujoco.GLContext(side, side)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._scene = mujoco.MjvScene(m, maxgeom=1000)
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = self.env.camera
        self._buffer = np.empty((side, side, 3), np.uint8)

    def _pose(self, block: int, centre: np.ndarray, yaw: float) -> np.ndarray:
        poses = np.zeros((3, 7))
        poses[:, :3] = [[5.0 + i, 5.0, -1.0] for i in range(3)]  # out of view
        poses[:, 3] = 1.0
        poses[block, :3] = centre
        poses[block, 3:] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        return poses

    def render(self, block: int, q8: np.ndarray, centres: np.ndarray, yaw: float) -> list[np.ndarray]:
        """(size, size, 3) uint8 images of cube ``block`` at each of ``centres`` (N, 3) with
        the robot at ``q8``, rendered into the buffer's tiles and read back in one read per
        ``TILES**2``."""
        self.env.set_robot(q8)
        self._gl.make_current()
        m, d, s = self.env.model, self.env.data, self.size
        images = []
        for start in range(0, len(centres), TILES * TILES):
            chunk = centres[start:start + TILES * TILES]
            for i, c in enumerate(chunk):
                self.env.set_blocks(self._pose(block, c, yaw))
                mujoco.mjv_updateScene(m, d, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL,
                                       self._scene)
                mujoco.mjr_render(mujoco.MjrRect((i % TILES) * s, (i // TILES) * s, s, s), self._scene, self._ctx)
            rows = (len(chunk) + TILES - 1) // TILES
            view = self._buffer[: rows * s]
            mujoco.mjr_readPixels(view, None, mujoco.MjrRect(0, 0, TILES * s, rows * s), self._ctx)
            # OpenGL's rows run bottom-up: tile i's rows are (i // TILES) * s onwards, flipped
            images += [np.flipud(view[(i // TILES) * s:(i // TILES + 1) * s, (i % TILES) * s:(i % TILES + 1) * s])
                       for i in range(len(chunk))]
        return images

    def mismatches(self, mask: np.ndarray, block: int, q8: np.ndarray, centres: np.ndarray,
                   yaw: float) -> np.ndarray:
        """Per hypothesis in ``centres`` (N, 3): the pixels where the rendered cube's colour
        mask and ``mask`` differ."""
        return np.array([np.count_nonzero(colour_masks(img)[block] != mask)
                         for img in self.render(block, q8, np.asarray(centres, float), yaw)])

    def search(self, image: np.ndarray, block: int, q8: np.ndarray, origin: np.ndarray,
               axes: np.ndarray, yaw: float = 0.0, span=0.03, coarse: float = 0.01,
               fine: float = 0.001) -> tuple[np.ndarray, int, int]:
        """Best cube centre ``origin + axes.T @ s`` with ``|s_i| <= span`` (per axis or one for
        all): a grid of step <= ``coarse`` over the span, a pattern search from its best that halves
        its step from ``coarse / 2`` to ``2 * fine``, then a grid of step ``fine`` over +-3
        ``fine`` around that, whose equally good hypotheses are averaged (the middle of a
        plateau). The coarse grid has an odd number of points per axis (5 at least) from
        ``-span`` to ``span``, at most ``coarse`` apart. Returns (centre, its mismatch, the worst mismatch of the
        coarse grid)."""
        mask = colour_masks(np.asarray(image))[block]
        axes = np.atleast_2d(np.asarray(axes, float))
        spans = np.broadcast_to(np.asarray(span, float), (len(axes),))
        seen: dict[tuple, int] = {}  # hypotheses on the lattice of step fine, each rendered once

        def evaluate(ss: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """The points ``ss`` snapped to the lattice inside the span, and their mismatches."""
            keys = [tuple(k) for k in np.round(np.clip(ss, -spans, spans) / fine).astype(int)]
            new = sorted({k for k in keys if k not in seen})
            if new:
                points = np.array(new, float) * fine
                for k, v in zip(new, self.mismatches(mask, block, q8, origin + points @ axes, yaw)):
                    seen[k] = int(v)
            return np.array(keys, float) * fine, np.array([seen[k] for k in keys])

        def grid(centre, halves, step):
            mesh = np.meshgrid(*[centre[i] + np.arange(-h, h + 1e-9, step) for i, h in enumerate(halves)],
                               indexing="ij")
            return np.stack([g.ravel() for g in mesh], 1)

        # the coarse grid reaches the span's ends (its worst hypothesis is the far one) and its centre
        ends = [np.linspace(-h, h, 2 * max(int(np.ceil(h / coarse - 1e-9)), 2) + 1) for h in spans]
        ss, ms = evaluate(np.stack([g.ravel() for g in np.meshgrid(*ends, indexing="ij")], 1))
        worst, best_s, best = int(ms.max()), ss[int(ms.argmin())], int(ms.min())
        step = coarse / 2
        while step >= 2 * fine - 1e-12:
            for _ in range(8):  # move to the best neighbour until the centre is the best
                ss, ms = evaluate(grid(best_s, np.full(len(axes), step), step))
                if ms.min() >= best:
                    break
                best_s, best = ss[int(ms.argmin())], int(ms.min())
            step /= 2
        ss, ms = evaluate(grid(best_s, np.full(len(axes), 3 * fine), fine))
        best = int(ms.min())
        return origin + np.unique(ss[ms == best], axis=0).mean(axis=0) @ axes, best, worst

    def close(self) -> None:
        """Free the OpenGL context (and the renderer's simulation's)."""
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None
            self._gl.free()
        self.env.close()


def _park_scene() -> Scene:
    """A scene to reset the renderer's simulation with (its cubes are moved before any render)."""
    return Scene.sample("test", seed=0)
