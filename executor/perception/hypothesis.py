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

Only the window where the cube can appear is rendered. The cubes centred anywhere in the
search box form a convex set (the box plus the cube), so its image lies inside the bounding
box of the projected vertices: every box corner plus every cube corner
(:meth:`HypothesisRenderer.window`). The camera's frustum is narrowed to that window, pixel
for pixel: with the full frame's half-height :math:`h` at the near plane and :math:`n` pixels
a side, a pixel is :math:`2h/n` wide, and the window of columns :math:`[c_0, c_0 + w)` and GL
rows :math:`[y_0, y_0 + r)` has the frustum left :math:`-h + 2h c_0/n`, half-width
:math:`h w/n`, bottom :math:`-h + 2h y_0/n`, top :math:`-h + 2h (y_0 + r)/n`. Outside the
window the hypothesis has no cube pixel, so the mismatch there is the image's own mask pixels,
the same for every hypothesis: the count is exact, at a fraction of the pixels.
"""

from __future__ import annotations

import mujoco
import numpy as np

from executor.perception.localise import colour_masks
from executor.sim.env import Env
from robots.camera import Camera
from robots.scene import BLOCK_SIZE, Scene

#: tiles per side of the offscreen buffer: up to TILES**2 full-frame hypotheses per read
TILES = 7
#: pixels added around a window (the pinhole model's and the rasteriser's rounding)
WINDOW_MARGIN = 2
#: a window of the image: top row, left column, rows, columns (pixels, top-left origin)
Window = tuple[int, int, int, int]
_CUBE_CORNERS = 0.5 * BLOCK_SIZE * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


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
        self._side = side
        self._pinhole = Camera.scene(image_size)

    def _pose(self, block: int, centre: np.ndarray, yaw: float) -> np.ndarray:
        poses = np.zeros((3, 7))
        poses[:, :3] = [[5.0 + i, 5.0, -1.0] for i in range(3)]  # out of view
        poses[:, 3] = 1.0
        poses[block, :3] = centre
        poses[block, 3:] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        return poses

    def full(self) -> Window:
        """The whole image as a window."""
        return 0, 0, self.size, self.size

    def window(self, centres: np.ndarray, yaw: float) -> Window:
        """The smallest window (plus :data:`WINDOW_MARGIN`) that holds the cube, yawed by
        ``yaw``, centred at any point of the convex hull of ``centres`` (N, 3): the bounding box
        of every centre plus every cube corner, projected. Clipped to the image."""
        c, s = np.cos(yaw), np.sin(yaw)
        corners = _CUBE_CORNERS @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        uv = self._pinhole.project(np.asarray(centres, float)[:, None, :] + corners[None]).reshape(-1, 2)
        lo = np.clip(np.floor(uv.min(0)).astype(int) - WINDOW_MARGIN, 0, self.size)
        hi = np.clip(np.ceil(uv.max(0)).astype(int) + WINDOW_MARGIN, 0, self.size)
        if np.any(hi - lo < 1):  # out of view: one pixel (its mismatch is the image's own mask)
            return 0, 0, 1, 1
        return int(lo[1]), int(lo[0]), int(hi[1] - lo[1]), int(hi[0] - lo[0])

    def _narrow(self, window: Window) -> None:
        """Narrow the scene's cameras' frustum to ``window`` (module doc)."""
        row0, col0, rows, cols = window
        y0 = self.size - (row0 + rows)  # OpenGL counts rows from the bottom
        for cam in self._scene.camera:
            bottom, top = cam.frustum_bottom, cam.frustum_top
            px = (top - bottom) / self.size
            left = cam.frustum_center - (cam.frustum_width or 0.5 * (top - bottom))
            cam.frustum_center = left + (col0 + 0.5 * cols) * px
            cam.frustum_width = 0.5 * cols * px
            cam.frustum_bottom, cam.frustum_top = bottom + y0 * px, bottom + (y0 + rows) * px

    def render(self, block: int, q8: np.ndarray, centres: np.ndarray, yaw: float,
               window: Window | None = None) -> list[np.ndarray]:
        """(rows, cols, 3) uint8 images of ``window`` (default: the whole image) with cube
        ``block`` at each of ``centres`` (N, 3) and the robot at ``q8``, rendered into the
        buffer's tiles and read back in one read per buffer."""
        self.env.set_robot(q8)
        self._gl.make_current()
        m, d = self.env.model, self.env.data
        _, _, rows, cols = window = self.full() if window is None else window
        across, down = self._side // cols, self._side // rows
        narrow = window != self.full()
        images = []
        for start in range(0, len(centres), across * down):
            chunk = centres[start:start + across * down]
            for i, c in enumerate(chunk):
                self.env.set_blocks(self._pose(block, c, yaw))
                mujoco.mjv_updateScene(m, d, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL,
                                       self._scene)
                if narrow:
                    self._narrow(window)
                mujoco.mjr_render(mujoco.MjrRect((i % across) * cols, (i // across) * rows, cols, rows),
                                  self._scene, self._ctx)
            used = (len(chunk) + across - 1) // across
            view = np.empty((used * rows, across * cols, 3), np.uint8)
            mujoco.mjr_readPixels(view, None, mujoco.MjrRect(0, 0, across * cols, used * rows), self._ctx)
            # OpenGL's rows run bottom-up: tile i's rows are (i // across) * rows onwards, flipped
            images += [np.flipud(view[(i // across) * rows:(i // across + 1) * rows,
                                      (i % across) * cols:(i % across + 1) * cols]) for i in range(len(chunk))]
        return images

    def mismatches(self, mask: np.ndarray, block: int, q8: np.ndarray, centres: np.ndarray,
                   yaw: float, window: Window | None = None) -> np.ndarray:
        """Per hypothesis in ``centres`` (N, 3): the pixels of the whole image where the rendered
        cube's colour mask and ``mask`` differ, rendered in ``window`` only (default: the
        window of ``centres``, :meth:`window`); outside it the count is ``mask``'s own pixels."""
        centres = np.asarray(centres, float)
        window = self.window(centres, yaw) if window is None else window
        row0, col0, rows, cols = window
        inside = mask[row0:row0 + rows, col0:col0 + cols]
        outside = int(np.count_nonzero(mask)) - int(np.count_nonzero(inside))
        return np.array([np.count_nonzero(colour_masks(img)[block] != inside) + outside
                         for img in self.render(block, q8, centres, yaw, window)])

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
        box = np.stack([g.ravel() for g in np.meshgrid(*[[-h, h] for h in spans], indexing="ij")], 1)
        window = self.window(origin + box @ axes, yaw)  # every hypothesis's cube is inside it

        def evaluate(ss: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            """The points ``ss`` snapped to the lattice inside the span, and their mismatches."""
            keys = [tuple(k) for k in np.round(np.clip(ss, -spans, spans) / fine).astype(int)]
            new = sorted({k for k in keys if k not in seen})
            if new:
                points = np.array(new, float) * fine
                for k, v in zip(new, self.mismatches(mask, block, q8, origin + points @ axes, yaw, window)):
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
