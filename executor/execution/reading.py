"""Reading a decoded plan: which blocks it picks and places; does its attention track its hand?

:func:`goal_identification`: the blocks the plan grasps and the blocks it places them on, from
its TCP at the gripper keyframes against the perceived blocks; the pipeline records it with
every result and evaluation aggregates it.

:func:`attention_vs_tcp` (the paper's claim, measured): for each step of a plan, the
distance (pixels of the 64x64 image) between the centre of the ventral stream's attention
window and the TCP of the plan's own joints projected by the scene camera, against the baseline
of a window fixed at the image centre.
"""

from __future__ import annotations

import numpy as np

from executor.errors import ExecutorError
from executor.execution.contact import nearest_block
from kinematics.trajectory import JointTrajectory
from robots import panda
from robots.camera import Camera
from robots.scene import BLOCK_NAMES, BLOCK_SIZE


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


def goal_identification(traj: JointTrajectory, blocks: np.ndarray, goal: str) -> dict:
    """Which blocks the plan grasps (first, second) and places them on, from its TCP at the
    gripper keyframes against the initial block positions (3, 3) (the pipeline passes the
    blocks perceived in the first camera frame; offline evaluations may pass a dataset's).

    A grasp takes the block nearest to the TCP in xy; the release after it places that block
    on the nearest other one, which from then on carries it one cube higher (so a second place
    onto the stack goes to its top). ``picks_right``: the picks are the goal's second and third
    blocks; ``order_right``: also the places are its first and second."""
    kfs = traj.keyframes()
    grasps = [k for k in kfs if k.kind == "grasp"]
    releases = [k for k in kfs if k.kind == "release"]
    tcp = panda.tcp_positions(traj.q)
    picks, places = [], []
    pos = np.asarray(blocks, float)[:, :3].copy()
    for g in grasps[:2]:
        i = nearest_block(tcp[g.index, :2], pos)
        picks.append(BLOCK_NAMES[i])
        rel = [r for r in releases if r.index > g.index]
        if rel:
            j = nearest_block(tcp[rel[0].index, :2], pos, exclude=[i])
            places.append(BLOCK_NAMES[j])
            pos[i] = pos[j] + [0, 0, BLOCK_SIZE]
    want_picks, want_places = [goal[1], goal[2]], [goal[0], goal[1]]
    return {"grasps": len(grasps), "releases": len(releases), "picks": picks, "places": places,
            "picks_right": picks == want_picks,
            "order_right": picks == want_picks and places == want_places}
