"""Contact-pose grounding (issue 11): perturbed expert plans stack again; wrong plans are
reported and left alone; grounding keeps the plan's picks and places; perturbations."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from executor.execution.contact import WRONG_PLAN_DISTANCE, find_contacts, ground_contacts, snap_yaw
from executor.sim.env import Env
from executor.execution.reading import goal_identification
from executor.sim.expert import Expert, stored_ticks, stored_trajectory
from executor.perception.localise import localise_blocks, perceive_scene
from executor.execution.closed_loop import LoopLog, correction_events
from executor.execution.pipeline import ExecuteOptions, execute_planned, make_trajectory, observe, plan_then_execute
from executor.sim.track import track
from executor.sim.verify import verify
from kinematics.perturb import move_keyframes, perturb_plan, shift_contacts
from robots.scene import Scene

GOAL = "GBR"


@pytest.fixture(scope="module")
def setup():
    scene = Scene.sample("test", seed=21)
    env = Env()
    demo = Expert(Env()).run(scene, GOAL, render=False)
    frames, joints = observe(env, scene, 50, 5)
    return scene, env, frames, stored_trajectory(demo.joints[stored_ticks(50)], observed=joints)


def test_snap_yaw():
    assert snap_yaw(0.3) == 0.0 and snap_yaw(1.3) == pytest.approx(np.pi / 2)
    assert snap_yaw(-2.0) == pytest.approx(-np.pi / 2)


def test_perturbed_plan_is_grounded_and_stacks(setup):
    scene, env, frames, plan = setup
    rng = np.random.default_rng([0, 21, 4])
    bad, drawn = perturb_plan(plan, rng, xy=0.04, z=0.02, steps=2, noise=0.01)
    assert len(bad.keyframes()) == 4 and np.abs(bad.q - plan.q).max() > 0.01
    raw = execute_planned(bad, scene, GOAL, env, frames[0], options=ExecuteOptions(ground=False, render_every=0))
    ex = execute_planned(bad, scene, GOAL, env, frames[0], options=ExecuteOptions(ground=True, render_every=0))
    g = ex.grounding
    assert g.applied and not g.wrong_plan, g.summary()
    # the plan's decisions stand: the same picks and places as the raw plan's
    gi = goal_identification(bad, scene.blocks, GOAL)
    assert g.picks == gi["picks"] == ["B", "R"] and g.places == gi["places"] == ["G", "B"]
    # grasps at the true block centres (localisation error only), keyframe times kept
    for c in g.contacts:
        if c.kind == "grasp":
            assert np.linalg.norm(c.position[:2] - scene.blocks[c.block, :2]) < 0.01
    assert [round(k.time, 6) for k in bad.keyframes()] == [round(c.time, 6) for c in g.contacts]
    assert ex.report.ok and ex.outcome.success, (ex.outcome.reason, ex.report.summary())
    assert not raw.outcome.success, raw.outcome.reason


def test_a_raw_plan_is_made_feasible_under_the_grounded_plans_rules(setup):
    """The fair raw ablation: a raw plan gets the same kinematics rules as a grounded one, the
    finger contacts of its own grasps in progress with the block they take exempt and only real
    contacts repaired (grasp_windows from its own keyframes against the perceived blocks, the
    very windows grounding gives the same plan); the expert's own plan, executed raw, is
    feasible, executed and stacks."""
    from executor.execution.pipeline import grasp_windows

    scene, env, frames, plan = setup
    perceived = perceive_scene(frames[0])
    windows = grasp_windows(plan, perceived, None)
    assert [w[0] for w in windows] == ["block_B", "block_R"]  # GBR: B picked first, then R
    assert windows == ground_contacts(plan, perceived.blocks)[1].grasp_windows()  # the grounded rule's
    raw = execute_planned(plan, scene, GOAL, env, frames[0],
                          options=ExecuteOptions(ground=False, render_every=0, kinematics_budget=math.inf))
    assert raw.report.ok and raw.executed, raw.report.summary()
    assert raw.outcome.success, raw.outcome.reason


def test_a_wrong_plan_is_reported_and_not_fixed(setup):
    scene, env, frames, plan = setup
    far = shift_contacts(plan, np.tile([0.09, 0.0, 0.0], (4, 1)))  # every contact 9 cm off
    blocks = localise_blocks(frames[0])
    out, g = ground_contacts(far, blocks)
    assert g.wrong_plan and not g.applied and out is far
    assert all(c.distance > WRONG_PLAN_DISTANCE for c in g.contacts)
    assert "wrong plan" in g.summary() and "cm from the nearest block" in g.summary()
    assert min(c.distance for c in g.contacts) > 0.055  # 9 cm from the centres, ~6 from the cubes
    # ... and the Result says so (a given plan: no planning, no model needed)
    cfg = SimpleNamespace(seq_len=50, prefix_len=5, n_joints=8, preset="test", intention="none",
                          observe_prefix=True)
    p = SimpleNamespace(joints=far.q, attention=np.tile([0.5, 0.0, 0.0], (50, 1)),
                        attention_px=np.full((50, 2), 31.5), loss_history=[0.0])
    res = plan_then_execute(scene, goal=GOAL, model=(None, cfg), plan=p, env=env,
                           options=ExecuteOptions(render_every=0))
    j = res.to_json()
    assert j["grounding"]["wrong_plan"] and not j["grounding"]["applied"]
    assert "wrong plan" in res.outcome.reason and not res.outcome.success
    assert np.allclose(res.planned.q, far.q)


def test_only_one_contact_far_is_still_a_wrong_plan(setup):
    scene, _, frames, plan = setup
    shifts = np.zeros((4, 3))
    shifts[3] = [0.0, 0.10, 0.0]  # the second release lands 10 cm beside the tower
    far = shift_contacts(plan, shifts)
    cs = find_contacts(far, localise_blocks(frames[0]))
    assert [c.wrong for c in cs] == [False, False, False, True]
    assert ground_contacts(far, localise_blocks(frames[0]))[0] is far


def test_move_keyframes_keeps_order(setup):
    _, _, _, plan = setup
    k0 = [k.index for k in plan.keyframes()]
    moved = move_keyframes(plan, [2, -2, -2, 2])
    assert [k.index for k in moved.keyframes()] == [k0[0] + 2, k0[1] - 2, k0[2] - 2, k0[3] + 2]
    assert [k.kind for k in moved.keyframes()] == ["grasp", "release"] * 2


def test_closed_loop_follows_a_nudged_block_and_checks_each_step(setup):
    scene, env, frames, plan = setup
    nudged = Scene(cells=scene.cells, split=scene.split)
    b = np.array(scene.blocks)
    b[2, :2] += [0.015, -0.015]  # B (picked first) nudged after the first frame was taken
    object.__setattr__(nudged, "blocks", b)
    perceived = perceive_scene(frames[0])  # what the robot saw before the nudge
    grounded, g = ground_contacts(plan, perceived.blocks)
    traj, report = make_trajectory(grounded, perceived, grasp_windows=[])
    assert report.ok, report.summary()
    env.reset(nudged, q=traj.q[0])
    track(env, traj)  # open loop: the grasp misses the nudged block
    assert not verify(env.blocks(), GOAL, env.block_velocities()).success
    log = LoopLog()
    env.reset(nudged, q=traj.q[0])
    track(env, traj, events=correction_events(g, traj, frames[0], log))
    first = next(c for c in log.corrections if c["step"] == "grasp")
    assert first["block"] == "B" and np.allclose(first["corrected_cm"][:2], [1.5, -1.5], atol=0.6)
    out = verify(env.blocks(), GOAL, env.block_velocities())
    assert out.success, (out.reason, log.to_dict())
    steps = log.steps
    assert [(s["placed"], s["on"], s["ok"]) for s in steps] == [("B", "G", True), ("R", "B", True)]


def test_the_wrong_plan_radius_is_a_parameter(setup):
    """The radius beyond which a plan is wrong decides, per plan, grounded or as planned: a plan
    whose contacts are ~2 cm from the cubes (4.5 cm from their centres) is grounded under the
    default 5 cm and wrong under 1 cm, and the summary names the radius used."""
    _, _, frames, plan = setup
    blocks = localise_blocks(frames[0])
    near = shift_contacts(plan, np.tile([0.045, 0.0, 0.0], (4, 1)))
    out5, g5 = ground_contacts(near, blocks)
    out1, g1 = ground_contacts(near, blocks, wrong_distance=0.01)
    assert g5.applied and not g5.wrong_plan and out5 is not near
    assert g1.wrong_plan and not g1.applied and out1 is near and "(> 1 cm)" in g1.summary()
    assert [c.distance for c in g1.contacts] == [c.distance for c in g5.contacts]
    assert all(0.01 < c.distance < WRONG_PLAN_DISTANCE for c in g1.contacts)
