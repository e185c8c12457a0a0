"""kinematics: check, refine (mink) and smooth (casadi) joint plans of the Panda.

Typical use::

    from kinematics import JointTrajectory, check, make_feasible
    plan = JointTrajectory(times, q)            # q: (N, 8) = 7 arm joints (rad) + gripper (m)
    report = check(plan, scene)                 # limits, self-collision, table/blocks
    traj, report = make_feasible(plan, scene)   # 50 Hz, refined + smoothed, re-checked
    if not report.ok: ...                       # never execute an infeasible plan silently

Names are imported lazily, so ``import kinematics.ik`` does not pull in casadi or coal.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "JointTrajectory": "trajectory", "Keyframe": "trajectory",
    "check": "check", "Report": "check", "Violation": "check", "KINDS": "check",
    "refine": "refine",
    "smooth": "smooth", "SmoothInfo": "smooth",
    "make_feasible": "feasible", "keyframe_shifts": "feasible", "KeyframeShift": "feasible",
    "CONTROL_DT": "feasible",
    "SymbolicFK": "symbolic_fk",
    "KinematicsError": "errors", "TrajectoryError": "errors", "TrajectoryShapeError": "errors",
    "NonFiniteTrajectoryError": "errors", "TimeOrderError": "errors",
    "SceneMismatchError": "errors",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f"kinematics.{_EXPORTS[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'kinematics' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
