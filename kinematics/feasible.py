"""The whole repair pipeline: check -> resample -> refine -> smooth -> check.

:func:`make_feasible` returns the trajectory on the control-rate grid and the final
:class:`~kinematics.check.Report`, whose ``notes`` tell the story (input verdict, repaired
waypoints, solver status, keyframe displacement). If smoothing makes a waypoint collide
(it cuts corners), the tracking weight around it is raised and the smoothing repeated; if
the solver fails, the refined but unsmoothed trajectory is returned and the report says
so. The caller decides what to do with a report that is not ok: never execute it silently.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from kinematics.check import Report, check
from kinematics.collision_model import build_collision_world
from kinematics.refine import refine
from kinematics.smooth import SmoothInfo, smooth
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import Scene

CONTROL_DT = 0.02  # s, 50 Hz: the executor's control period (executor.env.CONTROL_DT)


class KeyframeShift(NamedTuple):
    """How far the TCP moved at one keyframe (m), input vs output, at the input's keyframe
    time; ``index_out`` is where the output's own keyframe of that kind lies."""

    kind: str
    index_in: int
    index_out: int | None
    displacement: float


def keyframe_shifts(reference: JointTrajectory, output: JointTrajectory) -> list[KeyframeShift]:
    """TCP displacement at each keyframe of ``reference`` when ``output`` (same time grid or
    not: it is interpolated) replaces it. Keyframes are matched in order."""
    from kinematics.collision_model import _panda

    pm = _panda()
    kin, kout = reference.keyframes(), output.keyframes()
    out = []
    for n, kf in enumerate(kin):
        p_in = pm.tcp_pose(reference.q[kf.index])[:3, 3]
        p_out = pm.tcp_pose(output.at(kf.time))[:3, 3]
        match = kout[n].index if n < len(kout) and kout[n].kind == kf.kind else None
        out.append(KeyframeShift(kf.kind, kf.index, match, float(np.linalg.norm(p_out - p_in))))
    return out


def _windows(indices: list[int], n: int, half: int) -> np.ndarray:
    mask = np.zeros(n, dtype=bool)
    for i in indices:
        mask[max(0, i - half):i + half + 1] = True
    return mask


def make_feasible(traj: JointTrajectory, scene: Scene, dt: float = CONTROL_DT, *,
                  max_rounds: int = 3, weight_boost: float = 30.0, boost_window: float = 0.3,
                  refine_kw: dict | None = None, smooth_kw: dict | None = None,
                  ) -> tuple[JointTrajectory, Report]:
    """Turn a (decoded) joint plan into a feasible trajectory at the control rate.

    Steps: ``check`` the input; resample it to ``dt`` (linear); ``refine`` the infeasible
    configurations (mink); ``smooth`` (casadi/IPOPT); ``check`` the result. Where the smoothed
    trajectory collides or leaves the joint range, the tracking weights within
    ``boost_window`` seconds are multiplied by ``weight_boost`` and smoothing is repeated, up
    to ``max_rounds`` solves.

    Args:
        traj: the plan (any time grid).
        scene: the blocks' positions.
        dt: control period (s) of the output.
        refine_kw, smooth_kw: keyword arguments for :func:`refine` / :func:`smooth`.

    Returns:
        (trajectory on the ``dt`` grid, final report). ``report.ok`` tells whether it may be
        executed; ``report.notes`` records each stage.
    """
    t_start = time.perf_counter()
    refine_kw, smooth_kw = dict(refine_kw or {}), dict(smooth_kw or {})
    world = build_collision_world()
    notes = []
    r_in = check(traj, scene, world=world)
    notes.append(f"input ({len(traj)} waypoints): "
                 + ("feasible" if r_in.ok else ", ".join(f"{n} {k}" for k, n in r_in.counts().items())))
    up = traj if traj.is_uniform(dt) else traj.resample(dt)
    r_up = check(up, scene, world=world) if up is not traj else r_in
    bad = r_up.infeasible_poses()
    refined = refine(up, scene, r_up, world=world, **refine_kw)
    notes.append(f"resampled to {len(up)} samples at dt={dt:g} s; refined {len(bad)} "
                 f"infeasible configurations")
    weights = np.ones(len(up))
    out, report, info = refined, None, None
    for rnd in range(max(1, max_rounds)):
        smoothed, info = smooth(refined, scene, dt, weights=weights, **smooth_kw)
        notes.append(f"round {rnd + 1}: {info}")
        if not info.success:
            out = refined
            report = check(out, scene, world=world)
            notes.append("smoothing failed: returning the refined, unsmoothed trajectory")
            break
        out = smoothed
        report = check(out, scene, world=world)
        pose_bad = report.infeasible_poses()
        if report.ok or not pose_bad:
            break
        weights[_windows(pose_bad, len(up), int(round(boost_window / dt)))] *= weight_boost
    shifts = keyframe_shifts(up, out)
    if shifts:
        worst = max(shifts, key=lambda s: s.displacement)
        notes.append(f"keyframe TCP displacement: max {1000 * worst.displacement:.2f} mm "
                     f"({worst.kind} at sample {worst.index_in}) over {len(shifts)} keyframes")
    notes.append(f"make_feasible took {time.perf_counter() - t_start:.3f} s")
    return out, report.with_notes(*notes)


__all__ = ["make_feasible", "keyframe_shifts", "KeyframeShift", "CONTROL_DT", "SmoothInfo"]
