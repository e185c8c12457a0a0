"""Grounding: localise the R, G, B cubes in a camera image (never from simulator state).

Colour segmentation (a channel dominating the other two) gives each cube's pixel centroid;
its camera ray meets the horizontal plane through the cube centres (table top + half a cube)
at the cube's position. At 64x64 a pixel spans ~1 cm on the table, so expect ~0.5-1 cm error.

:func:`perceive_scene` wraps that estimate as the scene model (:class:`robots.scene.PerceivedScene`)
that every stage before execution works with: grounding, goal identification and kinematics.
"""

from __future__ import annotations

import numpy as np

from executor.errors import LocalisationError
from robots.camera import Camera
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, TABLE_TOP, PerceivedScene


def colour_masks(image: np.ndarray, dominance: float = 1.5, min_value: int = 70) -> np.ndarray:
    """(3, H, W) boolean masks of red, green and blue pixels in an (H, W, 3) uint8 image."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
        raise LocalisationError(f"expected an (H, W, 3) uint8 RGB image, got {img.shape} {img.dtype}; "
                                "pass a camera frame such as Env.render()")
    x = img.astype(float) + 1.0
    masks = []
    for ch in range(3):
        o = [i for i in range(3) if i != ch]
        masks.append((x[..., ch] > min_value) & (x[..., ch] > dominance * x[..., o[0]])
                     & (x[..., ch] > dominance * x[..., o[1]]))
    return np.stack(masks)


def localise_blocks(image: np.ndarray, camera: Camera | None = None,
                    table_top: float = TABLE_TOP, min_pixels: int = 3) -> np.ndarray:
    """(3, 3) R, G, B centre positions (m, world frame) estimated from one image of cubes
    resting on the table."""
    img = np.asarray(image)
    camera = camera or Camera.scene(img.shape[0])
    out = np.zeros((3, 3))
    for i, m in enumerate(colour_masks(img)):
        vs, us = np.nonzero(m)
        if len(us) < min_pixels:
            raise LocalisationError(f"block {BLOCK_NAMES[i]} not found in the image "
                                    f"({len(us)} {BLOCK_NAMES[i]} pixels)")
        uv = np.array([us.mean() + 0.5, vs.mean() + 0.5])
        out[i] = camera.backproject_to_plane(uv, table_top + BLOCK_SIZE / 2)
    return out


def perceive_scene(image: np.ndarray, camera: Camera | None = None,
                   table_top: float = TABLE_TOP) -> PerceivedScene:
    """The scene model the robot plans and checks its motion in: the blocks localised in
    ``image`` (:func:`localise_blocks`, the first camera frame before the robot moves) and the
    known table height. What the robot may know: this image, its joint readings and the
    workcell's fixed geometry; never the simulator's block poses.

    Raises:
        LocalisationError: a block is not seen in the image (the robot does not know where
            it is, so there is nothing to plan the motion around).
    """
    return PerceivedScene(localise_blocks(image, camera, table_top), table_top,
                          source="localise_blocks(first camera frame)")


def read_tower(image: np.ndarray, camera: Camera | None = None, table_top: float = TABLE_TOP,
               min_pixels: int = 3, max_offset_m: float = 0.03) -> str | None:
    """The order, base first (e.g. "GBR"), of the tower of three cubes that ``image`` shows,
    or None when it shows none.

    A tower: each of R, G, B found by :func:`colour_masks` (at least ``min_pixels``); ordered
    from the lowest in the image (the base) up, the bottom edge of each one's pixels, cast onto
    the plane of its level's bottom (table + level cubes), lies within ``max_offset_m`` of the
    base's. (A cube stacked on another casts its bottom edge onto the other's top; cubes
    standing apart on the table, at the grids' minimum distance, come out several times
    ``max_offset_m`` apart.)
    """
    img = np.asarray(image)
    camera = camera or Camera.scene(img.shape[0])
    blobs = []
    for m in colour_masks(img):
        vs, us = np.nonzero(m)
        if len(us) < min_pixels:
            return None
        blobs.append((float(vs.mean()), np.array([us.mean() + 0.5, vs.max() + 1.0])))
    order = sorted(range(3), key=lambda i: -blobs[i][0])
    xy = [camera.backproject_to_plane(blobs[i][1], table_top + level * BLOCK_SIZE)[:2]
          for level, i in enumerate(order)]
    if max(float(np.linalg.norm(p - xy[0])) for p in xy[1:]) > max_offset_m:
        return None
    return "".join(BLOCK_NAMES[i] for i in order)


class HypothesisRenderer:
    """Analysis by synthesis: the scene *model* rendered with the robot at its measured joints
    and one cube at a hypothesised pose (the other cubes out of view), compared pixel by pixel
    with a camera image. Handles occlusion by the hand and fingers exactly, which a colour
    centroid cannot. Reads no simulator state: only the model, the camera and the joints."""

    def __init__(self, image_size: int = 64):
        from executor.env import Env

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


def _park_scene():
    from robots.scene import Scene

    return Scene.sample("test", seed=0)
