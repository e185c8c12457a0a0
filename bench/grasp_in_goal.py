"""Does the goal image show how precise the grasps were? The world's answer, without a model.

Issue 24 asks a planning loss on the observed prefix and the goal image to rank plans by their
grasp error. The prefix ends before the first grasp, so the goal image must carry it. This
bench asks the simulator, not a network, whether it does: the goal term a *perfect* mental
simulation would score.

For N test scenes (all six goal combos in turn, the scenes of ``bench/grounding_robustness.py``)
the scripted expert's run is downsampled to the model's 50-step joint plan (its first 5 steps
the observed ones) and its last recorded frame is the goal image. Then K + 1 plans per scene:
the expert's own and K with both grasps shifted in xy (length uniform in [0, ``--max-cm``], a
uniform direction; the releases not shifted: :func:`kinematics.perturb.shift_contacts`), the way
a learned plan that grasps off the centre is wrong. Each is executed raw (no grounding, as
``--ground off``), also where the kinematics check finds it infeasible: a finger that lands on
the cube is what such a plan does, and the world's answer includes it (``feasible`` in the
rows). The simulated final frame is scored against the goal image
by the planning loss's goal term (:mod:`vpc.planning.problem`: the squared error over the
pixels, plus ``colour_weight`` times the same over the goal's block pixels).

Reported: Spearman's rho pooled within scenes between the goal term and the grasp error (the
mean of the two grasps' xy errors), over the executed plans and over those that stacked (a
verified tower: where a plan's grasp error no longer shows as a fallen block). Beside the goal
term, the simulator's own answer: the mean xy distance of the three blocks' final positions from
the goal's (``final_pose_cm``, the most that any loss on an image of the final scene could read).
Also: how often the unshifted plan (the expert's) scores the lowest goal term of its scene, and the grasp error of
each scene's lowest. A rho far below 0.5 says that no planning loss on the goal image can rank
the grasps to the issue's threshold, for any model: the world does not show them.

    python bench/grasp_in_goal.py [--scenes 20] [--shifts 8] [--max-cm 3] [--json out.json]

**With a model** (``--run RUN --data VAL.h5``): the plans are the model's own instead, the
mental simulations of its encoder's intention and of ``--shifts`` samples of that intention's
sigma (the search's first candidates, the planning-loss bench's ``near``) for ``--scenes``
episodes of the dataset (round-robin over the goal orders); each is executed raw in the
episode's scene and scored against the episode's goal image. The simulator plays a perfect
mental simulation of the same plans, beside the model's own L_p of them: how the world's goal
term ranks the plans near the encoder, and which grasp its lowest one has against the encoder's.
That is the best a planning loss on the goal image could do for this model's search.

The measured numbers and their reading are in docs/planning_quality.md ("Does the goal image
show the grasp? The world's answer").
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

T, TG = 50, 5


def goal_terms(frame: np.ndarray, goal: np.ndarray, colour_weight: float) -> float:
    """The planning loss's goal term (:func:`vpc.planning.problem.loss_terms`, ``goal_vision`` +
    ``colour_weight`` x ``goal_colour``) of the uint8 ``frame`` against the uint8 ``goal``."""
    import vpc
    from vpc.model.pixel_weight import colour_weights

    x, g = vpc.frames_to_tensor(frame[None]), vpc.frames_to_tensor(goal[None])
    err = (x - g) ** 2
    ramp = colour_weights(g, 1.0) - 1
    return float(err.sum() + colour_weight * (ramp * err).sum())


def lowest_per_scene(rows: list[dict], key: str) -> list[dict]:
    """Each scene's row of the lowest ``key``, in scene order."""
    return [min((r for r in rows if r["scene"] == i), key=lambda r: r[key]) for i in sorted({r["scene"] for r in rows})]


def grasp_shifts(rng: np.random.Generator, n_keyframes: int, kinds: list[str], max_m: float) -> np.ndarray:
    """``(n_keyframes, 3)`` m: each grasp keyframe shifted in xy by a length uniform in
    [0, ``max_m``] in a uniform direction, the releases by zero."""
    out = np.zeros((n_keyframes, 3))
    for k, kind in enumerate(kinds):
        if kind == "grasp":
            r, a = rng.uniform(0, max_m), rng.uniform(0, 2 * np.pi)
            out[k, :2] = r * np.cos(a), r * np.sin(a)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--shifts", type=int, default=8, help="shifted plans per scene, besides the expert's")
    ap.add_argument("--max-cm", type=float, default=3.0, help="largest grasp shift (cm)")
    ap.add_argument("--seed", type=int, default=7, help="scene seed (test split)")
    ap.add_argument("--shift-seed", type=int, default=0)
    ap.add_argument("--colour-weight", type=float, default=20.0,
                    help="the goal term's colour weight (default 20, the planning loss's for the shipped model)")
    ap.add_argument("--run", default=None, help="plan with this model instead of shifting the expert's plans")
    ap.add_argument("--data", default=None, help="with --run: the episodes (a validation split)")
    ap.add_argument("--threads", type=int, default=2, help="with --run: torch threads")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if a.scenes < 1 or a.shifts < 2 or a.max_cm <= 0:
        ap.error("need --scenes >= 1, --shifts >= 2 and --max-cm > 0")
    if (a.run is None) != (a.data is None):
        ap.error("--run and --data go together: the model's plans for that split's episodes")

    from tqdm import tqdm

    from executor.execution.pipeline import ExecuteOptions, execute_planned
    from executor.sim.env import Env
    from planning_loss import pooled_spearman

    env = Env()
    t0 = time.perf_counter()
    bar = tqdm(total=a.scenes * (a.shifts + 1), desc="executions", unit="plan")

    def execute(p, scene, goal, first_frame, goal_image, goal_blocks) -> dict:
        ex = execute_planned(p, scene, goal, env, first_frame, prefix=TG,
                             options=ExecuteOptions(ground=False, render_every=0, execute_infeasible=True))
        final = env.render() if ex.executed else None  # an infeasible plan leaves no frame of its own
        bar.update(1)
        pose = None if final is None else float(
            100 * np.linalg.norm(env.blocks()[:, :2] - np.asarray(goal_blocks)[:, :2], axis=1).mean())
        return {"stacked": bool(ex.outcome.success), "executed": bool(ex.executed), "feasible": bool(ex.report.ok),
                "reason": ex.outcome.reason, "final_pose_cm": pose,
                "goal_term": None if final is None else goal_terms(final, goal_image, a.colour_weight),
                "goal_term_unweighted": None if final is None else goal_terms(final, goal_image, 0.0)}

    rows = (model_rows if a.run is not None else expert_rows)(a, execute)
    bar.close()
    done = [r for r in rows if r["executed"]]  # the ranks are over the executed plans
    scene_of = np.array([r["scene"] for r in done])
    err = np.array([r["grasp_error_cm"] for r in done])
    stacked = np.array([r["stacked"] for r in done], dtype=bool)
    plan0_rows = [r for r in rows if r["plan"] == 0]
    out = {"run": a.run, "data": a.data, "scenes": a.scenes, "shifts": a.shifts, "max_cm": a.max_cm, "seed": a.seed,
           "shift_seed": a.shift_seed,
           "colour_weight": a.colour_weight, "seconds": round(time.perf_counter() - t0, 1),
           "executed": len(done) / len(rows), "feasible": float(np.mean([r["feasible"] for r in rows])),
           "stacked": float(np.mean([r["stacked"] for r in rows])),
           "stacked_plan0": float(np.mean([r["stacked"] for r in plan0_rows]))}
    for key in ("goal_term", "goal_term_unweighted", "final_pose_cm") + (("model_lp",) if a.run else ()):
        v = np.array([r[key] for r in done])  # model_lp: the model's own L_p of the same plans
        out[f"rho_{key}_all"] = pooled_spearman(v, err, scene_of)
        out[f"rho_{key}_stacked"] = pooled_spearman(v[stacked], err[stacked], scene_of[stacked])
        lowest = lowest_per_scene(done, key)
        if key != "model_lp":
            out[f"plan0_lowest_{key}"] = float(np.mean([r["plan"] == 0 for r in lowest]))
        out[f"argmin_grasp_cm_{key}"] = float(np.mean([r["grasp_error_cm"] for r in lowest]))
    out["plan0_grasp_cm"] = float(np.mean([r["grasp_error_cm"] for r in plan0_rows]))
    out["grasp_cm"] = float(np.mean([r["grasp_error_cm"] for r in rows]))
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, {**out, "rows": rows})
    what = (f"{a.run}'s encoder intention and {a.shifts} samples of its sigma" if a.run
            else f"the expert's plan and {a.shifts} with its grasps shifted up to {a.max_cm:g} cm")
    print(f"{a.scenes} scenes x {a.shifts + 1} plans ({what}), {out['seconds']} s")
    print(f"grasp xy error: {out['plan0_grasp_cm']:.2f} cm of the {'encoder' if a.run else 'expert'}'s plan, "
          f"{out['grasp_cm']:.2f} cm over all plans")
    print(f"executed: {100 * out['executed']:.0f} % (feasible {100 * out['feasible']:.0f} %); stacked: "
          f"{100 * out['stacked']:.0f} % of all plans, {100 * out['stacked_plan0']:.0f} % of the "
          f"{'encoder' if a.run else 'expert'}'s")
    for key, name in (("goal_term", f"goal term, colour weight {a.colour_weight:g}"),
                      ("goal_term_unweighted", "goal term, unweighted"),
                      ("final_pose_cm", "the blocks' final xy against the goal's (the truth, no image)")):
        print(f"{name}: rho with the grasp error {out[f'rho_{key}_all']:.2f} over all plans, "
              f"{out[f'rho_{key}_stacked']:.2f} over the stacked ones; the {'encoder' if a.run else 'expert'}'s "
              f"plan lowest in "
              f"{100 * out[f'plan0_lowest_{key}']:.0f} % of the scenes; the lowest one's grasp "
              f"{out[f'argmin_grasp_cm_{key}']:.2f} cm")
    if a.run is not None:
        print(f"the model's own L_p of the same plans: rho {out['rho_model_lp_all']:.2f} over all, "
              f"{out['rho_model_lp_stacked']:.2f} over the stacked ones; the lowest one's grasp "
              f"{out['argmin_grasp_cm_model_lp']:.2f} cm")
    return 0


def expert_rows(a: argparse.Namespace, execute) -> list[dict]:
    """The rows without ``--run``: per scene the expert's plan and ``a.shifts`` with both grasps
    shifted, each executed raw (``execute``) against the expert's own final frame."""
    from executor.execution.pipeline import observe
    from executor.sim.collect import episode_scene_goal
    from executor.sim.env import Env
    from executor.sim.expert import Expert, stored_ticks, stored_trajectory
    from kinematics.perturb import shift_contacts

    expert, rows = Expert(Env()), []
    for i in range(a.scenes):
        scene, goal = episode_scene_goal("test", a.seed, i, 0)
        demo = expert.run(scene, goal)
        stored = demo.downsample(T)
        goal_image, goal_blocks = stored["images"][-1], stored["blocks"][-1]
        frames, joints = observe(expert.env, scene, T, TG)
        plan = stored_trajectory(demo.joints[stored_ticks(T)], observed=joints)
        kinds = [k.kind for k in plan.keyframes()]
        rng = np.random.default_rng([a.shift_seed, i])
        for j in range(a.shifts + 1):
            shifts = np.zeros((len(kinds), 3)) if j == 0 else grasp_shifts(rng, len(kinds), kinds, a.max_cm / 100)
            p = plan if j == 0 else shift_contacts(plan, shifts, prefix=TG)
            grasp_cm = 100 * np.linalg.norm(shifts[[k == "grasp" for k in kinds], :2], axis=1)
            rows.append({"scene": i, "goal": goal, "plan": j, "grasp_shift_cm": grasp_cm.round(3).tolist(),
                         "grasp_error_cm": float(grasp_cm.mean()),
                         **execute(p, scene, goal, frames[0], goal_image, goal_blocks)})
    return rows


def model_rows(a: argparse.Namespace, execute) -> list[dict]:
    """The rows of ``--run``: per episode the encoder's intention and ``a.shifts`` samples of its
    sigma, each simulated by the model (its L_p) and executed raw (``execute``)."""
    import h5py
    import torch

    import vpc
    from executor.evaluation.probe import ProbeSet, plan_metrics
    from robots.scene import Scene

    torch.set_num_threads(a.threads)
    model = vpc.load(a.run).model.eval()
    Tg = model.config.prefix_len
    if Tg != TG:
        raise SystemExit(f"{a.run} observes {Tg} frames; this bench executes plans with a prefix of {TG}")
    ps = ProbeSet.from_dataset(vpc.read_dataset(a.data), a.scenes)
    with h5py.File(a.data, "r") as f:
        split = str(f.attrs["split"])
        cells = [f["episodes"][str(i)].attrs["cells"][()] for i in ps.index]
        final_blocks = [f["episodes"][str(i)]["blocks"][-1] for i in ps.index]
    from executor.sim.expert import stored_trajectory

    rows = []
    for n, i in enumerate(ps.index):
        frames, joints, goal, goal_image = ps.images[n, :Tg], ps.joints[n, :Tg], ps.goals[n], ps.images[n, -1]
        start = vpc.plan(model, frames, joints, goal_image, epochs=0)
        gen = torch.Generator().manual_seed(vpc.episode_seeds(a.shift_seed, [i])[0])
        eps = torch.randn((a.shifts, len(start.mu)), generator=gen).numpy()
        for j, s0 in enumerate([start.mu, *(start.mu + e * start.sigma for e in eps)]):
            pl = vpc.simulate(model, s0, frames, joints, goal_image, mu=start.mu, sigma=start.sigma)
            m = plan_metrics(pl.joints, ps.blocks0[n], goal)
            planned = stored_trajectory(pl.joints, observed=joints)
            rows.append({"scene": int(i), "goal": goal, "plan": j, "model_lp": float(pl.loss),
                         "order": bool(m["order"]), "grasp_error_cm": float(np.nanmean(m["grasp_xy_cm"])),
                         **execute(planned, Scene(cells=cells[n], split=split), goal, frames[0], goal_image,
                                   final_blocks[n])})
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
