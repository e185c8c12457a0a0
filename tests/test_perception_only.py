"""What the robot may know (issue 26, item 1): before execution, nothing reads the simulator's
state. Planning, grounding and the kinematics (collision repair and the verdict that gates
execution) see the camera, the joints and the blocks localised in the first frame; the true
scene is read only to simulate (``Env.reset``), to render the goal image from the goal order
(the task's specification) and, once execution has started, to verify.

The guard: a :class:`Scene` whose true block poses raise (and are recorded) when read outside
``Env.reset`` and ``render_goal_image``, and an ``Env`` whose block poses raise before
execution starts (``track``). ``plan_then_execute`` runs end to end with a VPC plan (the
shipped model, a small planning protocol) and with the expert's plan, grounded and raw.
"""

import traceback
from dataclasses import replace

import numpy as np
import pytest

import executor.execution.pipeline as P
import vpc
from executor.sim.env import Env
from executor.sim.expert import Expert, stored_ticks
from robots.scene import Scene

GOAL = "GBR"
CELLS = Scene.sample("test", seed=21).cells
FAST = vpc.Protocol(epochs=2, samples=2, restarts=1)


class TruthRead(AssertionError):
    """The simulator's true block poses were read where the robot may not know them."""


class Guard:
    def __init__(self):
        self.allowed = 0  # > 0 inside Env.reset / render_goal_image
        self.executing = False  # set when the execution (track) starts
        self.violations: list[str] = []
        self.simulated = self.verified = 0

    def deny(self, what: str):
        where = " <- ".join(f"{f.name} ({f.filename.rsplit('/', 1)[-1]}:{f.lineno})"
                            for f in reversed(traceback.extract_stack()[-8:-2]))
        self.violations.append(f"{what} read in {where}")
        raise TruthRead(f"{what} read before execution, in {where}: the robot's stages may use only the "
                        "camera, the joints and the perceived scene (executor.perception.localise.perceive_scene)")


GUARD = Guard()


class GuardedScene(Scene):
    """A Scene whose true poses may be read only where :data:`GUARD` allows it."""

    @property
    def blocks(self):
        if not GUARD.allowed:
            GUARD.deny("Scene.blocks (the true block poses)")
        return self.__dict__["_true_blocks"]

    @blocks.setter
    def blocks(self, value):  # Scene.__post_init__ sets it
        self.__dict__["_true_blocks"] = value

    def __repr__(self):
        return f"GuardedScene(cells={self.cells.tolist()})"


def allowing(fn, after=None):
    def wrapped(*a, **k):
        GUARD.allowed += 1
        try:
            return fn(*a, **k)
        finally:
            GUARD.allowed -= 1
            if after:
                after()
    return wrapped


@pytest.fixture
def guarded(monkeypatch):
    """Install the guard for one test; yields (scene, guard)."""
    GUARD.__init__()
    real_reset, real_blocks, real_vel = Env.reset, Env.blocks, Env.block_velocities
    real_track, real_verify = P.track, P.verify

    def count_sim():
        GUARD.simulated += 1

    def env_blocks(self):
        if not GUARD.executing and not GUARD.allowed:
            GUARD.deny("Env.blocks() (the simulated block poses)")
        return real_blocks(self)

    def env_velocities(self):
        if not GUARD.executing and not GUARD.allowed:
            GUARD.deny("Env.block_velocities() (the simulated block state)")
        return real_vel(self)

    def track(*a, **k):
        GUARD.executing = True
        return real_track(*a, **k)

    def verify(*a, **k):
        assert GUARD.executing, "verify() before the execution"
        GUARD.verified += 1
        return real_verify(*a, **k)

    monkeypatch.setattr(Env, "reset", allowing(real_reset, count_sim))
    monkeypatch.setattr(Env, "blocks", env_blocks)
    monkeypatch.setattr(Env, "block_velocities", env_velocities)
    monkeypatch.setattr(P, "render_goal_image", allowing(P.render_goal_image))  # the task's specification
    monkeypatch.setattr(P, "track", track)
    monkeypatch.setattr(P, "verify", verify)
    seen = []
    real_mf = P.make_feasible
    monkeypatch.setattr(P, "make_feasible", lambda traj, scene, *a, **k: (seen.append(scene), real_mf(
        traj, scene, *a, **k))[1])
    yield GuardedScene(cells=CELLS, split="test"), GUARD, seen


@pytest.fixture(scope="module")
def expert_joints():
    """The expert's joints at the stored steps on the test scene (made before any guard: the
    scripted expert is the teacher, it reads the simulator)."""
    demo = Expert(Env()).run(Scene(cells=CELLS, split="test"), GOAL, render=False)
    return np.asarray(demo.joints)[stored_ticks(50)]


def test_nothing_before_execution_reads_the_true_poses(expert_joints, guarded, one_torch_thread):
    scene, guard, seen = guarded
    env, model = Env(), P.load_model()
    truth = Scene(cells=CELLS, split="test")

    def run(ground, **kw):
        guard.executing = False  # a new episode: nothing executed yet
        options = P.ExecuteOptions(ground=ground, execute_infeasible=True, render_every=0)
        return P.plan_then_execute(scene, goal=GOAL, model=model, env=env, options=options, **kw)

    # a VPC plan (shipped model, small protocol), grounded
    planned = run(protocol=FAST, ground=True)
    assert planned.executed and guard.violations == [], guard.violations
    # the expert's plan, which grounding applies to: grounded (grasp exemptions, closed loop)
    # and raw, each through the kinematics and the simulation
    expert = replace(planned.plan, joints=expert_joints)
    results = {g: run(plan=expert, ground=g) for g in (True, False)}
    assert guard.violations == [], guard.violations
    assert results[True].grounding.applied, results[True].grounding.summary()
    for r in (planned, *results.values()):
        assert r.executed and r.rollout is not None
        assert np.linalg.norm(r.localised_blocks - truth.blocks, axis=1).max() < 0.02  # perceived, close
    assert results[True].outcome.success, results[True].outcome.reason
    # kinematics saw only perceived scenes (robots.scene.PerceivedScene), the estimate grounding used
    assert len(seen) == 3 and not any(isinstance(s, Scene) for s in seen), [type(s) for s in seen]
    assert np.array_equal(seen[1].blocks, results[True].localised_blocks)
    assert guard.simulated >= 6 and guard.verified == 3


def test_execute_planned_refuses_the_true_scene_as_perception():
    env = Env()
    scene = Scene(cells=CELLS, split="test")
    frames, joints = P.observe(env, scene, 50, 5)
    traj = P.stored_trajectory(np.repeat(joints[:1], 50, axis=0), observed=joints)
    with pytest.raises(P.PipelineError, match="perceived must be the robot's estimate"):
        P.execute_planned(traj, scene, GOAL, env, frames[0], perceived=scene)
