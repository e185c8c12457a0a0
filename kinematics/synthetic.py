"""A scripted pick-and-place joint plan, a stand-in for a decoded plan in tests and benchmarks.

The script mirrors the expert's schedule without simulating physics: hold at home, then for
each of the two moves hover -> descend -> settle -> close -> lift -> carry -> lower -> settle
-> open -> retreat, return home in joint space, hold. The TCP path is tracked with
:class:`kinematics.ik.TcpIK` (mink, no collision avoidance) at ``dt`` and then downsampled
to ``n_waypoints`` like a stored episode. The gripper channel imitates *measured* openings:
0.08 m open, ``BLOCK_SIZE - 1 mm`` while holding a block.
"""

from __future__ import annotations

import mink
import numpy as np

from kinematics.carry import initial_block_poses
from kinematics.collision_model import build_collision_world
from kinematics.errors import KinematicsError
from kinematics.ik import TcpIK, se3
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, CONTROL_DT, Scene

HOVER = 0.15  # m, TCP above the table top when hovering over a block
CARRY = 0.21  # m, TCP above the table top while carrying
GRASP_BELOW_CENTRE = 0.005  # m
RELEASE_GAP = 0.004  # m, carried block bottom above its support at the release
RETREAT = 0.08  # m
HELD_OPENING = BLOCK_SIZE - 0.001  # m, measured opening while holding a block
SCHEDULE = (("hover", 1.6), ("descend", 0.8), ("settle", 0.2), ("close", 0.4), ("lift", 0.6),
            ("carry", 1.4), ("lower", 0.8), ("settle", 0.2), ("open", 0.3), ("retreat", 0.5))
HOLD_START, RETURN_HOME, HOLD_END = 1.6, 1.6, 0.4  # s


def _min_jerk(s: np.ndarray | float):
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def down_rotation(yaw: float) -> np.ndarray:
    """TCP rotation pointing down (TCP z = -world z), finger axis at ``yaw`` about world z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])


def _yaw_for(target: np.ndarray, others: list[np.ndarray]) -> float:
    """0 or 90 deg, whichever keeps the finger axis (TCP y) pointing away from other blocks."""
    best, score = 0.0, -np.inf
    for yaw in (0.0, np.pi / 2):
        axis = np.array([-np.sin(yaw), np.cos(yaw)])  # finger axis (TCP y) in world xy
        # distance of the other blocks from the finger axis line (2-D cross product)
        s = min((abs(axis[0] * (o[1] - target[1]) - axis[1] * (o[0] - target[0]))
                 for o in others), default=1.0)
        if s > score:
            best, score = yaw, s
    return best


def pick_and_place_plan(scene: Scene, goal: str = "RGB", n_waypoints: int | None = 50,
                        dt: float = CONTROL_DT) -> JointTrajectory:
    """Joint plan stacking the scene's blocks in ``goal`` order (base first).

    Args:
        scene: block positions.
        goal: e.g. "RGB": G onto R, then B onto G.
        n_waypoints: downsample to this many waypoints (None: keep the ``dt`` grid).
        dt: control period of the script (s).
    """
    ik = TcpIK()
    ik.reset(panda.home().copy())
    script = _Recorder(ik, dt)
    top = scene.table_top
    blocks = np.array(scene.blocks, float)
    script.hold(HOLD_START)
    order = [BLOCK_NAMES.index(c) for c in goal.upper()]
    dur = dict(SCHEDULE)
    for level in (1, 2):
        mover, support = order[level], order[level - 1]
        pick = blocks[mover].copy()
        others = [blocks[i] for i in range(3) if i != mover]
        R = down_rotation(_yaw_for(pick, others))
        grasp = pick - [0, 0, GRASP_BELOW_CENTRE]
        script.move(dur["hover"], np.array([grasp[0], grasp[1], top + HOVER]), R)
        script.move(dur["descend"], grasp, R)
        script.hold(dur["settle"])
        script.gripper(dur["close"], HELD_OPENING)
        script.move(dur["lift"], np.array([grasp[0], grasp[1], top + CARRY]), R)
        place_centre = blocks[support] + [0, 0, BLOCK_SIZE + RELEASE_GAP]
        place_tcp = place_centre - [0, 0, GRASP_BELOW_CENTRE]
        script.move(dur["carry"], np.array([place_tcp[0], place_tcp[1], top + CARRY]), R)
        script.move(dur["lower"], place_tcp, R)
        script.hold(dur["settle"])
        script.gripper(dur["open"], panda.GRIPPER_MAX)
        script.move(dur["retreat"], place_tcp + [0, 0, RETREAT], R)
        blocks[mover] = place_centre
    q0 = ik.q.copy()
    n = int(round(RETURN_HOME / dt))
    for k in range(1, n + 1):
        script.emit(q0 + float(_min_jerk(k / n)) * (panda.home() - q0))
    ik.reset(panda.home())
    script.hold(HOLD_END)
    script.emit(panda.home())
    full = JointTrajectory.uniform(np.array(script.rows), dt)
    if n_waypoints is None:
        return full
    t = np.linspace(full.times[0], full.times[-1], n_waypoints)
    return JointTrajectory(t, full.at(t))


class _Recorder:
    """The scripted motions of :func:`pick_and_place_plan`: one row (arm from the IK, the
    gripper's current opening) per control tick ``dt``."""

    def __init__(self, ik: TcpIK, dt: float):
        self.ik, self.dt = ik, dt
        self.rows: list[np.ndarray] = []
        self.grip = panda.GRIPPER_MAX

    def emit(self, qa: np.ndarray) -> None:
        r = qa.copy()
        r[7] = self.grip
        self.rows.append(r)

    def hold(self, seconds: float) -> None:
        for _ in range(int(round(seconds / self.dt))):
            self.emit(self.ik.q)

    def move(self, seconds: float, p1: np.ndarray, R1: np.ndarray) -> None:
        """Min-jerk to TCP pose (p1, R1) along the rotation vector from the current one."""
        T0 = self.ik.tcp()
        p0, R0 = T0.translation(), T0.rotation()
        w = (R0.inverse() @ mink.SO3.from_matrix(R1)).log()  # rotation vector R0 -> R1
        n = int(round(seconds / self.dt))
        for k in range(1, n + 1):
            s = float(_min_jerk(k / n))
            Rs = (R0 @ mink.SO3.exp(s * w)).as_matrix()
            # two IK iterations of dt/2: VelocityLimit then bounds the motion per tick
            self.ik.step(se3(p0 + s * (p1 - p0), Rs), self.dt / 2, iterations=2)
            self.emit(self.ik.q)

    def gripper(self, seconds: float, target: float) -> None:
        """Min-jerk of the gripper opening to ``target``, the arm held."""
        g0 = self.grip
        n = int(round(seconds / self.dt))
        for k in range(1, n + 1):
            self.grip = g0 + float(_min_jerk(k / n)) * (target - g0)
            self.emit(self.ik.q)


# --------------------------------------------------------------------------- defects

DEFECTS = ("joint_limit", "velocity", "self_collision", "below_table", "through_block")


def _bump(plan: JointTrajectory, k: int, delta: np.ndarray, half_width: int) -> JointTrajectory:
    """Add ``delta`` (8,) at waypoint ``k``, faded in/out with cos^2 over +-half_width."""
    q = plan.q.copy()
    for d in range(-half_width, half_width + 1):
        i = k + d
        if 0 <= i < len(q):
            q[i] += np.cos(0.5 * np.pi * d / (half_width + 1)) ** 2 * delta
    return plan.with_q(q)


def with_defect(plan: JointTrajectory, scene: Scene, kind: str, index: int | None = None,
                seed: int = 0) -> tuple[JointTrajectory, int]:
    """A copy of ``plan`` (a :func:`pick_and_place_plan` with 50 waypoints) with one defect.

    Kinds:
        "joint_limit": panda_joint6 pushed 0.05 rad above its upper limit (smooth bump).
        "velocity": one waypoint of the initial hold with panda_joint1 + 0.8 rad (a spike:
            |v| ~ 2.3 rad/s > 2.175 into and out of it, accelerations still within limits).
        "self_collision": a smooth detour to a posture in which the arm hits itself
            (found by a seeded search around the plan's posture).
        "below_table": a smooth dip of the TCP 2 cm below the table top, beside the blocks.
        "through_block": a smooth detour that puts a finger 1.5 cm into a block that is not
            being carried.

    Returns:
        (defective plan, waypoint index of the defect).
    """
    make = {"velocity": _velocity_defect, "joint_limit": _joint_limit_defect,
            "below_table": _below_table_defect, "through_block": _through_block_defect,
            "self_collision": _self_collision_defect}.get(kind)
    if make is None:
        raise KinematicsError(f"unknown defect {kind!r}; use one of {', '.join(DEFECTS)}")
    kf = [k.index for k in plan.keyframes()]
    return make(plan, scene, kf, index, seed)


def _velocity_defect(plan: JointTrajectory, scene: Scene, kf: list[int], index: int | None,
                     seed: int) -> tuple[JointTrajectory, int]:
    k = 2 if index is None else index
    delta = np.zeros(8)
    delta[0] = 0.8
    return _bump(plan, k, delta, 0), k


def _joint_limit_defect(plan: JointTrajectory, scene: Scene, kf: list[int], index: int | None,
                        seed: int) -> tuple[JointTrajectory, int]:
    hi = panda.joint_ranges().T[1]
    k = (kf[0] + 4) if index is None else index  # during the first carry
    delta = np.zeros(8)
    delta[5] = (hi[5] + 0.05) - plan.q[k, 5]  # wrist pitch: tilts the hand, hits nothing
    return _bump(plan, k, delta, 2), k


def _below_table_defect(plan: JointTrajectory, scene: Scene, kf: list[int], index: int | None,
                        seed: int) -> tuple[JointTrajectory, int]:
    q, ik = plan.q, TcpIK()
    k = 5 if index is None else index  # leaving home, before the first hover
    ik.reset(q[k])
    # a spot on the table well away from the blocks, beside the task area
    spots = np.array([[0.25, 0.30], [0.25, -0.30]])
    far = spots[np.argmax([np.min(np.linalg.norm(scene.blocks[:, :2] - s_, axis=1))
                           for s_ in spots])]
    p = np.array([far[0], far[1], scene.table_top - 0.02])
    qt, _ = ik.solve(se3(p, ik.tcp().rotation().as_matrix()), q0=q[k], max_iters=400)
    delta = qt - q[k]
    delta[7] = 0.0
    return _bump(plan, k, delta, 3), k


def _through_block_defect(plan: JointTrajectory, scene: Scene, kf: list[int], index: int | None,
                          seed: int) -> tuple[JointTrajectory, int]:
    q, ik = plan.q, TcpIK()
    k = (kf[0] - 5) if index is None else index  # hovering toward the first block
    # a block that stays put during the first move: neither grasped there nor the support
    ik.reset(q[kf[0]])
    grasped = int(np.argmin(np.linalg.norm(scene.blocks - ik.tcp().translation(), axis=1)))
    ik.reset(q[kf[1] - 1])
    support = int(np.argmin(np.linalg.norm(scene.blocks[:, :2] - ik.tcp().translation()[:2],
                                           axis=1)))
    mover = next(b for b in range(3) if b not in (grasped, support))
    c = scene.blocks[mover] + np.array([0.0, 0.0, 0.02])  # 1.5 cm below its top face
    others = [scene.blocks[b, :2] for b in range(3) if b != mover]
    ik.reset(q[k])
    R = ik.tcp().rotation().as_matrix()  # keep the hand's orientation
    y = R[:, 1]  # finger axis: the left pad sits at TCP + opening / 2 * y
    options = [(c - 0.04 * y, c - 0.08 * y), (c + 0.04 * y, c + 0.08 * y)]  # (TCP, other pad)
    p = max(options, key=lambda o: min(np.linalg.norm(o[1][:2] - b) for b in others))[0]
    qt, _ = ik.solve(se3(p, R), q0=q[k], max_iters=400)
    delta = qt - q[k]
    delta[7] = 0.0
    return _bump(plan, k, delta, 3), k


def _self_collision_defect(plan: JointTrajectory, scene: Scene, kf: list[int], index: int | None,
                           seed: int) -> tuple[JointTrajectory, int]:
    lo, hi = panda.joint_ranges().T
    q = plan.q
    k = (kf[-1] + 4) if index is None else index
    w = build_collision_world()
    w.set_block_poses(initial_block_poses(scene.blocks))
    rng = np.random.default_rng(seed)
    best = None
    for _ in range(300):
        d = rng.normal(size=7)
        d /= np.linalg.norm(d)
        for s in np.linspace(0.1, 1.5, 15):
            qc = q[k].copy()
            qc[:7] += s * d
            if np.any(qc < lo) or np.any(qc > hi):
                break
            ds, _, de, _ = w.min_distances(panda.to_finger_q(qc))
            if de < 0.03:
                break
            if ds < -0.01:
                if best is None or s < best[0]:
                    best = (s, qc)
                break
    if best is None:
        raise KinematicsError("no self-colliding posture found near the plan; try another seed")
    delta = best[1] - q[k]
    return _bump(plan, k, delta, 2), k
