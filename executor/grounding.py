"""Grounding: localise the R, G, B cubes in a camera image (never from simulator state).

Colour segmentation (a channel dominating the other two) gives each cube's pixel centroid;
its camera ray meets the horizontal plane through the cube centres (table top + half a cube)
at the cube's position. At 64x64 a pixel spans ~1 cm on the table, so expect ~0.5-1 cm error.
"""

from __future__ import annotations

import numpy as np

from robots.camera import Camera
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, TABLE_TOP


class LocalisationError(ValueError):
    """A block could not be found in the image."""


def colour_masks(image: np.ndarray, dominance: float = 1.5, min_value: int = 70) -> np.ndarray:
    """(3, H, W) boolean masks of red, green and blue pixels in an (H, W, 3) uint8 image."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[-1] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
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
