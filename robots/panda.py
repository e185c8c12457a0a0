"""The Franka Panda from example-robot-data: files, joint order, limits, home posture, Pinocchio models.

The pip wheel of example-robot-data ships data only (no Python loader), so the URDF/SRDF are
located under the installed ``cmeel.prefix/share/example-robot-data``. One URDF feeds both
Pinocchio (here) and MuJoCo (:mod:`robots.scene`), so the two models agree by construction.

Joint vector ("motor") convention used everywhere in the project: the 7 arm joints (rad)
followed by the gripper *opening* in metres (distance between the fingers, 0 to 0.08 m).
Each finger joint is half the opening.
"""

from __future__ import annotations

import functools
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robots.errors import RobotDataNotFound

ARM_JOINT_NAMES: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINT_NAMES: tuple[str, ...] = ("panda_finger_joint1", "panda_finger_joint2")
JOINT_NAMES: tuple[str, ...] = ARM_JOINT_NAMES + ("gripper",)
N_JOINTS = len(JOINT_NAMES)  # 8
GRIPPER_MAX = 0.08  # m, fully open (2 x 0.04 finger travel)
TCP_FRAME = "panda_hand_tcp"
HAND_FRAME = "panda_hand"


@functools.cache
def share_dir() -> Path:
    """``<prefix>/share`` of the installed example-robot-data (what ``package://`` resolves against)."""
    for p in sys.path:
        cand = Path(p) / "cmeel.prefix" / "share"
        if (cand / "example-robot-data" / "robots" / "panda_description").is_dir():
            return cand
        cand = Path(p).joinpath("..", "..", "..", "share").resolve()
        if (cand / "example-robot-data" / "robots" / "panda_description").is_dir():
            return cand
    raise RobotDataNotFound(
        "example-robot-data's Panda files were not found on sys.path; "
        "install the project (`make install` or `pip install example-robot-data==6.0.0`)"
    )


def description_dir() -> Path:
    return share_dir() / "example-robot-data" / "robots" / "panda_description"


def urdf_path() -> Path:
    return description_dir() / "urdf" / "panda.urdf"


def srdf_path() -> Path:
    return description_dir() / "srdf" / "panda.srdf"


def _urdf_limits() -> dict[str, tuple[float, float, float, float]]:
    """joint name -> (lower, upper, velocity, effort) read from the URDF."""
    out = {}
    for j in ET.parse(urdf_path()).getroot().iter("joint"):
        lim = j.find("limit")
        if lim is not None and j.get("type") in ("revolute", "prismatic"):
            out[j.get("name")] = tuple(
                float(lim.get(k)) for k in ("lower", "upper", "velocity", "effort")
            )
    return out


@functools.cache
def joint_ranges() -> np.ndarray:
    """(8, 2) [lower, upper] of the 7 arm joints (rad, URDF) and the gripper opening (m)."""
    lim = _urdf_limits()
    r = [lim[n][:2] for n in ARM_JOINT_NAMES]
    f = lim[FINGER_JOINT_NAMES[0]]
    r.append((2 * f[0], 2 * f[1]))
    out = np.array(r, dtype=np.float64)
    out.setflags(write=False)
    return out


@functools.cache
def velocity_limits() -> np.ndarray:
    """(8,) URDF velocity limits: rad/s for the arm, m/s for the gripper opening (2 x finger)."""
    lim = _urdf_limits()
    v = [lim[n][2] for n in ARM_JOINT_NAMES] + [2 * lim[FINGER_JOINT_NAMES[0]][2]]
    out = np.array(v)
    out.setflags(write=False)
    return out


# The URDF carries no acceleration limits. These are Franka's published joint-space limits
# (Franka Control Interface documentation, "Limits for Panda": q_ddot_max = 15, 7.5, 10, 12.5,
# 15, 20, 20 rad/s^2); the gripper value is ours (the fingers are slow and light).
ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0, 1.0])
ACCELERATION_LIMITS.setflags(write=False)


@functools.cache
def home() -> np.ndarray:
    """The SRDF ``default`` posture of the arm with the gripper open: (8,)."""
    root = ET.parse(srdf_path()).getroot()
    vals = {}
    for gs in root.iter("group_state"):
        if gs.get("name") == "default":
            vals = {j.get("name"): float(j.get("value")) for j in gs.iter("joint")}
    q = np.array([vals[n] for n in ARM_JOINT_NAMES] + [GRIPPER_MAX])
    q.setflags(write=False)
    return q


def to_finger_q(q8: np.ndarray) -> np.ndarray:
    """(…, 8) project joint vector -> (…, 9) Pinocchio/MuJoCo configuration (two fingers)."""
    q8 = np.asarray(q8, dtype=float)
    half = q8[..., 7:8] / 2.0
    return np.concatenate([q8[..., :7], half, half], axis=-1)


def from_finger_q(q9: np.ndarray) -> np.ndarray:
    """(…, 9) configuration with two finger joints -> (…, 8) project joint vector."""
    q9 = np.asarray(q9, dtype=float)
    return np.concatenate([q9[..., :7], q9[..., 7:8] + q9[..., 8:9]], axis=-1)


@dataclass(frozen=True)
class PinocchioPanda:
    """The Panda as Pinocchio models: kinematic ``model``, ``collision_model`` (SRDF-disabled
    pairs removed), ``visual_model``; ``tcp_frame`` is the frame id of ``panda_hand_tcp``."""

    model: object
    collision_model: object
    visual_model: object
    tcp_frame: int

    def tcp_pose(self, q8: np.ndarray) -> np.ndarray:
        """4x4 world pose of the TCP for a project joint vector (8,)."""
        return self.tcp_poses(q8)[0]

    def tcp_poses(self, q8s: np.ndarray) -> np.ndarray:
        """(N, 4, 4) world poses of the TCP for joint vectors (N, 8): the project's one TCP
        forward-kinematics loop (fresh Pinocchio data per call, so safe to share)."""
        import pinocchio as pin  # lazy: `import robots` stays light (no Pinocchio)

        q9s = to_finger_q(np.atleast_2d(q8s))
        data = self.model.createData()
        out = np.empty((len(q9s), 4, 4))
        for i, q9 in enumerate(q9s):
            pin.framesForwardKinematics(self.model, data, q9)
            out[i] = data.oMf[self.tcp_frame].homogeneous
        return out


@functools.cache
def pinocchio_panda() -> PinocchioPanda:
    """A shared, cached :func:`build_pinocchio` for read-only use (FK); don't add geometry to it."""
    return build_pinocchio()


def tcp_positions(q8s: np.ndarray) -> np.ndarray:
    """(N, 3) world positions (m) of the TCP for joint vectors (N, 8) (the shared model's FK)."""
    return pinocchio_panda().tcp_poses(q8s)[:, :3, 3]


def build_pinocchio() -> PinocchioPanda:
    """Build fresh Pinocchio models of the Panda (callers may add environment geometry)."""
    import pinocchio as pin  # lazy: `import robots` stays light (no Pinocchio)

    model, cmodel, vmodel = pin.buildModelsFromUrdf(
        str(urdf_path()), package_dirs=[str(share_dir())]
    )
    cmodel.addAllCollisionPairs()
    pin.removeCollisionPairs(model, cmodel, str(srdf_path()))
    return PinocchioPanda(model, cmodel, vmodel, model.getFrameId(TCP_FRAME))


os.environ.setdefault("MUJOCO_GL", "egl")
