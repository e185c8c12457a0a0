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
        """Stack ``scene``'s blocks in ``goal`` order (base first) -> the full-rate demonstration,
        verified. ``render``: record the camera at the ``T`` stored ticks."""
        goal = check_combo(goal)
        self.env.reset(scene)
        self.ik.reset(panda.home())
        script = _Script(self.env, self.ik, set(stored_ticks(T).tolist()) if render else set())
        script.hold(HOLD_START, panda.home())
        order = [BLOCK_NAMES.index(c) for c in goal]
        for level in (1, 2):
            script.pick_and_place(order[level], order[level - 1], scene.table_top)
        script.return_home()
        script.record(panda.home())  # the final state (tick == episode_ticks())
        demo = Demonstration(scene, goal, np.array(script.log_j), np.array(script.log_t),
                             np.array(script.log_b), script.images)
        demo.outcome = verify(self.env.blocks(), goal, self.env.block_velocities(), scene.table_top)
        return demo


class _Script:
    """The expert's motions in one run: each control tick commands a joint target, steps the
    simulation and records the joints, the target, the blocks (and the camera at the stored
    ticks)."""

    def __init__(self, env: Env, ik: TcpIK, render_at: set[int]):
        self.env, self.ik, self.render_at = env, ik, render_at
        self.log_j: list[np.ndarray] = []
        self.log_t: list[np.ndarray] = []
        self.log_b: list[np.ndarray] = []
        self.images: dict[int, np.ndarray] = {}
        self.tick_n, self.grip = 0, GRIPPER_OPEN

    def record(self, target: np.ndarray) -> None:
        if self.tick_n in self.render_at:
            self.images[self.tick_n] = self.env.render()
        self.log_j.append(self.env.joints())
        self.log_t.append(target.copy())
        self.log_b.append(self.env.blocks())

    def tick(self, target: np.ndarray) -> None:
        self.record(target)
        self.env.step(target)
        self.tick_n += 1

    def hold(self, seconds: float, q: np.ndarray | None = None) -> None:
        """Hold ``q`` (default: the IK's joints), the gripper at its current opening."""
        for _ in range(int(round(seconds / CONTROL_DT))):
            q_t = self.ik.q if q is None else q
            q_t = q_t.copy()
            q_t[7] = self.grip
            self.tick(q_t)

    def move(self, seconds: float, p1: np.ndarray, R1: np.ndarray) -> None:
        """Min-jerk in task space to TCP pose (p1, R1) (slerp for the rotation), two IK
        half-steps per tick."""
        T0 = self.ik.tcp()
        p0, R0 = T0.translation(), T0.rotation().as_matrix()
        slerp = Slerp([0, 1], Rotation.from_matrix([R0, R1]))
        n = int(round(seconds / CONTROL_DT))
        for k in range(1, n + 1):
            s = min_jerk(k / n)
            target = se3(p0 + s * (np.asarray(p1) - p0), slerp(s).as_matrix())
            q = self.ik.step(target, CONTROL_DT / 2, iterations=2)  # two half-steps per tick
            q[7] = self.grip
            self.tick(q)

    def gripper(self, seconds: float, opening: float) -> None:
        self.grip = opening
        self.hold(seconds)

    def place_target(self, mover: int, support: int) -> np.ndarray:
        """The TCP position that puts the carried cube ``RELEASE_GAP`` above ``support``, from
        where the cube sits in the hand now (it can swing about the finger axis while carried)."""
        in_hand = self.env.blocks()[mover, :3] - self.env.tcp_pose()[0]
        centre = self.env.blocks()[support, :3] + [0, 0, BLOCK_SIZE + RELEASE_GAP]
        return centre - in_hand

    def pick_and_place(self, mover: int, support: int, top: float) -> None:
        """Grasp ``mover`` from above (yaw clear of the other cubes), carry it over ``support``
        and release it there; the place is re-measured after the lift, above the tower and
        once more before letting go."""
        dur = dict(SEGMENTS)
        blocks = self.env.blocks()
        pick = blocks[mover, :3]
        others = [(blocks[i, :2], blocks[i, 2] + BLOCK_SIZE / 2 - top)
                  for i in range(3) if i != mover]
        R = grasp_rotation(choose_yaw(pick[:2], others))
        grasp = pick - np.array([0, 0, GRASP_BELOW_CENTRE])
        self.move(dur["hover"], grasp + [0, 0, HOVER_Z - grasp[2] + top], R)
        self.move(dur["descend"], grasp, R)
        self.hold(dur["settle"])
        self.gripper(dur["close"], GRIPPER_CLOSED)
        self.move(dur["lift"], grasp + [0, 0, CARRY_Z - grasp[2] + top], R)
        place_tcp = self.place_target(mover, support)
        self.move(dur["carry"], [place_tcp[0], place_tcp[1], top + CARRY_Z], R)
        self.hold(dur["settle"])
        self.move(dur["lower"], self.place_target(mover, support), R)
        place_tcp = self.place_target(mover, support)  # the residual xy error before letting go
        self.move(CORRECT_S, place_tcp, R)
        self.hold(dur["settle"])
        self.gripper(dur["open"], GRIPPER_OPEN)
        self.move(dur["retreat"], place_tcp + [0, 0, 0.08], R)

    def return_home(self) -> None:
        """Back home in joint space (min-jerk), then hold."""
        q0 = self.ik.q.copy()
        n = int(round(RETURN_HOME / CONTROL_DT))
        for k in range(1, n + 1):
            self.tick(q0 + min_jerk(k / n) * (panda.home() - q0))
        self.ik.reset(panda.home())
        self.hold(HOLD_END, panda.home())
