r"""Feasibility check of a joint trajectory: limits, self-collision, collision with the scene.

For waypoints :math:`i` with time stamps :math:`t_i`:

* ``joint_limit``: :math:`q_{i,j} \notin [q^-_j, q^+_j]` (URDF ranges; the gripper opening
  0..0.08 m).
* ``velocity``: :math:`|v_{i,j}| > \dot q^{max}_j` with the backward difference
  :math:`v_i = (q_i - q_{i-1})/(t_i - t_{i-1})`, reported at waypoint :math:`i \ge 1`
  (URDF velocity limits).
* ``acceleration``: :math:`|a_{i,j}| > \ddot q^{max}_j` with
  :math:`a_i = (v_{i+1} - v_i)/((t_{i+1} - t_{i-1})/2)`, reported at :math:`1 \le i \le N-2`.
  The URDF has no acceleration limits; :data:`robots.panda.ACCELERATION_LIMITS` are Franka's
  published joint limits (Franka Control Interface docs, "Limits for Panda") plus our
  gripper value.
* ``self_collision``: signed distance < ``min_distance`` between robot links (SRDF-disabled
  pairs removed).
* ``collision``: signed distance < ``min_distance`` between a robot link and the table or a
  block at its tracked position (:mod:`kinematics.carry`: the carried block is exempt).

Distances come from :mod:`kinematics.collision_model` (Pinocchio + coal, convex hulls),
in metres; one violation is reported per waypoint and link pair (the closest geometries).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from kinematics.carry import BlockTrack, track_blocks
from kinematics.collision_model import OBSTACLES, SELF, CollisionWorld, build_collision_world
from kinematics.errors import OptionError, SceneMismatchError, TrajectoryTypeError
from kinematics.trajectory import JointTrajectory, Keyframe
from robots import panda
from robots.scene import SceneModel

Kind = Literal["joint_limit", "velocity", "acceleration", "self_collision", "collision"]
KINDS: tuple[str, ...] = ("joint_limit", "velocity", "acceleration", "self_collision", "collision")
POSE_KINDS: frozenset[str] = frozenset({"joint_limit", "self_collision", "collision"})
_UNITS = ("rad",) * 7 + ("m",)
_REL_TOL = 1e-6  # relative slack on velocity / acceleration limits (finite-difference noise)
EXACT_BELOW = 0.03  # m: distances below this are exact in a Report (refine reads 0.01 + 1 mm)
_DISTANCE_TOL = 1e-5  # m: GJK's accuracy, subtracted from the sweep bound
_POS_TOL = 1e-4  # rad (m): slack on joint position limits (the simulated fingers overshoot
# their 0.04 m stop by ~2e-5 m under the soft joint limits, so measured openings reach 0.08004)


@dataclass(frozen=True)
class Violation:
    """One infeasibility.

    Attributes:
        kind: "joint_limit", "velocity", "acceleration", "self_collision" or "collision".
        index: waypoint index (for velocity: the later waypoint of the offending step).
        time: t of that waypoint (s).
        detail: human-readable description, e.g. "panda_link6 vs table: -1.2 cm at t=3.40 s".
        value: offending value: joint position (rad / m), |velocity| (rad/s), |acceleration|
            (rad/s^2) or signed distance (m).
        limit: the bound it crosses (same unit).
        joint: joint name for limit kinds, else None.
        pair: (robot link, other link or obstacle) for collision kinds, else None.
    """

    kind: str
    index: int
    time: float
    detail: str
    value: float
    limit: float
    joint: str | None = None
    pair: tuple[str, str] | None = None

    def __str__(self) -> str:
        return f"[{self.kind} @ {self.index}] {self.detail}"


@dataclass(frozen=True)
class Report:
    """Verdict of :func:`check`.

    Attributes:
        ok: True when there is no violation.
        violations: all violations, sorted by waypoint index.
        times: (N,) time stamps of the checked trajectory (s).
        min_self_distance: (N,) smallest self-collision distance per waypoint (m): exact where
            below ``exact_below``, elsewhere possibly a proven lower bound >= ``exact_below``.
        min_env_distance: (N,) the same for the robot-vs-table/blocks distance.
        closest_self, closest_env: the link pairs of the overall minima (when a minimum is
            not below ``exact_below``: of the closest exact query before it).
        keyframes: gripper keyframes of the trajectory.
        carried: (N,) index (0 R, 1 G, 2 B) of the carried block per waypoint, -1 none.
        notes: free-form lines added by the pipeline (stages, solver status...).
        exact_below: see ``min_self_distance`` (m).
    """

    ok: bool
    violations: tuple[Violation, ...]
    times: np.ndarray
    min_self_distance: np.ndarray
    min_env_distance: np.ndarray
    closest_self: tuple[str, str]
    closest_env: tuple[str, str]
    keyframes: tuple[Keyframe, ...]
    carried: np.ndarray
    notes: tuple[str, ...] = field(default=())
    exact_below: float = np.inf

    @property
    def n_waypoints(self) -> int:
        return len(self.times)

    def of_kind(self, kind: str) -> list[Violation]:
        if kind not in KINDS:
            raise OptionError(f"unknown violation kind {kind!r}; use one of {', '.join(KINDS)}")
        return [v for v in self.violations if v.kind == kind]

    def indices(self, kind: str | None = None) -> list[int]:
        """Sorted distinct waypoint indices with a violation (of ``kind`` if given)."""
        vs = self.violations if kind is None else self.of_kind(kind)
        return sorted({v.index for v in vs})

    def infeasible_poses(self) -> list[int]:
        """Waypoints whose configuration itself is infeasible (limits or collisions): the
        ones :func:`kinematics.refine` repairs."""
        return sorted({v.index for v in self.violations if v.kind in POSE_KINDS})

    def counts(self) -> dict[str, int]:
        return {k: n for k in KINDS if (n := sum(v.kind == k for v in self.violations))}

    @property
    def min_distance(self) -> float:
        return float(min(self.min_self_distance.min(), self.min_env_distance.min()))

    def with_notes(self, *notes: str) -> "Report":
        return replace(self, notes=self.notes + tuple(notes))

    def summary(self, max_items: int = 3) -> str:
        def minimum(d: np.ndarray, pair: tuple[str, str]) -> str:
            if d.min() >= self.exact_below:
                return f">= {100 * self.exact_below:.1f} cm"
            return f"{100 * d.min():.1f} cm ({' vs '.join(pair)})"

        head = (f"{'ok' if self.ok else 'NOT FEASIBLE'}: {self.n_waypoints} waypoints over "
                f"{self.times[-1] - self.times[0]:.2f} s; min self distance "
                f"{minimum(self.min_self_distance, self.closest_self)}, min scene distance "
                f"{minimum(self.min_env_distance, self.closest_env)}")
        lines = [head]
        if not self.ok:
            c = ", ".join(f"{n} {k}" for k, n in self.counts().items())
            lines.append(f"  {len(self.violations)} violations ({c}) at "
                         f"{len(self.indices())} waypoints")
            shown = []
            for k in KINDS:  # the worst of each kind
                vs = self.of_kind(k)
                if vs:
                    worst = min(vs, key=lambda v: v.value) if k.endswith("collision") else \
                        max(vs, key=lambda v: abs(v.value) - abs(v.limit))
                    shown.append(worst)
            for v in shown[:max_items + 2]:
                lines.append(f"  worst {v.kind} (waypoint {v.index}): {v.detail}")
        lines.extend(f"  {n}" for n in self.notes)
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


# --------------------------------------------------------------------------- limits


def _limit_violations(traj: JointTrajectory) -> list[Violation]:
    out = []
    t, q = traj.times, traj.q
    lo, hi = panda.joint_ranges().T
    names = panda.JOINT_NAMES
    rows, cols = np.nonzero((q < lo - _POS_TOL) | (q > hi + _POS_TOL))
    for i, j in zip(rows, cols):
        x = q[i, j]
        side, lim = ("below lower", lo[j]) if x < lo[j] else ("above upper", hi[j])
        out.append(Violation("joint_limit", int(i), float(t[i]),
                             f"{names[j]} = {x:.4f} {_UNITS[j]} {side} limit {lim:.4f} "
                             f"{_UNITS[j]} at t={t[i]:.2f} s", float(x), float(lim), names[j]))
    # (kind, symbol, unit suffix, decimals, finite differences, limits); row r of either
    # difference is reported at waypoint r + 1 (velocity: the later end of step r)
    rates = [("velocity", "v", "/s", 3, traj.velocities(), panda.velocity_limits())]
    if len(traj) >= 3:
        rates.append(("acceleration", "a", "/s^2", 2, traj.accelerations(),
                      panda.ACCELERATION_LIMITS))
    for kind, sym, per, nd, x, xmax in rates:
        rows, cols = np.nonzero(np.abs(x) > xmax * (1 + _REL_TOL))
        for r, j in zip(rows, cols):
            i = r + 1
            when = (f"between t={t[i - 1]:.2f} s and t={t[i]:.2f} s" if kind == "velocity"
                    else f"at t={t[i]:.2f} s")
            out.append(Violation(kind, int(i), float(t[i]),
                                 f"{names[j]}: |{sym}| = {abs(x[r, j]):.{nd}f} {_UNITS[j]}{per} > "
                                 f"{xmax[j]:.{nd}f} {when}",
                                 float(abs(x[r, j])), float(xmax[j]), names[j]))
    return out


# --------------------------------------------------------------------------- collisions


def _scene_blocks(scene: SceneModel) -> np.ndarray:
    b = np.asarray(getattr(scene, "blocks", None), dtype=float)
    if b.shape != (3, 3) or not np.all(np.isfinite(b)):
        raise SceneMismatchError(
            f"scene.blocks must be a finite (3, 3) array of R, G, B centres in metres, got "
            f"shape {b.shape}; pass a scene model: robots.scene.PerceivedScene (the blocks localised "
            f"in a camera image) or robots.scene.Scene (a known layout)"
        )
    return b


def _collision_pass(traj: JointTrajectory, world: CollisionWorld, track: BlockTrack,
                    min_distance: float, exact_below: float):
    r"""Distances and collision violations per waypoint, by conservative advancement
    (:mod:`kinematics.sweep_bound`): within a segment (constant block poses), a group of
    pairs (self / environment) is queried at waypoint ``i`` only when its lower bound from
    the last queried waypoint ``r``, :math:`d(q_r) - \max_k R_k \cdot |q_i - q_r|`, is
    below ``exact_below``; otherwise that bound (and the pair closest at ``r``) is the
    waypoint's value. Every distance below ``exact_below`` is therefore exact."""
    n = len(traj)
    q9 = panda.to_finger_q(traj.q)
    thresh = min_distance - 1e-9
    exact_below = max(exact_below, min_distance)
    groups = (True, False)  # self pairs, environment pairs
    radius = [world.pair_radius[world.pair_obstacle == SELF],
              world.pair_radius[world.pair_obstacle != SELF]]
    dist, arg = np.empty((2, n)), np.full((2, n), -1)
    out = []
    t = traj.times
    for seg in track.segments:
        world.set_block_poses(seg.block_poses)
        world.set_exempt_block(seg.carried)
        ref = [-1, -1]
        for i in range(seg.start, seg.stop):
            queried = []
            for g in (0, 1):
                r = ref[g]
                if r >= 0:
                    bound = dist[g, r] - float((radius[g] @ np.abs(q9[i] - q9[r])).max()) - _DISTANCE_TOL
                    if bound >= exact_below:
                        dist[g, i], arg[g, i] = bound, arg[g, r]
                        continue
                dist[g, i], arg[g, i] = world.group_distance(q9[i], groups[g])
                ref[g] = i
                if dist[g, i] < thresh:
                    queried.append(groups[g])
            if not queried:
                continue
            d = world.pair_distances(tuple(queried))
            best: dict[tuple[str, str], tuple[float, int]] = {}
            for k in np.flatnonzero(d < thresh):
                key = world.pair_links[k]
                if key not in best or d[k] < best[key][0]:
                    best[key] = (float(d[k]), int(k))
            for (a, b), (dk, k) in sorted(best.items(), key=lambda kv: kv[1][0]):
                kind = "self_collision" if world.pair_obstacle[k] == SELF else "collision"
                out.append(Violation(kind, int(i), float(t[i]),
                                     f"{a} vs {b}: {100 * dk:+.1f} cm at t={t[i]:.2f} s",
                                     dk, float(min_distance), pair=(a, b)))
    closest = [world.pair_links[arg[g, int(np.argmin(dist[g]))]] for g in (0, 1)]
    return out, dist[0], dist[1], closest[0], closest[1]


def check(traj: JointTrajectory, scene: SceneModel, *, min_distance: float = 0.0,
          world: CollisionWorld | None = None, exact_below: float = EXACT_BELOW) -> Report:
    """Check every waypoint of ``traj`` in ``scene``.

    Args:
        traj: the trajectory (its own waypoints are checked; resample it first to check the
            motion at the control rate).
        scene: a scene model (:class:`robots.scene.SceneModel`): the block positions and
            the table height the check assumes, i.e. what the caller knows of the scene (the
            executor passes the blocks perceived in the camera image; the check reads nothing
            else of the world).
        min_distance: clearance (m) below which a pair counts as colliding (0: touching is ok).
        world: a collision world to reuse (else a new one is built).
        exact_below: per-waypoint distances below this (m) are exact; above it a waypoint may
            hold a proven lower bound (>= ``exact_below``) instead, which saves the distance
            queries where the robot is far from everything (``report.exact_below``).

    Returns:
        A :class:`Report`; ``report.ok`` is True when nothing is violated.
    """
    if not isinstance(traj, JointTrajectory):
        raise TrajectoryTypeError(f"check() needs a JointTrajectory, got {type(traj).__name__}; wrap "
                        "arrays with JointTrajectory(times, q)")
    blocks = _scene_blocks(scene)
    world = world or build_collision_world()
    tcp = panda.pinocchio_panda().tcp_poses(traj.q)
    track = track_blocks(traj, blocks, tcp)
    viol = _limit_violations(traj)
    coll, min_self, min_env, cs, ce = _collision_pass(traj, world, track, min_distance,
                                                      exact_below)
    viol = sorted(viol + coll, key=lambda v: (v.index, KINDS.index(v.kind)))
    notes = []
    for kf, b in track.events:
        if kf.kind == "grasp" and b is None:
            notes.append(f"grasp keyframe at waypoint {kf.index} (t={kf.time:.2f} s) holds no "
                         f"block (none within reach of the TCP)")
    return Report(not viol, tuple(viol), traj.times, min_self, min_env, cs, ce,
                  tuple(traj.keyframes()), track.carried, tuple(notes),
                  max(exact_below, min_distance))


__all__ = ["Violation", "Report", "check", "KINDS", "POSE_KINDS", "OBSTACLES"]
