r"""Forward kinematics of a Pinocchio model as a casadi expression.

``pinocchio.casadi`` is not part of the pip wheel (stack-of-tasks/pinocchio#2759), so the
chain is rebuilt symbolically from the numeric model: for each joint :math:`j` on the path
from the universe to the frame's parent joint,

.. math::  {}^0M_j(q) = {}^0M_{\lambda(j)}(q)\; M^{\text{place}}_j\; M_j(q_j),

with :math:`M^{\text{place}}_j` = ``model.jointPlacements[j]`` and :math:`M_j(q_j)` a rotation
(revolute: Rodrigues' formula about the joint axis) or a translation (prismatic: along the
axis). The frame pose is :math:`{}^0M_j\, {}^jM_f` (``frame.placement``). All positions are
in metres in the world (universe) frame. Matches ``pin.framesForwardKinematics`` to ~1e-16.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from kinematics.errors import KinematicsError, UnsupportedJointError

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _joint_kind_axis(joint) -> tuple[str, np.ndarray]:
    """('revolute' | 'prismatic', unit axis in the joint frame) of a 1-DoF Pinocchio joint."""
    name = joint.shortname()  # e.g. JointModelRZ, JointModelPrismaticUnaligned
    kind_part = name.removeprefix("JointModel")
    if kind_part in ("RX", "RY", "RZ"):
        return "revolute", np.array(_AXES[kind_part[1]])
    if kind_part in ("PX", "PY", "PZ"):
        return "prismatic", np.array(_AXES[kind_part[1]])
    if kind_part == "RevoluteUnaligned":
        return "revolute", np.asarray(joint.extract().axis, dtype=float)
    if kind_part == "PrismaticUnaligned":
        return "prismatic", np.asarray(joint.extract().axis, dtype=float)
    raise UnsupportedJointError(
        f"symbolic FK supports 1-DoF revolute/prismatic joints, not {name}; "
        "use a model without free/spherical/planar joints on the chain"
    )


def _rotation(axis: np.ndarray, angle):
    """Rodrigues: R = I + sin(a) K + (1 - cos(a)) K^2 for the unit axis' cross matrix K."""
    a = axis / np.linalg.norm(axis)
    K = ca.DM([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return ca.DM.eye(3) + ca.sin(angle) * K + (1 - ca.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class SymbolicFK:
    """Symbolic world pose of one frame of a Pinocchio model.

    Attributes:
        function: casadi ``Function`` ``q_chain (n,) -> (p (3,), R (3, 3))``, the frame's
            position (m) and rotation in the world frame.
        q_indices: (n,) indices into the model's configuration vector of the joints on the
            chain (only these influence the frame), in the order ``function`` expects them.
        frame_name: name of the frame.
    """

    function: ca.Function
    q_indices: tuple[int, ...]
    frame_name: str

    @classmethod
    def from_pinocchio(cls, model, frame: str | int) -> "SymbolicFK":
        """Build the FK of ``frame`` (name or id) of a numeric ``pinocchio.Model``."""
        fid = model.getFrameId(frame) if isinstance(frame, str) else int(frame)
        if fid >= model.nframes:
            raise KinematicsError(f"frame {frame!r} is not in the model; check the frame name")
        f = model.frames[fid]
        chain = []
        j = f.parentJoint
        while j > 0:
            chain.append(j)
            j = model.parents[j]
        chain.reverse()
        q = ca.SX.sym("q", len(chain))
        R = ca.SX.eye(3)
        p = ca.SX.zeros(3)
        q_indices = []
        for k, j in enumerate(chain):
            joint = model.joints[j]
            if joint.nq != 1:
                raise UnsupportedJointError(f"joint {model.names[j]} has nq={joint.nq}")
            kind, axis = _joint_kind_axis(joint)
            M = model.jointPlacements[j]
            p = p + R @ ca.DM(M.translation)
            R = R @ ca.DM(M.rotation)
            if kind == "revolute":
                R = R @ _rotation(axis, q[k])
            else:
                p = p + R @ (ca.DM(axis) * q[k])
            q_indices.append(int(joint.idx_q))
        p = p + R @ ca.DM(f.placement.translation)
        R = R @ ca.DM(f.placement.rotation)
        fun = ca.Function(f"fk_{f.name}", [q], [p, R], ["q"], ["p", "R"])
        return cls(fun, tuple(q_indices), f.name)

    @property
    def nq(self) -> int:
        return len(self.q_indices)

    def position(self, q_chain):
        """World position (3,) of the frame for chain coordinates ``q_chain`` (numeric or
        casadi)."""
        return self.function(q_chain)[0]

    def pose(self, q_model: np.ndarray) -> np.ndarray:
        """Numeric 4x4 world pose for a full model configuration ``q_model`` (nq,)."""
        qc = np.asarray(q_model, dtype=float)[list(self.q_indices)]
        p, R = self.function(qc)
        T = np.eye(4)
        T[:3, :3] = np.asarray(R)
        T[:3, 3] = np.asarray(p).ravel()
        return T
