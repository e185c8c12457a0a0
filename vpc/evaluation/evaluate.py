"""The paper's evaluation: plan every test episode from its first Tg steps and its last frame.

Per episode: DTW and RMSE between the decoded and the demonstrated joint sequences
(:mod:`vpc.evaluation.metrics`), SSIM and PSNR of the predicted vs. the demonstrated frames (the
whole sequence and the final frame), the planning loss and the planning time. Aggregates over all
episodes and split into the goal combos seen in training (RGB, RBG, GRB, GBR) and the unseen
ones (BRG, BGR). Several runs give one comparison table (e.g. proposed / no background memory /
deterministic).

The task's own scores (is the pick-and-place order right, how far the grasp is from the block)
need the forward kinematics, which this layer does not know: a caller that has it passes
``task_metrics`` (the ``vpc-stack`` command line passes the executor's, so ``vpc-stack eval``
reports ``order`` and ``grasp_xy_cm`` beside DTW), and their numbers join the rows, the
aggregates and the table.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..data import EpisodeSet
from ..errors import VPCError
from ..model.checkpoint import load
from ..planning import Plan, Protocol, episode_seeds, plan_batch
from .metrics import frame_scores, joint_dtw, joint_rmse

SEEN_COMBOS = ("RGB", "RBG", "GRB", "GBR")
UNSEEN_COMBOS = ("BRG", "BGR")
METRICS = ("dtw", "rmse", "ssim", "psnr", "ssim_final", "psnr_final", "seconds", "loss")

#: The task scores a ``task_metrics`` callable returns, in the order the table shows them.
TASK_METRICS = ("order", "grasp_xy_cm", "release_xy_cm")

#: ``task_metrics(episode, plan) -> {name: value}``: a plan's task scores (:data:`TASK_METRICS`,
#: aggregated; other keys, such as which blocks it picks, are kept in the row only).
TaskMetrics = Callable[[int, Plan], dict[str, Any]]


def select_episodes(goals: Sequence[str], k: int | None) -> list[int]:
    """``k`` episode indices, taken round-robin over the goal combos (in file order within each),
    so that a small ``k`` still covers every combo; all episodes when ``k`` is None."""
    n = len(goals)
    if k is None:
        return list(range(n))
    if k < 1:
        raise VPCError(f"--episodes must be >= 1, not {k}")
    if k > n:
        raise VPCError(f"--episodes {k}: the dataset has only {n} episodes")
    by_goal: dict[str, list[int]] = {}
    for i, g in enumerate(goals):
        by_goal.setdefault(g, []).append(i)
    order = sorted(range(n), key=lambda i: (by_goal[goals[i]].index(i), i))
    return sorted(order[:k])


def plan_metrics(plan: Plan, frames: np.ndarray, joints: np.ndarray) -> dict[str, float]:
    """DTW, RMSE (joints) and SSIM/PSNR (frames) of a plan against a demonstration."""
    T = plan.T
    if frames.shape[0] < T or joints.shape[0] < T:
        raise VPCError(f"the demonstration has {frames.shape[0]} steps, the plan {T}")
    out = {"dtw": joint_dtw(plan.joints, joints[:T]), "rmse": joint_rmse(plan.joints, joints[:T])}
    out.update(frame_scores(plan.frames, frames[:T]))
    return out


def _stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "median": float("nan")}
    return {"mean": float(a.mean()), "std": float(a.std()), "median": float(np.median(a))}


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean / std / median of every metric (and of every task metric the rows have) over all,
    seen and unseen episodes."""
    groups = {
        "all": rows,
        "seen": [r for r in rows if r["goal"] in SEEN_COMBOS],
        "unseen": [r for r in rows if r["goal"] in UNSEEN_COMBOS],
    }
    out: dict[str, Any] = {}
    for name, rs in groups.items():
        g: dict[str, Any] = {"n": len(rs)}
        for m in METRICS + tuple(m for m in TASK_METRICS if any(m in r for r in rows)):
            g[m] = _stats([r[m] for r in rs if m in r and r[m] is not None])
        out[name] = g
    return out


def evaluate_run(
    run: str | Path,
    data: EpisodeSet,
    episodes: Sequence[int],
    protocol: Protocol | None = None,
    *,
    seed: int = 0,
    batch_episodes: int = 1,
    progress: Callable[[str], None] | None = None,
    device: str = "cpu",
    task_metrics: TaskMetrics | None = None,
) -> dict[str, Any]:
    """Plan ``episodes`` of ``data`` with the model of ``run``; per-episode rows and aggregates.

    ``protocol`` (default: the model's, :class:`~vpc.planning.Protocol`) goes to
    :func:`vpc.plan_batch`, and episode i is seeded with ``seed + i`` (:func:`vpc.episode_seeds`),
    so its plan does not depend on ``batch_episodes``. ``task_metrics(episode, plan)`` adds the
    task's scores to each row (:data:`TASK_METRICS`; ``None``: the paper's scores only).
    With ``batch_episodes > 1`` episodes are planned together; each row's ``seconds`` is then
    the batch's time divided by its size.
    """
    loaded = load(run, data=data, device=device)
    model, cfg = loaded.model, loaded.config
    if batch_episodes < 1:
        raise VPCError(f"--batch-episodes must be >= 1, not {batch_episodes}")
    rows: list[dict[str, Any]] = []
    eps = list(episodes)
    t_run = time.perf_counter()
    for start in range(0, len(eps), batch_episodes):
        chunk = eps[start : start + batch_episodes]
        plans = plan_batch(
            model,
            [data.images[i] for i in chunk],
            [data.joints[i] for i in chunk],
            [data.images[i, -1] for i in chunk],
            protocol,
            seed=episode_seeds(seed, chunk),
        )
        for i, p in zip(chunk, plans):
            row = {
                "episode": int(i),
                "name": data.names[i],
                "goal": data.goals[i],
                "seen": data.goals[i] in SEEN_COMBOS,
                **plan_metrics(p, data.images[i], data.joints[i]),
                "seconds": p.seconds,
                "loss": p.loss,
                "start_loss": p.start_loss,
                "best_epoch": p.best_epoch,
                "loss_terms": p.loss_terms,
                **(task_metrics(int(i), p) if task_metrics is not None else {}),
            }
            rows.append(row)
            if progress is not None:
                progress(
                    f"{Path(run).name}: episode {i} ({row['goal']}) dtw {row['dtw']:.3f} rmse {row['rmse']:.3f} "
                    f"ssim {row['ssim']:.3f} loss {row['loss']:.5g} ({p.seconds:.1f} s) "
                    f"[{len(rows)}/{len(eps)}]"
                )
    return {
        "run": str(run),
        "name": Path(run).name or str(run),
        "checkpoint_epoch": loaded.epoch,
        "config": {k: cfg.to_dict()[k] for k in ("preset", "intention", "observe_prefix", "background_memory",
                                                  "stochastic", "s0_dim", "beta", "sigma_floor")},
        "protocol": plans[0].protocol if eps else {},
        "seconds_total": time.perf_counter() - t_run,
        "aggregate": aggregate(rows),
        "episodes": rows,
    }


def _seconds(aggregate: dict[str, Any]) -> str:
    """Planning seconds per episode with 3 significant digits: a plan from the encoder's
    intention takes hundredths of a second, the paper's search minutes."""
    if aggregate["all"]["n"] == 0:
        return "-"
    s = aggregate["all"]["seconds"]["mean"]
    return f"{s:.0f}" if s >= 100 else f"{s:.3g}"


def comparison_table(results: list[dict[str, Any]]) -> str:
    """One row per run: DTW (all / seen / unseen), RMSE, SSIM, PSNR (sequence and final frame),
    planning seconds per episode (means; +- the standard deviation for DTW over all); where the
    rows have task metrics, also the order right (seen / unseen) and the grasp error."""
    task = any("order" in r["aggregate"]["all"] for r in results)
    head = ["run", "epoch", "n", "DTW all", "DTW seen", "DTW unseen", "RMSE", "SSIM", "PSNR",
            "SSIM@Te", "PSNR@Te", *(["order seen", "order unseen", "grasp xy cm"] if task else []), "s/episode"]
    lines = []
    for r in results:
        a = r["aggregate"]
        f = lambda g, m, d=3: "-" if a[g]["n"] == 0 or m not in a[g] else f"{a[g][m]['mean']:.{d}f}"  # noqa: E731
        lines.append([
            r["name"], str(r["checkpoint_epoch"]), str(a["all"]["n"]),
            f"{f('all', 'dtw')} +- {a['all']['dtw']['std']:.3f}" if a["all"]["n"] else "-",
            f("seen", "dtw"), f("unseen", "dtw"), f("all", "rmse"), f("all", "ssim"), f("all", "psnr", 2),
            f("all", "ssim_final"), f("all", "psnr_final", 2),
            *([f("seen", "order", 2), f("unseen", "order", 2), f("all", "grasp_xy_cm", 2)] if task else []),
            _seconds(a),
        ])
    widths = [max(len(h), *(len(x[i]) for x in lines)) if lines else len(h) for i, h in enumerate(head)]
    fmt = lambda cells: "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([fmt(head), sep, *(fmt(x) for x in lines)])
