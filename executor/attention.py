"""Does the attention window track the end effector? (the paper's claim, measured)

For each step of a plan: the distance (pixels of the 64x64 image) between the centre of the
ventral stream's attention window and the TCP of the plan's own joints projected by the scene
camera, against the baseline of a window fixed at the image centre.
"""

from __future__ import annotations

import numpy as np

from executor.errors import ExecutorError
from robots import panda
from robots.camera import Camera


def tcp_pixels(joints: np.ndarray, camera: Camera | None = None) -> np.ndarray:
    """(T, 8) joint vectors -> (T, 2) pixel coordinates (u, v) of the TCP."""
    camera = camera or Camera.scene()
    return camera.project(panda.tcp_positions(joints))


def attention_vs_tcp(attention_px: np.ndarray, joints: np.ndarray,
                     camera: Camera | None = None) -> dict:
    """Per-step and mean distances (px) of the attention centre and of the image centre to the
    projected TCP. ``attention_px``: (T, 2) window centres (u, v) in image pixels."""
    camera = camera or Camera.scene()
    att = np.asarray(attention_px, float)
    tcp = tcp_pixels(joints, camera)
    if att.shape != tcp.shape:
        raise ExecutorError(f"attention centres {att.shape} and joints {np.shape(joints)} differ in "
                            "length; pass one (u, v) centre per plan step")
    d_att = np.linalg.norm(att - tcp, axis=1)
    d_ctr = np.linalg.norm(np.full_like(tcp, camera.size / 2) - tcp, axis=1)
    return {"per_step_px": d_att.tolist(), "centre_per_step_px": d_ctr.tolist(),
            "mean_px": float(d_att.mean()), "centre_baseline_mean_px": float(d_ctr.mean()),
            "ratio_to_baseline": float(d_att.mean() / max(d_ctr.mean(), 1e-9))}
