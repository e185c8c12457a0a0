"""Perturb a joint plan the way a learned plan is wrong: right in structure, off by centimetres.

:func:`perturb_plan` takes a plan (e.g. the scripted expert's, downsampled to the model's 50
steps) and, with a seeded generator:

1. shifts each grasp and release point (the TCP over the keyframe's gripper phase) by a
   random vector: xy of length uniform in [0, ``xy``] in a uniform direction, z uniform in
   [-``z``, ``z``]; the shift blends linearly to the neighbouring keyframes' shifts in
   between, and to zero at the observed prefix and at the end; every waypoint is re-solved
   with mink IK for its shifted TCP (orientation and posture kept);
2. moves each gripper keyframe by a uniform integer number of waypoints in
   [-``steps``, ``steps``] (never across the neighbouring keyframes);
3. adds smooth joint noise to the arm joints: Gaussian-filtered white noise (``noise_width``
   waypoints) scaled to a standard deviation of ``noise`` rad, zero over the observed prefix
   and at the end.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from kinematics.ik import TcpIK, se3
from kinematics.trajectory import JointTrajectory
from robots import panda


def _anchor_windows(traj: JointTrajectory) -> list[tuple[int, int]]:
    """Per keyframe, the waypoints of its contact: a grasp at g -> [g-1, g+1], a release at r
    -> [r-2, r] (the last closed waypoints and the first open one)."""
    n = len(traj)
    out = []
    for k in traj.keyframes():
        lo, hi = (k.index - 1, k.index + 1) if k.kind == "grasp" else (k.index - 2, k.index)
        out.append((max(lo, 0), min(hi, n - 1)))
    return out


def shift_contacts(traj: JointTrajectory, shifts: np.ndarray, prefix: int = 5) -> JointTrajectory:
    """Shift the TCP at each keyframe's contact waypoints by ``shifts`` (K, 3) m (K keyframes),
    blended linearly in between and to zero at the prefix and the last waypoint."""
    q = np.asarray(traj.q, float)
    n = len(q)
    wins = _anchor_windows(traj)
    if not wins:
        return traj
    ts, ds = [prefix - 1], [np.zeros(3)]
    for (lo, hi), d in zip(wins, shifts):
        for i in (lo, hi):
            if i > ts[-1]:
                ts.append(i)
                ds.append(np.asarray(d, float))
    ts.append(n - 1)
    ds.append(np.zeros(3))
    offset = np.stack([np.interp(np.arange(n), ts, [d[j] for d in ds]) for j in range(3)], 1)
    for (lo, hi), d in zip(wins, shifts):
        offset[lo:hi + 1] = d
    offset[:prefix] = 0
    offset[-1] = 0
    robot, ik = panda.pinocchio_panda(), TcpIK()
    out = q.copy()
    for i in range(n):
        if np.linalg.norm(offset[i]) < 1e-5:
            continue
        T = robot.tcp_pose(q[i])
        qi, _ = ik.solve(se3(T[:3, 3] + offset[i], T[:3, :3]), q0=q[i], dt=0.1, max_iters=60,
                         posture=q[i])
        out[i, :7] = qi[:7]
    return traj.with_q(out)


def move_keyframes(traj: JointTrajectory, moves: list[int], prefix: int = 5) -> JointTrajectory:
    """Move each gripper keyframe by ``moves[k]`` waypoints (clipped so that every gripper phase
    keeps at least two waypoints and none enters the observed prefix)."""
    q = np.asarray(traj.q, float).copy()
    kfs = traj.keyframes()
    g = q[:, 7].copy()
    idx = [k.index for k in kfs]
    new = []
    for n, (k, m) in enumerate(zip(kfs, moves)):
        lo = max(prefix + 1, (new[-1] + 2) if new else prefix + 1)
        hi = (idx[n + 1] - 2) if n + 1 < len(idx) else len(q) - 3
        new.append(int(np.clip(k.index + m, lo, max(lo, hi))))
    out = g.copy()
    for (k, i_new) in zip(kfs, new):
        if i_new > k.index:  # later: the old state continues
            out[k.index:i_new] = g[k.index - 1]
        elif i_new < k.index:  # earlier: the new state starts sooner
            out[i_new:k.index] = g[k.index]
    q[:, 7] = out
    return traj.with_q(q)


def joint_noise(traj: JointTrajectory, std: float, rng: np.random.Generator, width: float = 3.0,
                prefix: int = 5) -> JointTrajectory:
    """Add smooth noise (Gaussian-filtered, ``width`` waypoints) of standard deviation ``std``
    (rad) to the arm joints, faded in after the prefix and out at the end."""
    q = np.asarray(traj.q, float).copy()
    n = len(q)
    if std <= 0:
        return traj
    w = gaussian_filter1d(rng.standard_normal((n + 20, 7)), width, axis=0)[10:10 + n]
    w *= std / max(w.std(), 1e-12)
    fade = np.clip((np.arange(n) - prefix + 1) / 3.0, 0.0, 1.0)  # 0 over the prefix, then in
    fade = np.minimum(fade, np.clip((n - 1 - np.arange(n)) / 2.0, 0.0, 1.0))  # out at the end
    q[:, :7] += w * fade[:, None]
    lo, hi = panda.joint_ranges()[:7].T
    q[:, :7] = np.clip(q[:, :7], lo, hi)
    return traj.with_q(q)


def perturb_plan(traj: JointTrajectory, rng: np.random.Generator, *, xy: float, z: float,
                 steps: int, noise: float, prefix: int = 5) -> tuple[JointTrajectory, dict]:
    """All three perturbations (module doc); returns the plan and what was drawn."""
    kfs = traj.keyframes()
    ang = rng.uniform(0, 2 * np.pi, len(kfs))
    mag = rng.uniform(0, xy, len(kfs))
    shifts = np.stack([mag * np.cos(ang), mag * np.sin(ang), rng.uniform(-z, z, len(kfs))], 1)
    moves = [int(m) for m in rng.integers(-steps, steps + 1, len(kfs))]
    out = shift_contacts(traj, shifts, prefix)
    out = move_keyframes(out, moves, prefix)
    out = joint_noise(out, noise, rng, prefix=prefix)
    return out, {"shifts_cm": np.round(100 * shifts, 2).tolist(), "keyframe_moves": moves,
                 "noise_rad": noise}


__all__ = ["perturb_plan", "shift_contacts", "move_keyframes", "joint_noise"]
