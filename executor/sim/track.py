"""Closed-loop tracking of a joint trajectory in MuJoCo.

Every control tick (``CONTROL_DT``) the position actuators get the trajectory's arm joints at
that time; the gripper is driven open or closed (full force) by the grasp/release keyframes of
the trajectory's gripper channel, so grasps are real, by friction. Tracking stops early —
and says why — when a joint lags its target by more than ``max_tracking_error`` or a robot
contact pushes harder than ``max_contact_force``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from executor.sim.env import Env
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.scene import CONTROL_DT


@dataclass
class Rollout:
    """What happened in the simulator: one row per control tick."""

    times: np.ndarray  # (N,) s
    joints: np.ndarray  # (N, 8) measured
    targets: np.ndarray  # (N, 8) commanded
    blocks: np.ndarray  # (N, 3, 7)
    frames: list = field(default_factory=list)  # rendered (64, 64, 3) images, when asked
    frame_ticks: list = field(default_factory=list)
    stopped_early: bool = False
    stop_reason: str = ""
    max_tracking_error: float = 0.0  # rad, arm joints
    max_contact_force: float = 0.0  # N

    def to_dict(self) -> dict:
        return {"ticks": int(len(self.times)), "duration_s": float(self.times[-1] if len(self.times) else 0),
                "stopped_early": self.stopped_early, "stop_reason": self.stop_reason,
                "max_tracking_error_rad": self.max_tracking_error,
                "max_contact_force_n": self.max_contact_force}


def track(env: Env, traj: JointTrajectory, *, settle: float = 0.5, render_every: int = 0,
          max_tracking_error: float = 0.5, max_contact_force: float = 300.0,
          reset_scene=None, events: dict | None = None) -> Rollout:
    """Follow ``traj`` from the env's current state; then hold the last posture ``settle`` s.

    Args:
        env: a reset :class:`Env` (the robot should be at ``traj.q[0]``).
        traj: the trajectory; its times are relative to its first sample.
        render_every: render a frame every that many ticks (0: none).
        max_tracking_error: rad; larger lag of an arm joint stops the run (the servos lag
            ~0.1 s x joint speed: kv/kp = 0.1 s, so fast wrist motions lag ~0.25 rad).
        max_contact_force: N; a larger normal force on a robot contact stops the run.
        events: {tick: callback(env, traj, tick) -> traj}: closed-loop corrections; at that
            tick (before its target is sent) the callback may return a corrected trajectory
            (same time grid) that is followed from then on.
    """
    if reset_scene is not None:
        env.reset(reset_scene, q=traj.q[0])
    closed = traj.gripper_closed()
    t0 = float(traj.times[0])
    n = int(np.floor((traj.times[-1] - t0) / CONTROL_DT + 1e-9)) + 1
    n_settle = int(round(settle / CONTROL_DT))
    times, joints, targets, blocks, frames, fticks = [], [], [], [], [], []
    worst_err = worst_f = 0.0
    stopped, reason = False, ""
    for k in range(n + n_settle):
        if events and k in events:
            traj = events[k](env, traj, k)
            closed = traj.gripper_closed()
        t = min(t0 + k * CONTROL_DT, float(traj.times[-1]))
        target = traj.at(t)
        i = min(int(np.searchsorted(traj.times, t, side="right")) - 1, len(traj) - 1)
        target[7] = 0.0 if closed[i] else panda.GRIPPER_MAX
        q = env.joints()
        times.append(k * CONTROL_DT)
        joints.append(q)
        targets.append(target)
        blocks.append(env.blocks())
        if render_every and k % render_every == 0:
            frames.append(env.render())
            fticks.append(k)
        err = float(np.abs(q[:7] - target[:7]).max()) if k > 0 else 0.0
        force = env.robot_block_contact_force()
        worst_err, worst_f = max(worst_err, err), max(worst_f, force)
        if err > max_tracking_error:
            j = int(np.abs(q[:7] - target[:7]).argmax())
            stopped, reason = True, (f"tracking error {err:.2f} rad on {panda.JOINT_NAMES[j]} at "
                                     f"t={times[-1]:.2f} s (limit {max_tracking_error} rad)")
            break
        if force > max_contact_force:
            stopped, reason = True, (f"contact force {force:.0f} N at t={times[-1]:.2f} s "
                                     f"(limit {max_contact_force:.0f} N)")
            break
        env.step(target)
    return Rollout(np.array(times), np.array(joints), np.array(targets), np.array(blocks),
                   frames, fticks, stopped, reason, worst_err, worst_f)
