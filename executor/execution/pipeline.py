"""Plan-then-execute: observe -> goal image -> VPC plan -> make feasible -> execute -> verify.

    from executor import Scene, plan_then_execute
    result = plan_then_execute(Scene.sample(split="test", seed=3), goal="BGR")
    result.outcome.success, result.plan, result.trajectory, result.report

What the robot may know: before execution, every stage sees only the camera images, the
joint readings, the workcell's fixed geometry (table, camera) and what perception estimated
from them: the scene model :class:`robots.scene.PerceivedScene`, the blocks localised in the
first camera frame (:func:`executor.perception.localise.perceive_scene`, one estimate for every
stage).
The simulator's truth, the :class:`robots.scene.Scene` given to :func:`plan_then_execute`, is
used only to simulate (``Env.reset``, stepping MuJoCo) and to verify the outcome; the goal
image rendered from a goal order is the task's specification
(:func:`executor.sim.goal.render_goal_image`).

Stages (each timed in ``Result.timings``):

1. **observe**: the robot holds its start posture (home) while the first Tg frames and joint
   readings are taken at the demonstrations' stored time steps; the blocks are localised in
   the first frame (the perceived scene).
2. **goal**: a goal order is rendered into a goal image (:mod:`executor.sim.goal`), or the given
   ``goal_image`` is used.
3. **plan**: error regression of the VPC intention (:func:`vpc.plan`); its decoded joints are
   the plan, on the stored time grid with the observed prefix as the first Tg waypoints (the
   robot is really there: :func:`executor.sim.expert.stored_trajectory`). Which blocks it picks
   and places (:func:`executor.execution.reading.goal_identification`, against the perceived
   blocks) and how well its attention follows its TCP (:mod:`executor.execution.reading`) are
   recorded.
4. **ground** (default on): the plan's grasp and release keyframes get contact poses from the
   perceived scene (:mod:`executor.perception.localise`, never simulator state), and the motion
   around them is re-synthesised (:func:`executor.execution.contact.ground_contacts`); the
   plan's picks, places and timing stand. A plan whose keyframe is > 5 cm from every block is
   wrong, not imprecise: it is left as it is and ``Result.grounding`` says so.
5. **feasible**: :func:`kinematics.make_feasible` (refine + smooth + check) or, with
   ``ExecuteOptions(refine=False, smooth=False)``, only upsampling and :func:`kinematics.check`,
   in the perceived scene (collision repair and the verdict that gates execution), grounded or
   not.
6. **execute**: closed-loop tracking in MuJoCo (:func:`executor.sim.track.track`), the
   simulation reset to the true scene — refused for an infeasible plan unless
   ``ExecuteOptions(execute_infeasible=True)``, and the result says so.
7. **verify**: :func:`executor.sim.verify.verify` on the final (simulated, true) block poses.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np
import torch

import kinematics
import vpc
from executor.errors import PipelineError
from executor.execution.closed_loop import LoopLog, correction_events
from executor.execution.contact import WRONG_PLAN_DISTANCE, Grounding, find_contacts, ground_contacts
from executor.execution.reading import attention_vs_tcp, goal_identification
from executor.perception.localise import perceive_scene, read_tower
from executor.sim.env import Env
from executor.sim.expert import stored_ticks, stored_trajectory
from executor.sim.goal import render_goal_image
from executor.sim.track import Rollout, track
from executor.sim.verify import Outcome, verify
from kinematics import JointTrajectory, Report, check, make_feasible
from robots import panda
from robots.scene import CONTROL_DT, IMAGE_SIZE, PerceivedScene, Scene, SceneModel, check_combo
from vpc import Plan, Protocol
from vpc.files import atomic_write_json

REPO = Path(__file__).resolve().parents[2]
SHIPPED_RUN = REPO / "runs" / "shipped"


def shipped_run() -> Path:
    """The checkpoint committed with the repository (``$VPC_STACK_RUN`` overrides it)."""
    return Path(os.environ.get("VPC_STACK_RUN", SHIPPED_RUN))


def load_model(run: str | Path | None = None) -> tuple[Any, Any]:
    """Load a trained VPC run (default: the shipped one) -> (model, config)."""
    path = Path(run) if run is not None else shipped_run()
    if not (path / "checkpoint.pt").exists() and not (path.is_file() and path.suffix == ".pt"):
        raise PipelineError(f"no checkpoint at {path}: train one with `vpc-stack train ... --out "
                            f"{path}` or pass --run RUN_DIR")
    model, config = vpc.load(path)
    model.eval()
    return model, config


def check_goal_image(img: Any) -> np.ndarray:
    """``img`` as the (64, 64, 3) uint8 RGB array a goal image must be."""
    a = np.asarray(img)
    if a.shape != (IMAGE_SIZE, IMAGE_SIZE, 3) or a.dtype != np.uint8:
        raise PipelineError(f"goal image must be a ({IMAGE_SIZE}, {IMAGE_SIZE}, 3) uint8 RGB "
                            f"array, got {a.shape} {a.dtype}; render one with "
                            "executor.sim.goal.render_goal_image(scene, 'GBR')")
    return a


class GoalImageWarning(UserWarning):
    """A goal image in which no tower of the three blocks is seen (:func:`check_goal_tower`)."""


def check_goal_tower(goal_image: np.ndarray, goal: str | None) -> str | None:
    """The tower ``goal_image`` shows (:func:`executor.perception.localise.read_tower`), checked
    against ``goal``.

    Warns (:class:`GoalImageWarning`) when the image shows no tower: the plan then follows an
    image of no goal (an all-black image, a scene before stacking...).

    Raises:
        PipelineError: ``goal`` names another tower than the image shows (the plan would follow
            the image, the verification the string).
    """
    shown = read_tower(goal_image)
    if shown is None:
        warnings.warn("the goal image shows no tower (the three blocks, found by colour, stacked); the plan "
                      "follows it all the same: pass goal='GBR' alone, or an image such as "
                      "executor.sim.goal.render_goal_image(scene, 'GBR')", GoalImageWarning, stacklevel=3)
    elif goal is not None and shown != goal:
        raise PipelineError(f"goal={goal!r} contradicts the goal image, which shows the tower {shown} (base "
                            "first): the plan would follow the image and the check the string; pass one of "
                            "them, or both for the same tower")
    return shown


# --------------------------------------------------------------------------- stages


def observe(env: Env, scene: Scene, T: int, Tg: int) -> tuple[np.ndarray, np.ndarray]:
    """Reset the simulation to ``scene`` (the truth, to simulate), hold home, and record what
    the robot senses: (Tg, 64, 64, 3) frames and (Tg, 8) joints at the demonstrations' stored
    ticks."""
    env.reset(scene)
    ticks = stored_ticks(T)[:Tg]
    frames, joints, tick = [], [], 0
    for t in ticks:
        env.step(panda.home(), n=int(t - tick))
        tick = int(t)
        frames.append(env.render())
        joints.append(env.joints())
    return np.stack(frames), np.stack(joints)


@dataclass(frozen=True)
class ExecuteOptions:
    """The switches of a plan-then-execute run (:func:`plan_then_execute`, :func:`execute_planned`).

    Attributes:
        ground: contact-pose grounding on the blocks localised in the camera image (``False``
            executes the raw plan, made feasible: it measures the plan itself).
        refine, smooth: the kinematics stages (both ``False``: upsample and check only).
        closed_loop: with grounding, re-localise before each descent and check each partial
            stack (:mod:`executor.execution.closed_loop`).
        execute_infeasible: execute even when the kinematics report is not ok (the outcome
            says so).
        render_every: record a camera frame every this many control ticks (0: none).
        kinematics_budget: wall time (s) that :func:`kinematics.make_feasible`'s smoothing
            rounds may take (bounded latency); ``math.inf`` runs all its rounds, so that the
            verdict does not depend on the machine's load (what evaluation does).
        seed: seeds the planning (torch and :func:`vpc.plan`'s samples).
        progress: show the planning's progress bar.
        wrong_plan_distance: m; a plan whose grasp or release is farther than this from every
            block is wrong and executed as planned (not grounded). The default is
            :data:`executor.execution.contact.WRONG_PLAN_DISTANCE`; ``bench/baselines.py`` sweeps it.
    """

    ground: bool = True
    refine: bool = True
    smooth: bool = True
    closed_loop: bool = True
    execute_infeasible: bool = False
    render_every: int = 10
    kinematics_budget: float = 1.0
    seed: int = 0
    progress: bool = False
    wrong_plan_distance: float = WRONG_PLAN_DISTANCE

    def to_dict(self) -> dict:
        """The switches as JSON-ready data (``Result.settings``)."""
        return {"refine": self.refine, "smooth": self.smooth, "ground": self.ground,
                "seed": self.seed, "execute_infeasible": self.execute_infeasible,
                "wrong_plan_distance": self.wrong_plan_distance}


class Execution(NamedTuple):
    """The back half of the pipeline: a decoded plan grounded, made feasible, executed."""

    planned: JointTrajectory  # after grounding (if on)
    localised: np.ndarray  # the perceived scene's blocks: what every stage before execution saw
    grounding: Grounding | None
    trajectory: JointTrajectory
    report: Report
    rollout: Rollout | None
    executed: bool
    outcome: Outcome
    closed_loop: LoopLog | None = None


def execute_planned(planned: JointTrajectory, scene: Scene, goal: str | None, env: Env,
                    first_frame: np.ndarray, *, perceived: PerceivedScene | None = None,
                    options: ExecuteOptions | None = None, prefix: int = 5,
                    lap: Callable[[str], None] | None = None) -> Execution:
    """Ground ``planned`` on the perceived scene (when ``options.ground``), make it feasible in
    the perceived scene, execute it in ``env`` (reset to ``scene``) and verify against ``goal``.

    What the robot may know: ``perceived``, the blocks localised in ``first_frame``
    (default :func:`executor.perception.localise.perceive_scene` of it; pass the estimate
    already made so that every stage uses one), is the only scene model grounding and
    kinematics see, with or without grounding. ``scene``, the simulator's truth, only resets
    the simulation for the execution; the outcome is verified on the simulated block poses.

    ``options``: the switches (:class:`ExecuteOptions`; ``None``: its defaults, recording no
    camera frames). ``prefix``: the observed waypoints, which grounding leaves as they are.
    ``lap(stage)``: called as each stage ends (the pipeline's timings).

    Raises:
        PipelineError: ``perceived`` is the simulator's :class:`Scene` (the true poses).
        LocalisationError: a block is not seen in ``first_frame``.
    """
    options = options if options is not None else ExecuteOptions(render_every=0)
    lap = lap or (lambda name: None)
    if isinstance(perceived, Scene):
        raise PipelineError("perceived must be the robot's estimate of the scene, not the simulator's Scene "
                            "(its true poses): pass executor.perception.localise.perceive_scene(first_frame) "
                            "or None")
    perceived = perceived if perceived is not None else perceive_scene(first_frame)
    grounding = None
    if options.ground:
        planned, grounding = ground_contacts(planned, perceived.blocks, prefix=prefix,
                                             wrong_distance=options.wrong_plan_distance)
    lap("ground")
    traj, report = make_trajectory(planned, perceived, refine=options.refine, smooth=options.smooth,
                                   grasp_windows=grasp_windows(planned, perceived, grounding),
                                   time_budget=options.kinematics_budget)
    lap("feasible")
    rollout, log = None, None
    if report.ok or options.execute_infeasible:
        rollout, log = _execute(traj, scene, env, first_frame, grounding, options)
        lap("execute")
        outcome = _executed_outcome(env, goal, report, rollout, log)
    else:
        outcome = Outcome(False, "not executed: the plan is infeasible after refinement "
                                 f"({report.summary(max_items=1).splitlines()[0]}); pass "
                                 "ExecuteOptions(execute_infeasible=True) (--execute-infeasible) "
                                 "to run it anyway")
    if grounding is not None and grounding.wrong_plan:
        outcome = Outcome(outcome.success, f"{outcome.reason} ({grounding.summary()})")
    return Execution(planned=planned, localised=perceived.blocks, grounding=grounding, trajectory=traj,
                     report=report, rollout=rollout, executed=rollout is not None, outcome=outcome,
                     closed_loop=log)


def _execute(traj: JointTrajectory, scene: Scene, env: Env, first_frame: np.ndarray,
             grounding: Grounding | None,
             options: ExecuteOptions) -> tuple[Rollout, LoopLog | None]:
    """Track ``traj`` in ``env`` reset to the true ``scene``, the loop closed on the camera when
    the plan was grounded (and ``options.closed_loop``)."""
    env.reset(scene, q=traj.q[0])
    events, log = None, None
    if options.closed_loop and grounding is not None and grounding.applied:
        log = LoopLog()
        events = correction_events(grounding, traj, first_frame, log)
    return track(env, traj, render_every=options.render_every, events=events), log


def _executed_outcome(env: Env, goal: str | None, report: Report, rollout: Rollout,
                      log: LoopLog | None) -> Outcome:
    """The verdict on the simulated block poses after execution, with why it failed: an
    infeasible plan run anyway, a stop before the end, the closed loop's failed step."""
    outcome = verify(env.blocks(), goal, env.block_velocities()) if goal else Outcome(
        False, "executed; no goal order given to verify against")
    if report.ok is False:
        outcome = Outcome(outcome.success, outcome.reason + " (executed although the "
                          "kinematics report is NOT FEASIBLE: execute_infeasible)")
    if rollout.stopped_early:
        outcome = Outcome(False, f"stopped early: {rollout.stop_reason}; {outcome.reason}")
    failed = log.failed_step if log is not None else None
    if failed and not outcome.success:
        outcome = Outcome(False, f"{outcome.reason}; step {failed['step']} failed: "
                                 f"{failed['placed']} placed {failed['xy_off_cm']} cm off "
                                 f"{failed['on']} (height {failed['height_cm']} cm, tilt "
                                 f"{failed['tilt_deg']} deg)")
    return outcome


def grasp_windows(planned: JointTrajectory, perceived: SceneModel,
                  grounding: Grounding | None) -> list[tuple[str, float, float]]:
    """The plan's grasps in progress, ``(obstacle, t0, t1)`` each, for :func:`make_trajectory`:
    those of the grounding where it was applied, else those of the plan's own grasp keyframes
    against the perceived blocks (:func:`executor.execution.contact.find_contacts`; the plan is not
    changed). So a raw plan is made feasible under the same rules as a grounded one, and the
    raw ablation differs from the grounded path by the grounding alone."""
    if grounding is not None and grounding.applied:
        return grounding.grasp_windows()
    return Grounding(contacts=find_contacts(planned, perceived.blocks)).grasp_windows()


def make_trajectory(planned: JointTrajectory, scene: SceneModel, refine: bool = True,
                    smooth: bool = True, grasp_windows: list[tuple[str, float, float]] | None = None,
                    time_budget: float = 1.0) -> tuple[JointTrajectory, Report]:
    """The kinematics stage with its two switches: both on = :func:`kinematics.make_feasible`;
    otherwise upsample to the control rate, apply the enabled stage, and check.

    ``scene``: the scene model the motion is repaired and checked in (:class:`SceneModel`);
    the pipeline passes the perceived one (:class:`PerceivedScene`), never the simulator's.

    ``grasp_windows`` (the pipeline's :func:`grasp_windows`, grounded or raw): the plan's grasps
    in progress. A grasp's closing fingers pass within millimetres of the block they take; such
    near misses are the grasp itself, not something to smooth around (``repair_margin=0``: only
    real contacts are repaired), and the fingers' contacts with that block in its window are
    exempt. None: :func:`kinematics.make_feasible`'s defaults (a plan without grasps)."""
    if refine and smooth:
        if grasp_windows is not None:
            return make_feasible(planned, scene, dt=CONTROL_DT, repair_margin=0.0,
                                 grasp_windows=grasp_windows, time_budget=time_budget)
        return make_feasible(planned, scene, dt=CONTROL_DT, time_budget=time_budget)
    traj = planned.resample(CONTROL_DT)
    if refine:
        traj = kinematics.refine(traj, scene)
    if smooth:
        traj, info = kinematics.smooth(traj, scene, CONTROL_DT)
        return traj, check(traj, scene).with_notes(f"smooth only: {info}")
    return traj, check(traj, scene).with_notes("refine" if refine else "check only")


# --------------------------------------------------------------------------- result


@dataclass
class Result:
    """Everything one plan-then-execute run produced: what the robot observed and planned, and
    the :class:`Execution` of that plan (its fields read through, e.g. ``result.outcome``)."""

    scene: Scene
    goal: str | None
    plan: Plan
    observed_frames: np.ndarray
    goal_image: np.ndarray
    execution: Execution
    goal_identification: dict | None = None
    attention: dict | None = None
    timings: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    @property
    def outcome(self) -> Outcome:
        return self.execution.outcome

    @property
    def planned(self) -> JointTrajectory:
        """The decoded plan at the stored steps (after grounding if on)."""
        return self.execution.planned

    @property
    def trajectory(self) -> JointTrajectory:
        """What was (or would have been) executed, at the control rate."""
        return self.execution.trajectory

    @property
    def report(self) -> Report:
        """The kinematics report of :attr:`trajectory`."""
        return self.execution.report

    @property
    def rollout(self) -> Rollout | None:
        return self.execution.rollout

    @property
    def executed(self) -> bool:
        return self.execution.executed

    @property
    def localised_blocks(self) -> np.ndarray:
        """The perceived scene's blocks (first frame), grounded or not."""
        return self.execution.localised

    @property
    def grounding(self) -> Grounding | None:
        return self.execution.grounding

    def to_json(self) -> dict:
        """The result as JSON-ready data (what ``result.json`` holds)."""
        return {
            "scene": self.scene.to_dict(), "goal": self.goal,
            "outcome": {"success": bool(self.outcome.success), "reason": self.outcome.reason},
            "executed": self.executed,
            "kinematics": None if self.report is None else {
                "ok": bool(self.report.ok), "summary": self.report.summary(),
                "violations": self.report.counts()},
            "rollout": None if self.rollout is None else self.rollout.to_dict(),
            "goal_identification": self.goal_identification,
            "attention_vs_tcp": None if self.attention is None else {
                k: v for k, v in self.attention.items() if not k.endswith("per_step_px")},
            "localised_blocks": None if self.localised_blocks is None else
            np.asarray(self.localised_blocks).round(4).tolist(),
            "grounding": None if self.grounding is None else self.grounding.to_dict(),
            "plan": {"loss_final": float(np.asarray(self.plan.loss_history)[-1]),
                     "epochs": int(len(self.plan.loss_history))},
            "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
            "settings": self.settings,
        }

    def save_json(self, path: str | Path) -> Path:
        """Write :meth:`to_json` atomically (:func:`vpc.files.atomic_write_json`)."""
        return atomic_write_json(path, self.to_json())


# --------------------------------------------------------------------------- pipeline


def _short(x: Any) -> str:
    text = repr(x)
    return f"{type(x).__name__} {text[:40]}{'...' if len(text) > 40 else ''}"


def check_arguments(scene: Any, model: Any, plan: Any, protocol: Any) -> None:
    """Refuse arguments of :func:`plan_then_execute` of the wrong kind with one
    :class:`PipelineError` naming the argument and what it takes (instead of a TypeError or
    an AttributeError deep inside)."""
    if not isinstance(scene, Scene):
        raise PipelineError(f"scene must be a robots.scene.Scene, e.g. Scene.sample('test', seed=3), not "
                            f"{_short(scene)} (the goal order is goal=...)")
    # a (network, config) pair; with a given plan the network may be None (no planning)
    pair = isinstance(model, (tuple, list)) and len(model) == 2 and hasattr(model[1], "seq_len") \
        and (isinstance(model[0], torch.nn.Module) or (model[0] is None and plan is not None))
    if not (model is None or isinstance(model, (str, os.PathLike, vpc.LoadedRun)) or pair):
        raise PipelineError(f"model must be None (the shipped checkpoint), a run directory, vpc.load(RUN) or "
                            f"a (network, config) pair, not {_short(model)}")
    if plan is not None and not (isinstance(plan, vpc.Plan) or hasattr(plan, "joints")):
        raise PipelineError(f"the given plan must be a vpc.Plan made by this model (e.g. an earlier result.plan) or "
                            f"None, not {_short(plan)}")
    if protocol is not None and not isinstance(protocol, vpc.Protocol):
        raise PipelineError(f"protocol must be a vpc.Protocol, e.g. vpc.Protocol(epochs=10), or None, not "
                            f"{_short(protocol)}")


def plan_then_execute(scene: Scene, goal: str | None = None, goal_image: np.ndarray | None = None,
                      model: Any = None, *, options: ExecuteOptions = ExecuteOptions(),
                      protocol: Protocol | None = None, plan: Plan | None = None,
                      env: Env | None = None, **switches: Any) -> Result:
    """Plan a stack with VPC and execute it in MuJoCo. See the module docstring.

    ``switches`` exist only to name the fix: a switch such as ``ground=False`` is a field of
    ``options`` (``options=ExecuteOptions(ground=False)``), and is refused with that message.

    Args:
        scene: where the blocks start: the simulator's truth, used only to simulate (observe,
            execute) and to verify; the robot's stages see the blocks localised in the first
            camera frame instead (``Result.localised_blocks``). A goal order is rendered into
            the goal image on it (the task's specification).
        goal: a goal order ("GBR": base G, then B, then R) — rendered into a goal image —
            or ``goal_image``: a (64, 64, 3) uint8 image of the goal tower.
        model: ``(model, config)`` / a :class:`vpc.LoadedRun` / a run directory; ``None``
            loads the checkpoint shipped in the repository.
        options: the run's switches (:class:`ExecuteOptions`: grounding, the kinematics stages,
            the closed loop, executing an infeasible plan, frames, the kinematics budget, the
            planning seed and progress).
        protocol: the planning protocol (default: the model's, :class:`vpc.Protocol`).
        plan: a :class:`vpc.Plan` already made by this model for this scene and goal (e.g. by
            an earlier call's ``result.plan``): it is executed as is, without planning again.
            The grounding ablation uses it to execute one plan with and without grounding.
        env: the simulation to run in (default: a new :class:`executor.sim.env.Env`).
    """
    if switches:
        known = sorted(set(switches) & {f.name for f in fields(ExecuteOptions)})
        if known:
            given = ", ".join(f"{k}={switches[k]!r}" for k in known)
            raise PipelineError(f"{', '.join(known)} {'is an' if len(known) == 1 else 'are'} ExecuteOptions "
                                f"field{'s' if len(known) > 1 else ''}: pass options=ExecuteOptions({given})")
        raise TypeError(f"plan_then_execute() got unexpected keyword argument(s): {', '.join(sorted(switches))}")
    check_arguments(scene, model, plan, protocol)
    goal, goal_image = _check_goal(goal, goal_image)
    timings: dict[str, float] = {}
    tick = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal tick
        now = time.perf_counter()
        timings[name] = now - tick
        tick = now

    net, cfg = _model(model, protocol, plan)
    lap("load")
    T, Tg = int(cfg.seq_len), int(cfg.prefix_len)
    env = env or Env()
    frames, joints = observe(env, scene, T, Tg)
    perceived = perceive_scene(frames[0])  # the one estimate every stage before execution uses
    lap("observe")
    if goal_image is None:
        goal_image = render_goal_image(scene, goal, env)
    lap("goal")
    if plan is None:
        torch.manual_seed(options.seed)
        plan = vpc.plan(net, frames, joints, goal_image, protocol, seed=options.seed,
                        progress=options.progress)
    lap("plan")
    planned = stored_trajectory(plan.joints, observed=joints)
    ident = goal_identification(planned, perceived.blocks, goal) if goal else None
    # Plan.attention_px counts from the top-left pixel's centre, the camera from its corner
    attention = attention_vs_tcp(np.asarray(plan.attention_px) + 0.5, planned.q)
    ex = execute_planned(planned, scene, goal, env, frames[0], perceived=perceived, options=options,
                         prefix=Tg, lap=lap)
    lap("verify")
    settings = {**options.to_dict(), "protocol": (protocol or vpc.Protocol()).to_dict(),
                "model": {"preset": cfg.preset, "intention": cfg.intention,
                          "observe_prefix": cfg.observe_prefix}}
    return Result(scene=scene, goal=goal, plan=plan, observed_frames=frames, goal_image=goal_image,
                  execution=ex, goal_identification=ident, attention=attention, timings=timings,
                  settings=settings)


def _check_goal(goal: str | None, goal_image: Any) -> tuple[str | None, np.ndarray | None]:
    """The goal order checked (:func:`robots.scene.check_combo`) and the goal image checked
    (:func:`check_goal_image`) and held against it (:func:`check_goal_tower`)."""
    if goal is None and goal_image is None:
        raise PipelineError("give a goal order (e.g. goal='GBR') or a goal_image")
    goal = check_combo(goal) if goal is not None else None
    if goal_image is not None:
        goal_image = check_goal_image(goal_image)
        check_goal_tower(goal_image, goal)
    return goal, goal_image


def _model(model: Any, protocol: Protocol | None, plan: Plan | None) -> tuple[Any, Any]:
    """The (network, config) pair that ``model`` names (loading a run directory or the shipped
    one), with ``protocol`` and a given ``plan`` checked against it before the observation."""
    if model is None or isinstance(model, (str, Path)):
        net, cfg = load_model(model)
    else:
        net, cfg = model
    if protocol is not None:
        protocol.resolved(net)  # a bad field fails now, not after the observation
    T = int(cfg.seq_len)
    if plan is not None and np.shape(plan.joints) != (T, cfg.n_joints):
        raise PipelineError(f"the given plan has joints of shape {np.shape(plan.joints)}, but this "
                            f"model plans ({T}, {cfg.n_joints}); pass a plan made by the same model")
    return net, cfg
