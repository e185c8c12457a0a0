"""Does error regression improve the encoder's plan? (issue 24, steps 2 and 4)

Plans the same episodes with the amortised encoder's intention alone (0 epochs) and with error
regression from it, under each given planning-loss colour weight, with the same checkpoint and
seed, in one run. Per protocol: the pick-and-place order (seen / unseen combos), the grasp and
release xy errors (:func:`executor.evaluation.probe.plan_metrics`; the JSON keeps them per episode
too, with L_p of the start and of the plan, so flips can be counted), the share of plans with
L_p(plan) <= L_p(start) (the sound search: always), the share where the best *sample* alone was
worse than the start (what a search that returned its best sample, as before, would have
returned), the share that kept the start, and the planning seconds per episode (in the batch,
and one episode alone).

``--role-orders`` adds the role orders (``Protocol.role_orders``: the start's places given to
the roles in every order, the lowest L_p kept) without a search and before every error
regression. A model that infers its roles (``role_inference``) always plans so; its
``encoder`` row is then the role orders without a search.

    MUJOCO_GL=egl python bench/inference_gain.py runs/shipped --data data/val.h5 --episodes 45 \\
        [--protocol 1x8x10] [--colour-weights 0 20] [--lr 0.1 0.03] [--anchor 0 100] [--role-orders] [--threads 2] [--json FILE]
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import _episodes  # noqa: E402  (bench/_episodes.py, beside this script)


def main() -> int:
    ap = _episodes.parser(__doc__, episodes=45)
    ap.add_argument("--protocol", default="1x8x10", help="RESTARTSxSAMPLESxEPOCHS of the error regression")
    ap.add_argument("--colour-weights", type=float, nargs="+", default=[0.0, 20.0])
    ap.add_argument("--lr", type=float, nargs="+", default=None,
                    help="Adam lr of the search, one row per value and colour weight (default: the protocol's)")
    ap.add_argument("--anchor", type=float, nargs="+", default=[0.0],
                    help="weight of KL(q || start) in the search's objective, one row per value (default 0)")
    ap.add_argument("--role-orders", action="store_true",
                    help="add the role orders without a search, and start every error regression from them")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()

    import numpy as np

    import vpc
    from executor.evaluation.probe import plan_metrics, summarise
    from vpc.evaluation.evaluate import UNSEEN_COMBOS

    model, ps = _episodes.model_and_episodes(a)
    seen = [g not in UNSEEN_COMBOS for g in ps.goals]
    Tg = model.config.prefix_len
    args = (list(ps.images[:, :Tg]), list(ps.joints[:, :Tg]), list(ps.images[:, -1]))
    R, S, E = (int(x) for x in a.protocol.split("x"))
    runs = {"encoder": vpc.Protocol(epochs=0)}
    if a.role_orders:
        runs["role orders, no search"] = vpc.Protocol(epochs=0, role_orders=True)
    for w in a.colour_weights:
        for lr in a.lr or [None]:
            for anchor in a.anchor:
                name = (f"ER {a.protocol}, colour {w:g}" + ("" if a.lr is None or len(a.lr) == 1 else f", lr {lr:g}")
                        + (f", anchor {anchor:g}" if anchor else ""))
                runs[name] = vpc.Protocol(epochs=E, samples=S, restarts=R, colour_weight=w, role_orders=a.role_orders,
                                          anchor=anchor, **({} if lr is None else {"lr": lr}))
    out: dict = {"run": a.run, "data": a.data, "episodes": ps.index, "threads": a.threads, "rows": {}}
    print(f"{a.run} on {len(ps.index)} episodes of {a.data}, seed {a.seed}, {a.threads} threads")
    for name, protocol in runs.items():
        t0 = time.perf_counter()
        plans = vpc.plan_batch(model, *args, protocol, seed=vpc.episode_seeds(a.seed, ps.index), progress=True)
        wall = time.perf_counter() - t0
        t1 = time.perf_counter()
        vpc.plan(model, args[0][0], args[1][0], args[2][0], protocol, seed=vpc.episode_seeds(a.seed, ps.index[:1])[0])
        alone = time.perf_counter() - t1
        rows = [plan_metrics(p.joints, b, g) for p, b, g in zip(plans, ps.blocks0, ps.goals)]
        s = summarise(rows, seen=seen)
        lp = np.asarray([p.loss for p in plans])
        start = np.asarray([p.start_loss for p in plans])
        best_sample = np.asarray([p.loss_history.min() if p.protocol["epochs_run"] else p.start_loss
                                  for p in plans])
        r = out["rows"][name] = {
            **{k: s[k] for k in ("order", "order_seen", "order_unseen", "grasp_xy_cm", "grasp_z_cm",
                                 "release_xy_cm")},
            "lp_not_above_start": float(np.mean(lp <= start * (1 + 1e-6))),
            "best_sample_worse_than_start": float(np.mean(best_sample > start)),
            "kept_start": float(np.mean([p.best_epoch == -1 for p in plans])),
            "lp_start_mean": float(start.mean()), "lp_plan_mean": float(lp.mean()),
            "seconds_per_episode_in_batch": wall / len(plans), "seconds_one_episode_alone": alone,
            "protocol": plans[0].protocol,
            "per_episode": [{"order": m["order"], "grasp_xy_cm": float(np.nanmean(m["grasp_xy_cm"])),
                             "lp_start": float(p.start_loss), "lp_plan": float(p.loss),
                             "best_epoch": int(p.best_epoch), "role_order": p.protocol.get("role_order")}
                            for m, p in zip(rows, plans)],
        }
        pct = lambda x: "n/a" if x is None else f"{100 * x:.0f}"  # noqa: E731  (no episode of that kind)
        print(f"{name:26s} order {100 * r['order']:5.1f} % (seen {pct(r['order_seen'])}, unseen "
              f"{pct(r['order_unseen'])})  grasp xy {r['grasp_xy_cm']:.2f} cm  release xy "
              f"{r['release_xy_cm']:.2f} cm  L_p {r['lp_start_mean']:.1f} -> {r['lp_plan_mean']:.1f}  "
              f"L_p(plan) <= L_p(start) {100 * r['lp_not_above_start']:.0f} %  best sample worse "
              f"{100 * r['best_sample_worse_than_start']:.0f} %  kept start {100 * r['kept_start']:.0f} %  "
              f"{r['seconds_per_episode_in_batch']:.2f} s/ep batched, {alone:.2f} s alone", flush=True)
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
