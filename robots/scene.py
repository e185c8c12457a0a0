"""The stacking scene: a table, red/green/blue 5 cm cubes on a grid, a fixed camera, lights.

Frames and units: world frame at the Panda's base (x forward, z up), metres. The table top is
the plane ``z = TABLE_TOP`` (the base height). The task area is a 30 cm x 30 cm square in
front of the robot; block cells come from a 10x10 (train) or 8x8 (test) grid over it, as in
the paper's experiment.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Literal, Protocol, runtime_checkable

import numpy as np

from robots import panda
from robots.errors import SceneError

BLOCK_NAMES: tuple[str, ...] = ("R", "G", "B")
BLOCK_COLORS = {"R": (0.85, 0.1, 0.1, 1.0), "G": (0.1, 0.75, 0.15, 1.0), "B": (0.1, 0.2, 0.9, 1.0)}
BLOCK_SIZE = 0.05  # m, cube edge
BLOCK_MASS = 0.1  # kg
TABLE_TOP = 0.0  # m, z of the table surface (= robot base height)
TASK_CENTER = (0.50, 0.0)  # m, xy centre of the task area
TASK_EXTENT = 0.30  # m, edge of the square task area
GRID_N = {"train": 10, "test": 8}
MIN_BLOCK_DISTANCE = 0.09  # m, centre-to-centre: leaves room for the open fingers
COMBOS = {
    "train": ("RGB", "RBG", "GRB", "GBR"),
    "test": ("RGB", "RBG", "GRB", "GBR", "BRG", "BGR"),
}
ALL_COMBOS = COMBOS["test"]
SPLITS = tuple(GRID_N)

# Camera (MuJoCo convention: looks along its -z axis). Framed so that the task area fills most
# of the 64x64 image (a cube is ~5 px) with the arm in view.
CAMERA_NAME = "front"
CAMERA_POS = np.array([1.15, 0.0, 0.80])
CAMERA_TARGET = np.array([0.40, 0.0, 0.16])
CAMERA_FOVY = 42.0  # degrees
IMAGE_SIZE = 64

# Simulation and control clocks: MuJoCo integrates at PHYSICS_DT; the robot's position
# actuators get a new joint target every CONTROL_DT (50 Hz, 10 physics steps). Every joint
# trajectory the executor tracks, the expert records and the kinematics stage makes feasible
# runs on the CONTROL_DT grid.
PHYSICS_DT = 0.002  # s
CONTROL_DT = 0.02  # s, 50 Hz


def check_split(split: str) -> str:
    if split not in GRID_N:
        raise SceneError(f"unknown split {split!r}: use one of {', '.join(SPLITS)}")
    return split


def check_combo(goal: str) -> str:
    """Validate a goal order such as "GBR" (first letter = base block)."""
    g = str(goal).upper()
    if sorted(g) != sorted(BLOCK_NAMES):
        raise SceneError(
            f"unknown goal {goal!r}: a goal names each of R, G, B once, base first "
            f"(one of {', '.join(ALL_COMBOS)})"
        )
    return g


def grid_centers(n: int) -> np.ndarray:
    """(n, n, 2) xy centres of an n x n grid over the task area, cell (i, j) -> x_i, y_j."""
    half = TASK_EXTENT / 2
    xs = np.linspace(TASK_CENTER[0] - half, TASK_CENTER[0] + half, n)
    ys = np.linspace(TASK_CENTER[1] - half, TASK_CENTER[1] + half, n)
    return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)


def check_cells(cells) -> np.ndarray:
    """``cells`` as the (3, 2) int array of grid cells (row, column) of R, G, B.

    Raises:
        SceneError: not three pairs, or not whole numbers (a float such as 7.99 is refused,
            not truncated to 7).
    """
    example = "e.g. [[0, 0], [4, 5], [9, 9]]"
    try:
        a = np.asarray(cells)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (3, 2) or a.dtype.kind not in "iuf":
        what = "ragged" if a is None else f"shape {a.shape}, dtype {a.dtype}"
        raise SceneError(f"cells must be 3 (row, column) pairs of whole numbers, one per block R, G, B "
                         f"({example}); got {cells!r} ({what})")
    if a.dtype.kind == "f" and not (np.isfinite(a).all() and np.array_equal(a, np.round(a))):
        raise SceneError(f"cells must be whole numbers (grid indices), got {a.tolist()}; round them "
                         "yourself if that is what you mean")
    return a.astype(int)


def check_apart(xy: np.ndarray, cells: np.ndarray) -> None:
    """Refuse block centres ``xy`` (3, 2) of which two cubes would overlap (both their x and y
    offsets under :data:`BLOCK_SIZE`): the simulator would push them apart, off ``Scene.blocks``."""
    for i in range(3):
        for j in range(i + 1, 3):
            d = np.abs(xy[i] - xy[j])
            if (d < BLOCK_SIZE - 1e-9).all():
                raise SceneError(
                    f"cells {cells[i].tolist()} and {cells[j].tolist()} put blocks {BLOCK_NAMES[i]} and "
                    f"{BLOCK_NAMES[j]} {100 * float(np.hypot(*d)):.1f} cm apart, so the "
                    f"{100 * BLOCK_SIZE:.0f} cm cubes would overlap; choose cells further apart")


@dataclass(frozen=True, eq=False)
class Scene:
    """Where the three blocks start: the simulator's truth.

    The executor uses it to set up the simulation (``Env.reset``) and to verify outcomes; the
    robot's own stages (planning, grounding, kinematics) see a :class:`PerceivedScene` made
    from the camera instead. Both are :class:`SceneModel` s.

    Attributes:
        cells: (3, 2) int grid cells of R, G, B.
        split: "train" (10x10 grid) or "test" (8x8 grid).
        blocks: (3, 3) R, G, B centre positions in metres, world frame.
        table_top: z of the table surface (m).
    """

    cells: np.ndarray
    split: str = "train"
    blocks: np.ndarray = field(init=False)
    table_top: float = TABLE_TOP

    def __post_init__(self):
        check_split(self.split)
        cells = check_cells(self.cells)
        n = GRID_N[self.split]
        if cells.min() < 0 or cells.max() >= n:
            raise SceneError(f"cells {cells.tolist()} outside the {n}x{n} grid of split {self.split!r}")
        if len({tuple(c) for c in cells}) != 3:
            raise SceneError(f"cells {cells.tolist()} are not distinct")
        xy = grid_centers(n)[cells[:, 0], cells[:, 1]]
        check_apart(xy, cells)
        z = np.full((3, 1), self.table_top + BLOCK_SIZE / 2)
        blocks = np.concatenate([xy, z], axis=1)
        cells.setflags(write=False)
        blocks.setflags(write=False)
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "blocks", blocks)

    def __eq__(self, other) -> bool:
        return (isinstance(other, Scene) and self.split == other.split
                and np.array_equal(self.cells, other.cells) and self.table_top == other.table_top)

    def __hash__(self) -> int:
        return hash((self.split, self.cells.tobytes(), self.table_top))

    @property
    def grid_n(self) -> int:
        return GRID_N[self.split]

    def min_distance(self) -> float:
        d = np.linalg.norm(self.blocks[:, None, :2] - self.blocks[None, :, :2], axis=-1)
        return float(d[np.triu_indices(3, 1)].min())

    @classmethod
    def sample(cls, split: Literal["train", "test"] = "train", seed: int | np.random.Generator = 0,
               min_distance: float = MIN_BLOCK_DISTANCE) -> "Scene":
        """Draw three distinct cells of the split's grid, at least ``min_distance`` apart (seeded)."""
        check_split(split)
        if not isinstance(seed, np.random.Generator) and (
                isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise SceneError(f"seed must be an integer >= 0 or a numpy Generator, not {seed!r}")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        n = GRID_N[split]
        centers = grid_centers(n).reshape(-1, 2)
        for _ in range(10_000):
            idx = rng.choice(n * n, size=3, replace=False)
            xy = centers[idx]
            d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)[np.triu_indices(3, 1)]
            if d.min() >= min_distance:
                return cls(cells=np.stack([idx // n, idx % n], axis=1), split=split)
        raise SceneError(f"no placement with min distance {min_distance} m on a {n}x{n} grid")

    def to_dict(self) -> dict:
        return {"split": self.split, "cells": self.cells.tolist(), "blocks": self.blocks.tolist()}


# --------------------------------------------------------------------------- scene models


@runtime_checkable
class SceneModel(Protocol):
    """What a planner or the kinematics stage may know of a scene: where the three blocks
    stand and the table's height. Anything with these two attributes is a scene model.

    On the robot's side of the pipeline this is :class:`PerceivedScene`, the blocks localised
    in the first camera image (:func:`executor.perception.localise.perceive_scene`); a :class:`Scene`
    (the simulator's truth) also fits, for tests and tools that know the layout exactly, but
    the executor passes it only to the simulation and the verification.

    Attributes:
        blocks: (3, 3) R, G, B centre positions in metres, world frame.
        table_top: z of the table surface (m).
    """

    blocks: np.ndarray
    table_top: float


@dataclass(frozen=True, eq=False)
class PerceivedScene:
    """The scene as the robot knows it before it moves: the R, G, B centres its perception
    estimated (``source`` says from what, e.g. "localise_blocks(first camera frame)") and the
    workcell's known geometry (the table height, as the camera's calibration is known). Never
    the simulator's state. A :class:`SceneModel`.

    Attributes:
        blocks: (3, 3) R, G, B centre estimates in metres, world frame (read-only).
        table_top: z of the table surface (m).
        source: what the estimate was made from.

    Raises:
        SceneError: ``blocks`` is not a finite (3, 3) array.
    """

    blocks: np.ndarray
    table_top: float = TABLE_TOP
    source: str = ""

    def __post_init__(self):
        b = np.array(self.blocks, dtype=float)
        if b.shape != (3, 3) or not np.isfinite(b).all():
            raise SceneError(f"a perceived scene needs (3, 3) finite R, G, B centres in metres, got shape "
                             f"{b.shape}; pass executor.perception.localise.localise_blocks(image)")
        b.setflags(write=False)
        object.__setattr__(self, "blocks", b)
        object.__setattr__(self, "table_top", float(self.table_top))

    def to_dict(self) -> dict:
        return {"blocks": self.blocks.round(4).tolist(), "table_top": self.table_top,
                "source": self.source}


# --------------------------------------------------------------------------- MuJoCo model


def robot_spec():
    """MjSpec of the Panda from the example-robot-data URDF (STL collision meshes), with a TCP
    site, joint armature/damping, gravity compensation, and no actuators yet."""
    import mujoco  # lazy: `import robots` stays light (no MuJoCo)

    spec = mujoco.MjSpec.from_file(str(panda.urdf_path()))
    spec.meshdir = str(panda.description_dir() / "meshes" / "collision")
    for m in spec.meshes:
        m.file = m.file.replace("\\", "/").rsplit("/", 1)[-1]
    spec.option.timestep = PHYSICS_DT
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10
    # A site on the (static) TCP body survives the fusing of static links at compile time.
    tcp = spec.body(panda.TCP_FRAME)
    tcp.add_site(name="tcp", size=[0.005, 0.005, 0.005], rgba=[1, 1, 0, 1])
    for j in spec.joints:
        j.armature = 0.1
        j.damping = [1.0, 0.0, 0.0] if np.ndim(j.damping) else 1.0
    for b in spec.bodies:
        if b.name.startswith("panda_"):
            b.gravcomp = 1.0
    for g in spec.geoms:
        g.contype, g.conaffinity = 2, 1  # robot geoms never collide with each other
        g.condim = 4
        g.friction = [1.5 if "finger" in (g.name or "") else 1.0, 0.005, 0.0001]
    for b in spec.bodies:
        if "finger" in b.name:
            for g in b.geoms:
                g.friction = [1.5, 0.005, 0.0001]
    return spec


ARM_KP = (4500, 4500, 3500, 3500, 2000, 2000, 2000)
ARM_FORCE = (87, 87, 87, 87, 12, 12, 12)


def _add_actuators(spec) -> None:
    import mujoco  # lazy: `import robots` stays light (no MuJoCo)

    lo_hi = panda.joint_ranges()
    for i, name in enumerate(panda.ARM_JOINT_NAMES):
        a = spec.add_actuator(name=f"act_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=ARM_KP[i], kv=ARM_KP[i] / 10)
        a.ctrlrange = lo_hi[i]
        a.forcerange = [-ARM_FORCE[i], ARM_FORCE[i]]
        a.forcelimited = True
    for name in panda.FINGER_JOINT_NAMES:  # both fingers get the same command (+ mimic equality)
        a = spec.add_actuator(name=f"act_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=1000, kv=20)
        a.ctrlrange = [0.0, panda.GRIPPER_MAX / 2]
        a.forcerange = [-20, 20]
        a.forcelimited = True


def _look_at_quat(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) of a camera at ``pos`` whose -z axis points at ``target``."""
    fwd = target - pos
    fwd /= np.linalg.norm(fwd)
    z = -fwd
    x = np.cross(np.array([0.0, 0.0, 1.0]), z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    import mujoco  # lazy: `import robots` stays light (no MuJoCo)

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, R.flatten())
    return q


def build_spec(robot_only: bool = False):
    """The whole scene as one ``mujoco.MjSpec``: Panda + actuators + table + 3 free cubes +
    camera + lights. ``robot_only=True`` gives the arm alone (for IK: no free joints)."""
    import mujoco  # lazy: `import robots` stays light (no MuJoCo)

    spec = robot_spec()
    _add_actuators(spec)
    world = spec.worldbody
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    spec.visual.quality.shadowsize = 0  # shadows cost most of the render time under software EGL
    if robot_only:
        return spec
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    world.add_light(name="key", pos=[0.6, -0.4, 1.5], dir=[-0.1, 0.3, -1.0],
                    diffuse=[0.5, 0.5, 0.5], castshadow=False)
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[2, 2, 0.1],
                   pos=[0, 0, -0.75], rgba=[0.35, 0.35, 0.38, 1], contype=1, conaffinity=3)
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=TABLE_HALF_SIZE,
                   pos=TABLE_CENTER, rgba=[0.78, 0.72, 0.62, 1], contype=1, conaffinity=3,
                   condim=4, friction=[1.0, 0.005, 0.0001])
    for i, name in enumerate(BLOCK_NAMES):
        b = world.add_body(name=f"block_{name}", pos=[0.5, -0.2 + 0.2 * i, TABLE_TOP + BLOCK_SIZE / 2])
        b.add_freejoint(name=f"block_{name}")
        b.add_geom(name=f"block_{name}", type=mujoco.mjtGeom.mjGEOM_BOX,
                   size=[BLOCK_SIZE / 2] * 3, rgba=BLOCK_COLORS[name], mass=BLOCK_MASS,
                   contype=1, conaffinity=3, condim=4, friction=[1.0, 0.005, 0.0001])
    world.add_camera(name=CAMERA_NAME, pos=CAMERA_POS, quat=_look_at_quat(CAMERA_POS, CAMERA_TARGET),
                     fovy=CAMERA_FOVY)
    return spec


# Table: a slab in front of the robot whose top is z = TABLE_TOP; it stops short of the base.
TABLE_HALF_SIZE = (0.56, 0.5, 0.02)
TABLE_CENTER = (0.32, 0.0, TABLE_TOP - 0.02)


@functools.cache
def _compiled(robot_only: bool):
    return build_spec(robot_only=robot_only).compile()


def mj_model(robot_only: bool = False):
    """A compiled MjModel of the scene (cached; treat as read-only, make your own MjData)."""
    return _compiled(robot_only)
