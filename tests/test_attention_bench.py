"""bench/attention.py --detail: what a coarser periphery leaves of the recorded frames."""

import importlib.util
from pathlib import Path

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
