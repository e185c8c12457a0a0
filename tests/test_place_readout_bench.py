"""bench/place_readout.py's split of the role choice by the places' error."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

BENCH = Path(__file__).parents[1] / "bench"
sys.path.insert(0, str(BENCH))  # the script imports bench/_episodes.py, beside it
spec = importlib.util.spec_from_file_location("place_readout_bench", BENCH / "place_readout.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


LOSSES = {bench.LOSS: {"goal_vision": 1.0, "kl": 1e-5}}


def _row(episode, goal, built, loss):
    terms = {"goal_vision": loss, "kl": 0.0}
    return {"episode": episode, "goal": goal, "kind": "perm", "motor_tower": built, **terms}


def test_each_bin_counts_the_episodes_whose_lowest_loss_order_builds_the_goal():
    index = [4, 7, 9]  # dataset indices, not positions
    rows = [_row(4, "RGB", "RGB", 1.0), _row(4, "RGB", "RBG", 2.0),      # right: the goal's order is lowest
            _row(7, "GRB", "GBR", 1.0), _row(7, "GRB", "GRB", 3.0),      # wrong
            _row(9, "BGR", "BGR", 0.5), _row(9, "BGR", "BRG", 0.7),      # right
            {"episode": 7, "goal": "GRB", "kind": "near", "motor_tower": "GRB", "goal_vision": 0.0, "kl": 0.0}]
    bins = bench._by_worst_block(np.array([1.0, 3.0, 9.0]), index,
                                 {"episodes": index, "rows": rows, "candidates": LOSSES})
    assert [b["episodes"] for b in bins] == [1, 1, 1]  # a "near" row is not a role order
    assert [b["argmin_right"] for b in bins] == [1.0, 0.0, 1.0]
    with pytest.raises(SystemExit, match="other episodes"):
        bench._by_worst_block(np.array([1.0, 3.0, 9.0]), index,
                              {"episodes": [0, 1, 2], "rows": rows, "candidates": LOSSES})
