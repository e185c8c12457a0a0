"""Small synthetic datasets in the collector's exact HDF5 layout, for tests and benchmarks.

A fixed background (a "table" gradient), three coloured 6-pixel squares (R, G, B) at seeded
random cells, and a white "hand" marker that holds still at home for the first ``prefix``
steps, then moves to the second block of the goal, carries it onto the first, and goes home.
The 8 "joints" are smooth functions of the hand position plus a gripper channel, so both the
images and the motor sequence depend on the block layout and the goal.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .files import atomic_write

JOINT_NAMES = [f"panda_joint{i}" for i in range(1, 8)] + ["gripper"]
#: The Panda's joint limits (rad; gripper opening in m), as the collector stores them.
PANDA_RANGES = np.array(
    [
        [-2.8973, 2.8973],
        [-1.7628, 1.7628],
        [-2.8973, 2.8973],
        [-3.0718, -0.0698],
        [-2.8973, 2.8973],
        [-0.0175, 3.7525],
        [-2.8973, 2.8973],
        [0.0, 0.08],
    ]
)
COLOURS = {"R": (220, 40, 40), "G": (40, 200, 60), "B": (50, 70, 230)}
HOME = np.array([8.0, 32.0])  # (row, col) of the hand at home


def _background(size: int) -> np.ndarray:
    r = np.linspace(0, 1, size)[:, None, None]
    c = np.linspace(0, 1, size)[None, :, None]
    bg = 90 + 60 * r + 20 * c * np.array([1.0, 0.8, 0.6])
    return bg.clip(0, 255)


def _joints(pos: np.ndarray, grip: float, size: int) -> np.ndarray:
    y, x = (pos / size - 0.5) * 2  # [-1, 1]
    return np.array(
        [
            0.6 * x,
            0.3 + 0.4 * y,
            0.2 * x * y,
            -1.8 + 0.5 * y,
            0.1 * np.sin(2 * x),
            1.9 + 0.3 * y,
            0.8 + 0.2 * x,
            grip,
        ],
        dtype=np.float32,
    )


def make_episode(rng: np.random.Generator, T: int, size: int, goal: str, prefix: int = 5) -> dict[str, Any]:
    """One episode: images (T, S, S, 3) uint8, joints (T, 8), blocks (T, 3, 7), cells (3, 2)."""
    grid = np.linspace(size * 0.4, size * 0.85, 6)
    cols = np.linspace(size * 0.15, size * 0.85, 6)
    cells = []
    while len(cells) < 3:
        c = (int(rng.integers(6)), int(rng.integers(6)))
        if all(abs(c[0] - d[0]) + abs(c[1] - d[1]) >= 2 for d in cells):
            cells.append(c)
    pos = {k: np.array([grid[c[0]], cols[c[1]]]) for k, c in zip("RGB", cells)}
    base, carried = goal[0], goal[1]
    # hand path: home (prefix steps) -> carried block -> on top of base -> home
    moving = T - prefix
    keys = [HOME, pos[carried], pos[base] - np.array([4.0, 0.0]), HOME]
    seg = np.linspace(0, len(keys) - 1, moving) if moving > 0 else np.zeros(0)
    hand = [HOME.copy() for _ in range(prefix)]
    for s in seg:
        k = min(int(s), len(keys) - 2)
        a = s - k
        hand.append((1 - a) * keys[k] + a * keys[k + 1])
    hand = np.array(hand[:T])
    bg = _background(size)
    images = np.empty((T, size, size, 3), np.uint8)
    joints = np.empty((T, 8), np.float32)
    blocks = np.zeros((T, 3, 7), np.float32)
    for t in range(T):
        s = (t - prefix) / max(moving - 1, 1) * (len(keys) - 1) if t >= prefix else -1.0
        holding = 1.0 <= s <= 2.0
        img = bg.copy()
        block_pos = dict(pos)
        if holding:
            block_pos[carried] = hand[t] + np.array([3.0, 0.0])
        elif s > 2.0:
            block_pos[carried] = pos[base] - np.array([4.0, 0.0])
        for k in "RGB":
            r, c = np.round(block_pos[k]).astype(int)
            img[max(r - 3, 0) : r + 3, max(c - 3, 0) : c + 3] = COLOURS[k]
            blocks[t, "RGB".index(k), :2] = block_pos[k] / size
            blocks[t, "RGB".index(k), 3] = 1.0
        r, c = np.round(hand[t]).astype(int)
        img[max(r - 2, 0) : r + 2, max(c - 2, 0) : c + 2] = 245
        images[t] = img.clip(0, 255).astype(np.uint8)
        joints[t] = _joints(hand[t], 0.0 if holding else 0.04, size)
    return {"images": images, "joints": joints, "blocks": blocks, "cells": np.array(cells), "goal": goal}


def write_synthetic_dataset(
    path: str | Path,
    n_episodes: int = 4,
    T: int = 12,
    image_size: int = 64,
    seed: int = 0,
    split: str = "train",
    combos: tuple[str, ...] = ("RGB", "RBG", "GRB", "GBR"),
    drop_attrs: tuple[str, ...] = (),
    dt: float = 0.2,
) -> Path:
    """Write a synthetic dataset in the collector's layout (atomically).

    ``dt`` is the root attribute of that name: seconds between two stored steps of an episode
    (the collector writes the robot's, ``executor.sim.expert.stored_dt(T)``; nothing in vpc reads
    it, and vpc does not know the robot's control period). ``drop_attrs`` removes root
    attributes (to test the validation).
    """
    rng = np.random.default_rng(seed)
    episodes = [make_episode(rng, T, image_size, combos[i % len(combos)]) for i in range(n_episodes)]
    root = {
        "version": 1,
        "split": split,
        "seed": seed,
        "grid_n": 6,
        "T": T,
        "dt": float(dt),
        "image_size": image_size,
        "joint_names": JOINT_NAMES,
        "joint_ranges": PANDA_RANGES,
        "combos": list(combos),
    }

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            for k, v in root.items():
                if k not in drop_attrs:
                    f.attrs[k] = v
            g = f.create_group("episodes")
            for i, ep in enumerate(episodes):
                e = g.create_group(str(i))
                e.create_dataset("images", data=ep["images"])
                e.create_dataset("joints", data=ep["joints"])
                e.create_dataset("blocks", data=ep["blocks"])
                e.attrs["goal"] = ep["goal"]
                e.attrs["cells"] = ep["cells"]
                e.attrs["success"] = True

    return atomic_write(path, write)
