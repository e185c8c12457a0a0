r"""Repair infeasible waypoints with differential IK (mink) on the MuJoCo model.

For each waypoint :math:`i` whose configuration violates a joint limit or collides (the
"pose" kinds of :func:`kinematics.check`), the configuration is re-solved *from its
feasible neighbour* :math:`q_{i-1}` (or :math:`q_{i+1}` for a run at the very start), in
``substeps`` QP steps of :math:`\Delta t = (t_i - t_{i-1}) / \text{substeps}` each:

.. math::
    \min_{v}\; \|e_{\text{TCP}}(q) + J v\|^2_{W} + c_p \|q + v\Delta t - q_i\|^2
    \quad \text{s.t.} \quad q^- \le q + v \Delta t \le q^+,\; |v| \le \dot q^{max},\;
    \dot d_k \ge -\gamma\, (d_k - d_{min}) / \Delta t

with :math:`e_{\text{TCP}}` the error to the input waypoint's TCP pose (``FrameTask`` on the
``tcp`` site), the ``PostureTask`` toward the input posture, ``ConfigurationLimit``,
``VelocityLimit`` (URDF) and ``CollisionAvoidanceLimit`` (:math:`d_k`: distance of geom pair
:math:`k`) for every robot geom (links, hand, finger pads) against the table and the
blocks that are not being carried, and the SRDF self-collision pairs. The finger joints are
frozen (``DofFreezingTask`` as an equality constraint) at the input gripper opening,
clipped to its range.

Safeguards, because the collision limit is a linearisation (box edges slip past it) and
differential IK is local:

* every QP step is validated with the checker's exact distance and undone / halved if it
  ends closer than the floor *and* closer than before (below the floor clearance can only
  grow); the floor is ``min_distance`` in a run;
* a run is extended over up to ``grow`` seconds of neighbours with less than
  ``min_distance`` clearance, so that the repair starts where there is room;
* after a run the IK keeps following the input (strong posture task, floor = the input's
  own clearance less 1 mm, >= 2 mm) until it has rejoined it, so that no jump is left
  where the run ends (a repaired run lags: it is velocity-limited and slides along
  obstacles); the catch-up stops at the next feasible keyframe.

Feasible keyframes and all waypoints outside the runs and catch-ups are returned unchanged.
Known limitation: when the input passes through an obstacle right before a grasp, the
repaired configuration can end up on the wrong side of it and fail to rejoin the approach
before the grasp keyframe; the jump that remains makes the final check fail (reported).
"""

from __future__ import annotations

import numpy as np

from kinematics.carry import track_blocks
from kinematics.check import Report, check
from kinematics.collision_model import SELF, CollisionWorld, build_collision_world
from kinematics.ik import CollisionIK
from kinematics.mujoco_model import ik_world
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import SceneModel


def _runs(indices: list[int]) -> list[tuple[int, int]]:
    """[3, 4, 5, 9] -> [(3, 5), (9, 9)]"""
    out: list[tuple[int, int]] = []
    for i in indices:
        if out and i == out[-1][1] + 1:
            out[-1] = (out[-1][0], i)
        else:
            out.append((i, i))
    return out


def _grow(runs: list[tuple[int, int]], clearance: np.ndarray, margin: float, limit: int,
          keep: set[int]) -> list[tuple[int, int]]:
    """Extend each run over up to ``limit`` neighbours on each side whose clearance is below
    ``margin`` (never into ``keep``), so that the repair starts from a waypoint with room to
    spare; runs that meet are merged."""
    n = len(clearance)
    grown = []
    for a, b in runs:
        a0, b0 = a, b
        while a > 0 and a0 - a < limit and clearance[a - 1] < margin and a - 1 not in keep:
            a -= 1
        while b < n - 1 and b - b0 < limit and clearance[b + 1] < margin and b + 1 not in keep:
            b += 1
        if grown and a <= grown[-1][1] + 1:
            grown[-1] = (grown[-1][0], max(b, grown[-1][1]))
        else:
            grown.append((a, b))
    return grown


MIN_DISTANCE = 0.01  # m: refine's default clearance


def clearance_exact_below(min_distance: float = MIN_DISTANCE) -> float:
    """The ``exact_below`` (m) a :func:`check` report needs for :func:`refine` to read its
    clearances (the runs grow over waypoints closer than ``min_distance``, read 1 mm beyond)."""
    return float(min_distance) + 1e-3


def refine(traj: JointTrajectory, scene: SceneModel, report: Report | None = None, *,
           substeps: int = 4, min_distance: float = MIN_DISTANCE, detection_distance: float = 0.03,
           grow: float = 0.1, catchup: float = 2.0, rejoin_tol: float = 0.01,
           posture_cost: float = 1e-2, orientation_cost: float = 0.5, gain: float = 0.85,
           world: CollisionWorld | None = None) -> JointTrajectory:
    """Repair the waypoints of ``traj`` whose configuration is infeasible.

    Args:
        traj: the trajectory (any time grid; at the control rate the velocity limit is
            meaningful per step).
        scene: a scene model (:class:`robots.scene.SceneModel`): the block positions and table
            height the repair avoids, as the caller knows them (the executor: perceived).
        report: ``check(traj, scene)`` if already computed.
        substeps: QP steps per waypoint.
        min_distance: clearance (m) the collision limit keeps between geom pairs. A run of
            infeasible waypoints is extended over its neighbours that are closer than this,
            so that the repair starts where there is that much room, by at most ``grow``
            seconds on each side and never over a grasp/release keyframe.
        detection_distance: pairs closer than this (m) enter the QP.
        grow: see ``min_distance`` (s).
        catchup, rejoin_tol: after a run, keep tracking the input (posture cost 1) for at
            most ``catchup`` seconds until every arm joint is within ``rejoin_tol`` rad of it.
        posture_cost, orientation_cost: task weights (the TCP position cost is 1).
        gain: collision-limit gain in (0, 1].
        world: a collision world to reuse for ``check``.

    Returns:
        A trajectory with the same time stamps; only the repaired waypoints differ (the
        gripper channel is clipped to its range there).
    """
    world = world or build_collision_world()
    if report is not None and not report.infeasible_poses():
        return traj  # nothing to repair (a report's collisions are exact whatever its exact_below)
    if report is None or report.exact_below < clearance_exact_below(min_distance):  # clearances read below
        report = check(traj, scene, world=world, exact_below=clearance_exact_below(min_distance))
    bad = report.infeasible_poses()
    if not bad:
        return traj
    n = len(traj)
    clearance = np.minimum(report.min_self_distance, report.min_env_distance)
    step = float(np.median(np.diff(traj.times)))
    # feasible keyframes are never touched (a grasp pose has the fingers closer to the block
    # than min_distance: the collision limit would not let the IK get there)
    keep = {k.index for k in traj.keyframes()} - set(bad)
    runs = _grow(_runs(bad), clearance, min_distance, int(round(grow / step)), keep)
    bad_set = {i for a, b in runs for i in range(a, b + 1)}
    # clearance to keep per waypoint: min_distance in the runs; while catching up, as close as
    # the (feasible) input less 1 mm where it is closer (a hand about to grasp has its fingers
    # ~6 mm from the block), but at least 2 mm
    floor = np.full(n, min_distance)
    outside = np.ones(n, dtype=bool)
    outside[sorted(bad_set)] = False  # the runs (with their lead-ins) keep min_distance
    floor[outside] = np.clip(clearance[outside] - 1e-3, 2e-3, min_distance)
    fix = _Repair(traj, scene, world, floor, substeps,
                  CollisionIK(ik_world(), _self_pairs(world), min_distance=min_distance,
                              detection_distance=detection_distance, posture_cost=posture_cost,
                              orientation_cost=orientation_cost, gain=gain))
    max_catchup = int(round(catchup / step))
    for a, b in runs:
        if a == 0 and b < n - 1:  # a run at the very start: repair backwards from b + 1
            for i in range(b, -1, -1):
                fix.repair(i, i + 1, False)
            continue
        for i in range(a, b + 1):
            fix.repair(i, max(i - 1, 0), False)
        # catch up: follow the input (strong posture) until the repaired configuration has
        # rejoined it, so that no jump is left where the run ends
        i = b + 1
        while (i < n and i - b <= max_catchup and i not in bad_set and i not in keep
               and np.max(np.abs(fix.out[i - 1, :7] - fix.q9[i - 1, :7])) > rejoin_tol):
            fix.repair(i, i - 1, True)
            i += 1
    return fix.result()


def _self_pairs(world: CollisionWorld) -> list[tuple[int, int]]:
    """The robot's own geom pairs (self-collision) of ``world``'s collision model."""
    return [(p.first, p.second) for k, p in enumerate(world.geom_model.collisionPairs)
            if world.pair_obstacle[k] == SELF]


class _Repair:
    """:func:`refine`'s repair of one trajectory, waypoint by waypoint: each one re-solved by the
    collision-aware IK from a neighbour already repaired, with the blocks posed as the carry
    track (:func:`kinematics.carry.track_blocks`) has them at that waypoint."""

    def __init__(self, traj: JointTrajectory, scene: SceneModel, world: CollisionWorld,
                 floor: np.ndarray, substeps: int, ik: CollisionIK):
        self.traj, self.world, self.floor, self.substeps, self.ik = traj, world, floor, substeps, ik
        self.q9 = panda.to_finger_q(traj.q)
        self.tcp = panda.pinocchio_panda().tcp_poses(traj.q)
        self.track = track_blocks(traj, np.asarray(scene.blocks, float), self.tcp)
        self.segment_of = np.empty(len(traj), dtype=int)
        for s, seg in enumerate(self.track.segments):
            self.segment_of[seg.start:seg.stop] = s
        self.out = self.q9.copy()
        self.changed: list[int] = []
        self._segment = -1

    def exact_clearance(self, q: np.ndarray) -> float:
        ds, _, de, _ = self.world.min_distances(q)
        return min(ds, de)

    def repair(self, i: int, prev: int, strong_posture: bool) -> None:
        """Re-solve waypoint ``i`` from the (repaired) waypoint ``prev``."""
        s = self.segment_of[i]
        if s != self._segment:
            seg = self.track.segments[s]
            self.ik.world.set_block_poses(seg.block_poses)
            self.world.set_block_poses(seg.block_poses)
            self.world.set_exempt_block(seg.carried)
            self._segment = s
        t = self.traj.times
        self.out[i] = self.ik.advance(self.out[prev], self.q9[i], self.tcp[i],
                                      self.track.segments[s].carried, abs(t[i] - t[prev]) or 1e-2,
                                      self.substeps, self.exact_clearance, self.floor[i],
                                      strong_posture)
        self.changed.append(i)

    def result(self) -> JointTrajectory:
        """The trajectory with the repaired waypoints (their gripper channel clipped to its
        range)."""
        q8 = panda.from_finger_q(self.out)
        lo, hi = panda.joint_ranges().T
        changed_idx = np.array(sorted(set(self.changed)), dtype=int)
        q8[changed_idx, 7] = np.clip(q8[changed_idx, 7], lo[7], hi[7])
        return self.traj.with_q(q8)
