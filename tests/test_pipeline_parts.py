"""Pipeline pieces that need no trained model: goal identification, grounding, attention."""

import numpy as np
import pytest

from executor.execution.reading import attention_vs_tcp, tcp_pixels
from executor.sim.env import Env
from executor.sim.expert import Expert, stored_trajectory
from executor.perception.localise import localise_blocks
from executor.execution.contact import ground_contacts
from executor.execution.reading import goal_identification
from executor.execution.pipeline import PipelineError, check_goal_image, load_model, make_trajectory, observe
from executor.sim.track import track
from executor.sim.verify import verify
from robots.panda import tcp_positions
from robots.scene import Scene


@pytest.fixture(scope="module")
def demo():
    scene = Scene.sample("test", seed=11)
    d = Expert().run(scene, "BRG")
    ep = d.downsample(50)
    return scene, d, stored_trajectory(ep["joints"]), ep


def test_goal_identification_of_the_expert(demo):
    scene, _, plan, _ = demo
    gi = goal_identification(plan, scene.blocks, "BRG")
    assert gi["picks"] == ["R", "G"] and gi["places"] == ["B", "R"] and gi["order_right"]
    # the second place lands on the top of the stack, whichever index the blocks have
    for goal, seed in (("GRB", 12), ("RGB", 13)):
        sc = Scene.sample("test", seed=seed)
        ep = Expert().run(sc, goal).downsample(50)
        p = stored_trajectory(ep["joints"])
        assert goal_identification(p, sc.blocks, goal)["order_right"], goal
    wrong = goal_identification(plan, scene.blocks, "BGR")
    assert not wrong["picks_right"]


def test_contact_grounding_snaps_a_shifted_plan_back(demo):
    scene, _, plan, ep = demo
    # the whole motion after the observed prefix is 4 cm off in x and 3 cm in y
    from kinematics.ik import TcpIK, se3
    from robots import panda

    robot, ik = panda.build_pinocchio(), TcpIK()
    q = np.array(plan.q)
    for i in range(5, len(q) - 1):
        T = robot.tcp_pose(q[i])
        q[i, :7] = ik.solve(se3(T[:3, 3] + [0.04, 0.03, 0.0], T[:3, :3]), q0=q[i], posture=q[i])[0][:7]
    shifted = plan.with_q(q)
    blocks = localise_blocks(ep["images"][0])
    grounded, info = ground_contacts(shifted, blocks)
    assert info.applied and not info.wrong_plan, info.summary()
    grasps = [k.index for k in plan.keyframes() if k.kind == "grasp"]
    err_shift = [np.linalg.norm(tcp_positions(shifted.q[[i]])[0, :2] - scene.blocks[j, :2])
                 for i, j in zip(grasps, [0, 1])]
    # the grounded motion is on new knots: read it at the plan's grasp times (kept)
    times = [c.time for c in info.contacts if c.kind == "grasp"]
    err_ground = [np.linalg.norm(tcp_positions(grounded.at([t]))[0, :2] - scene.blocks[j, :2])
                  for t, j in zip(times, [0, 1])]
    assert min(err_shift) > 0.03 and max(err_ground) < 0.01, (err_shift, err_ground)
    # and the grounded plan, made feasible, really stacks
    traj, report = make_trajectory(grounded, scene, grasp_windows=info.grasp_windows())
    env = Env()
    env.reset(scene, q=traj.q[0])
    r = track(env, traj)
    assert verify(env.blocks(), "BRG", env.block_velocities()).success, (report.summary(), r.stop_reason)


def test_observe_holds_home_and_matches_the_demonstration(demo):
    scene, _, _, ep = demo
    frames, joints = observe(Env(), scene, 50, 5)
    assert frames.shape == (5, 64, 64, 3) and joints.shape == (5, 8)
    assert np.abs(joints - ep["joints"][:5]).max() < 1e-4
    assert np.abs(frames.astype(int) - ep["images"][:5].astype(int)).max() <= 2


def test_attention_vs_tcp(demo):
    _, _, plan, _ = demo
    tcp = tcp_pixels(plan.q)
    on = attention_vs_tcp(tcp, plan.q)
    assert on["mean_px"] < 1e-9 and on["centre_baseline_mean_px"] > 3
    centre = attention_vs_tcp(np.full_like(tcp, 32.0), plan.q)
    assert abs(centre["ratio_to_baseline"] - 1.0) < 1e-9
    with pytest.raises(ValueError, match="differ"):
        attention_vs_tcp(tcp[:3], plan.q)


def test_bad_input():
    with pytest.raises(PipelineError, match="uint8"):
        check_goal_image(np.zeros((32, 32, 3), np.uint8))
    with pytest.raises(PipelineError, match="no checkpoint"):
        load_model("/nonexistent/run")
