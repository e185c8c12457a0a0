"""The scripted stacking expert: task-space waypoints -> mink IK -> closed-loop tracking in MuJoCo.

A demonstration follows a fixed schedule (the same number of control ticks for every scene, so
that the stored, temporally downsampled episode has one ``dt``): hold still at home, then for
each of the two moves (the goal's second block onto the base, the third onto the second)
hover -> descend -> close -> lift -> carry -> descend -> open -> retreat, and back home. Grasps
are real, by friction: no welds, no teleporting blocks. The expert reads the simulator state
(it is privileged); the learned planner never does.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from executor.sim.env import Env
from executor.sim.verify import Outcome, verify
from kinematics.ik import TcpIK, se3
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, CONTROL_DT, Scene, check_combo

# TCP heights (m, above the table top) and timings (s) of the script.
HOVER_Z = 0.15  # above a block before descending
CARRY_Z = 0.21  # TCP height while carrying over the tower
GRASP_BELOW_CENTRE = 0.005  # TCP this far below the cube centre at the grasp
RELEASE_GAP = 0.004  # release with the carried cube's bottom this far above its support
HAND_HALF = (0.032, 0.104)  # hand footprint half-extents across / along the finger axis
HAND_UNDERSIDE = 0.037  # hand underside above the TCP
SEGMENTS = (  # (name, seconds) of one pick-and-place
    ("hover", 1.6), ("descend", 0.8), ("settle", 0.2), ("close", 0.4), ("lift", 0.6),
    ("carry", 1.4), ("lower", 0.8), ("settle", 0.2), ("open", 0.3), ("retreat", 0.5),
)
CORRECT_S = 0.2  # s, final xy correction before the release
HOLD_START = 1.6  # s still at home (covers the first Tg = 5 stored steps)
RETURN_HOME = 1.6
HOLD_END = 0.4
T_DEFAULT = 50
GRIPPER_OPEN, GRIPPER_CLOSED = panda.GRIPPER_MAX, 0.0


def episode_ticks() -> int:
    """Control ticks of one demonstration (the same for every scene)."""
    secs = HOLD_START + 2 * (sum(s for _, s in SEGMENTS) + dict(SEGMENTS)["settle"] + CORRECT_S) \
        + RETURN_HOME + HOLD_END
    return int(round(secs / CONTROL_DT))


def stored_ticks(T: int = T_DEFAULT) -> np.ndarray:
    """Which control ticks are stored when an episode is downsampled to T steps."""
    return np.round(np.linspace(0, episode_ticks(), T)).astype(int)


def stored_dt(T: int = T_DEFAULT) -> float:
    """Mean seconds between two stored steps of a T-step episode."""
    return episode_ticks() * CONTROL_DT / (T - 1)


def stored_trajectory(joints: np.ndarray, observed: np.ndarray | None = None) -> JointTrajectory:
    """Joints at the T stored steps of an episode ((T, 8): a demonstration's or a decoded
    plan's) as a :class:`~kinematics.JointTrajectory` on the control clock, waypoint ``t`` at
    ``stored_ticks(T)[t] * CONTROL_DT`` s. ``observed`` (Tg, 8), the joints measured over the
    observed prefix, replaces the first Tg waypoints (the robot really is there)."""
    q = np.array(joints, dtype=float, copy=True)
    if observed is not None:
        q[:len(observed)] = observed
    return JointTrajectory(stored_ticks(len(q)) * CONTROL_DT, q)


def min_jerk(s: float) -> float:
    r"""Minimum-jerk time scaling :math:`10 s^3 - 15 s^4 + 6 s^5` of :math:`s` clipped to
    :math:`[0, 1]` (zero velocity and acceleration at both ends)."""
    s = min(max(s, 0.0), 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def grasp_rotation(yaw: float) -> np.ndarray:
    """TCP rotation pointing down (z to -z world) with the finger axis at ``yaw`` about z."""
    return Rotation.from_euler("z", yaw).as_matrix() @ np.diag([1.0, -1.0, -1.0])


def choose_yaw(target_xy: np.ndarray, obstacles: list[tuple[np.ndarray, float]]) -> float:
    """Pick 0 or 90 deg so that the hand's footprint keeps the most clearance from the other
    blocks / the tower; obstacles are (xy, top height) pairs."""
    best, best_score = 0.0, -np.inf
    for yaw in (0.0, np.pi / 2):
        c, s = np.cos(yaw), np.sin(yaw)
        score = np.inf
        for xy, top in obstacles:
            d = np.asarray(xy) - target_xy
            across, along = abs(c * d[0] + s * d[1]), abs(-s * d[0] + c * d[1])
            clear = max(across - HAND_HALF[0], along - HAND_HALF[1]) - BLOCK_SIZE / 2
            score = min(score, clear + (0.05 if top < HAND_UNDERSIDE + BLOCK_SIZE / 2 else 0.0))
        if score > best_score:
            best, best_score = yaw, score
    return best


@dataclass
class Demonstration:
    """A full-rate expert run. ``joints``/``blocks``/``targets`` have one row per control tick."""

    scene: Scene
    goal: str
    joints: np.ndarray  # (N, 8) measured
    targets: np.ndarray  # (N, 8) commanded joint targets
    blocks: np.ndarray  # (N, 3, 7)
    images: dict[int, np.ndarray] = field(default_factory=dict)  # tick -> (64, 64, 3)
    outcome: Outcome = Outcome(False, "not run")

    def downsample(self, T: int = T_DEFAULT) -> dict:
        ticks = stored_ticks(T)
        return {
            "images": np.stack([self.images[t] for t in ticks]).astype(np.uint8),
            "joints": self.joints[ticks].astype(np.float32),
            "blocks": self.blocks[ticks].astype(np.float32),
        }


class Expert:
    """Runs the script in an :class:`Env` (one per process; reuses its renderer)."""

    def __init__(self, env: Env | None = None):
        self.env = env or Env()
        self.ik = TcpIK()

    def run(self, scene: Scene, goal: str, T: int = T_DEFAULT, render: bool = True) -> Demonstration:
        goal = check_combo(goal)
        env, ik = self.env, self.ik
        env.reset(scene)
        ik.reset(panda.home())
        render_at = set(stored_ticks(T).tolist()) if render else set()
        log_j, log_t, log_b, images = [], [], [], {}
        state = {"tick": 0, "grip": GRIPPER_OPEN}

        def record(target):
            t = state["tick"]
            if t in render_at:
                images[t] = env.render()
            log_j.append(env.joints())
            log_t.append(target.copy())
            log_b.append(env.blocks())

        def tick(target):
            record(target)
            env.step(target)
            state["tick"] += 1

        def hold(seconds, q=None):
            for _ in range(int(round(seconds / CONTROL_DT))):
                q_t = ik.q if q is None else q
                q_t = q_t.copy()
                q_t[7] = state["grip"]
                tick(q_t)

        def move(seconds, p1, R1):
            T0 = ik.tcp()
            p0, R0 = T0.translation(), T0.rotation().as_matrix()
            slerp = Slerp([0, 1], Rotation.from_matrix([R0, R1]))
            n = int(round(seconds / CONTROL_DT))
            for k in range(1, n + 1):
                s = min_jerk(k / n)
                target = se3(p0 + s * (np.asarray(p1) - p0), slerp(s).as_matrix())
                q = ik.step(target, CONTROL_DT / 2, iterations=2)  # two half-steps per tick
                q[7] = state["grip"]
                tick(q)

        def gripper(seconds, opening):
            state["grip"] = opening
            hold(seconds)

        hold(HOLD_START, panda.home())
        top = scene.table_top
        order = [BLOCK_NAMES.index(c) for c in goal]
        dur = dict(SEGMENTS)
        for level in (1, 2):
            mover, support = order[level], order[level - 1]
            blocks = env.blocks()
            pick = blocks[mover, :3]
            others = [(blocks[i, :2], blocks[i, 2] + BLOCK_SIZE / 2 - top)
                      for i in range(3) if i != mover]
            yaw = choose_yaw(pick[:2], others)
            R = grasp_rotation(yaw)
            grasp = pick - np.array([0, 0, GRASP_BELOW_CENTRE])
            move(dur["hover"], grasp + [0, 0, HOVER_Z - grasp[2] + top], R)
            move(dur["descend"], grasp, R)
            hold(dur["settle"])
            gripper(dur["close"], GRIPPER_CLOSED)
            move(dur["lift"], grasp + [0, 0, CARRY_Z - grasp[2] + top], R)
            # where the cube sits in the hand (it can swing about the finger axis while
            # carried): measured after the lift and again above the tower, before lowering
            def place_target():
                in_hand = env.blocks()[mover, :3] - env.tcp_pose()[0]
                centre = env.blocks()[support, :3] + [0, 0, BLOCK_SIZE + RELEASE_GAP]
                return centre - in_hand
            place_tcp = place_target()
            move(dur["carry"], [place_tcp[0], place_tcp[1], top + CARRY_Z], R)
            hold(dur["settle"])
            place_tcp = place_target()
            move(dur["lower"], place_tcp, R)
            # last correction of the residual xy error before letting go
            place_tcp = place_target()
            move(CORRECT_S, place_tcp, R)
            hold(dur["settle"])
            gripper(dur["open"], GRIPPER_OPEN)
            move(dur["retreat"], place_tcp + [0, 0, 0.08], R)
        # back home in joint space (min-jerk), then hold
        q0 = ik.q.copy()
        n = int(round(RETURN_HOME / CONTROL_DT))
        for k in range(1, n + 1):
            q = q0 + min_jerk(k / n) * (panda.home() - q0)
            tick(q)
        ik.reset(panda.home())
        hold(HOLD_END, panda.home())
        record(panda.home())  # the final state (tick == episode_ticks())
        demo = Demonstration(scene, goal, np.array(log_j), np.array(log_t), np.array(log_b), images)
        demo.outcome = verify(env.blocks(), goal, env.block_velocities(), scene.table_top)
        return demo
