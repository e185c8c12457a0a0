"""Camera model and block localisation from rendered images."""

import numpy as np
import pytest

from executor.sim.env import Env
from executor.perception.localise import LocalisationError, localise_blocks
from robots.camera import Camera
from robots.scene import Scene


def test_projection_round_trip():
    cam = Camera.scene()
    pts = np.random.default_rng(0).uniform([0.3, -0.2, 0.0], [0.7, 0.2, 0.2], size=(50, 3))
    uv = cam.project(pts)
    back = cam.backproject_to_plane(uv, 0.0)
    assert np.allclose(cam.project(back), uv, atol=1e-9)


def test_projection_matches_the_renderer():
    env = Env(image_size=128)
    cam = Camera.scene(128)
    env.reset(Scene(cells=[[0, 0], [9, 9], [4, 5]], split="train"))
    img = env.render()
    from executor.perception.localise import colour_masks

    for i, m in enumerate(colour_masks(img)):
        vs, us = np.nonzero(m)
        assert np.linalg.norm(cam.project(env.blocks()[i, :3]) - [us.mean() + 0.5, vs.mean() + 0.5]) < 2.0


def test_localisation_error_on_rendered_scenes():
    env = Env()
    errs = []
    for seed in range(20):
        scene = Scene.sample("test", seed=seed)
        env.reset(scene)
        est = localise_blocks(env.render())
        errs.append(np.linalg.norm(est[:, :2] - scene.blocks[:, :2], axis=1))
    errs = np.concatenate(errs)
    assert errs.mean() < 0.01 and errs.max() < 0.02, (errs.mean(), errs.max())


def test_missing_block_is_an_error():
    img = np.full((64, 64, 3), 200, np.uint8)
    with pytest.raises(LocalisationError, match="block R not found"):
        localise_blocks(img)
    with pytest.raises(ValueError, match="uint8"):
        localise_blocks(img.astype(float))
