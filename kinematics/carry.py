r"""Where the blocks are along a trajectory: which one is carried, where the others sit.

The blocks start at the scene model's positions (upright, axis-aligned). At a grasp keyframe
:math:`k` the block whose centre is nearest to the TCP at waypoint :math:`k-1` or :math:`k`,
if closer than ``grasp_radius``, becomes *carried*: its pose relative to the TCP (at that
waypoint) is frozen, :math:`{}^{tcp}T_b = ({}^0T_{tcp})^{-1}\,{}^0T_b`, and it moves rigidly
with the hand until the next release keyframe :math:`k'`, where it stays at
:math:`{}^0T_{tcp}(k'-1)\,{}^{tcp}T_b`, the last waypoint at which it was held (it does not
drop under gravity here). Using the waypoint before the keyframe matters for coarse plans,
whose first "open" waypoint may already be part of the retreat. The collision checks
exempt the carried block (it is between the fingers by construction) and treat every other
block, placed ones included, as a static obstacle. Between keyframes the world is constant,
so the trajectory splits into :class:`Segment` s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kinematics.trajectory import GRASP_HYSTERESIS, GRASP_THRESHOLD, JointTrajectory, Keyframe

GRASP_RADIUS = 0.04  # m: TCP-to-block-centre distance below which a closing gripper holds it


@dataclass(frozen=True)
class Segment:
    """Waypoints ``[start, stop)`` with constant block world state.

    Attributes:
        block_poses: (3, 4, 4) world poses of R, G, B during the segment (the carried block's
            entry is its pose at the segment start; it is exempt anyway).
        carried: index 0..2 of the carried block, or None.
    """

    start: int
    stop: int
    block_poses: np.ndarray
    carried: int | None


@dataclass(frozen=True)
class BlockTrack:
    """Block states along a trajectory.

    Attributes:
        segments: consecutive :class:`Segment` s covering all waypoints.
        carried: (N,) index of the carried block per waypoint, -1 for none.
        events: (keyframe, block index or None) for every gripper keyframe.
    """

    segments: tuple[Segment, ...]
    carried: np.ndarray
    events: tuple[tuple[Keyframe, int | None], ...]

    @property
    def final_block_poses(self) -> np.ndarray:
        return self.segments[-1].block_poses


def initial_block_poses(blocks: np.ndarray) -> np.ndarray:
    """(3, 4, 4) upright poses of the blocks with centres ``blocks`` (3, 3)."""
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = np.asarray(blocks, float)
    return T


def track_blocks(traj: JointTrajectory, block_centres: np.ndarray, tcp_poses: np.ndarray,
                 grasp_radius: float = GRASP_RADIUS, threshold: float = GRASP_THRESHOLD,
                 hysteresis: float = GRASP_HYSTERESIS) -> BlockTrack:
    """Follow the blocks through ``traj`` given the TCP world poses (N, 4, 4) of its waypoints."""
    poses = initial_block_poses(block_centres)
    carried: int | None = None
    offset = np.eye(4)
    segments, events = [], []
    carried_idx = np.full(len(traj), -1, dtype=int)
    start = 0
    for kf in traj.keyframes(threshold, hysteresis):
        segments.append(Segment(start, kf.index, poses.copy(), carried))
        start = kf.index
        prev = max(kf.index - 1, 0)
        if kf.kind == "grasp":
            free = [b for b in range(3) if b != carried]
            # the TCP when the gripper started closing (k-1) or once closed (k): the nearer
            cands = [(np.linalg.norm(poses[b, :3, 3] - tcp_poses[i][:3, 3]), b, i)
                     for b in free for i in (prev, kf.index)]
            d, b, i = min(cands)
            if d < grasp_radius:
                carried = b
                offset = np.linalg.inv(tcp_poses[i]) @ poses[b]
            events.append((kf, carried))
        else:
            if carried is not None:  # left where it was while the gripper was still closed
                poses[carried] = tcp_poses[prev] @ offset
            events.append((kf, carried))
            carried = None
    segments.append(Segment(start, len(traj), poses.copy(), carried))
    segments = [s for s in segments if s.stop > s.start]
    for s in segments:
        carried_idx[s.start:s.stop] = -1 if s.carried is None else s.carried
    return BlockTrack(tuple(segments), carried_idx, tuple(events))
