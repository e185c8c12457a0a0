"""Localisation: the R, G, B cubes in a camera image (never from simulator state).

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
