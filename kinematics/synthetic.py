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

from kinematics.ik import TcpIK, se3
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, Scene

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
        s = min((abs(float(np.cross(axis, o[:2] - target[:2]))) for o in others), default=1.0)
        if s > score:
            best, score = yaw, s
    return best


def pick_and_place_plan(scene: Scene, goal: str = "RGB", n_waypoints: int | None = 50,
                        dt: float = 0.02) -> JointTrajectory:
    """Joint plan stacking the scene's blocks in ``goal`` order (base first).

    Args:
        scene: block positions.
        goal: e.g. "RGB": G onto R, then B onto G.
        n_waypoints: downsample to this many waypoints (None: keep the ``dt`` grid).
        dt: control period of the script (s).
    """
    ik = TcpIK()
    q = panda.home().copy()
    ik.reset(q)
    rows: list[np.ndarray] = []
    grip = panda.GRIPPER_MAX
    top = scene.table_top
    blocks = np.array(scene.blocks, float)

    def emit(qa: np.ndarray) -> None:
        r = qa.copy()
        r[7] = grip
        rows.append(r)

    def hold(seconds: float) -> None:
        for _ in range(int(round(seconds / dt))):
            emit(ik.q)

    def move(seconds: float, p1: np.ndarray, R1: np.ndarray) -> None:
        T0 = ik.tcp()
        p0, R0 = T0.translation(), T0.rotation()
        w = (R0.inverse() @ mink.SO3.from_matrix(R1)).log()  # rotation vector R0 -> R1
        n = int(round(seconds / dt))
        for k in range(1, n + 1):
            s = float(_min_jerk(k / n))
            Rs = (R0 @ mink.SO3.exp(s * w)).as_matrix()
            # two IK iterations of dt/2: VelocityLimit then bounds the motion per tick
            ik.step(se3(p0 + s * (p1 - p0), Rs), dt / 2, iterations=2)
            emit(ik.q)

    def gripper(seconds: float, target: float) -> None:
        nonlocal grip
        g0 = grip
        n = int(round(seconds / dt))
        for k in range(1, n + 1):
            grip = g0 + float(_min_jerk(k / n)) * (target - g0)
            emit(ik.q)

    hold(HOLD_START)
    order = [BLOCK_NAMES.index(c) for c in goal.upper()]
    dur = dict(SCHEDULE)
    for level in (1, 2):
        mover, support = order[level], order[level - 1]
        pick = blocks[mover].copy()
        others = [blocks[i] for i in range(3) if i != mover]
        R = down_rotation(_yaw_for(pick, others))
        grasp = pick - [0, 0, GRASP_BELOW_CENTRE]
        move(dur["hover"], np.array([grasp[0], grasp[1], top + HOVER]), R)
        move(dur["descend"], grasp, R)
        hold(dur["settle"])
        gripper(dur["close"], HELD_OPENING)
        move(dur["lift"], np.array([grasp[0], grasp[1], top + CARRY]), R)
        place_centre = blocks[support] + [0, 0, BLOCK_SIZE + RELEASE_GAP]
        place_tcp = place_centre - [0, 0, GRASP_BELOW_CENTRE]
        move(dur["carry"], np.array([place_tcp[0], place_tcp[1], top + CARRY]), R)
        move(dur["lower"], place_tcp, R)
        hold(dur["settle"])
        gripper(dur["open"], panda.GRIPPER_MAX)
        move(dur["retreat"], place_tcp + [0, 0, RETREAT], R)
        blocks[mover] = place_centre
    q0 = ik.q.copy()
    n = int(round(RETURN_HOME / dt))
    for k in range(1, n + 1):
        qa = q0 + float(_min_jerk(k / n)) * (panda.home() - q0)
        emit(qa)
    ik.reset(panda.home())
    hold(HOLD_END)
    emit(panda.home())
    full = JointTrajectory.uniform(np.array(rows), dt)
    if n_waypoints is None:
        return full
    t = np.linspace(full.times[0], full.times[-1], n_waypoints)
    return JointTrajectory(t, full.at(t))
