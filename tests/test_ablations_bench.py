"""bench/ablations.py's own measures: the block-mask distance and the paired bootstrap interval."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from robots.scene import BLOCK_NAMES

_spec = importlib.util.spec_from_file_location("ablations", Path(__file__).parents[1] / "bench" / "ablations.py")
ablations = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ablations)


def _frame(places: dict[str, tuple[int, int]]) -> np.ndarray:
    """A grey 64 px frame with saturated 4 px squares of the named colours at (row, col)."""
    img = np.full((64, 64, 3), 128, np.uint8)
    for name, (r, c) in places.items():
        colour = np.zeros(3, np.uint8)
        colour[BLOCK_NAMES.index(name)] = 230
        img[r:r + 4, c:c + 4] = colour
    return img


def test_block_mask_distance_is_zero_in_place_and_grows_as_blocks_move_or_vanish():
    true = np.stack([_frame({"R": (10, 10), "G": (30, 30), "B": (50, 20)})] * 3)
    assert ablations.block_mask_distance(true, true) == pytest.approx(0.0)
    half = np.stack([_frame({"R": (10, 12), "G": (30, 30), "B": (50, 20)})] * 3)  # R 2 px off
    gone = np.stack([_frame({"G": (30, 30), "B": (50, 20)})] * 3)  # R not drawn
    d_half, d_gone = ablations.block_mask_distance(half, true), ablations.block_mask_distance(gone, true)
    assert 0 < d_half < d_gone
    assert d_gone == pytest.approx(1 / 3)  # one of three colours lost in every frame


def test_paired_interval_covers_the_true_difference_and_excludes_zero_for_a_clear_effect():
    rng = np.random.default_rng(1)
    a = rng.normal(0, 1, 45)
    b = a + 0.5 + rng.normal(0, 0.2, 45)  # paired: the episodes' spread cancels
    d = ablations.paired_interval(a, b)
    assert d["n"] == 45 and d["lo"] < 0.5 < d["hi"] and d["lo"] > 0
    same = ablations.paired_interval(a, a.copy())
    assert same["mean"] == 0 and same["lo"] == 0 == same["hi"]
    a[3] = np.nan  # an episode a metric is undefined for is left out of the pairs
    assert ablations.paired_interval(a, b)["n"] == 44


def test_the_summary_pairs_every_run_with_the_first():
    rows = {"p": [{"episode": 0, "dtw": 1.0}, {"episode": 1, "dtw": 2.0}],
            "q": [{"episode": 0, "dtw": 2.0}, {"episode": 1, "dtw": 3.5}]}
    s = ablations.summary(rows)
    assert "minus_p" not in s["p"]["dtw"]
    assert s["q"]["dtw"]["minus_p"]["mean"] == pytest.approx(1.25)
    assert "diff +1.25" in ablations.table(s) and "q (2 episodes)" in ablations.table(s)


def test_runs_are_named_once_each_with_their_protocol():
    assert ablations.parse_runs(["p=runs/a", "d=runs/c", "d_er=runs/c@paper"]) == [
        ("p", "runs/a", "default"), ("d", "runs/c", "default"), ("d_er", "runs/c", "paper")]
    for bad in (["runs/a"], ["=runs/a"], ["p="], ["p=runs/a@fast"]):
        with pytest.raises(ValueError, match="NAME=RUN or NAME=RUN@paper"):
            ablations.parse_runs(bad)
    with pytest.raises(ValueError, match="names must differ"):
        ablations.parse_runs(["p=runs/a", "p=runs/a@paper"])


def test_the_summary_pairs_rows_by_episode_not_by_position():
    rows = {"p": [{"episode": 0, "dtw": 1.0}, {"episode": 1, "dtw": 2.0}, {"episode": 2, "dtw": 5.0}],
            "q": [{"episode": 2, "dtw": 6.0}, {"episode": 0, "dtw": 1.5}]}  # a subset, in another order
    s = ablations.summary(rows)
    d = s["q"]["dtw"]["minus_p"]
    assert d["n"] == 2 and d["mean"] == pytest.approx(0.75) and s["q"]["episodes"] == 2


def test_an_interrupted_report_is_reused_per_episode_for_the_same_data_seed_and_execution(tmp_path):
    path = str(tmp_path / "report.json")
    specs = [("p", "runs/a", "default"), ("d_er", "runs/c", "paper")]
    rows = {"p": [{"episode": 0, "dtw": 1.0, "success_raw": 1.0}, {"episode": 3, "dtw": 2.0}]}
    ablations.save(path, "data/test.h5", [0, 3, 5], 0, specs, rows)  # d_er not measured yet
    assert list(tmp_path.glob("*.tmp")) == []  # written atomically: no temporary file left
    got = ablations.reusable(path, "data/test.h5", 0, execute=False)
    assert got == {"p": (("runs/a", "default"), {0: rows["p"][0], 3: rows["p"][1]})}
    executed = ablations.reusable(path, "data/test.h5", 0, execute=True)
    assert list(executed["p"][1]) == [0]  # episode 3 was not executed: it is planned again
    assert ablations.reusable(path, "data/val.h5", 0, execute=False) == {}  # other split
    assert ablations.reusable(path, "data/test.h5", 1, execute=False) == {}  # other seed
    assert ablations.reusable(str(tmp_path / "none.json"), "data/test.h5", 0, execute=False) == {}


def test_shards_are_united_per_run_and_episode_and_a_name_keeps_one_run(tmp_path):
    specs = [("d_er", "runs/c", "paper")]
    ablations.save(str(tmp_path / "a.json"), "data/test.h5", [0, 1], 0, specs,
                   {"d_er": [{"episode": 0, "dtw": 1.0}, {"episode": 1, "dtw": 2.0}]})
    ablations.save(str(tmp_path / "b.json"), "data/test.h5", [5], 0, specs, {"d_er": [{"episode": 5, "dtw": 3.0}]})
    got = ablations.merged([str(tmp_path / "a.json"), str(tmp_path / "b.json")], "data/test.h5", 0, False)
    assert got["d_er"][0] == ("runs/c", "paper") and sorted(got["d_er"][1]) == [0, 1, 5]
    ablations.save(str(tmp_path / "c.json"), "data/test.h5", [7], 0, [("d_er", "runs/other", "paper")],
                   {"d_er": [{"episode": 7, "dtw": 3.0}]})
    with pytest.raises(ValueError, match="d_er is"):
        ablations.merged([str(tmp_path / "a.json"), str(tmp_path / "c.json")], "data/test.h5", 0, False)
