"""kinematics: check, refine (mink) and smooth (casadi) joint plans of the Panda.

Typical use::

    from kinematics import JointTrajectory, check, make_feasible
    plan = JointTrajectory(times, q)            # q: (N, 8) = 7 arm joints (rad) + gripper (m)
    report = check(plan, scene)                 # limits, self-collision, table/blocks
    traj, report = make_feasible(plan, scene)   # 50 Hz, refined + smoothed, re-checked
    if not report.ok: ...                       # never execute an infeasible plan silently

``scene`` is a scene model (:class:`robots.scene.SceneModel`: the blocks' centres and the table
height): what the caller knows of the world, nothing more is read. The executor passes the
blocks perceived in the first camera image (:class:`robots.scene.PerceivedScene`), never the
simulator's state.

As in mink, the functions ``check``, ``refine`` and ``smooth`` shadow their modules of the
same name on the package; import other names from the modules
(``from kinematics.check import POSE_KINDS``).
"""

from kinematics.errors import (KinematicsError, NonFiniteTrajectoryError, SceneMismatchError,
                               TimeOrderError, TrajectoryError, TrajectoryShapeError)
from kinematics.trajectory import JointTrajectory, Keyframe
from kinematics.symbolic_fk import SymbolicFK
from kinematics.check import KINDS, Report, Violation, check
from kinematics.refine import refine
from kinematics.smooth import SmoothInfo, smooth
from kinematics.feasible import KeyframeShift, keyframe_shifts, make_feasible

__all__ = [
    "JointTrajectory", "Keyframe", "check", "Report", "Violation", "KINDS", "refine", "smooth",
    "SmoothInfo", "make_feasible", "keyframe_shifts", "KeyframeShift",
    "SymbolicFK", "KinematicsError", "TrajectoryError", "TrajectoryShapeError",
    "NonFiniteTrajectoryError", "TimeOrderError", "SceneMismatchError",
]
