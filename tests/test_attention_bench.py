"""bench/attention.py --detail: what a coarser periphery leaves of the recorded frames."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import vpc
from vpc.synthetic import write_synthetic_dataset

spec = importlib.util.spec_from_file_location("attention_bench", Path(__file__).parents[1] / "bench" / "attention.py")
attention = importlib.util.module_from_spec(spec)
spec.loader.exec_module(attention)


def test_a_coarser_periphery_leaves_more_of_the_frames(tmp_path):
    """At the image's own resolution nothing is left; every halving of the periphery leaves more
    of the frame; the shares are fractions of the frames' pixels."""
    ds = vpc.read_dataset(write_synthetic_dataset(tmp_path / "d.h5", n_episodes=3, T=10, seed=0))
    rows = attention.detail(ds, [0, 1, 2], view=ds.image_size, factors=(1, 2, 4))
    assert [r["periphery_px"] for r in rows] == [ds.image_size, ds.image_size // 2, ds.image_size // 4]
    assert rows[0]["residual_all"] < 1e-9
    assert rows[0]["residual_all"] < rows[1]["residual_all"] < rows[2]["residual_all"]
    assert 0 < rows[1]["moving_pixels"] < 1 and 0 <= rows[1]["block_pixels"] < 1
    assert 0 <= rows[1]["moving_share_of_residual"] <= 1


def test_pursuit_is_one_for_a_window_that_moves_with_the_hand_and_near_zero_for_one_that_does_not():
    rng = np.random.default_rng(0)
    tcp = np.cumsum(rng.normal(size=(3, 40, 2)), axis=1) + 32
    follows = attention.pursuit_of(tcp + (0.0, -13.0), tcp)  # a constant offset: still pursuit
    assert follows[0] == pytest.approx(follows[1]) and follows[2] == pytest.approx(1.0)
    own = attention.pursuit_of(np.cumsum(rng.normal(size=(3, 40, 2)), axis=1), tcp)
    assert abs(own[2]) < 0.2
    still = attention.pursuit_of(np.full_like(tcp, 32.0), tcp)
    assert still[0] == 0 and np.isnan(still[2])


def test_moving_centroids_are_the_moving_pixels_mean_and_few_pixels_are_not_counted():
    moving = np.zeros((1, 2, 16, 16), bool)
    moving[0, 0, 2:6, 10:14] = True  # 16 pixels: rows 2-5 (v), columns 10-13 (u)
    moving[0, 1, 0, 0] = True
    centroid, seen = attention.moving_centroids(moving, least=10)
    assert centroid[0, 0] == pytest.approx([12.0, 4.0]) and seen.tolist() == [[True, False]]


def test_the_place_undoes_the_size_scale_and_reaches_one_at_the_border():
    s = np.array([0.5, 0.25, 0.8])
    alpha = np.stack([s, (1 - s) * np.array([0.0, 1.0, -0.3]), (1 - s) * np.array([-1.0, 0.5, 2.0])], -1)
    p = attention.places(alpha)
    np.testing.assert_allclose(p, [[0.0, -1.0], [1.0, 0.5], [-0.3, 2.0]])
    assert ((np.abs(p) > 0.99).any(-1) == [True, True, True]).all()
    assert not (np.abs(attention.places(np.array([0.5, 0.1, -0.2]))) > 0.99).any()


def test_the_residual_window_goes_to_the_largest_error_and_its_distance_is_to_the_tcp():
    """A faint error everywhere and a strong blob: the window covering the most error is centred
    on the blob whatever its size, the centroid lies between the two, and both distances are
    measured to the TCP."""
    import torch

    r = torch.arange(32.0) + 0.5  # pixel centres
    blob = torch.exp(-((r[None, :] - 8.5) ** 2 + (r[:, None] - 22.5) ** 2) / 4)  # at u = 8.5, v = 22.5
    err = (0.01 + 5 * blob).expand(1, 2, 32, 32)
    tcp = np.array([[[8.5, 22.5], [8.5, 12.5]]])
    out = attention.residual_places(err, tcp, half=3.0, halves=(1, 6))
    assert out["residual_window_px"] == pytest.approx(5.0)  # 0 and 10 px: mean 5
    assert out["residual_window_px_h1"] == pytest.approx(5.0)
    assert out["residual_window_px_h6"] == pytest.approx(5.0)
    assert 0 < out["residual_centroid_px"] - 5.0 < 3.0  # the faint background pulls it off the blob


def test_forcing_windows_that_are_already_centred_changes_nothing_and_restores_the_head():
    """centred_rise: a head whose places are 0 everywhere (its last layer's weights zeroed) is
    already centred, so both rises are 0; afterwards the head is its class's own again, and a
    head that places its windows elsewhere loses something when forced to the centre."""
    import torch

    from vpc.config import VPCConfig
    from vpc.model.network import VPCNetwork

    torch.manual_seed(0)
    cfg = VPCConfig.from_preset("tiny", intention="free")
    model = VPCNetwork.for_data(cfg, np.random.default_rng(0).normal(size=(2, 6, 8)).astype(np.float32)).eval()
    cfg = model.config
    frames = torch.rand(2, 6, 3, cfg.image_size, cfg.image_size) * 2 - 1
    motor = model.encode_joints(torch.zeros(2, 6, 8))
    s0 = model.intention.prior().mu.expand(2, -1)
    with torch.no_grad():
        model.attention_head.net[-1].weight.zero_()
        ro = model.training_rollout(s0, frames, motor)
        out = attention.centred_rise(model, s0, frames, motor, ro)
        assert out == {"centred_frame_rise": pytest.approx(0, abs=1e-6), "centred_motor_rise": pytest.approx(0, abs=1e-6)}
        assert "forward" not in vars(model.attention_head)
        model.attention_head.net[-1].bias[1:] = 2.0  # windows at the bottom right
        ro = model.training_rollout(s0, frames, motor)
        moved = attention.centred_rise(model, s0, frames, motor, ro)
    assert moved["centred_frame_rise"] != 0
