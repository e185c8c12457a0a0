"""The whole repair pipeline: check -> resample -> refine -> smooth -> check.

:func:`make_feasible` returns the trajectory on the control-rate grid and the final
:class:`~kinematics.check.Report`, whose ``notes`` tell the story (input verdict, repaired
waypoints, solver status, keyframe displacement). If smoothing makes a waypoint collide
(it cuts corners), the distances of the offending pairs are linearised around the smoothed
path at those samples and added to the next smoothing round as linear constraints
(sequential convexification, as in TrajOpt); if the solver fails, the refined but
unsmoothed trajectory is returned and the report says so. The caller decides what to do
with a report that is not ok: never execute it silently.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from kinematics.carry import BlockTrack, track_blocks
from kinematics.check import Report, check
from kinematics.collision_model import CollisionWorld, build_collision_world
from kinematics.refine import MIN_DISTANCE, clearance_exact_below, refine
from kinematics.smooth import LinearCut, SmoothInfo, smooth
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import CONTROL_DT, SceneModel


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
    kin, kout = reference.keyframes(), output.keyframes()
    if not kin:
        return []
    p_in = panda.tcp_positions(reference.q[[kf.index for kf in kin]])
    p_out = panda.tcp_positions(np.array([output.at(kf.time) for kf in kin]))
    out = []
    for n, kf in enumerate(kin):
        match = kout[n].index if n < len(kout) and kout[n].kind == kf.kind else None
        out.append(KeyframeShift(kf.kind, kf.index, match,
                                 float(np.linalg.norm(p_out[n] - p_in[n]))))
    return out


def _with_margin(report: Report, min_distance: float) -> Report:
    """The same check with a smaller collision margin: drop the collision violations whose
    distance is not below ``min_distance`` (distances do not depend on the margin)."""
    keep = tuple(v for v in report.violations
                 if not v.kind.endswith("collision") or v.value < min_distance - 1e-9)
    keep = tuple(v if not v.kind.endswith("collision") else replace(v, limit=min_distance)
                 for v in keep)
    return replace(report, ok=not keep, violations=keep)


def _exempt(report: Report, windows) -> Report:
    """Drop finger-pad collisions with a block during a grasp in progress: ``windows`` are
    (obstacle name, t0, t1); a closing hand is *meant* to touch the block it takes, and a
    plan's gripper channel shows the fingers half-closed there while the real command
    (binary, at the keyframe) has them open."""
    if not windows:
        return report
    def exempt(v):
        return (v.pair is not None and v.kind.endswith("collision") and "finger" in v.pair[0]
                and any(v.pair[1] == name and t0 <= v.time <= t1 for name, t0, t1 in windows))
    keep = tuple(v for v in report.violations if not exempt(v))
    if len(keep) == len(report.violations):
        return report
    return replace(report, ok=not keep, violations=keep)


def _input_keyframe_pins(traj: JointTrajectory, r_in: Report, up: JointTrajectory,
                         refined: JointTrajectory) -> list[tuple[float, np.ndarray]]:
    """Arm-joint pins at the input's own waypoints on both sides of each of its gripper
    events (the last waypoint before and the first after), where the input is feasible and
    refine left the samples around them alone. On the control-rate grid the keyframe samples
    are pinned by :func:`smooth` itself; this keeps a coarse plan's keyframe waypoints too."""
    if traj is up:
        return []
    bad = set(r_in.infeasible_poses())
    moved = np.any(refined.q != up.q, axis=1)
    pins = []
    for kf in traj.keyframes():
        for i in (kf.index - 1, kf.index):
            if i < 1 or i in bad:
                continue
            j = int(np.searchsorted(up.times, traj.times[i]))
            if moved[max(0, j - 1):j + 1].any():
                continue
            pins.append((float(traj.times[i]), traj.q[i, :7].copy()))
    return pins


_WORLDS = threading.local()


def _world() -> CollisionWorld:
    """This thread's collision world, built once (a world is mutable, so one per thread; every
    user sets the block poses it needs before a query)."""
    if not hasattr(_WORLDS, "world"):
        _WORLDS.world = build_collision_world()
    return _WORLDS.world


def _track(traj: JointTrajectory, scene: SceneModel) -> BlockTrack:
    return track_blocks(traj, np.asarray(scene.blocks, float),
                        panda.pinocchio_panda().tcp_poses(traj.q))


def _collision_cuts(traj: JointTrajectory, report: Report, world, track: BlockTrack,
                    margin: float, neighbours: int) -> dict[tuple[int, int], LinearCut]:
    r"""Linearise the distance of every offending pair at the offending samples (and
    ``neighbours`` samples on each side) around ``traj``:
    :math:`d(q) \approx d(\bar q) + g^T (q - \bar q) \ge` ``margin``."""
    q9 = panda.to_finger_q(traj.q)
    n = len(traj)
    pair_index = {pl: k for k, pl in enumerate(world.pair_links)}
    wanted: dict[tuple[int, int], None] = {}
    for v in report.violations:
        if v.pair is None:
            continue
        # all pairs between these two links (a link has several geometries)
        ks = [k for k, pl in enumerate(world.pair_links) if pl == v.pair] or [pair_index[v.pair]]
        for i in range(max(0, v.index - neighbours), min(n, v.index + neighbours + 1)):
            for k in ks:
                wanted[(i, k)] = None
    seg_of = np.empty(n, dtype=int)
    for s, seg in enumerate(track.segments):
        seg_of[seg.start:seg.stop] = s
    cuts = {}
    for (i, k) in sorted(wanted, key=lambda ik: seg_of[ik[0]]):
        seg = track.segments[seg_of[i]]
        if world.pair_obstacle[k] >= 1 and world.pair_obstacle[k] - 1 == seg.carried:
            continue  # the carried block is exempt
        world.set_block_poses(seg.block_poses)
        d, g = world.distance_gradient(q9[i], k)
        if d > margin + 0.02 or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-6:
            continue  # far away, or no usable gradient
        cuts[(i, k)] = LinearCut(i, g, float(margin - d + g @ q9[i, :7]))
    return cuts


def make_feasible(traj: JointTrajectory, scene: SceneModel, dt: float = CONTROL_DT, *,
                  max_rounds: int = 4, repair_margin: float = 0.003,
                  cut_margin: float = 0.006, cut_neighbours: int = 2,
                  refine_kw: dict | None = None, smooth_kw: dict | None = None,
                  grasp_windows: list[tuple[str, float, float]] | None = None,
                  time_budget: float = 1.0,
                  ) -> tuple[JointTrajectory, Report]:
    """Turn a (decoded) joint plan into a feasible trajectory at the control rate.

    Steps: ``check`` the input; resample it to ``dt`` (linear); ``refine`` the infeasible
    configurations (mink); ``smooth`` (casadi/IPOPT) with the keyframe samples pinned and,
    for a coarse input, its arm joints also pinned at the input's own waypoints on both sides
    of each gripper event (where feasible); ``check`` the result. Where the smoothed
    trajectory comes closer than ``repair_margin`` to a collision, the offending pairs'
    distances are linearised there (and ``cut_neighbours`` samples around) and smoothing is
    repeated with them as constraints, up to ``max_rounds`` solves.

    Args:
        traj: the plan (any time grid).
        scene: a scene model (:class:`robots.scene.SceneModel`): the block positions and table
            height that collisions are repaired around and the verdict is checked against,
            i.e. what the caller knows (the executor passes the blocks perceived in the camera
            image, never the simulator's state).
        dt: control period (s) of the output.
        repair_margin: between rounds, waypoints closer than this (m) count as colliding
            (the final verdict uses 0).
        cut_margin: clearance (m) the linearised collision constraints ask for.
        cut_neighbours: samples on each side of an offending one that get the cut too.
        refine_kw, smooth_kw: keyword arguments for :func:`refine` / :func:`smooth`.
        grasp_windows: (obstacle, t0, t1): finger contacts with that block (e.g. "block_G")
            between t0 and t1 are a grasp in progress, not collisions (a grounded plan's grasp
            is at the localised block centre, a few mm of localisation error from the real one).
        time_budget: wall time (s) the smoothing rounds (each solve and its check) may take
            together: each round's solver gets what is left (``smooth``'s ``max_wall_time``),
            and no round starts once it is spent or when less is left than the last round
            took (a collision-cut round costs at least as much as the one before: it has more
            cuts). What the last round returned is then checked and reported as it is (not
            ok if it is infeasible), so a hard plan costs a bounded time.

    Returns:
        (trajectory on the ``dt`` grid, final report). ``report.ok`` tells whether it may be
        executed; ``report.notes`` records each stage.
    """
    t_start = time.perf_counter()
    refine_kw, smooth_kw = dict(refine_kw or {}), dict(smooth_kw or {})
    world = _world()
    notes: list[str] = []
    up, r_in, refined = _check_resample_refine(traj, scene, dt, world, grasp_windows, refine_kw,
                                               notes)
    arm_pins = _input_keyframe_pins(traj, r_in, up, refined)
    out, report = _smoothing_rounds(refined, up, scene, dt, world, arm_pins, grasp_windows, notes,
                                    max_rounds=max_rounds, repair_margin=repair_margin,
                                    cut_margin=cut_margin, cut_neighbours=cut_neighbours,
                                    time_budget=time_budget, smooth_kw=smooth_kw)
    report = _with_margin(report, 0.0)
    shifts = keyframe_shifts(up, out)
    if shifts:
        worst = max(shifts, key=lambda s: s.displacement)
        notes.append(f"keyframe TCP displacement: max {1000 * worst.displacement:.2f} mm "
                     f"({worst.kind} at sample {worst.index_in}) over {len(shifts)} keyframes")
    notes.append(f"make_feasible took {time.perf_counter() - t_start:.3f} s")
    return out, report.with_notes(*notes)


def _check_resample_refine(traj: JointTrajectory, scene: SceneModel, dt: float,
                           world: CollisionWorld, grasp_windows: list[tuple[str, float, float]] | None, refine_kw: dict,
                           notes: list[str]) -> tuple[JointTrajectory, Report, JointTrajectory]:
    """The first steps of :func:`make_feasible`: check the input, resample it to ``dt`` and
    refine its infeasible configurations -> (resampled, the input's report, refined)."""
    # the verdicts need no clearances (exact_below=0: only what collides is queried exactly);
    # refine reads them only where there is something to repair
    r_in = _exempt(check(traj, scene, world=world, exact_below=0.0), grasp_windows)
    verdict = "feasible" if r_in.ok else ", ".join(f"{n} {k}" for k, n in r_in.counts().items())
    notes.append(f"input ({len(traj)} waypoints): {verdict}")
    up = traj if traj.is_uniform(dt) else traj.resample(dt)
    r_up = _exempt(check(up, scene, world=world, exact_below=0.0), grasp_windows) if up is not traj else r_in
    need = clearance_exact_below(refine_kw.get("min_distance", MIN_DISTANCE))
    if r_up.infeasible_poses() and r_up.exact_below < need:
        r_up = _exempt(check(up, scene, world=world, exact_below=need), grasp_windows)
    bad = r_up.infeasible_poses()
    refined = refine(up, scene, r_up, world=world, **refine_kw)
    notes.append(f"resampled to {len(up)} samples at dt={dt:g} s; refined {len(bad)} "
                 f"infeasible configurations")
    return up, r_in, refined


def _smoothing_rounds(refined: JointTrajectory, up: JointTrajectory, scene: SceneModel, dt: float,
                      world: CollisionWorld, arm_pins: list[tuple[float, np.ndarray]],
                      grasp_windows: list[tuple[str, float, float]] | None,
                      notes: list[str], *, max_rounds: int, repair_margin: float, cut_margin: float,
                      cut_neighbours: int, time_budget: float,
                      smooth_kw: dict) -> tuple[JointTrajectory, Report]:
    """Smooth ``refined``, check, and smooth again with the near misses' linearised collision
    cuts, within ``max_rounds`` solves and ``time_budget`` s (see :func:`make_feasible`)
    -> (the last round that solved, or ``refined`` if none did; its report)."""
    cuts: dict[tuple[int, int], LinearCut] = {}
    out, report, info = refined, None, None
    track = None
    deadline = time.perf_counter() + float(time_budget)
    wall = float(smooth_kw.pop("max_wall_time", np.inf))
    last_round = 0.0  # wall time of the last round (solve + check): the next one costs as much or more
    for rnd in range(max(1, max_rounds)):
        left = deadline - time.perf_counter()
        if rnd and left <= 0:
            notes.append(f"time budget of {time_budget:g} s spent: no further round")
            break
        if rnd and left < last_round:
            notes.append(f"time budget of {time_budget:g} s: {left:.2f} s left, less than the last "
                         f"round's {last_round:.2f} s: no further round")
            break
        round_start = time.perf_counter()
        smoothed, info = smooth(refined, scene, dt, cuts=list(cuts.values()), arm_pins=arm_pins,
                                max_wall_time=max(min(wall, left), 0.0), **smooth_kw)
        notes.append(f"round {rnd + 1}: {info}" + (f" ({len(cuts)} collision cuts)" if cuts
                                                    else ""))
        if not info.success:
            if report is None:
                out = refined
                report = _exempt(check(out, scene, world=world), grasp_windows)
                notes.append("smoothing failed: returning the refined, unsmoothed trajectory")
            else:  # keep the last round that solved (and its report)
                notes.append(f"smoothing failed: returning round {rnd}'s trajectory")
            break
        out = smoothed
        # near misses (closer than repair_margin) count too: the linearisation is approximate
        report = _exempt(check(out, scene, world=world, min_distance=repair_margin), grasp_windows)
        last_round = time.perf_counter() - round_start
        if report.ok or rnd == max_rounds - 1:
            break
        if any(v.kind in ("joint_limit",) for v in report.violations):
            break  # cannot happen (bounds are constraints); nothing a cut would fix
        track = track or _track(up, scene)
        new = _collision_cuts(out, report, world, track, cut_margin, cut_neighbours)
        if not new:
            break
        cuts.update(new)
    return out, report


__all__ = ["make_feasible", "keyframe_shifts", "KeyframeShift", "SmoothInfo"]
