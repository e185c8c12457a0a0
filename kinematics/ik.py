"""Differential inverse kinematics for TCP targets with mink, on the robot-only MuJoCo model.

One :meth:`TcpIK.step` is one ``mink.solve_ik`` call (a velocity, integrated over ``dt``):
called once per control tick it makes the configuration follow a moving TCP target, which is
how the scripted expert turns task-space waypoints into joint targets.
"""

from __future__ import annotations

import mink
import numpy as np

from robots import panda
from robots.scene import CONTROL_DT, mj_model


def se3(position: np.ndarray, rotation: np.ndarray) -> mink.SE3:
    return mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(np.asarray(rotation)),
                                                  np.asarray(position, float))


class TcpIK:
    """mink IK of the Panda's TCP site: FrameTask (pose) + PostureTask (toward home),
    ConfigurationLimit and VelocityLimit (URDF velocities)."""

    def __init__(self, posture_cost: float = 1e-2, orientation_cost: float = 1.0,
                 solver: str = "daqp"):
        self.model = mj_model(robot_only=True)
        self.configuration = mink.Configuration(self.model)
        self.frame_task = mink.FrameTask("tcp", "site", position_cost=1.0,
                                         orientation_cost=orientation_cost, lm_damping=1.0)
        self.posture_task = mink.PostureTask(self.model, cost=posture_cost)
        self.posture_task.set_target(panda.to_finger_q(panda.home()))
        vel = dict(zip(panda.ARM_JOINT_NAMES, panda.velocity_limits()[:7]))
        self.limits = [mink.ConfigurationLimit(self.model), mink.VelocityLimit(self.model, vel)]
        self.solver = solver

    def reset(self, q8: np.ndarray) -> None:
        self.configuration.update(panda.to_finger_q(q8))

    @property
    def q(self) -> np.ndarray:
        """Current (8,) joint vector of the IK configuration."""
        return panda.from_finger_q(self.configuration.q)

    def tcp(self) -> mink.SE3:
        return self.configuration.get_transform_frame_to_world("tcp", "site")

    def step(self, target: mink.SE3, dt: float, iterations: int = 1) -> np.ndarray:
        """Move the configuration toward ``target`` for ``dt`` seconds; returns the (8,) q."""
        self.frame_task.set_target(target)
        for _ in range(iterations):
            v = mink.solve_ik(self.configuration, [self.frame_task, self.posture_task],
                              dt, self.solver, damping=1e-3, limits=self.limits)
            self.configuration.integrate_inplace(v, dt)
        return self.q

    def solve(self, target: mink.SE3, q0: np.ndarray | None = None, dt: float = CONTROL_DT,
              max_iters: int = 200, tol: float = 1e-4,
              posture: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Iterate to convergence; returns (q (8,), final position error in metres).

        ``posture`` (8,): the redundancy is resolved toward it instead of home (e.g. the
        planned posture when a waypoint is only nudged)."""
        if q0 is not None:
            self.reset(q0)
        if posture is not None:
            self.posture_task.set_target(panda.to_finger_q(posture))
        self.frame_task.set_target(target)
        err = np.inf
        try:
            for _ in range(max_iters):
                self.step(target, dt)
                e = self.frame_task.compute_error(self.configuration)
                err = float(np.linalg.norm(e[:3]))
                if err < tol and np.linalg.norm(e[3:]) < 1e-3:
                    break
        finally:
            if posture is not None:
                self.posture_task.set_target(panda.to_finger_q(panda.home()))
        return self.q, err
