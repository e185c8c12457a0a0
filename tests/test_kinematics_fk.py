"""The casadi forward kinematics built from the numeric Pinocchio model matches Pinocchio."""

import casadi as ca
import numpy as np
import pinocchio as pin

from kinematics import SymbolicFK
from robots import panda


def test_symbolic_tcp_fk_matches_pinocchio_on_100_random_configurations():
    P = panda.build_pinocchio()
    fk = SymbolicFK.from_pinocchio(P.model, panda.TCP_FRAME)
    assert fk.q_indices == tuple(range(7))  # the TCP depends on the arm joints only
    data = P.model.createData()
    lo, hi = panda.joint_ranges().T
    rng = np.random.default_rng(0)
    q8 = rng.uniform(lo, hi, size=(100, 8))
    pos_err, rot_err = 0.0, 0.0
    for q in q8:
        q9 = panda.to_finger_q(q)
        pin.framesForwardKinematics(P.model, data, q9)
        ref = data.oMf[P.tcp_frame]
        T = fk.pose(q9)
        pos_err = max(pos_err, np.abs(T[:3, 3] - ref.translation).max())
        rot_err = max(rot_err, np.abs(T[:3, :3] - ref.rotation).max())
    print(f"max TCP position error {pos_err:.2e} m, rotation error {rot_err:.2e}")
    assert pos_err < 1e-9
    assert rot_err < 1e-9
    # the same function evaluated symbolically (as the smoother does, mapped over samples)
    qs = ca.SX.sym("q", 7)
    f = ca.Function("p", [qs], [fk.position(qs)]).map(100)
    p = np.asarray(f(q8[:, :7].T)).T
    ref_p = np.array([P.tcp_pose(q)[:3, 3] for q in q8])
    assert np.abs(p - ref_p).max() < 1e-9


def test_symbolic_fk_handles_the_unaligned_prismatic_finger():
    """Finger frames sit on an ``Unaligned`` prismatic joint: the axis comes from the model."""
    P = panda.build_pinocchio()
    fk = SymbolicFK.from_pinocchio(P.model, "panda_rightfinger")
    data = P.model.createData()
    q9 = panda.to_finger_q(np.r_[panda.home()[:7], 0.06])
    pin.framesForwardKinematics(P.model, data, q9)
    fid = P.model.getFrameId("panda_rightfinger")
    assert np.abs(fk.pose(q9) - data.oMf[fid].homogeneous).max() < 1e-12
