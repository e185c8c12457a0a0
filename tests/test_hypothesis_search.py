"""The closed loop's analysis by synthesis: the hypothesis renderer finds a cube it can see."""

import numpy as np
import pytest

from executor.perception.hypothesis import TILES, HypothesisRenderer
from executor.perception.localise import colour_masks
from robots import panda


@pytest.fixture(scope="module")
def renderer():
    r = HypothesisRenderer(128)
    yield r
    r.close()


def test_tiles_render_what_one_render_does(renderer):
    """A batch larger than one buffer of tiles gives each cube where it was put: the mask of
    each tile is the mask of its own pose (tiles read back in the right order and rows)."""
    centres = np.array([[0.45 + 0.02 * (i % 5), -0.1 + 0.02 * (i // 5), 0.425] for i in range(TILES * TILES + 3)])
    images = renderer.render(0, panda.home(), centres, 0.0)
    assert len(images) == len(centres)
    for i in (0, 6, TILES * TILES - 1, TILES * TILES + 2):  # rows, columns and the second read
        alone = renderer.render(0, panda.home(), centres[i:i + 1], 0.0)[0]  # in the first tile
        a, b = colour_masks(images[i])[0], colour_masks(alone)[0]
        assert a.sum() > 20 and np.count_nonzero(a != b) <= 2, i
    assert np.count_nonzero(colour_masks(images[0])[0] != colour_masks(images[6])[0]) > 20


def test_search_finds_the_cube_within_a_millimetre_or_two(renderer):
    true = np.array([0.52, 0.03, 0.425])
    image = renderer.render(1, panda.home(), true[None], 0.0)[0]
    xy = np.eye(3)[:2]
    found, best, worst = renderer.search(image, 1, panda.home(), true + [0.017, -0.012, 0.0], xy, span=0.03)
    assert np.linalg.norm(found[:2] - true[:2]) < 0.002
    assert best <= 2 and worst - best > 16  # the image tells where it is (the closed loop's contrast)


def test_a_window_counts_what_the_whole_image_does(renderer):
    """Rendering only the window where the cube can be gives the full frame's mismatch (to the
    rasteriser's 0-2 edge pixels), and the window holds every hypothesis's whole cube."""
    true = np.array([0.5, -0.04, 0.425])
    image = renderer.render(2, panda.home(), true[None], 0.3)[0]
    mask = colour_masks(image)[2]
    g = np.stack(np.meshgrid(np.linspace(-0.03, 0.03, 5), np.linspace(-0.03, 0.03, 5), indexing="ij"), -1)
    centres = true + np.c_[g.reshape(-1, 2), np.zeros(25)]
    window = renderer.window(centres, 0.3)
    row0, col0, rows, cols = window
    assert rows * cols < 0.25 * renderer.size ** 2  # a fraction of the pixels
    for full in renderer.render(2, panda.home(), centres, 0.3):
        cube = colour_masks(full)[2]
        assert cube.sum() > 20 and cube.sum() == cube[row0:row0 + rows, col0:col0 + cols].sum()
    narrow = renderer.mismatches(mask, 2, panda.home(), centres, 0.3, window)
    whole = renderer.mismatches(mask, 2, panda.home(), centres, 0.3, renderer.full())
    assert np.abs(narrow - whole).max() <= 2 and whole.max() > 100
