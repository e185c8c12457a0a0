"""What early stopping (``Protocol.patience``) saves and costs, and the paper protocol's quality
next to the default one's, on validation episodes (issue 12, items 3 and "must show" 2).

One search with the given protocol (default the paper's 6 restarts x 16 samples x 50 epochs,
no early stopping) over K episodes of ``--data`` in one batch, and the default protocol (an
amortised model: its encoder's intention, 0 epochs). For each patience E two stopping rules
are applied to the full search's loss histories: the planner's, per restart
(:func:`vpc.planning.search.stalled_restarts`: each restart stopped on its own stall), and, for
comparison, per episode (all its restarts stopped when the episode's best over them stalls). A
restart runs the same epochs as in the full search up to its stop (same seed, same draws; the
planner drops stopped restarts from the batch, tested), so the early-stopped plan is the best
over what ran. It is the *same plan* when the full search's best was found before its stop. Printed per
rule and patience: the epochs until the last stop (mean over episodes), the rollouts saved,
plans identical, and the mean ratio of the stopped best loss to the full search's.
The pick order and grasp error of the full search's plans and of the default protocol's come
from :func:`executor.evaluation.probe.plan_metrics`.

    MUJOCO_GL=egl .venv/bin/python bench/early_stopping.py runs/shipped --data data/val.h5 \\
        --episodes 4 --threads 2 [--patience 5 10 15] [--json runs/early_stopping.json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")


def stop_epochs(history: np.ndarray, patience: int, min_improvement: float, rule: str) -> np.ndarray:
    """Epochs each restart of an early-stopped search runs, ``(R,)``, from its ``(E, R)``
    history: ``rule`` "restart" (the planner's: each restart on its own stall) or "episode"
    (every restart when the best over them stalls)."""
    from vpc.planning.search import stalled_restarts

    E, R = history.shape
    stop = np.full(R, E)
    for e in range(1, E + 1):
        h = history[:e, None]  # (e, 1, R): one episode
        if rule == "restart":
            stalled = stalled_restarts(h, patience, min_improvement)[0]
        else:
            stalled = np.repeat(stalled_restarts(h.min(-1, keepdims=True), patience, min_improvement)[0], R)
        stop = np.where((stop == E) & stalled, e, stop)
    return stop


def main(argv: list[str] | None = None) -> int:
    import torch

    import vpc
    from executor.evaluation.probe import ProbeSet, plan_metrics
    from vpc.planning import Protocol

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--restarts", type=int, default=6)
    ap.add_argument("--patience", type=int, nargs="+", default=[5, 10, 15])
    ap.add_argument("--min-improvement", type=float, default=Protocol.min_improvement)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    model = vpc.load(a.run).model.eval()
    ps = ProbeSet.from_dataset(vpc.read_dataset(a.data), a.episodes)
    goals = [im[-1] for im in ps.images]

    def score(plans) -> dict[str, float]:
        rows = [plan_metrics(p.joints, b, g) for p, b, g in zip(plans, ps.blocks0, ps.goals)]
        return {"order": float(np.mean([r["order"] for r in rows])),
                "grasp_xy_cm": float(np.nanmean([np.nanmean(r["grasp_xy_cm"]) for r in rows]))}

    t0 = time.perf_counter()
    default = vpc.plan_batch(model, list(ps.images), list(ps.joints), goals, seed=0)
    t_default = (time.perf_counter() - t0) / len(goals)
    proto = Protocol(epochs=a.epochs, samples=a.samples, restarts=a.restarts)
    t0 = time.perf_counter()
    full = vpc.plan_batch(model, list(ps.images), list(ps.joints), goals, proto, seed=0, progress=True)
    t_full = (time.perf_counter() - t0) / len(goals)
    out = {"run": str(a.run), "data": a.data, "episodes": [int(i) for i in ps.index],
           "protocol": proto.to_dict(), "default_seconds_per_plan": t_default,
           "search_seconds_per_plan": t_full, "default": score(default), "search": score(full), "patience": {}}
    print(f"{a.run}, {len(goals)} episodes of {a.data}, {a.threads or torch.get_num_threads()} threads")
    print("protocol | s / plan | order | grasp xy cm")
    print("--- | --- | --- | ---")
    print(f"default (epochs {default[0].protocol['epochs']}) | {t_default:.2f} | {out['default']['order']:.2f} | "
          f"{out['default']['grasp_xy_cm']:.2f}")
    print(f"{a.restarts} x {a.samples} x {a.epochs} | {t_full:.1f} | {out['search']['order']:.2f} | "
          f"{out['search']['grasp_xy_cm']:.2f}")
    print("\nrule | patience | epochs until the last stop (mean) | rollouts saved | same plan | "
          "stopped / full best loss")
    print("--- | --- | --- | --- | --- | ---")
    for rule, E in [(rule, E) for rule in ("restart", "episode") for E in a.patience]:
        stops = [stop_epochs(p.restart_loss_history, E, a.min_improvement, rule) for p in full]
        same = [p.best_epoch < s[p.best_restart] for p, s in zip(full, stops)]
        ratio = [float(min(p.restart_loss_history[: s[r], r].min() for r in range(len(s))) / p.loss_history.min())
                 for p, s in zip(full, stops)]
        row = {"epochs_run": float(np.mean([s.max() for s in stops])),
               "saved": 1 - float(np.mean([s.mean() for s in stops])) / a.epochs,
               "same_plan": float(np.mean(same)), "loss_ratio": float(np.mean(ratio))}
        out["patience"][f"{rule} {E}"] = row
        print(f"{rule} | {E} | {row['epochs_run']:.1f} | {100 * row['saved']:.0f} % | {sum(same)}/{len(same)} | "
              f"{row['loss_ratio']:.4f}")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
