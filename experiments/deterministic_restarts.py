"""Is it the deterministic search's noisy restarts, or the 500-epoch descent itself, that makes its
plans worse? The paper's deterministic protocol (6 restarts x 1 sample x 500 epochs; restarts
1-5 start at mu + N(0, 1), restart 0 at the encoder's mu) cut to its restart 0 alone, on the
same test episodes as docs/ablations.md's paper-search table, against the simulator's initial
blocks (verification only).

    MUJOCO_GL=egl python experiments/deterministic_restarts.py --run runs/ablation_deterministic --data data/test.h5
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=15, help="the first K episodes")
    ap.add_argument("--restarts", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    import torch

    import vpc
    from executor.evaluation.probe import plan_metrics

    torch.set_num_threads(a.threads)
    ds = vpc.read_dataset(a.data)
    model = vpc.load(a.run, data=ds).model.eval()
    protocol = replace(vpc.paper_protocol(model), restarts=a.restarts)
    eps = list(range(a.episodes))
    t0 = time.perf_counter()
    plans = vpc.plan_batch(model, [ds.images[i] for i in eps], [ds.joints[i] for i in eps],
                           [ds.images[i, -1] for i in eps], protocol, seed=0)
    wall = time.perf_counter() - t0
    rows = []
    for i, p in zip(eps, plans):
        task = plan_metrics(p.joints, ds.blocks0[i], ds.goals[i])
        rows.append({"episode": i, "order": float(task["order"]), "grasp_xy_cm": float(np.nanmean(task["grasp_xy_cm"])),
                     "start_loss": p.start_loss, "loss": p.loss, "best_epoch": p.best_epoch})
    print(f"{protocol}\norder {np.mean([r['order'] for r in rows]):.3f}, grasp xy "
          f"{np.mean([r['grasp_xy_cm'] for r in rows]):.2f} cm, L_p start {np.mean([r['start_loss'] for r in rows]):.0f}"
          f" -> {np.mean([r['loss'] for r in rows]):.0f}, best epoch median {np.median([r['best_epoch'] for r in rows]):.0f};"
          f" {wall:.0f} s")
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, {"run": a.run, "data": a.data, "protocol": str(protocol), "wall_s": wall,
                                   "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
