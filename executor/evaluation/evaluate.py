"""Executed evaluation: plan_then_execute on every selected test episode's scene.

For each run and episode: the scene (cells, split) and goal come from the dataset; the goal
image is rendered from the goal order (:mod:`executor.sim.goal`); the plan is grounded and made
feasible in the scene perceived in the first camera frame (as a real robot would: the
dataset's cells only set up the simulation and the verification,
:func:`executor.execution.pipeline.plan_then_execute`), executed and verified. Rows hold executed
success, the reason, goal identification (which blocks the decoded plan grasps and where it
places them, :func:`executor.execution.reading.goal_identification`) and the attention-vs-TCP
distances; aggregates are split by seen (training) and unseen goal combos.
"""

from __future__ import annotations

import math
import time

import h5py
import numpy as np

from executor.execution.pipeline import ExecuteOptions, load_model, plan_then_execute
from executor.sim.env import Env
from robots.scene import COMBOS, Scene
from vpc import Protocol, episode_seeds

SEEN = set(COMBOS["train"])


def _aggregate(rows: list[dict]) -> dict:
    if not rows:
        return {"n": 0}
    mean = lambda k: float(np.mean([r[k] for r in rows if r.get(k) is not None]))  # noqa: E731
    return {"n": len(rows), "success": mean("success"), "picks_right": mean("picks_right"),
            "order_right": mean("order_right"), "executed": mean("executed"),
            "attention_mean_px": mean("attention_mean_px"),
            "centre_baseline_mean_px": mean("centre_baseline_mean_px")}


def execute_episodes(run, data: str, episodes: list[int], *, grounds: tuple[bool, ...] = (False, True),
                     protocol: Protocol | None = None, seed: int = 0, progress=None,
                     plans: dict | None = None) -> list[dict]:
    """Rows and aggregates (all / seen / unseen) of executed plans for one run: one result per
    grounding setting in ``grounds`` (default both: the raw plan and the grounded one). Each
    episode is planned once and that plan is executed under every setting, so the grounding
    ablation is paired. The kinematics stage runs all its smoothing rounds (no wall-time
    budget): a verdict must not depend on how loaded the machine was; no frames are kept for
    figures (``render_every=0``: the verdict does not read them). ``plans`` ({episode:
    :class:`vpc.Plan`} made by this run for these episodes) are executed as they are, without
    planning again. Episode i is planned with ``seed + i`` (:func:`vpc.episode_seeds`), as in
    ``vpc-stack eval``'s batched planning, so both plan each episode alike.

    Every stage before execution (planning, grounding, kinematics and its verdict) sees only
    the camera, the joints and the blocks perceived in the first frame; the dataset's cells
    set up the simulation and the verification. ``localisation_error_cm`` (the largest
    distance between a perceived and a true block centre) is computed afterwards, to verify."""
    model = load_model(run)
    env = Env()
    rows: dict[bool, list[dict]] = {g: [] for g in grounds}
    with h5py.File(data, "r") as f:
        split = str(f.attrs["split"])
        meta = [(i, str(f["episodes"][str(i)].attrs["goal"]), f["episodes"][str(i)].attrs["cells"][()])
                for i in episodes]
    for n, (i, goal, cells) in enumerate(meta):
        plan = (plans or {}).get(i)
        for g in grounds:
            t = time.perf_counter()
            options = ExecuteOptions(ground=g, seed=episode_seeds(seed, [i])[0], kinematics_budget=math.inf,
                                     render_every=0)
            res = plan_then_execute(Scene(cells=cells, split=split), goal=goal, model=model,
                                    options=options, protocol=protocol, env=env, plan=plan)
            plan = res.plan
            gi = res.goal_identification or {}
            rows[g].append({"episode": i, "goal": goal, "seen": goal in SEEN,
                            "success": bool(res.outcome.success), "reason": res.outcome.reason,
                            "executed": res.executed, "feasible": bool(res.report.ok),
                            "picks": gi.get("picks"), "places": gi.get("places"),
                            "picks_right": bool(gi.get("picks_right")),
                            "order_right": bool(gi.get("order_right")),
                            "attention_mean_px": res.attention["mean_px"],
                            "centre_baseline_mean_px": res.attention["centre_baseline_mean_px"],
                            "localisation_error_cm": round(100 * float(np.linalg.norm(
                                res.localised_blocks - res.scene.blocks, axis=1).max()), 2),
                            "grounding": None if res.grounding is None else res.grounding.summary(),
                            "wrong_plan": bool(res.grounding is not None and res.grounding.wrong_plan),
                            "plan_seconds": res.timings.get("plan", 0.0),
                            "seconds": time.perf_counter() - t})
            if progress:
                progress(f"{run} ground={g} episode {i} ({n + 1}/{len(meta)}) {goal}: "
                         f"{'success' if res.outcome.success else 'fail'} - {res.outcome.reason}")
    return [{"run": str(run), "ground": g, "rows": r, "all": _aggregate(r),
             "seen": _aggregate([x for x in r if x["seen"]]),
             "unseen": _aggregate([x for x in r if not x["seen"]])} for g, r in rows.items()]


def executed_table(results: list[dict]) -> str:
    head = f"{'run':<28} {'ground':<6} {'set':<7} {'n':>3} {'success':>8} {'picks':>6} {'order':>6} {'att px':>7} {'centre px':>9}"
    lines = [head, "-" * len(head)]
    for r in results:
        for s in ("all", "seen", "unseen"):
            a = r[s]
            if not a.get("n"):
                continue
            lines.append(f"{r['run'][-28:]:<28} {str(r['ground']):<6} {s:<7} {a['n']:>3} "
                         f"{a['success']:>8.2f} {a['picks_right']:>6.2f} {a['order_right']:>6.2f} "
                         f"{a['attention_mean_px']:>7.1f} {a['centre_baseline_mean_px']:>9.1f}")
    return "\n".join(lines)
