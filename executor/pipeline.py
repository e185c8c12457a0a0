"""Plan-then-execute: observe -> goal image -> VPC plan -> make feasible -> execute -> verify.

    from executor import Scene, plan_then_execute
    result = plan_then_execute(Scene.sample(split="test", seed=3), goal="BGR")
    result.outcome.success, result.plan, result.trajectory, result.report

Stages (each timed in ``Result.timings``):

1. **observe**: the robot holds its start posture (home) while the first Tg frames and joint
   readings are taken at the demonstrations' stored time steps.
2. **goal**: a goal order is rendered into a goal image (:mod:`executor.goal`), or the given
   ``goal_image`` is used.
3. **plan**: error regression of the VPC intention (:func:`vpc.plan`); its decoded joints are
   the plan, with the observed prefix as the first Tg waypoints (the robot is really there).
4. **ground** (default on): the plan's grasp and release keyframes get contact poses from the
   blocks localised in the first camera image (:mod:`executor.grounding`, never simulator
   state), and the motion around them is re-synthesised (:mod:`executor.contact`); the plan's
   picks, places and timing stand. A plan whose keyframe is > 5 cm from every block is wrong,
   not imprecise: it is left as it is and ``Result.grounding`` says so.
5. **feasible**: :func:`kinematics.make_feasible` (refine + smooth + check) or, with
   ``refine=smooth=False``, only upsampling and :func:`kinematics.check`.
6. **execute**: closed-loop tracking in MuJoCo (:func:`executor.track.track`) — refused for an
   infeasible plan unless ``execute_infeasible=True``, and the result says so.
7. **verify**: :func:`executor.verify.verify` on the final block poses.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from typing import NamedTuple
from pathlib import Path

import numpy as np

from executor.attention import attention_vs_tcp
from executor.env import CONTROL_DT, Env
from executor.expert import GRASP_BELOW_CENTRE, RELEASE_GAP, stored_ticks
from executor.goal import render_goal_image
from executor.closed_loop import LoopLog, correction_events
from executor.contact import Grounding, ground_contacts
from executor.grounding import localise_blocks
from executor.track import Rollout, track
from executor.verify import Outcome, verify
from kinematics import JointTrajectory, Report, check, make_feasible
from kinematics.ik import TcpIK, se3
from robots import panda
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, IMAGE_SIZE, Scene, check_combo

REPO = Path(__file__).resolve().parents[1]
SHIPPED_RUN = REPO / "runs" / "shipped"


RELEASE_SNAP_MIN = 0.03  # m


class PipelineError(ValueError):
    """Bad input to the pipeline (goal, goal image, checkpoint)."""


def shipped_run() -> Path:
    """The checkpoint committed with the repository (``$VPC_STACK_RUN`` overrides it)."""
    return Path(os.environ.get("VPC_STACK_RUN", SHIPPED_RUN))


def load_model(run: str | Path | None = None):
    """Load a trained VPC run (default: the shipped one) -> (model, config)."""
    import vpc

    path = Path(run) if run is not None else shipped_run()
    if not (path / "checkpoint.pt").exists() and not (path.is_file() and path.suffix == ".pt"):
        raise PipelineError(f"no checkpoint at {path}: train one with `vpc-stack train ... --out "
                            f"{path}` or pass --run RUN_DIR")
    model, config = vpc.load(path)
    model.eval()
    return model, config


def check_goal_image(img) -> np.ndarray:
    a = np.asarray(img)
    if a.shape != (IMAGE_SIZE, IMAGE_SIZE, 3) or a.dtype != np.uint8:
        raise PipelineError(f"goal image must be a ({IMAGE_SIZE}, {IMAGE_SIZE}, 3) uint8 RGB "
                            f"array, got {a.shape} {a.dtype}; render one with "
                            "executor.goal.render_goal_image(scene, 'GBR')")
    return a


# --------------------------------------------------------------------------- stages


def observe(env: Env, scene: Scene, T: int, Tg: int) -> tuple[np.ndarray, np.ndarray]:
    """Reset the scene, hold home, and record (Tg, 64, 64, 3) frames and (Tg, 8) joints at
    the demonstrations' stored ticks."""
    env.reset(scene)
    ticks = stored_ticks(T)[:Tg]
    frames, joints, tick = [], [], 0
    for t in ticks:
        env.step(panda.home(), n=int(t - tick))
        tick = int(t)
        frames.append(env.render())
        joints.append(env.joints())
    return np.stack(frames), np.stack(joints)


def _nearest_block(xy: np.ndarray, blocks: np.ndarray, exclude=()) -> int:
    """Index of the block nearest in xy; of a stack (same xy), the top one."""
    d = np.linalg.norm(blocks[:, :2] - xy, axis=1) - 1e-3 * blocks[:, 2]
    d[list(exclude)] = np.inf
    return int(np.argmin(d))


def tcp_positions(q: np.ndarray) -> np.ndarray:
    robot = panda.pinocchio_panda()
    return np.stack([robot.tcp_pose(x)[:3, 3] for x in np.asarray(q)])


def goal_identification(traj: JointTrajectory, blocks: np.ndarray, goal: str) -> dict:
    """Which blocks the plan grasps (first, second) and places them on, from its TCP at the
    gripper keyframes against the initial block positions (3, 3)."""
    kfs = traj.keyframes()
    grasps = [k for k in kfs if k.kind == "grasp"]
    releases = [k for k in kfs if k.kind == "release"]
    tcp = tcp_positions(traj.q)
    picks, places = [], []
    pos = np.asarray(blocks, float)[:, :3].copy()
    for g in grasps[:2]:
        i = _nearest_block(tcp[g.index, :2], pos)
        picks.append(BLOCK_NAMES[i])
        rel = [r for r in releases if r.index > g.index]
        if rel:
            j = _nearest_block(tcp[rel[0].index, :2], pos, exclude=[i])
            places.append(BLOCK_NAMES[j])
            pos[i] = pos[j] + [0, 0, BLOCK_SIZE]
    want_picks, want_places = [goal[1], goal[2]], [goal[0], goal[1]]
    return {"grasps": len(grasps), "releases": len(releases), "picks": picks, "places": places,
            "picks_right": picks == want_picks,
            "order_right": picks == want_picks and places == want_places}


def ground_plan(traj: JointTrajectory, blocks: np.ndarray, prefix: int = 5) -> JointTrajectory:
    """Snap the plan's grasps and places, in xy, to block positions (3, 3) localised in the image.

    The earlier, xy-only grounding (kept for comparison; the pipeline grounds with
    :func:`executor.contact.ground_contacts`, which also sets heights and re-synthesises the
    motion around the contacts).

    Anchors: at each grasp keyframe the TCP goes over the nearest localised block. At the last
    closed waypoint before each release the plan's own aim is kept, shifted by the mean grasp
    correction (a plan that is off as a whole stays consistent), unless it then still misses
    the block it is placed on (the nearest other block, which moves onto its support once
    placed) by more than ``RELEASE_SNAP_MIN``; then it snaps onto it. The aim is not snapped
    blindly: the cube in the hand sits up to ~2 cm off the TCP (it shifts in the grip) and the
    demonstrations, hence the plans, compensate for that. The xy offsets needed at the anchors are
    held over each anchor's gripper phase, interpolated linearly between anchors, and zero
    during the observed prefix and at the end (home). Each waypoint is then re-solved with
    mink IK for its planned TCP pose shifted by that offset (height and orientation kept).
    """
    robot = panda.pinocchio_panda()
    q = np.asarray(traj.q, float)
    n = len(q)
    tcp = np.stack([robot.tcp_pose(x) for x in q])
    pos = np.asarray(blocks, float)[:, :3].copy()
    closed = traj.gripper_closed()
    # pass 1: which block each grasp takes and where the plan places it
    events, carried = [], None
    for k in traj.keyframes():
        if k.kind == "grasp":
            carried = _nearest_block(tcp[k.index, :2, 3], pos)
            events.append((k.index, carried, pos[carried, :2] - tcp[k.index, :2, 3]))
        elif carried is not None:
            i = max(k.index - 1, 0)  # still closed, at the place height
            support = _nearest_block(tcp[i, :2, 3], pos, exclude=[carried])
            events.append((i, None, pos[support, :2] - tcp[i, :2, 3]))
            pos[carried] = pos[support] + [0, 0, BLOCK_SIZE]
            carried = None
    grasp_deltas = [d for _, b, d in events if b is not None]
    common = np.mean(grasp_deltas, axis=0) if grasp_deltas else np.zeros(2)
    # pass 2: grasps snap fully; a place keeps the plan's own aim (shifted by the plan's common
    # grasp error) unless it then still misses its support by more than RELEASE_SNAP_MIN
    anchors: list[tuple[int, np.ndarray]] = []  # (waypoint, xy offset)
    for i, b, d in events:
        if b is None and np.linalg.norm(d - common) <= RELEASE_SNAP_MIN:
            d = common
        anchors.append((i, d))
    if not anchors:
        return traj
    # offset field: zero before the first motion and at the end; hold each anchor's offset over
    # the waypoints of its gripper phase next to it
    ts = [min(prefix, anchors[0][0]) - 1, *[a for a, _ in anchors], n - 2]
    ds = [np.zeros(2), *[d for _, d in anchors], np.zeros(2)]
    offset = np.stack([np.interp(np.arange(n), ts, [d[j] for d in ds]) for j in range(2)], 1)
    for a, d in anchors:
        lo, hi = a, a
        while lo - 1 >= 0 and closed[lo - 1] == closed[a] and a - lo < 2:
            lo -= 1
        while hi + 1 < n and closed[hi + 1] == closed[a] and hi - a < 1:
            hi += 1
        offset[lo:hi + 1] = d
    ik = TcpIK()
    out = q.copy()
    ik.reset(q[0])
    for i in range(n):
        if np.linalg.norm(offset[i]) < 1e-4:
            continue
        target = tcp[i, :3, 3] + [offset[i, 0], offset[i, 1], 0.0]
        qi, _ = ik.solve(se3(target, tcp[i, :3, :3]), q0=q[i], max_iters=100, posture=q[i])
        out[i, :7] = qi[:7]
    return traj.with_q(out)


class Execution(NamedTuple):
    """The back half of the pipeline: a decoded plan grounded, made feasible, executed."""

    planned: JointTrajectory  # after grounding (if on)
    localised: np.ndarray | None
    grounding: Grounding | None
    trajectory: JointTrajectory
    report: Report
    rollout: Rollout | None
    executed: bool
    outcome: Outcome
    closed_loop: LoopLog | None = None


def execute_planned(planned: JointTrajectory, scene: Scene, goal: str | None, env: Env,
                    first_frame: np.ndarray, *, ground: bool = True, refine: bool = True,
                    smooth: bool = True, execute_infeasible: bool = False, render_every: int = 0,
                    prefix: int = 5, closed_loop: bool = True, lap=None) -> Execution:
    """Ground ``planned`` on the blocks localised in ``first_frame`` (when ``ground``), make it
    feasible, execute it in ``env`` (reset to ``scene``) and verify against ``goal``.
    ``closed_loop`` (with grounding): re-localise before each descent and check each partial
    stack (:mod:`executor.closed_loop`)."""
    lap = lap or (lambda name: None)
    localised = grounding = None
    if ground:
        localised = localise_blocks(first_frame)
        planned, grounding = ground_contacts(planned, localised, prefix=prefix)
    lap("ground")
    applied = grounding is not None and grounding.applied
    traj, report = make_trajectory(planned, scene, refine=refine, smooth=smooth, grounded=applied,
                                   grounding=grounding if applied else None)
    lap("feasible")
    rollout, executed, log = None, False, None
    if report.ok or execute_infeasible:
        env.reset(scene, q=traj.q[0])
        events = None
        if closed_loop and grounding is not None and grounding.applied:
            log = LoopLog()
            events = correction_events(grounding, traj, first_frame, log)
        rollout = track(env, traj, render_every=render_every, events=events)
        executed = True
        lap("execute")
        outcome = verify(env.blocks(), goal, env.block_velocities()) if goal else Outcome(
            False, "executed; no goal order given to verify against")
        if report.ok is False:
            outcome = Outcome(outcome.success, outcome.reason + " (executed although the "
                              "kinematics report is NOT FEASIBLE: execute_infeasible=True)")
        if rollout.stopped_early:
            outcome = Outcome(False, f"stopped early: {rollout.stop_reason}; {outcome.reason}")
        failed = log.failed_step if log is not None else None
        if failed and not outcome.success:
            outcome = Outcome(False, f"{outcome.reason}; step {failed['step']} failed: "
                                     f"{failed['placed']} placed {failed['xy_off_cm']} cm off "
                                     f"{failed['on']} (height {failed['height_cm']} cm, tilt "
                                     f"{failed['tilt_deg']} deg)")
    else:
        outcome = Outcome(False, "not executed: the plan is infeasible after refinement "
                                 f"({report.summary(max_items=1).splitlines()[0]}); pass "
                                 "execute_infeasible=True to run it anyway")
    if grounding is not None and grounding.wrong_plan:
        outcome = Outcome(outcome.success, f"{outcome.reason} ({grounding.summary()})")
    return Execution(planned, localised, grounding, traj, report, rollout, executed, outcome, log)


def make_trajectory(planned: JointTrajectory, scene: Scene, refine: bool = True,
                    smooth: bool = True, grounded: bool = False,
                    grounding: Grounding | None = None) -> tuple[JointTrajectory, Report]:
    """The kinematics stage with its two switches: both on = :func:`kinematics.make_feasible`;
    otherwise upsample to the control rate, apply the enabled stage, and check.

    ``grounded``: the plan's grasps are at localised block centres, so its closing fingers pass
    within millimetres of the block they take; such near misses are the grasp itself, not
    something to smooth around (``repair_margin=0``: only real contacts are repaired), and
    with ``grounding`` the finger contacts of its grasps in progress are exempt."""
    import kinematics

    if refine and smooth:
        if grounded:
            windows = None if grounding is None else grounding.grasp_windows()
            return make_feasible(planned, scene, dt=CONTROL_DT, repair_margin=0.0,
                                 grasp_windows=windows)
        return make_feasible(planned, scene, dt=CONTROL_DT)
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
    """Everything one plan-then-execute run produced."""

    scene: Scene
    goal: str | None
    outcome: Outcome
    plan: object  # vpc Plan
    trajectory: JointTrajectory | None  # what was (or would have been) executed, control rate
    report: Report | None  # kinematics report of ``trajectory``
    rollout: Rollout | None
    executed: bool
    observed_frames: np.ndarray
    goal_image: np.ndarray
    planned: JointTrajectory  # the decoded plan at the stored steps (after grounding if on)
    goal_identification: dict | None = None
    attention: dict | None = None
    localised_blocks: np.ndarray | None = None
    grounding: Grounding | None = None
    timings: dict = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    def to_json(self) -> dict:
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
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=2))
        os.replace(tmp, path)
        return path

    def save_html(self, path: str | Path) -> Path:
        """meshcat replay: the executed rollout, and the plan as a translucent ghost."""
        from executor.viewer import Viewer

        v = Viewer(ghost=True)
        try:
            if self.rollout is not None:
                times, joints, blocks = self.rollout.times, self.rollout.joints, self.rollout.blocks
            else:  # not executed: show the plan only, blocks where they are
                times = np.arange(len(self.trajectory)) * CONTROL_DT if self.trajectory is not None \
                    else self.planned.times
                src = self.trajectory if self.trajectory is not None else self.planned
                joints = src.at(np.asarray(times) + src.times[0])
                b = np.zeros((3, 7))
                b[:, :3], b[:, 3] = self.scene.blocks, 1.0
                blocks = np.repeat(b[None], len(times), axis=0)
            ghost = self.planned.at(np.clip(times, 0, self.planned.times[-1]))
            v.animate(times, joints, blocks, ghost_joints=ghost, fps=10)
            return v.save_html(path)
        finally:
            v.close()

    def save_figures(self, directory: str | Path) -> list[Path]:
        """The mental simulation strip, attention, motor plots (vpc.figures) and an executed
        rollout strip; returns the written paths."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        paths = []
        try:
            from vpc import figures as vfig

            paths += list(vfig.save_plan_figures(self.plan, d, goal_image=self.goal_image))
        except (ImportError, AttributeError):
            pass
        if self.rollout is not None and self.rollout.frames:
            k = np.linspace(0, len(self.rollout.frames) - 1, 8).round().astype(int)
            fig, axes = plt.subplots(1, len(k) + 1, figsize=(2 * (len(k) + 1), 2.3))
            for ax, i in zip(axes, k):
                ax.imshow(self.rollout.frames[i])
                ax.set_title(f"t={self.rollout.frame_ticks[i] * CONTROL_DT:.1f}s", fontsize=8)
            axes[-1].imshow(self.goal_image)
            axes[-1].set_title("goal", fontsize=8)
            for ax in axes:
                ax.axis("off")
            fig.suptitle(f"executed: {self.outcome.reason}", fontsize=9)
            p = d / "executed.png"
            fig.savefig(p, dpi=100, bbox_inches="tight")
            plt.close(fig)
            paths.append(p)
        return paths


# --------------------------------------------------------------------------- pipeline


def plan_then_execute(scene: Scene, goal: str | None = None, goal_image: np.ndarray | None = None,
                      model=None, *, refine: bool = True, smooth: bool = True,
                      ground: bool = True, seed: int = 0, execute_infeasible: bool = False,
                      render_every: int = 10, plan_kwargs: dict | None = None,
                      progress: bool = False, env: Env | None = None, plan=None) -> Result:
    """Plan a stack with VPC and execute it in MuJoCo. See the module docstring.

    Args:
        scene: where the blocks start.
        goal: a goal order ("GBR": base G, then B, then R) — rendered into a goal image —
            or ``goal_image``: a (64, 64, 3) uint8 image of the goal tower.
        model: ``(model, config)`` / a :class:`vpc.LoadedRun` / a run directory; ``None``
            loads the checkpoint shipped in the repository.
        refine, smooth: the kinematics stages (False, False: check only).
        ground: contact-pose grounding on blocks localised in the camera image (the default;
            ``False`` executes the raw plan).
        execute_infeasible: execute even when the kinematics report is not ok.
        plan_kwargs: protocol overrides for :func:`vpc.plan` (epochs, samples, restarts...).
        plan: a :class:`vpc.Plan` already made by this model for this scene and goal (e.g. by
            an earlier call's ``result.plan``): it is executed as is, without planning again.
            The grounding ablation uses it to execute one plan with and without grounding.
    """
    import torch
    import vpc
    from vpc.stn import window_pixels

    if goal is None and goal_image is None:
        raise PipelineError("give a goal order (e.g. goal='GBR') or a goal_image")
    goal = check_combo(goal) if goal is not None else None
    if goal_image is not None:
        goal_image = check_goal_image(goal_image)
    timings: dict[str, float] = {}
    tick = time.perf_counter()

    def lap(name):
        nonlocal tick
        now = time.perf_counter()
        timings[name] = now - tick
        tick = now

    if model is None or isinstance(model, (str, Path)):
        net, cfg = load_model(model)
    else:
        net, cfg = model
    lap("load")
    T, Tg = int(cfg.seq_len), int(cfg.prefix_len)
    if plan is not None and np.shape(plan.joints) != (T, cfg.n_joints):
        raise PipelineError(f"the given plan has joints of shape {np.shape(plan.joints)}, but this "
                            f"model plans ({T}, {cfg.n_joints}); pass a plan made by the same model")
    env = env or Env()
    frames, joints = observe(env, scene, T, Tg)
    lap("observe")
    if goal_image is None:
        goal_image = render_goal_image(scene, goal, env)
    lap("goal")
    if plan is None:
        torch.manual_seed(seed)
        p = vpc.plan(net, frames, joints, goal_image, seed=seed, progress=progress,
                     **(plan_kwargs or {}))
    else:
        p = plan
    lap("plan")
    times = stored_ticks(T) * CONTROL_DT
    q_plan = np.array(p.joints, dtype=float, copy=True)
    q_plan[:Tg] = joints  # the robot really is where it was observed
    planned = JointTrajectory(times, q_plan)
    ident = goal_identification(planned, scene.blocks, goal) if goal else None
    att_px = window_pixels(torch.as_tensor(np.asarray(p.attention)), IMAGE_SIZE).numpy()[:, :2] + 0.5
    attention = attention_vs_tcp(att_px, q_plan)
    ex = execute_planned(planned, scene, goal, env, frames[0], ground=ground, refine=refine,
                         smooth=smooth, execute_infeasible=execute_infeasible,
                         render_every=render_every, prefix=Tg, lap=lap)
    planned, localised, grounding = ex.planned, ex.localised, ex.grounding
    traj, report, rollout, executed, outcome = ex.trajectory, ex.report, ex.rollout, ex.executed, ex.outcome
    lap("verify")
    settings = {"refine": refine, "smooth": smooth, "ground": ground, "seed": seed,
                "execute_infeasible": execute_infeasible, "plan_kwargs": plan_kwargs or {},
                "model": {"preset": cfg.preset, "intention": cfg.intention,
                          "observe_prefix": cfg.observe_prefix}}
    return Result(scene, goal, outcome, p, traj, report, rollout, executed, frames, goal_image,
                  planned, ident, attention, localised, grounding, timings, settings)
