"""MuJoCo simulation of the stacking scene: reset a Scene, step joint targets, render, observe.

Control: position targets for the 8-vector (7 arm joints, gripper opening in metres; each
finger gets half) at the control rate ``robots.scene.CONTROL_DT`` (50 Hz); physics at
``robots.scene.PHYSICS_DT`` (2 ms).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from robots import panda  # noqa: E402
from robots.scene import (BLOCK_NAMES, CAMERA_NAME, CONTROL_DT, IMAGE_SIZE, Scene,  # noqa: E402,F401
                          mj_model)


class Env:
    """One MuJoCo world of the scene. Not thread-safe; one per process."""

    def __init__(self, image_size: int = IMAGE_SIZE):
        self.model = mj_model()
        self.data = mujoco.MjData(self.model)
        self.image_size = image_size
        self._renderers: dict[int, mujoco.Renderer] = {}  # by image size, made on first use
        m = self.model
        self._arm_qadr = np.array([m.joint(n).qposadr[0] for n in panda.ARM_JOINT_NAMES])
        self._arm_dadr = np.array([m.joint(n).dofadr[0] for n in panda.ARM_JOINT_NAMES])
        self._fing_qadr = np.array([m.joint(n).qposadr[0] for n in panda.FINGER_JOINT_NAMES])
        self._fing_dadr = np.array([m.joint(n).dofadr[0] for n in panda.FINGER_JOINT_NAMES])
        self._block_qadr = [m.joint(f"block_{b}").qposadr[0] for b in BLOCK_NAMES]
        self._block_dadr = [m.joint(f"block_{b}").dofadr[0] for b in BLOCK_NAMES]
        self._block_geoms = [m.geom(f"block_{b}").id for b in BLOCK_NAMES]
        self.tcp_site = m.site("tcp").id
        self.camera = m.camera(CAMERA_NAME).id
        self.n_substeps = int(round(CONTROL_DT / m.opt.timestep))
        self.scene: Scene | None = None

    # ------------------------------------------------------------------ state
    def reset(self, scene: Scene, q: np.ndarray | None = None, settle: float = 0.3) -> None:
        """Put the blocks at the scene's positions and the robot at ``q`` (default: home), then
        let the contacts settle for ``settle`` seconds (the clock restarts at 0 afterwards)."""
        self.scene = scene
        d = self.data
        mujoco.mj_resetData(self.model, d)
        q = panda.home() if q is None else np.asarray(q, float)
        self.set_robot(q)
        for i, a in enumerate(self._block_qadr):
            d.qpos[a:a + 3] = scene.blocks[i]
            d.qpos[a + 3:a + 7] = (1, 0, 0, 0)
        self.set_target(q)
        mujoco.mj_forward(self.model, d)
        if settle > 0:
            mujoco.mj_step(self.model, d, nstep=int(round(settle / self.model.opt.timestep)))
            self.set_robot(q)
            d.time = 0.0
            mujoco.mj_forward(self.model, d)

    def set_robot(self, q8: np.ndarray) -> None:
        q9 = panda.to_finger_q(q8)
        self.data.qpos[self._arm_qadr] = q9[:7]
        self.data.qpos[self._fing_qadr] = q9[7:]
        self.data.qvel[self._arm_dadr] = 0
        self.data.qvel[self._fing_dadr] = 0

    def set_blocks(self, poses: np.ndarray) -> None:
        """Place the blocks at (3, 7) poses (position + quaternion w,x,y,z), at rest."""
        for i, a in enumerate(self._block_qadr):
            self.data.qpos[a:a + 7] = poses[i]
            self.data.qvel[self._block_dadr[i]:self._block_dadr[i] + 6] = 0
        mujoco.mj_forward(self.model, self.data)

    def set_target(self, q8: np.ndarray) -> None:
        """Position targets of the 9 actuators from the 8-vector (clipped to the control ranges)."""
        q9 = panda.to_finger_q(q8)
        lo, hi = self.model.actuator_ctrlrange.T
        self.data.ctrl[:] = np.clip(q9, lo, hi)

    def step(self, q_target: np.ndarray | None = None, n: int = 1) -> None:
        """Advance ``n`` control ticks (each ``CONTROL_DT``) tracking ``q_target`` (8,)."""
        if q_target is not None:
            self.set_target(q_target)
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps * n)

    # ------------------------------------------------------------------ observation
    @property
    def time(self) -> float:
        return float(self.data.time)

    def joints(self) -> np.ndarray:
        """Measured (8,) joint vector: 7 arm angles + gripper opening (finger sum)."""
        d = self.data
        return panda.from_finger_q(np.concatenate([d.qpos[self._arm_qadr], d.qpos[self._fing_qadr]]))

    def joint_velocities(self) -> np.ndarray:
        d = self.data
        return panda.from_finger_q(np.concatenate([d.qvel[self._arm_dadr], d.qvel[self._fing_dadr]]))

    def blocks(self) -> np.ndarray:
        """(3, 7) R, G, B poses: position (m) + quaternion (w, x, y, z), world frame."""
        return np.stack([self.data.qpos[a:a + 7] for a in self._block_qadr]).copy()

    def block_velocities(self) -> np.ndarray:
        """(3, 6) linear (m/s) and angular (rad/s) velocities of the blocks."""
        out = []
        for a in self._block_dadr:
            v = self.data.qvel[a:a + 6]
            out.append(v)
        return np.stack(out).copy()

    def tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """TCP position (3,) and rotation (3, 3) in the world frame."""
        return (self.data.site_xpos[self.tcp_site].copy(),
                self.data.site_xmat[self.tcp_site].reshape(3, 3).copy())

    def robot_block_contact_force(self) -> float:
        """Largest normal force (N) of a contact between a robot geom and anything else."""
        m, d = self.model, self.data
        f6 = np.zeros(6)
        worst = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            names = (m.body(b1).name, m.body(b2).name)
            if any(n.startswith("panda_") for n in names):
                mujoco.mj_contactForce(m, d, i, f6)
                worst = max(worst, abs(f6[0]))
        return worst

    def render(self, size: int | None = None) -> np.ndarray:
        """(size, size, 3) uint8 RGB image from the fixed camera (default size: ``image_size``);
        one renderer per size, kept for the next frame (an OpenGL context costs ~0.1 s)."""
        size = self.image_size if size is None else size
        if size not in self._renderers:
            self._renderers[size] = mujoco.Renderer(self.model, size, size)
        r = self._renderers[size]
        r.update_scene(self.data, camera=self.camera)
        return r.render().copy()

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers = {}

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass
