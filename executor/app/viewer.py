"""meshcat viewer: the Panda (visual meshes), the table and the cubes; animated rollouts, an
optional ghost of the planned motion, standalone HTML export (:func:`save_replay` for a
plan-then-execute result) and a live server.

The meshcat wheel bundles its viewer JavaScript, so both the live server and the exported page
work offline. ``static_html()`` inlines everything into one file. The server is
:mod:`executor.app.meshcat_server`: bound to 127.0.0.1 unless ``host`` says otherwise, ended with
its parent, and with ``web=False`` (the standalone-page export of ``run`` and ``demo``) it opens
no network port at all (the scene travels over a ZeroMQ IPC socket).
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from executor.app import meshcat_server
from executor.app.meshcat_server import LOCALHOST
from executor.errors import ExecutorError
from robots import panda
from robots.scene import (BLOCK_COLORS, BLOCK_NAMES, BLOCK_SIZE, CONTROL_DT, TABLE_CENTER,
                          TABLE_HALF_SIZE)
from vpc.files import atomic_write_text

if TYPE_CHECKING:
    from executor.execution.pipeline import Result


def _quat_pos_to_matrix(pose7: np.ndarray) -> np.ndarray:
    import meshcat.transformations as tf  # lazy: meshcat costs ~0.3 s of every vpc-stack start

    M = tf.quaternion_matrix(pose7[3:7])  # meshcat: (w, x, y, z), like MuJoCo
    M[:3, 3] = pose7[:3]
    return M


def _rgb_int(rgba) -> int:
    r, g, b = (int(255 * c) for c in rgba[:3])
    return (r << 16) + (g << 8) + b


class Viewer:
    """A meshcat scene of the stacking world.

    Args:
        zmq_url: connect to a running meshcat server instead of starting one.
        ghost: also load a translucent second robot (its collision meshes) for the planned motion.
        host: the interface the started server's web page binds (default 127.0.0.1 only).
        web: serve the page over HTTP (a live viewer); False opens no port (HTML export only).
    """

    def __init__(self, zmq_url: str | None = None, ghost: bool = False, host: str = LOCALHOST,
                 web: bool = True):
        import meshcat  # lazy: meshcat costs ~0.3 s of every vpc-stack start
        import meshcat.geometry as g  # lazy (as above)
        from pinocchio.visualize import MeshcatVisualizer  # lazy: it imports meshcat

        self._server: meshcat_server.Server | None = None
        self._ipc_dir: str | None = None
        if zmq_url is None:
            if not web:
                self._ipc_dir = tempfile.mkdtemp(prefix="vpc-meshcat-")
            self._server = meshcat_server.start(
                host=host, web=web, zmq_url=None if web else f"ipc://{self._ipc_dir}/meshcat.ipc")
            zmq_url = self._server.zmq_url
        self.vis = meshcat.Visualizer(zmq_url=zmq_url)
        self.robot = panda.build_pinocchio()
        self._viz = MeshcatVisualizer(self.robot.model, self.robot.collision_model,
                                      self.robot.visual_model)
        self._viz.initViewer(viewer=self.vis, open=False)
        self._viz.loadViewerModel(rootNodeName="panda")
        self._ghost = None
        if ghost:
            # The ghost draws the collision meshes (STL, ~0.1 MB) rather than a second copy of
            # the visual meshes (DAE, ~11 MB): the standalone page stays a third of the size.
            self._ghost = MeshcatVisualizer(self.robot.model, self.robot.collision_model,
                                            self.robot.collision_model)
            self._ghost.initViewer(viewer=self.vis, open=False)
            self._ghost.loadViewerModel(rootNodeName="plan_ghost", visual_color=[0.3, 0.6, 1.0, 0.3])
        self.vis["table"].set_object(
            g.Box([2 * s for s in TABLE_HALF_SIZE]),
            g.MeshLambertMaterial(color=0xC8B89E))
        self.vis["table"].set_transform(_quat_pos_to_matrix(np.r_[TABLE_CENTER, 1, 0, 0, 0]))
        for name in BLOCK_NAMES:
            self.vis[f"blocks/{name}"].set_object(
                g.Box([BLOCK_SIZE] * 3), g.MeshLambertMaterial(color=_rgb_int(BLOCK_COLORS[name])))
        # look at the task area from the front-right, like the scene camera
        self.vis["/Cameras/default"].set_transform(_quat_pos_to_matrix(np.r_[0.45, 0.0, 0.0, 1, 0, 0, 0]))
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [0.9, 0.6, 0.7])
        self.vis["/Grid"].set_property("visible", False)
        self.display(panda.home())

    @property
    def url(self) -> str:
        """The live viewer's web address (a viewer made with ``web=False`` has none)."""
        if self._server is not None:
            if self._server.web_url is None:
                raise ExecutorError("this viewer serves no web page (web=False); export it with save_html")
            return self._server.web_url
        return self.vis.url()

    def _node_transforms(self, viz, q8: np.ndarray) -> dict[str, np.ndarray]:
        q = panda.to_finger_q(q8)
        pin.forwardKinematics(viz.model, viz.data, q)
        pin.updateGeometryPlacements(viz.model, viz.data, viz.visual_model, viz.visual_data)
        out = {}
        for i, obj in enumerate(viz.visual_model.geometryObjects):
            node = viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)
            out[node] = viz.visual_data.oMg[i].homogeneous
        return out

    def display(self, q8: np.ndarray, blocks: np.ndarray | None = None,
                ghost_q8: np.ndarray | None = None) -> None:
        """Show one configuration (8,) and block poses (3, 7)."""
        for node, M in self._node_transforms(self._viz, q8).items():
            self.vis[node].set_transform(M)
        if self._ghost is not None and ghost_q8 is not None:
            for node, M in self._node_transforms(self._ghost, ghost_q8).items():
                self.vis[node].set_transform(M)
        if blocks is not None:
            for i, name in enumerate(BLOCK_NAMES):
                self.vis[f"blocks/{name}"].set_transform(_quat_pos_to_matrix(blocks[i]))

    def animate(self, times: np.ndarray, joints: np.ndarray, blocks: np.ndarray | None = None,
                ghost_joints: np.ndarray | None = None, fps: int = 25, play: bool = True) -> int:
        """Animate a rollout: ``joints`` (N, 8) and ``blocks`` (N, 3, 7) at ``times`` (N,) s,
        resampled to ``fps``. ``ghost_joints`` (N, 8) animates the translucent plan robot.
        Returns the number of animation frames."""
        from meshcat.animation import Animation  # lazy (as in __init__)

        times = np.asarray(times, float)
        frames = np.arange(0.0, times[-1] + 1e-9, 1.0 / fps)
        idx = np.clip(np.searchsorted(times, frames), 0, len(times) - 1)
        anim = Animation(default_framerate=fps)
        for k, i in enumerate(idx):
            with anim.at_frame(self.vis, k) as f:
                for node, M in self._node_transforms(self._viz, joints[i]).items():
                    f[node].set_transform(M)
                if self._ghost is not None and ghost_joints is not None:
                    for node, M in self._node_transforms(self._ghost, ghost_joints[i]).items():
                        f[node].set_transform(M)
                if blocks is not None:
                    for b, name in enumerate(BLOCK_NAMES):
                        f[f"blocks/{name}"].set_transform(_quat_pos_to_matrix(blocks[i, b]))
        self.vis.set_animation(anim, play=play, repetitions=0)
        return len(frames)

    def static_html(self) -> str:
        return self.vis.static_html()

    def save_html(self, path: str | Path) -> Path:
        """Write the standalone page atomically (:func:`vpc.files.atomic_write_text`)."""

        return atomic_write_text(path, self.static_html())

    def close(self) -> None:
        """Stop the server this viewer started (a connected one is left running)."""
        if self._server is not None:
            self._server.stop()
        if self._ipc_dir is not None:
            shutil.rmtree(self._ipc_dir, ignore_errors=True)


def save_replay(result: Result, path: str | Path) -> Path:
    """The standalone replay page of a plan-then-execute result: the executed rollout, and the
    plan as a translucent ghost. A plan that was not executed is shown alone, the blocks where
    they start."""
    v = Viewer(ghost=True, web=False)  # an export: no network port
    try:
        planned = result.planned
        if result.rollout is not None:
            r = result.rollout
            times, joints, blocks = r.times, r.joints, r.blocks
        else:
            if result.trajectory is not None:
                src, times = result.trajectory, np.arange(len(result.trajectory)) * CONTROL_DT
            else:
                src, times = planned, planned.times
            joints = src.at(np.asarray(times) + src.times[0])
            b = np.zeros((3, 7))
            b[:, :3], b[:, 3] = result.scene.blocks, 1.0
            blocks = np.repeat(b[None], len(times), axis=0)
        ghost = planned.at(np.clip(times, 0, planned.times[-1]))
        v.animate(times, joints, blocks, ghost_joints=ghost, fps=10)
        return v.save_html(path)
    finally:
        v.close()
