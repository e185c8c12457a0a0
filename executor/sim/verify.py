"""Outcome verification: is the goal tower standing, in order, aligned and at rest?"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from executor.errors import ExecutorError
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, TABLE_TOP, check_combo

XY_TOL = 0.015  # m, an upper block's centre within this of the one below (xy)
Z_TOL = 0.01  # m, vertical tolerance on each level's centre height
TILT_TOL_DEG = 15.0  # a block whose up-axis is tilted more than this has toppled
REST_LIN = 0.01  # m/s, "at rest" below these speeds
REST_ANG = 0.1  # rad/s


class Outcome(NamedTuple):
    """The verdict on a stack: ``success`` and a ``reason`` that names what is wrong."""

    success: bool
    reason: str


def tilt_deg(quat_wxyz: np.ndarray) -> float:
    """Degrees by which a cube at orientation ``quat_wxyz`` is off resting on a face."""
    w, x, y, z = quat_wxyz / np.linalg.norm(quat_wxyz)
    # z-component of the rotated z axis; a cube is "upright" when any face points up
    R = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    up = np.abs(R[2, :]).max()  # best-aligned body axis with world z
    return float(np.degrees(np.arccos(np.clip(up, -1, 1))))


def verify(blocks: np.ndarray, goal: str, velocities: np.ndarray | None = None,
           table_top: float = TABLE_TOP) -> Outcome:
    """Check final block poses against a goal order.

    Args:
        blocks: (3, 7) R, G, B poses (position m + quaternion w, x, y, z), world frame
            (or (3, 3) positions, then tilt is not checked).
        goal: order such as "GBR": first letter = base; "GBR" = B on G, then R on B.
        velocities: optional (3, 6) block velocities (linear, angular); when given the
            blocks must be at rest.
        table_top: z of the table surface (m).
    """
    goal = check_combo(goal)
    blocks = np.asarray(blocks, dtype=float)
    if blocks.shape not in ((3, 7), (3, 3)) or not np.isfinite(blocks).all():
        raise ExecutorError(f"blocks must be a finite (3, 7) or (3, 3) array, got shape {blocks.shape}; "
                            "pass Env.blocks() (poses) or (3, 3) positions")
    idx = [BLOCK_NAMES.index(c) for c in goal]
    pos = blocks[:, :3]
    problems = []
    if blocks.shape[1] == 7:
        tilted = [BLOCK_NAMES[i] for i in range(3) if tilt_deg(blocks[i, 3:]) > TILT_TOL_DEG]
        if tilted:
            return Outcome(False, f"tower fell: {', '.join(tilted)} toppled")
    base = pos[idx[0]]
    if abs(base[2] - (table_top + BLOCK_SIZE / 2)) > Z_TOL:
        problems.append(f"base {goal[0]} not on the table (centre z {base[2]:.3f} m)")
    for level in (1, 2):
        up, below = pos[idx[level]], pos[idx[level - 1]]
        name, under = goal[level], goal[level - 1]
        dxy = float(np.linalg.norm(up[:2] - below[:2]))
        dz = float(up[2] - below[2])
        if abs(dz - BLOCK_SIZE) > Z_TOL:
            if up[2] < table_top + BLOCK_SIZE / 2 + Z_TOL:
                problems.append(f"{name} not on {under}: on the table {dxy * 100:.1f} cm away")
            else:
                problems.append(f"{name} not on {under}: {dz * 100:.1f} cm above it, expected "
                                f"{BLOCK_SIZE * 100:.0f} cm")
        elif dxy > XY_TOL:
            problems.append(f"{name} not on {under}: {dxy * 100:.1f} cm off")
    if problems:
        return Outcome(False, "; ".join(problems))
    if velocities is not None:
        v = np.asarray(velocities, dtype=float).reshape(3, 6)
        lin, ang = np.linalg.norm(v[:, :3], axis=1), np.linalg.norm(v[:, 3:], axis=1)
        moving = [BLOCK_NAMES[i] for i in range(3) if lin[i] > REST_LIN or ang[i] > REST_ANG]
        if moving:
            return Outcome(False, f"not at rest: {', '.join(moving)} still moving "
                                  f"({lin.max() * 100:.1f} cm/s)")
    return Outcome(True, f"{goal} stacked")
