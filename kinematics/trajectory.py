"""Time-stamped joint trajectory of the Panda and its grasp / release keyframes.

A trajectory is ``times`` (N,) in seconds and ``q`` (N, 8): the 7 arm joint angles (rad,
URDF order) followed by the gripper opening (m, distance between the fingers), the joint
vector of :mod:`robots.panda`. It is immutable (arrays are read-only).

Keyframes come from the gripper channel with a Schmitt trigger (hysteresis): the gripper is
*closed* once its opening falls below ``threshold - hysteresis / 2`` and *open* again once it
rises above ``threshold + hysteresis / 2``. The default threshold, halfway between a held
5 cm block and the fully open gripper (0.065 m), works both for measured openings (a closed
gripper holding a block reads ~0.05 m) and for commanded ones (0 m). A *grasp* keyframe is the
first waypoint of a closed phase, a *release* keyframe the first waypoint of the open phase
that follows.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from kinematics.errors import NonFiniteTrajectoryError, TimeOrderError, TrajectoryShapeError
from robots import panda
from robots.scene import BLOCK_SIZE

N_DOF = panda.N_JOINTS  # 8
GRIPPER = 7  # column of the gripper opening in q
GRASP_THRESHOLD = 0.5 * (BLOCK_SIZE + panda.GRIPPER_MAX)  # m, 0.065
GRASP_HYSTERESIS = 0.005  # m


class Keyframe(NamedTuple):
    """A gripper event: ``kind`` is "grasp" (closing) or "release" (opening)."""

    kind: Literal["grasp", "release"]
    index: int  # waypoint index
    time: float  # s


@dataclass(frozen=True)
class JointTrajectory:
    """Joint-space trajectory of the Panda.

    Attributes:
        times: (N,) strictly increasing time stamps in seconds, N >= 2.
        q: (N, 8) joint vectors: 7 arm angles (rad) + gripper opening (m).
    """

    times: np.ndarray
    q: np.ndarray

    def __post_init__(self):
        times = np.array(self.times, dtype=np.float64, copy=True)
        q = np.array(self.q, dtype=np.float64, copy=True)
        if times.ndim != 1:
            raise TrajectoryShapeError(
                f"times must be a 1-D array (N,), got shape {times.shape}; pass one time "
                "stamp per waypoint"
            )
        if q.ndim != 2 or q.shape[1] != N_DOF:
            raise TrajectoryShapeError(
                f"q must have shape (N, {N_DOF}) (7 arm joints in rad + gripper opening in m), "
                f"got {q.shape}; for a (T, 8, K) sparse motor code decode it first"
            )
        if q.shape[0] != times.shape[0]:
            raise TrajectoryShapeError(
                f"times has {times.shape[0]} entries but q has {q.shape[0]} rows; "
                "give one time stamp per waypoint"
            )
        if times.shape[0] < 2:
            raise TrajectoryShapeError(
                f"a trajectory needs at least 2 waypoints, got {times.shape[0]}"
            )
        if not np.all(np.isfinite(times)):
            bad = np.flatnonzero(~np.isfinite(times))
            raise NonFiniteTrajectoryError(
                f"times contains NaN/inf at waypoint(s) {bad[:5].tolist()}; "
                "fix or drop those waypoints"
            )
        if not np.all(np.isfinite(q)):
            rows, cols = np.nonzero(~np.isfinite(q))
            raise NonFiniteTrajectoryError(
                f"q contains NaN/inf at waypoint(s) {sorted(set(rows.tolist()))[:5]} "
                f"(joint(s) {[panda.JOINT_NAMES[c] for c in sorted(set(cols.tolist()))]}); "
                "a decoded plan with NaNs usually means the model diverged: re-plan"
            )
        dt = np.diff(times)
        if np.any(dt <= 0):
            i = int(np.flatnonzero(dt <= 0)[0])
            raise TimeOrderError(
                f"times must be strictly increasing, but times[{i + 1}] = {times[i + 1]:.6g} s "
                f"<= times[{i}] = {times[i]:.6g} s; sort the waypoints or drop duplicates"
            )
        times.setflags(write=False)
        q.setflags(write=False)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "q", q)

    # ------------------------------------------------------------------ construction
    @classmethod
    def uniform(cls, q: npt.ArrayLike, dt: float, t0: float = 0.0) -> "JointTrajectory":
        """Waypoints ``q`` (N, 8) spaced ``dt`` seconds apart, starting at ``t0``."""
        q = np.asarray(q, dtype=float)
        if not (np.isfinite(dt) and dt > 0):
            raise TimeOrderError(f"dt must be a positive number of seconds, got {dt!r}")
        n = q.shape[0] if q.ndim >= 1 else 0
        return cls(t0 + dt * np.arange(n), q)

    def with_q(self, q: npt.ArrayLike) -> "JointTrajectory":
        """Same time stamps, new joint values."""
        return JointTrajectory(self.times, q)

    # ------------------------------------------------------------------ properties
    def __len__(self) -> int:
        return self.times.shape[0]

    @property
    def duration(self) -> float:
        """t_N-1 - t_0 in seconds."""
        return float(self.times[-1] - self.times[0])

    @property
    def arm(self) -> np.ndarray:
        """(N, 7) arm joint angles (rad)."""
        return self.q[:, :GRIPPER]

    @property
    def gripper(self) -> np.ndarray:
        """(N,) gripper opening (m)."""
        return self.q[:, GRIPPER]

    def is_uniform(self, dt: float | None = None, rtol: float = 1e-6) -> bool:
        """True when the waypoints are equally spaced (by ``dt`` if given)."""
        d = np.diff(self.times)
        ref = d[0] if dt is None else dt
        return bool(np.all(np.abs(d - ref) <= rtol * max(ref, 1e-12) + 1e-12))

    def velocities(self) -> np.ndarray:
        r"""(N-1, 8) backward differences :math:`v_i = (q_i - q_{i-1}) / (t_i - t_{i-1})`;
        row ``i - 1`` belongs to waypoint ``i`` (rad/s, m/s for the gripper)."""
        return np.diff(self.q, axis=0) / np.diff(self.times)[:, None]

    def accelerations(self) -> np.ndarray:
        r"""(N-2, 8) :math:`a_i = (v_{i+1} - v_i) / ((t_{i+1} - t_{i-1}) / 2)`; row ``i - 1``
        belongs to waypoint ``i`` (rad/s^2). On a uniform grid this is the central second
        difference :math:`(q_{i+1} - 2 q_i + q_{i-1}) / dt^2`."""
        v = self.velocities()
        h = 0.5 * (self.times[2:] - self.times[:-2])
        return np.diff(v, axis=0) / h[:, None]

    # ------------------------------------------------------------------ resampling
    def at(self, t: npt.ArrayLike) -> np.ndarray:
        """Joint vectors at times ``t`` by linear interpolation (clamped at the ends): (..., 8)."""
        t = np.asarray(t, dtype=float)
        out = np.stack([np.interp(t, self.times, self.q[:, j]) for j in range(N_DOF)], axis=-1)
        return out

    def resample(self, dt: float) -> "JointTrajectory":
        """Upsample (or downsample) to a uniform grid ``t_0, t_0 + dt, ...`` by linear
        interpolation in joint space; the last sample is the grid point at or before
        ``t_N-1`` and the final waypoint is appended when the grid does not reach it exactly.

        Linear interpolation keeps every sample inside the convex hull of its two
        neighbouring waypoints, so joint limits and velocities of the input carry over; the
        corners become acceleration peaks, which :func:`kinematics.smooth` removes.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise TimeOrderError(f"dt must be a positive number of seconds, got {dt!r}")
        t0, t1 = float(self.times[0]), float(self.times[-1])
        n = int(np.floor((t1 - t0) / dt + 1e-9))
        t = t0 + dt * np.arange(n + 1)
        if t1 - t[-1] > 1e-9 * max(1.0, abs(t1)):
            t = np.append(t, t1)
        if t.shape[0] < 2:
            t = np.array([t0, t1])
        return JointTrajectory(t, self.at(t))

    # ------------------------------------------------------------------ keyframes
    def gripper_closed(self, threshold: float = GRASP_THRESHOLD,
                       hysteresis: float = GRASP_HYSTERESIS) -> np.ndarray:
        """(N,) bool: the gripper state after a Schmitt trigger on the opening (see module
        docstring). The state before the first waypoint is taken from the first waypoint."""
        g = self.gripper
        lo, hi = threshold - hysteresis / 2, threshold + hysteresis / 2
        closed = np.empty(len(g), dtype=bool)
        state = bool(g[0] < threshold)
        for i, x in enumerate(g):
            if state and x > hi:
                state = False
            elif not state and x < lo:
                state = True
            closed[i] = state
        return closed

    def keyframes(self, threshold: float = GRASP_THRESHOLD,
                  hysteresis: float = GRASP_HYSTERESIS) -> list[Keyframe]:
        """Grasp (open -> closed) and release (closed -> open) events, in time order."""
        closed = self.gripper_closed(threshold, hysteresis)
        out = []
        for i in np.flatnonzero(closed[1:] != closed[:-1]) + 1:
            kind = "grasp" if closed[i] else "release"
            out.append(Keyframe(kind, int(i), float(self.times[i])))
        return out

    def __repr__(self) -> str:
        return (f"JointTrajectory(N={len(self)}, t=[{self.times[0]:.3f}, {self.times[-1]:.3f}] s, "
                f"keyframes={[(k.kind, k.index) for k in self.keyframes()]})")
