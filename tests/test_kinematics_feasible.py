"""make_feasible(): check -> refine -> smooth -> check on plans with one defect each."""

import numpy as np
import pytest

from kinematics import check, keyframe_shifts, make_feasible, refine
from kinematics.synthetic import DEFECTS, pick_and_place_plan, with_defect
from robots.scene import CONTROL_DT, Scene


def _assert_feasible_and_keyframes_kept(bad, scene, label):
    traj, rep = make_feasible(bad, scene)
    assert rep.ok, f"{label}:\n{rep}"
    assert traj.is_uniform(CONTROL_DT) and len(traj) == len(bad.resample(CONTROL_DT))
    assert check(traj, scene).ok  # the report is the report of the returned trajectory
    up = bad.resample(CONTROL_DT)
    infeasible = set(check(up, scene).infeasible_poses())
    shifts = [s for s in keyframe_shifts(up, traj) if s.index_in not in infeasible]
    assert len(shifts) >= 3, f"{label}: the input should be feasible at most keyframes"
    worst = max(s.displacement for s in shifts)
    print(f"\n{label}: keyframe TCP displacement max {1000 * worst:.3f} mm; "
          f"{[n for n in rep.notes if n.startswith('make_feasible')][0]}")
    assert worst < 0.005
    assert all(s.index_out is not None and abs(s.index_out - s.index_in) <= 2 for s in shifts)
    # and at the coarse input's own keyframe waypoints (first waypoint after the gripper event)
    bad_in = set(check(bad, scene).infeasible_poses())
    coarse = [s for s in keyframe_shifts(bad, traj) if s.index_in not in bad_in]
    assert len(coarse) >= 3 and max(s.displacement for s in coarse) < 0.005
    return traj, rep


def test_clean_plan(plan, scene):
    traj, rep = _assert_feasible_and_keyframes_kept(plan, scene, "clean")
    assert any("input (50 waypoints): feasible" in n for n in rep.notes)
    assert any("smoothing ok" in n for n in rep.notes)


@pytest.mark.parametrize("defect", DEFECTS)
def test_each_defect_is_repaired(plan, scene, defect):
    bad, _ = with_defect(plan, scene, defect)
    assert not check(bad, scene).ok
    _assert_feasible_and_keyframes_kept(bad, scene, defect)


def test_failed_smoothing_returns_the_refined_trajectory_and_says_so(plan, scene):
    bad, _ = with_defect(plan, scene, "below_table")
    traj, rep = make_feasible(bad, scene, smooth_kw={"max_iter": 2})
    up = bad.resample(CONTROL_DT)
    assert np.array_equal(traj.q, refine(up, scene).q)  # unsmoothed, never garbage
    assert any("Maximum_Iterations_Exceeded" in n for n in rep.notes)
    assert any("smoothing failed" in n for n in rep.notes)
    assert not rep.ok and "acceleration" in rep.counts()  # so it is not executed


def test_a_later_round_that_fails_keeps_the_round_that_solved(plan, scene, monkeypatch):
    """A collision-cut round whose problem is infeasible must not throw away the smoothed
    trajectory of the round before it (and the report is that trajectory's)."""
    import kinematics.feasible as feasible

    bad, _ = with_defect(plan, scene, "below_table")
    real, calls, outputs = feasible.smooth, [], []

    def first_round_only(*a, **kw):
        calls.append(len(kw.get("cuts") or []))
        traj, info = real(*a, **kw)
        outputs.append(traj)
        return (traj, info) if len(calls) == 1 else (a[0], info._replace(success=False, status="forced"))

    monkeypatch.setattr(feasible, "smooth", first_round_only)
    # a repair margin so large that round 1 always asks for a second, cut round
    traj, rep = make_feasible(bad, scene, repair_margin=0.025, max_rounds=3, time_budget=float("inf"))
    assert len(calls) == 2 and calls[1] > 0
    assert np.array_equal(traj.q, outputs[0].q)  # round 1's smoothed trajectory, not the refined input
    assert any("returning round 1's trajectory" in n for n in rep.notes)
    assert rep.ok == check(traj, scene).ok


def test_no_round_starts_that_the_budget_cannot_pay_for(plan, scene, monkeypatch):
    """With less of the budget left than the last round took, no further round starts (a
    cut round costs at least as much as the round before), and the report says so."""
    import time

    import kinematics.feasible as feasible

    bad, _ = with_defect(plan, scene, "below_table")
    real, calls = feasible.smooth, []

    def slow(*a, **kw):
        calls.append(kw["max_wall_time"])
        time.sleep(2.2)  # a round of over 2.2 s (with its check) in a budget of 4 s
        return real(*a, **kw)

    monkeypatch.setattr(feasible, "smooth", slow)
    _, rep = make_feasible(bad, scene, repair_margin=0.025, max_rounds=4, time_budget=4.0)
    assert len(calls) == 1, rep.notes
    assert any("less than the last round's" in n for n in rep.notes)


@pytest.mark.slow
def test_success_rate_on_more_scenes_and_goals():
    """16 scenes x (clean + 5 defects): every clean plan and >= 90 % of the defective ones
    come out feasible with the keyframes kept; every failure is reported as NOT FEASIBLE.
    Known failure mode: a detour through a block right before a grasp, after which the
    local (differential-IK) repair cannot rejoin the approach before the grasp keyframe."""
    results = []
    for seed in range(1, 9):
        for goal in ("RGB", "GBR"):
            scene = Scene.sample("train", seed=seed)
            plan = pick_and_place_plan(scene, goal)
            _assert_feasible_and_keyframes_kept(plan, scene, f"seed {seed} {goal} clean")
            for defect in DEFECTS:
                bad, k = with_defect(plan, scene, defect)
                assert k in check(bad, scene).indices()
                try:
                    _assert_feasible_and_keyframes_kept(bad, scene, f"{seed} {goal} {defect}")
                    results.append(True)
                except AssertionError as e:
                    traj, rep = make_feasible(bad, scene)
                    assert not rep.ok or "keyframe" in str(e)  # failures are not hidden
                    print(f"FAILED seed {seed} {goal} {defect}: {rep.counts()}")
                    results.append(False)
    rate = float(np.mean(results))
    print(f"\nmake_feasible success on defective plans: {sum(results)}/{len(results)} = {rate:.0%}")
    assert rate >= 0.9
