"""bench/grasp_in_goal.py: the goal term of a simulated final frame, and the grasps it shifts."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).parents[1] / "bench"
sys.path.insert(0, str(BENCH))  # the script imports bench/planning_loss.py, beside it
spec = importlib.util.spec_from_file_location("grasp_in_goal_bench", BENCH / "grasp_in_goal.py")
bench = importlib.util.module_from_spec(spec)
spec.loader.exec_module(bench)


def test_the_goal_term_is_the_planning_losss_and_weighs_the_block_pixels():
    goal = np.full((64, 64, 3), 128, np.uint8)
    goal[30:34, 30:34] = (220, 30, 30)  # a red block
    assert bench.goal_terms(goal, goal, 20.0) == 0.0
    moved = np.full_like(goal, 128)
    moved[30:34, 34:38] = (220, 30, 30)  # the block 4 px to the right
    grey = goal.copy()
    grey[0:4, 0:4] = 60  # the same number of changed pixels on the table, far from any block
    assert bench.goal_terms(moved, goal, 0.0) > 0
    assert bench.goal_terms(moved, goal, 20.0) > 5 * bench.goal_terms(moved, goal, 0.0)  # block pixels weigh 21x
    assert bench.goal_terms(grey, goal, 20.0) == bench.goal_terms(grey, goal, 0.0)  # table pixels weigh 1


def test_only_the_grasps_are_shifted_within_the_largest_shift():
    rng = np.random.default_rng(0)
    kinds = ["grasp", "release", "grasp", "release"]
    for _ in range(50):
        s = bench.grasp_shifts(rng, 4, kinds, 0.03)
        assert np.all(s[[1, 3]] == 0) and np.all(s[:, 2] == 0)
        assert np.all(np.linalg.norm(s[[0, 2], :2], axis=1) <= 0.03 + 1e-12)


def test_one_scene_end_to_end(tmp_path, monkeypatch):
    out = tmp_path / "g.json"
    monkeypatch.setattr(sys, "argv", ["grasp_in_goal.py", "--scenes", "1", "--shifts", "2", "--json", str(out)])
    assert bench.main() == 0
    d = json.loads(out.read_text())
    assert [r["plan"] for r in d["rows"]] == [0, 1, 2]
    assert d["rows"][0]["grasp_error_cm"] == 0.0 and all(r["grasp_error_cm"] > 0 for r in d["rows"][1:])
    for r in d["rows"]:  # an executed plan is scored on its own final frame, an infeasible one not at all
        assert (r["goal_term"] is None) == (not r["executed"]) == (r["final_pose_cm"] is None)
    assert all(r["final_pose_cm"] >= 0 for r in d["rows"] if r["executed"]) and "rho_final_pose_cm_all" in d


def test_the_models_plans_are_simulated_and_executed(tmp_path, monkeypatch):
    """--run: the encoder's intention is plan 0, each row holds the model's L_p of its plan, and
    the plan's grasp error is the plan's own (the encoder's, as the planner scores it)."""
    from executor.sim.collect import collect

    data = tmp_path / "val.h5"
    collect("test", 1, 2, data, workers=1, progress=False)
    out = tmp_path / "m.json"
    run = str(BENCH.parent / "runs" / "shipped")
    monkeypatch.setattr(sys, "argv", ["grasp_in_goal.py", "--run", run, "--data", str(data), "--scenes", "1",
                                      "--shifts", "2", "--threads", "1", "--json", str(out)])
    assert bench.main() == 0
    d = json.loads(out.read_text())
    assert [r["plan"] for r in d["rows"]] == [0, 1, 2] and d["run"].endswith("shipped")
    assert all(np.isfinite(r["model_lp"]) and r["executed"] for r in d["rows"])
    assert len({r["model_lp"] for r in d["rows"]}) == 3  # the samples are other plans than the encoder's
    assert d["plan0_grasp_cm"] == d["rows"][0]["grasp_error_cm"]
