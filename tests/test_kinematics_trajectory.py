"""JointTrajectory: validation (one typed ValueError per kind of bad input), resampling,
grasp/release keyframes."""

import numpy as np
import pytest

from kinematics import (JointTrajectory, NonFiniteTrajectoryError, TimeOrderError,
                        TrajectoryError, TrajectoryShapeError, check)
from robots import panda
from robots.scene import Scene


def _q(n=5):
    return np.tile(panda.home(), (n, 1))


@pytest.mark.parametrize("times, q, match", [
    (np.arange(5.0), np.zeros((5, 7)), r"shape \(N, 8\)"),
    (np.arange(5.0), np.zeros((5, 8, 10)), r"shape \(N, 8\)"),
    (np.arange(5.0)[:, None], _q(), r"1-D array"),
    (np.arange(4.0), _q(5), r"4 entries but q has 5 rows"),
    (np.arange(1.0), _q(1), r"at least 2 waypoints"),
])
def test_wrong_shapes_raise_shape_error(times, q, match):
    with pytest.raises(TrajectoryShapeError, match=match) as e:
        JointTrajectory(times, q)
    assert isinstance(e.value, ValueError) and isinstance(e.value, TrajectoryError)


def test_nans_raise_non_finite_error_naming_waypoint_and_joint():
    q = _q()
    q[3, 1] = np.nan
    with pytest.raises(NonFiniteTrajectoryError, match=r"waypoint\(s\) \[3\].*panda_joint2") as e:
        JointTrajectory(np.arange(5.0), q)
    assert isinstance(e.value, ValueError)
    t = np.arange(5.0)
    t[2] = np.inf
    with pytest.raises(NonFiniteTrajectoryError, match="times contains NaN/inf"):
        JointTrajectory(t, _q())


@pytest.mark.parametrize("times", [[0, 1, 1, 2, 3], [0, 1, 3, 2, 4], [4, 3, 2, 1, 0]])
def test_non_increasing_times_raise_time_order_error(times):
    with pytest.raises(TimeOrderError, match="strictly increasing") as e:
        JointTrajectory(np.asarray(times, float), _q())
    assert isinstance(e.value, ValueError)


def test_arrays_are_copied_and_read_only():
    q = _q()
    tr = JointTrajectory(np.arange(5.0), q)
    q[0, 0] = 1.0
    assert tr.q[0, 0] == panda.home()[0]
    with pytest.raises(ValueError):
        tr.q[0, 0] = 2.0


def test_check_refuses_raw_arrays():
    with pytest.raises(TypeError, match="JointTrajectory"):
        check(_q(), Scene.sample("train", seed=0))


def test_resample_upsamples_to_the_control_rate_and_keeps_waypoints():
    rng = np.random.default_rng(0)
    lo, hi = panda.joint_ranges().T
    coarse = JointTrajectory(np.linspace(0.0, 17.2, 50), rng.uniform(lo, hi, (50, 8)))
    up = coarse.resample(0.02)
    assert len(up) == 861 and up.is_uniform(0.02)
    assert up.times[0] == 0.0 and abs(up.times[-1] - 17.2) < 1e-9
    # every sample lies on the piecewise-linear interpolant of the waypoints
    k = np.searchsorted(coarse.times, up.times, side="right").clip(1, 49)
    s = (up.times - coarse.times[k - 1]) / (coarse.times[k] - coarse.times[k - 1])
    expected = coarse.q[k - 1] + s[:, None] * (coarse.q[k] - coarse.q[k - 1])
    assert np.allclose(up.q, expected, atol=1e-12)
    assert np.allclose(up.q[[0, -1]], coarse.q[[0, -1]])
    # linear interpolation stays inside the joint ranges
    assert np.all(up.q >= lo - 1e-12) and np.all(up.q <= hi + 1e-12)
    # a duration that is not a multiple of dt keeps the final waypoint
    odd = JointTrajectory([0.0, 0.05], _q(2)).resample(0.02)
    assert np.allclose(odd.times, [0.0, 0.02, 0.04, 0.05])


def test_keyframes_from_the_gripper_channel_with_hysteresis():
    t = np.arange(0, 10.0, 0.02)
    g = np.where((t > 2) & (t < 5), 0.049, 0.08)  # close at 2 s, open at 5 s (measured openings)
    g = g + 0.004 * np.sin(40 * t)  # chatter smaller than the hysteresis band +-2.5 mm
    q = np.tile(panda.home(), (len(t), 1))
    q[:, 7] = g
    kf = JointTrajectory(t, q).keyframes()
    assert [k.kind for k in kf] == ["grasp", "release"]
    assert abs(kf[0].time - 2.0) <= 0.03 and abs(kf[1].time - 5.0) <= 0.03
    # commanded openings (0 = closed) give the same events
    q[:, 7] = np.where((t > 2) & (t < 5), 0.0, 0.08)
    assert [(k.kind, k.index) for k in JointTrajectory(t, q).keyframes()] == \
        [("grasp", 101), ("release", 250)]


def test_velocities_and_accelerations_are_finite_differences():
    t = np.array([0.0, 0.1, 0.3, 0.4])
    q = np.zeros((4, 8))
    q[:, 0] = [0.0, 0.1, 0.5, 0.5]
    tr = JointTrajectory(t, q)
    assert np.allclose(tr.velocities()[:, 0], [1.0, 2.0, 0.0])
    assert np.allclose(tr.accelerations()[:, 0], [(2.0 - 1.0) / 0.15, (0.0 - 2.0) / 0.15])


def test_check_rejects_a_scene_without_block_positions():
    from types import SimpleNamespace

    from kinematics import SceneMismatchError

    tr = JointTrajectory(np.arange(5.0), _q())
    with pytest.raises(SceneMismatchError, match=r"\(3, 3\)") as e:
        check(tr, SimpleNamespace(blocks=np.zeros((2, 3)), table_top=0.0))
    assert isinstance(e.value, ValueError)
