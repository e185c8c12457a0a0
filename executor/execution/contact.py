"""Contact-pose grounding: a plan right in structure, off by centimetres, made right in contact.

The plan decides *what* happens (which block is picked, what it is placed on, when the
gripper closes and opens); grounding decides only *where exactly* the hand is at those
moments, from the blocks localised in the first camera image (:mod:`executor.perception.localise`,
never simulator state) and the scene's known geometry:

* **grasp** (a close keyframe): the block taken is the localised block nearest in xy to the
  plan's contact point (its lowest TCP within ``KEYFRAME_SLACK`` waypoints of the keyframe: a
  decoded plan's gripper and arm can disagree by a step or two; of a stack, the top block). The contact pose is that block's centre less
  the expert's ``GRASP_BELOW_CENTRE``, pointing down, with the plan's yaw snapped to the
  cube's nearest face pair (the cubes stand axis-aligned).
* **release** (the open keyframe after it): the support is the nearest other block to the
  plan's contact point there (lowest TCP near its last closed waypoint). The contact pose puts the carried cube's bottom
  ``RELEASE_GAP`` above the support's top (its height after earlier places), less the
  carried cube's expected offset in the hand (``IN_HAND_OFFSET``: it slides along the pads
  while lifted; measured on the expert's demonstrations).

Around each contact the approach / descent / hold / lift (grasp) and lower / hold / retreat
(release) segments are re-synthesised vertically above the contact, on the plan's own
clock: the gripper switches exactly at the plan's keyframe times, the arm is still at the
contact ``*_HOLD`` seconds before and after. Between contacts the plan's own TCP path is
kept, shifted and turned by a correction that blends linearly (slerp for the rotation)
from one contact's segment to the next, and to zero at the observed prefix and at the end.
Every knot is solved with mink IK (:class:`kinematics.ik.TcpIK`), posture toward the plan's.
Joint limits, collisions, velocities and accelerations are left to
:func:`kinematics.make_feasible`.

Grounding never changes which block is picked or what it is placed on. A plan whose contact
point is more than ``WRONG_PLAN_DISTANCE`` from every block (from the cube it would take, or
from the cube-sized place on top of the support it would release onto) is a *wrong* plan, not
an imprecise one: it is returned unchanged, and :class:`Grounding` says which keyframe was how
far off. Execution then closes the loop on the camera (:mod:`executor.execution.closed_loop`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from executor.sim.expert import GRASP_BELOW_CENTRE, RELEASE_GAP, grasp_rotation, min_jerk
from kinematics.ik import TcpIK, se3
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import BLOCK_NAMES, BLOCK_SIZE

WRONG_PLAN_DISTANCE = 0.05  # m, the plan's contact point from the nearest block (its volume)
KEYFRAME_SLACK = 2  # waypoints: the plan's contact point is its lowest TCP this near a keyframe
# where the carried cube's centre sits relative to the TCP at the release (world frame, m), by
# the axis the fingers close along; 24 expert demonstrations per row (train split, seeds
# 500-523): fingers along world y (yaw 0): x +1.0 +- 0.5 cm; along world x (yaw 90):
# y -0.6 +- 0.6 cm; height +0.37 cm (+0.6 to +0.9 cm after a grounded grasp, which is at the
# localised centre, 1 mm lower than the expert's tracked one). The closed loop measures it.
IN_HAND_OFFSET = {0: np.array([0.010, 0.0, 0.007]), 1: np.array([0.0, -0.006, 0.007])}
# segment durations (s) around a grasp and a release, and heights above the contact (m)
DESCEND, GRASP_PRE_HOLD, GRASP_POST_HOLD, LIFT = 0.8, 0.25, 0.6, 1.0
LOWER, RELEASE_PRE_HOLD, RELEASE_POST_HOLD, RETREAT = 0.8, 0.25, 0.35, 0.5
HOVER_MIN, HOVER_MAX = 0.08, 0.15  # descent start above the grasp contact
LIFT_MIN, LIFT_MAX = 0.12, 0.20  # lift end above the grasp contact
LOWER_MIN, LOWER_MAX = 0.06, 0.15  # lower start above the release contact
RETREAT_UP = 0.08
MIN_TRANSFER = 0.6  # s left for the plan's own path between two contacts' segments
MIN_SCALE = 0.4  # segments shrink to at most this fraction of their duration to fit
# the plan's gripper channel: open, and the opening of a hand holding a cube (the grasp
# threshold is halfway between, so smoothing the step does not move the keyframe)
GRIPPER_OPEN, GRIPPER_CLOSED = panda.GRIPPER_MAX, BLOCK_SIZE
GRIPPER_RAMP = 0.4  # s
#: m, TCP position tolerance of each knot's IK solve. The posture task (toward the plan's own
#: posture) pulls the converged solution up to ~0.7 mm off the target, so a 0.1 mm tolerance
#: was rarely reached and those solves ran to their iteration limit. 1 mm is well inside the
#: localisation error (timings: docs/kinematics_speed.md).
IK_TOL = 1e-3


@dataclass
class Contact:
    """One gripper keyframe of the plan and the contact pose grounding gives it."""

    kind: str  # "grasp" / "release"
    index: int  # the plan's keyframe waypoint
    time: float  # s, the plan's keyframe time (kept)
    block: int  # the block picked (grasp) or placed on (release)
    plan_position: np.ndarray  # (3,) the plan's contact point (its lowest TCP near the keyframe)
    position: np.ndarray  # (3,) the contact TCP position
    yaw: float  # rad, finger-axis yaw (snapped to the cube's faces)
    distance: float  # m, plan_position from the cube taken (grasp) / the place on the support
    segment: tuple[float, float] | None = None  # s, the re-synthesised segment around it
    limit: float = WRONG_PLAN_DISTANCE  # m, farther than this from its block: a wrong plan

    @property
    def moved(self) -> float:
        """How far (m) grounding moves the plan's contact point."""
        return float(np.linalg.norm(self.plan_position - self.position))

    @property
    def wrong(self) -> bool:
        return self.distance > self.limit

    def to_dict(self) -> dict:
        return {"kind": self.kind, "index": self.index, "time": round(self.time, 3),
                "block": BLOCK_NAMES[self.block], "distance_cm": round(100 * self.distance, 2),
                "moved_cm": round(100 * self.moved, 2),
                "plan_tcp": np.round(self.plan_position, 4).tolist(),
                "contact_tcp": np.round(self.position, 4).tolist(),
                "yaw_deg": round(float(np.degrees(self.yaw)), 1), "wrong": self.wrong}


@dataclass
class Grounding:
    """What grounding did: the contacts, and whether the plan was wrong (left unchanged)."""

    contacts: list[Contact] = field(default_factory=list)
    applied: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def wrong_plan(self) -> bool:
        return any(c.wrong for c in self.contacts)

    @property
    def picks(self) -> list[str]:
        return [BLOCK_NAMES[c.block] for c in self.contacts if c.kind == "grasp"]

    @property
    def places(self) -> list[str]:
        return [BLOCK_NAMES[c.block] for c in self.contacts if c.kind == "release"]

    def grasp_windows(self) -> list[tuple[str, float, float]]:
        """(obstacle, t0, t1) of each grasp in progress: the closing fingers may touch the block
        (for :func:`kinematics.make_feasible`'s ``grasp_windows``)."""
        return [(f"block_{BLOCK_NAMES[c.block]}", c.time - GRIPPER_RAMP / 2 - 0.1,
                 c.time + GRIPPER_RAMP / 2) for c in self.contacts if c.kind == "grasp"]

    def summary(self) -> str:
        if self.wrong_plan:
            bad = [c for c in self.contacts if c.wrong]
            return "wrong plan, not grounded: " + "; ".join(
                f"{c.kind} at waypoint {c.index} is {100 * c.distance:.1f} cm from the nearest "
                f"block{'' if c.kind == 'grasp' else ' top'} (> {100 * c.limit:g} cm)"
                for c in bad)
        if not self.applied:
            return "not grounded: " + ("; ".join(self.notes) or "no gripper keyframes")
        moves = ", ".join(f"{c.kind} {BLOCK_NAMES[c.block]} moved {100 * c.moved:.1f} cm"
                          for c in self.contacts)
        return f"grounded {len(self.contacts)} contacts ({moves})"

    def to_dict(self) -> dict:
        return {"applied": self.applied, "wrong_plan": self.wrong_plan, "summary": self.summary(),
                "picks": self.picks, "places": self.places,
                "contacts": [c.to_dict() for c in self.contacts], "notes": self.notes}


def finger_yaw(R: np.ndarray) -> float:
    """Yaw (rad, about world z) of the finger axis of a TCP rotation ``R`` (3, 3) pointing down."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def snap_yaw(yaw: float) -> float:
    """The nearest finger-axis yaw aligned with the cube's faces (a multiple of 90 deg)."""
    return float(np.round(yaw / (np.pi / 2)) * (np.pi / 2))


def in_hand_offset(grasp_yaw: float, release_yaw: float) -> np.ndarray:
    """Expected carried-cube centre minus TCP (world, m) at the release."""
    off = IN_HAND_OFFSET[int(np.round(grasp_yaw / (np.pi / 2))) % 2].copy()
    c, s = np.cos(release_yaw - grasp_yaw), np.sin(release_yaw - grasp_yaw)
    off[:2] = [c * off[0] - s * off[1], s * off[0] + c * off[1]]
    return off


def nearest_block(xy: np.ndarray, blocks: np.ndarray, exclude: Sequence[int] = ()) -> int:
    """Index of the block (rows of ``blocks``, (3, >=3) centres) nearest to ``xy`` in the
    plane, ``exclude`` left out; of a stack (the same xy), the top one."""
    d = np.linalg.norm(blocks[:, :2] - xy, axis=1) - 1e-3 * blocks[:, 2]
    d[list(exclude)] = np.inf
    return int(np.argmin(d))


def _box_distance(p: np.ndarray, centre: np.ndarray) -> float:
    """Distance (m) of point ``p`` from an axis-aligned cube at ``centre`` (0 inside)."""
    return float(np.linalg.norm(np.maximum(np.abs(np.asarray(p) - centre) - BLOCK_SIZE / 2, 0.0)))


def find_contacts(traj: JointTrajectory, blocks: np.ndarray) -> list[Contact]:
    """The plan's grasp / release keyframes and their contact poses (see the module doc)."""
    tcp = panda.pinocchio_panda().tcp_poses(traj.q)
    z = tcp[:, 2, 3]
    n = len(z)

    def _lowest(a: int, b: int) -> int:
        # the plan's contact point: its lowest TCP within KEYFRAME_SLACK waypoints of the
        # keyframe (a decoded plan's gripper and arm can disagree by a few steps)
        lo, hi = max(a - KEYFRAME_SLACK, 0), min(b + KEYFRAME_SLACK, n - 1)
        return lo + int(np.argmin(z[lo:hi + 1]))

    pos = np.asarray(blocks, float)[:, :3].copy()
    out: list[Contact] = []
    carried, grasp_yaw = None, 0.0
    for k in traj.keyframes():
        if k.kind == "grasp":
            T = tcp[_lowest(k.index - 1, k.index)]
            b = nearest_block(T[:2, 3], pos)
            yaw = snap_yaw(finger_yaw(T[:3, :3]))
            target = pos[b] - [0, 0, GRASP_BELOW_CENTRE]
            out.append(Contact("grasp", k.index, k.time, b, T[:3, 3].copy(), target, yaw,
                               _box_distance(T[:3, 3], pos[b])))
            carried, grasp_yaw = b, yaw
        elif carried is not None:
            T = tcp[_lowest(k.index - 1, k.index - 1)]
            s = nearest_block(T[:2, 3], pos, exclude=[carried])
            yaw = snap_yaw(finger_yaw(T[:3, :3]))
            cube = pos[s] + [0, 0, BLOCK_SIZE + RELEASE_GAP]
            target = cube - in_hand_offset(grasp_yaw, yaw)
            out.append(Contact("release", k.index, k.time, s, T[:3, 3].copy(), target, yaw,
                               _box_distance(T[:3, 3], pos[s] + [0, 0, BLOCK_SIZE])))
            pos[carried] = pos[s] + [0, 0, BLOCK_SIZE]
            carried = None
    return out


class _Segment:
    """The re-synthesised motion around one contact: knots (t, TCP position) on a vertical
    line above the contact, one rotation, and the window [start, end] it covers."""

    def __init__(self, c: Contact, before: tuple[float, float, float], after: tuple[float, float, float]):
        # before/after: (move s, hold s, height above the contact m)
        self.contact = c
        (mv_b, hold_b, h_b), (mv_a, hold_a, h_a) = before, after
        p = np.asarray(c.position, float)
        t0 = c.time
        self.start, self.end = t0 - hold_b - mv_b, t0 + hold_a + mv_a
        knots = []
        for f in np.linspace(0.0, 1.0, 5):  # approach/lower: min-jerk down the vertical
            knots.append((self.start + f * mv_b, p + [0, 0, h_b * (1 - min_jerk(f))]))
        knots.append((t0, p.copy()))
        knots.append((t0 + hold_a, p.copy()))
        for f in np.linspace(0.0, 1.0, 5)[1:]:  # lift/retreat
            knots.append((t0 + hold_a + f * mv_a, p + [0, 0, h_a * min_jerk(f)]))
        knots = [(t, x) for t, x in knots]
        self.times = np.array([t for t, _ in knots])
        self.positions = np.array([x for _, x in knots])
        self.rotation = grasp_rotation(c.yaw)


def _durations(contacts: list[Contact], t_first: float, t_last: float) -> list[tuple[float, float]]:
    """Per contact: (scale of the move before it, scale of the move after it) so that every
    gap between two contacts leaves ``MIN_TRANSFER`` s for the plan's own path."""
    def parts(c):
        if c.kind == "grasp":
            return (DESCEND, GRASP_PRE_HOLD), (LIFT, GRASP_POST_HOLD)
        return (LOWER, RELEASE_PRE_HOLD), (RETREAT, RELEASE_POST_HOLD)

    scales = [[1.0, 1.0] for _ in contacts]
    for n in range(len(contacts) + 1):
        left = contacts[n - 1] if n > 0 else None
        right = contacts[n] if n < len(contacts) else None
        ta = left.time if left else t_first
        tb = right.time if right else t_last
        hold = (parts(left)[1][1] if left else 0.0) + (parts(right)[0][1] if right else 0.0)
        move = (parts(left)[1][0] if left else 0.0) + (parts(right)[0][0] if right else 0.0)
        room = tb - ta - hold - MIN_TRANSFER
        f = 1.0 if move == 0 else float(np.clip(room / move, MIN_SCALE, 1.0))
        if left:
            scales[n - 1][1] = min(scales[n - 1][1], f)
        if right:
            scales[n][0] = min(scales[n][0], f)
    return [tuple(s) for s in scales]


def ground_contacts(traj: JointTrajectory, blocks: np.ndarray, prefix: int = 5,
                    wrong_distance: float = WRONG_PLAN_DISTANCE) -> tuple[JointTrajectory, Grounding]:
    """Ground the plan's contacts on localised ``blocks`` (3, 3) -> (grounded plan, report).

    The first ``prefix`` waypoints (observed) and the last one (home) are kept as they are.
    A wrong plan (a keyframe more than ``wrong_distance``, default ``WRONG_PLAN_DISTANCE``,
    from its contact pose) is returned unchanged; so is one with no grasp, or one whose re-synthesised segments would
    not fit between its keyframes (``Grounding.notes`` says which).

    Steps: the contacts (:func:`find_contacts`); a segment around each (:func:`_segments`);
    the knots, the plan's waypoints outside the segments and the segments' own
    (:func:`_knot_times`); the plan's TCP corrections at the segment boundaries
    (:func:`_boundary_corrections`); every knot solved with IK (:func:`_solve_knots`); the
    gripper channel (:func:`_gripper_channel`).
    """
    contacts = [replace(c, limit=wrong_distance) for c in find_contacts(traj, blocks)]
    info = Grounding(contacts)
    if info.wrong_plan:
        return traj, info
    if not contacts:
        info.notes.append("the plan never closes the gripper")
        return traj, info
    times = np.asarray(traj.times, float)
    t_first = float(times[min(prefix, len(times)) - 1])
    t_last = float(times[-1])
    if contacts[0].time - t_first < GRASP_PRE_HOLD + MIN_SCALE * DESCEND or \
            t_last - contacts[-1].time < 0.5:
        info.notes.append("a keyframe is too close to the observed prefix or the end")
        return traj, info
    segs = _segments(traj, contacts, t_first, t_last)
    knot_t = _knot_times(times, segs)
    boundaries = _boundary_corrections(traj, segs, t_first, t_last) if knot_t is not None else None
    if boundaries is None:
        info.notes.append("segments overlap (keyframes too close together)")
        return traj, info
    out = _solve_knots(traj, knot_t, segs, boundaries, t_first, t_last)
    _gripper_channel(out, knot_t, contacts, t_first, t_last)
    info.applied = True
    return JointTrajectory(knot_t, out), info


def _segments(traj: JointTrajectory, contacts: list[Contact], t_first: float,
              t_last: float) -> list[_Segment]:
    """The re-synthesised segment around each contact (its moves scaled to fit,
    :func:`_durations`; its heights from the plan's own TCP before and after it, clipped);
    each contact's ``segment`` is set to its window."""
    robot = panda.pinocchio_panda()
    times = np.asarray(traj.times, float)
    segs = []
    for c, (fb, fa) in zip(contacts, _durations(contacts, t_first, t_last)):
        t_b, t_a = c.time - GRASP_PRE_HOLD - DESCEND * fb, None
        plan_z_before = robot.tcp_pose(traj.at(max(t_b, times[0])))[2, 3] - c.position[2]
        if c.kind == "grasp":
            t_a = c.time + GRASP_POST_HOLD + LIFT * fa
            plan_z_after = robot.tcp_pose(traj.at(min(t_a, t_last)))[2, 3] - c.position[2]
            before = (DESCEND * fb, GRASP_PRE_HOLD, float(np.clip(plan_z_before, HOVER_MIN, HOVER_MAX)))
            after = (LIFT * fa, GRASP_POST_HOLD, float(np.clip(plan_z_after, LIFT_MIN, LIFT_MAX)))
        else:
            before = (LOWER * fb, RELEASE_PRE_HOLD, float(np.clip(plan_z_before, LOWER_MIN, LOWER_MAX)))
            after = (RETREAT * fa, RELEASE_POST_HOLD, RETREAT_UP)
        segs.append(_Segment(c, before, after))
        c.segment = (float(segs[-1].start), float(segs[-1].end))
    return segs


def _knot_times(times: np.ndarray, segs: list[_Segment]) -> np.ndarray | None:
    """The sorted knot times: the plan's waypoints outside the segments and the segments' own
    knots; None where two knots coincide (overlapping segments)."""
    inside = np.zeros(len(times), bool)
    for s in segs:
        inside |= (times >= s.start - 1e-9) & (times <= s.end + 1e-9)
    keep_idx = [i for i in range(len(times)) if not inside[i]]
    knot_t = np.concatenate([times[keep_idx], *[s.times for s in segs]])
    order = np.argsort(knot_t, kind="stable")
    knot_t = knot_t[order]
    if np.any(np.diff(knot_t) <= 1e-6):
        return None
    return knot_t


def _boundary_corrections(traj: JointTrajectory, segs: list[_Segment], t_first: float, t_last: float
                          ) -> tuple[np.ndarray, np.ndarray, list[Rotation]] | None:
    """(times, position corrections (n, 3), rotation corrections) at the segment boundaries:
    each segment's target against the plan's own TCP there, zero at the end of the observed
    prefix and at the last waypoint. None where the boundaries are out of order (overlap)."""
    robot = panda.pinocchio_panda()
    bt, bp, br = [t_first], [np.zeros(3)], [Rotation.identity()]
    for s in segs:
        for t, x in ((s.times[0], s.positions[0]), (s.times[-1], s.positions[-1])):
            T = robot.tcp_pose(traj.at(t))
            bt.append(t)
            bp.append(x - T[:3, 3])
            br.append(Rotation.from_matrix(s.rotation @ T[:3, :3].T))
    bt.append(t_last)
    bp.append(np.zeros(3))
    br.append(Rotation.identity())
    bt = np.array(bt)
    if np.any(np.diff(bt) < 0):
        return None
    return bt, np.array(bp), br


def _solve_knots(traj: JointTrajectory, knot_t: np.ndarray, segs: list[_Segment],
                 boundaries: tuple[np.ndarray, np.ndarray, list[Rotation]], t_first: float,
                 t_last: float) -> np.ndarray:
    """(len(knot_t), 8) joints: the plan's own outside (t_first, t_last); a segment's knot at
    its target; any other knot at the plan's TCP moved by the boundary corrections, blended
    linearly (slerp for the rotation). Each solved by IK from the previous knot, posture toward
    the plan's (its gripper channel is set after)."""
    robot = panda.pinocchio_panda()
    bt, bp, br = boundaries
    seg_of = {}
    for n, s in enumerate(segs):
        for m, t in enumerate(s.times):
            seg_of[round(float(t), 9)] = (n, m)
    ik = TcpIK()
    out = np.zeros((len(knot_t), 8))
    prev = np.asarray(traj.q, float)[0]
    for j, t in enumerate(knot_t):
        q_plan = traj.at(t)
        if t <= t_first + 1e-9 or t >= t_last - 1e-9:
            out[j] = q_plan
            prev = q_plan
            continue
        key = round(float(t), 9)
        if key in seg_of:
            n, m = seg_of[key]
            p_target, R_target = segs[n].positions[m], segs[n].rotation
        else:
            T = robot.tcp_pose(q_plan)
            k = int(np.clip(np.searchsorted(bt, t, side="right") - 1, 0, len(bt) - 2))
            f = (t - bt[k]) / max(bt[k + 1] - bt[k], 1e-9)
            dp = bp[k] + f * (bp[k + 1] - bp[k])
            dR = Slerp([0.0, 1.0], Rotation.concatenate([br[k], br[k + 1]]))(f)
            if np.linalg.norm(dp) < 1e-4 and dR.magnitude() < 1e-3:
                out[j] = q_plan
                prev = q_plan
                continue
            p_target, R_target = T[:3, 3] + dp, dR.as_matrix() @ T[:3, :3]
        qi, _ = ik.solve(se3(p_target, R_target), q0=prev, dt=0.1, max_iters=40, tol=IK_TOL,
                         posture=q_plan)
        out[j, :7] = qi[:7]
        prev = out[j].copy()
    return out


def _gripper_channel(out: np.ndarray, knot_t: np.ndarray, contacts: list[Contact], t_first: float,
                     t_last: float) -> None:
    """Set ``out``'s gripper channel in place: it ramps over ``GRIPPER_RAMP`` s through the
    midpoint at the plan's keyframe times (within the gripper's velocity and acceleration
    limits); outside (t_first, t_last) it stays the plan's."""
    events = sorted([(c.time, c.kind) for c in contacts])
    for j, t in enumerate(knot_t):
        if t <= t_first + 1e-9 or t >= t_last - 1e-9:
            continue
        g = GRIPPER_OPEN
        for te, kind in events:
            f = float(np.clip((t - te) / GRIPPER_RAMP + 0.5, 0.0, 1.0))
            closed = f if kind == "grasp" else 1.0 - f
            if t >= te - GRIPPER_RAMP / 2:
                g = GRIPPER_OPEN + closed * (GRIPPER_CLOSED - GRIPPER_OPEN)
        out[j, 7] = g


__all__ = ["Contact", "Grounding", "WRONG_PLAN_DISTANCE", "IN_HAND_OFFSET",
           "find_contacts", "ground_contacts", "nearest_block", "snap_yaw",
           "in_hand_offset"]
