"""Does planning find the intention? (issue 4's measurement)

For each trained run (e.g. ``runs/prefix_on``, ``runs/prefix_off``, ``runs/amortised``) this
plans test episodes and training episodes from their first Tg steps and last frame, and scores
the decoded joints against the demonstration (DTW and RMSE, :mod:`vpc.evaluation.metrics`):

- ``planned``: error regression (:func:`vpc.plan_batch`, protocol from the flags);
- ``random``: a random prior sample rolled out after the same prefix (lower bound; the mean
  over ``--random-samples`` draws);
- ``own`` (train episodes): the sequence's own intention rolled out after its prefix (upper
  bound): the free posterior's mean, or for an amortised run the encoder's output for the true
  prefix and last frame;
- ``encoder`` (amortised runs): the encoder's output alone, without error regression;
- ``swap`` (train episodes): episode i's own intention rolled out after the prefix of another
  training episode j: ``closer_to_other`` says whether the joints are closer (DTW) to j's
  demonstration than to i's — yes means the image, not s0, carries the block layout;
- references: the mean training trajectory, and another demonstration of the same split.

With ``executor`` importable, the pick order of each plan is also read off its joints (the
executor's forward kinematics and gripper keyframes against the episode's initial blocks,
:func:`executor.execution.reading.goal_identification`); the demonstrations' own pick order is the check.

Work is split into (run, chunk of episodes) tasks over ``--jobs`` processes with one thread
each; the JSON is rewritten (atomically) after every task.

    .venv/bin/python bench/planning_quality.py --runs runs/prefix_on runs/prefix_off runs/amortised \\
        --test-episodes 45 --train-episodes 20 --epochs 20 --samples 8 --restarts 2 --jobs 1 \\
        --json runs/planning_quality_full.json      [--resume: keep finished tasks after a crash]

The measured tables (December 2026: three cpu-preset runs of 30 epochs, 45 test and 20
training episodes each), their commands and the reading are in docs/planning_quality.md.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

METHODS = ("planned", "random", "own", "encoder", "swap", "mean_trajectory", "other_demo", "demo")


# --------------------------------------------------------------------------- helpers
def _torch(threads: int):
    import torch

    torch.set_num_threads(threads)
    return torch


def _pick_order_fn():
    """``f(joints (T, 8), blocks0 (3, >=3), goal) -> bool`` or None when executor is unavailable."""
    try:
        os.environ.setdefault("MUJOCO_GL", "egl")
        from executor.execution.reading import goal_identification
        from executor.sim.expert import stored_trajectory
    except Exception as e:  # noqa: BLE001
        print(f"pick order: unavailable ({type(e).__name__}: {e})", file=sys.stderr)
        return None

    def f(joints: np.ndarray, blocks0: np.ndarray, goal: str) -> bool | None:
        # goal_identification's "places" compares xy only, so once a block sits on the base the
        # second release is as near to the base as to it and the tie goes to the lower index;
        # the second place therefore counts as right over either block of the stack.
        try:
            g = goal_identification(stored_trajectory(joints), blocks0, goal)
            places = g["places"]
            return bool(g["picks"] == [goal[1], goal[2]] and len(places) == 2 and places[0] == goal[0]
                        and places[1] in (goal[0], goal[1]))
        except Exception:  # noqa: BLE001
            return None

    return f


def _blocks0(path: str, names: list[str]) -> np.ndarray:
    import h5py

    with h5py.File(path, "r") as f:
        return np.stack([f["episodes"][n]["blocks"][0] for n in names])


def _select(goals: list[str], k: int) -> list[int]:
    from vpc.evaluation.evaluate import select_episodes

    return select_episodes(goals, min(k, len(goals)))


# --------------------------------------------------------------------------- tasks
def task_plan(spec: dict) -> list[dict]:
    """Plan a chunk of episodes of one split with one run; per-episode rows."""
    torch = _torch(spec["threads"])
    import vpc
    from vpc.evaluation.metrics import joint_dtw, joint_rmse

    ds = vpc.read_dataset(spec["data"])
    model = vpc.load(spec["run"], data=ds).model
    idx = spec["episodes"]
    t0 = time.perf_counter()
    plans = vpc.plan_batch(model, [ds.images[i] for i in idx], [ds.joints[i] for i in idx],
                           [ds.images[i, -1] for i in idx], **spec["protocol"])
    wall = time.perf_counter() - t0
    pick = _pick_order_fn() if spec["pick_order"] else None
    blocks = _blocks0(spec["data"], [ds.names[i] for i in idx]) if pick else None
    rows = []
    own = None
    if spec["split"] == "train" and not model.intention.amortised:
        own = model.intention.posterior_mu.detach()
    for k, (i, p) in enumerate(zip(idx, plans)):
        row = {"run": spec["name"], "split": spec["split"], "method": "planned", "episode": int(i),
               "goal": ds.goals[i], "dtw": joint_dtw(p.joints, ds.joints[i]), "rmse": joint_rmse(p.joints, ds.joints[i]),
               "loss": p.loss, "start_loss": p.start_loss, "loss_terms": p.loss_terms, "best_epoch": p.best_epoch,
               "seconds": wall / len(idx), "mu_norm": float(np.linalg.norm(p.mu))}
        if own is not None:  # is the truth's planning loss lower than what error regression found?
            sim = vpc.simulate(model, own[i].numpy(), ds.images[i], ds.joints[i], ds.images[i, -1])
            row["own_loss"] = sim.loss
            row["found_lower_than_own"] = bool(p.loss < sim.loss)
        if pick:
            row["order_right"] = pick(p.joints, blocks[k], ds.goals[i])
        rows.append(row)
    del torch
    return rows


def task_bounds(spec: dict) -> list[dict]:
    """Random prior samples, own intention, encoder, prefix swap and references for one run."""
    torch = _torch(spec["threads"])
    import vpc
    from vpc.evaluation.metrics import joint_dtw, joint_rmse

    model = vpc.load(spec["run"]).model
    intention = model.intention
    pick = _pick_order_fn() if spec["pick_order"] else None
    g = torch.Generator().manual_seed(spec["seed"])
    prior = intention.prior()
    Tg = model.config.prefix_len
    rows = []
    train = vpc.read_dataset(spec["train"])
    mean_traj = train.joints.mean(0)

    def encoder_mu(ds, i, goal_idx=None):
        with torch.no_grad():
            q = model.intention_start(
                vpc.frames_to_tensor(ds.images[i : i + 1, :Tg]),
                model.encode_joints(torch.from_numpy(ds.joints[i : i + 1, :Tg])),
                vpc.frames_to_tensor(ds.images[i : i + 1, -1]),
            )
        return q.mu[0].numpy()

    def score(ds, split, i, joints, method, extra=None, blocks0=None):
        row = {"run": spec["name"], "split": split, "method": method, "episode": int(i),
               "goal": ds.goals[i], "dtw": joint_dtw(joints, ds.joints[i]), "rmse": joint_rmse(joints, ds.joints[i])}
        if pick and blocks0 is not None:
            row["order_right"] = pick(joints, blocks0, ds.goals[i])
        row.update(extra or {})
        rows.append(row)
        return row

    for split, path, eps in (("test", spec["test"], spec["test_episodes"]), ("train", spec["train"], spec["train_episodes"])):
        ds = train if split == "train" else vpc.read_dataset(path)
        blocks = _blocks0(path, [ds.names[i] for i in eps]) if pick else [None] * len(eps)
        for k, i in enumerate(eps):
            goal = ds.images[i, -1]
            # lower bound: random prior samples after the same prefix
            d, r, o, losses = [], [], [], []
            for _ in range(spec["random_samples"]):
                s0 = (prior.mu + prior.sigma * torch.randn(prior.mu.shape, generator=g))[0].detach().numpy()
                sim = vpc.simulate(model, s0, ds.images[i], ds.joints[i], goal)
                d.append(joint_dtw(sim.joints, ds.joints[i]))
                r.append(joint_rmse(sim.joints, ds.joints[i]))
                losses.append(sim.loss)
                if pick:
                    o.append(pick(sim.joints, blocks[k], ds.goals[i]))
            row = {"run": spec["name"], "split": split, "method": "random", "episode": int(i), "goal": ds.goals[i],
                   "dtw": float(np.mean(d)), "rmse": float(np.mean(r)), "samples_dtw": d, "loss": float(np.mean(losses))}
            if pick:
                ok = [x for x in o if x is not None]
                row["order_right"] = float(np.mean(ok)) if ok else None
            rows.append(row)
            if pick:  # the pick-order reader on the demonstration itself (should be right)
                score(ds, split, i, ds.joints[i], "demo", blocks0=blocks[k])
            # reference: the mean training trajectory
            score(ds, split, i, mean_traj, "mean_trajectory", blocks0=blocks[k])
            # the amortised encoder alone
            if intention.amortised:
                mu = encoder_mu(ds, i)
                sim = vpc.simulate(model, mu, ds.images[i], ds.joints[i], goal)
                score(ds, split, i, sim.joints, "encoder", {"loss": sim.loss}, blocks[k])
        # reference: another demonstration of the split (the next selected episode)
        for k, i in enumerate(eps):
            j = eps[(k + 1) % len(eps)]
            score(ds, split, i, ds.joints[j], "other_demo", {"other": int(j)})
        if split != "train":
            continue
        # upper bound and prefix swap on training episodes
        for k, i in enumerate(eps):
            j = eps[(k + 1) % len(eps)]
            if intention.amortised:
                mu = encoder_mu(ds, i)
            else:
                mu = intention.posterior_mu[i].detach().numpy()
            sim = vpc.simulate(model, mu, ds.images[i], ds.joints[i], ds.images[i, -1])
            score(ds, split, i, sim.joints, "own", {"loss": sim.loss, "mu_norm": float(np.linalg.norm(mu))}, blocks[k])
            sw = vpc.simulate(model, mu, ds.images[j], ds.joints[j], ds.images[i, -1])
            d_own = joint_dtw(sw.joints, ds.joints[i])
            d_other = joint_dtw(sw.joints, ds.joints[j])
            rows.append({"run": spec["name"], "split": "train", "method": "swap", "episode": int(i), "other": int(j),
                         "goal": ds.goals[i], "dtw": d_own, "dtw_to_other": d_other,
                         "rmse": joint_rmse(sw.joints, ds.joints[i]),
                         "rmse_to_other": joint_rmse(sw.joints, ds.joints[j]),
                         "closer_to_other": bool(d_other < d_own),
                         "dtw_change_vs_own_prefix": joint_dtw(sw.joints, sim.joints)})
    return rows


def _task_key(t: dict) -> tuple:
    return (t.get("name", t.get("run")), t["kind"], t.get("split"), tuple(t.get("episodes", [])))


def _run_task(spec: dict) -> tuple[dict, list[dict], float]:
    t0 = time.perf_counter()
    rows = task_plan(spec) if spec["kind"] == "plan" else task_bounds(spec)
    return spec, rows, time.perf_counter() - t0


# --------------------------------------------------------------------------- report
def summarise(rows: list[dict]) -> list[dict]:
    out = []
    keys = sorted({(r["run"], r["split"], r["method"]) for r in rows},
                  key=lambda k: (k[0], k[1], METHODS.index(k[2]) if k[2] in METHODS else 99))
    for run, split, method in keys:
        rs = [r for r in rows if (r["run"], r["split"], r["method"]) == (run, split, method)]
        d = np.array([r["dtw"] for r in rs])
        e = np.array([r["rmse"] for r in rs])
        s = {"run": run, "split": split, "method": method, "n": len(rs),
             "dtw_mean": float(d.mean()), "dtw_std": float(d.std()), "dtw_median": float(np.median(d)),
             "rmse_mean": float(e.mean()), "rmse_std": float(e.std())}
        orders = [r["order_right"] for r in rs if r.get("order_right") is not None]
        if orders:
            s["order_right"] = float(np.mean(orders))
            s["order_n"] = len(orders)
        if method == "swap":
            s["closer_to_other"] = float(np.mean([r["closer_to_other"] for r in rs]))
            s["dtw_to_other_mean"] = float(np.mean([r["dtw_to_other"] for r in rs]))
            s["dtw_change_vs_own_prefix_mean"] = float(np.mean([r["dtw_change_vs_own_prefix"] for r in rs]))
        if method == "planned":
            s["seconds_mean"] = float(np.mean([r["seconds"] for r in rs]))
            lower = [r["found_lower_than_own"] for r in rs if "found_lower_than_own" in r]
            if lower:
                s["found_lower_loss_than_own"] = float(np.mean(lower))
        for split_name, combos in (("seen", ("RGB", "RBG", "GRB", "GBR")), ("unseen", ("BRG", "BGR"))):
            sub = [r["dtw"] for r in rs if r["goal"] in combos]
            if sub and split == "test":
                s[f"dtw_{split_name}_mean"] = float(np.mean(sub))
        out.append(s)
    return out


def _paired(a: dict[int, float], b: dict[int, float], seed: int = 0) -> dict | None:
    """Mean of a - b over the episodes both have, with a bootstrap 95 % interval."""
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        return None
    d = np.array([a[i] - b[i] for i in common])
    rng = np.random.default_rng(seed)
    boots = d[rng.integers(0, len(d), (4000, len(d)))].mean(1)
    lo, hi = np.percentile(boots, [2.5, 97.5])
    return {"n": len(d), "mean_diff": float(d.mean()), "ci95": [float(lo), float(hi)],
            "a_better_fraction": float(np.mean(d < 0))}


def comparisons(rows: list[dict], metric: str = "dtw") -> list[dict]:
    """Paired differences (per episode) of the planned sequences: each run against the others,
    and planned against the random prior sample and the mean trajectory within each run."""
    out = []
    by: dict[tuple, dict[int, float]] = {}
    for r in rows:
        by.setdefault((r["run"], r["split"], r["method"]), {})[r["episode"]] = r[metric]
    runs = sorted({r["run"] for r in rows})
    for split in ("test", "train"):
        for i, a in enumerate(runs):
            for b in runs[i + 1 :]:
                c = _paired(by.get((a, split, "planned"), {}), by.get((b, split, "planned"), {}))
                if c:
                    out.append({"split": split, "a": f"{a}/planned", "b": f"{b}/planned", "metric": metric, **c})
            for ref in ("random", "mean_trajectory", "own"):
                c = _paired(by.get((a, split, "planned"), {}), by.get((a, split, ref), {}))
                if c:
                    out.append({"split": split, "a": f"{a}/planned", "b": f"{a}/{ref}", "metric": metric, **c})
    return out


def table(summary: list[dict]) -> str:
    head = ["run", "split", "method", "n", "DTW mean +- std", "DTW seen/unseen", "RMSE", "order right", "notes"]
    lines = []
    for s in summary:
        notes = []
        if s["method"] == "swap":
            notes.append(f"closer to other {100 * s['closer_to_other']:.0f}%, DTW to other {s['dtw_to_other_mean']:.2f}, "
                         f"change vs own prefix {s['dtw_change_vs_own_prefix_mean']:.2f}")
        if s["method"] == "planned":
            notes.append(f"{s['seconds_mean']:.1f} s/episode")
            if "found_lower_loss_than_own" in s:
                notes.append(f"loss below own posterior's {100 * s['found_lower_loss_than_own']:.0f}%")
        su = (f"{s['dtw_seen_mean']:.2f} / {s['dtw_unseen_mean']:.2f}"
              if "dtw_seen_mean" in s and "dtw_unseen_mean" in s else "")
        lines.append([s["run"], s["split"], s["method"], str(s["n"]), f"{s['dtw_mean']:.3f} +- {s['dtw_std']:.3f}",
                      su, f"{s['rmse_mean']:.3f}",
                      f"{100 * s['order_right']:.0f}% ({s['order_n']})" if "order_right" in s else "",
                      "; ".join(notes)])
    widths = [max(len(h), *(len(x[i]) for x in lines)) for i, h in enumerate(head)]
    fmt = lambda c: "| " + " | ".join(a.ljust(w) for a, w in zip(c, widths)) + " |"  # noqa: E731
    return "\n".join([fmt(head), "|" + "|".join("-" * (w + 2) for w in widths) + "|", *(fmt(x) for x in lines)])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", nargs="+", default=["runs/prefix_on", "runs/prefix_off", "runs/amortised"])
    ap.add_argument("--train", default="data/train.h5")
    ap.add_argument("--test", default="data/test.h5")
    ap.add_argument("--test-episodes", type=int, default=45)
    ap.add_argument("--train-episodes", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--restarts", type=int, default=6)
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch-episodes", type=int, default=8, help="episodes planned together in one batch")
    ap.add_argument("--random-samples", type=int, default=4)
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (one thread each)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    ap.add_argument("--no-pick-order", action="store_true")
    ap.add_argument("--json", default="runs/planning_quality.json")
    ap.add_argument("--resume", action="store_true", help="keep the finished tasks of --json, run the others")
    args = ap.parse_args()

    import vpc
    from vpc.files import atomic_write_json

    test = vpc.read_dataset(args.test, images=False)
    train = vpc.read_dataset(args.train, images=False)
    test_eps = _select(test.goals, args.test_episodes)
    # training episodes spread over the file (their posteriors are indexed by file order)
    train_eps = sorted({int(x) for x in np.linspace(0, len(train) - 1, args.train_episodes).round()})
    protocol = {"epochs": args.epochs, "samples": args.samples, "restarts": args.restarts, "lr": args.lr,
                "seed": args.seed}
    pick = not args.no_pick_order
    specs = []
    for run in args.runs:
        name = Path(run).name
        ck = vpc.load(run)
        common = {"run": run, "name": name, "threads": args.threads, "pick_order": pick}
        specs.append({**common, "kind": "bounds", "train": args.train, "test": args.test, "test_episodes": test_eps,
                      "train_episodes": train_eps, "random_samples": args.random_samples, "seed": args.seed})
        for split, path, eps in (("test", args.test, test_eps), ("train", args.train, train_eps)):
            for c in range(0, len(eps), args.batch_episodes):
                specs.append({**common, "kind": "plan", "split": split, "data": path,
                              "episodes": eps[c : c + args.batch_episodes], "protocol": protocol})
        del ck
    # longest first (plan tasks), bounds last
    specs.sort(key=lambda s: s["kind"] != "plan")
    runs_info = {}
    for run in args.runs:
        lr = vpc.load(run)
        runs_info[Path(run).name] = {"run": run, "checkpoint_epoch": lr.epoch,
                                     "config": {k: lr.config.to_dict()[k] for k in
                                                ("preset", "intention", "observe_prefix", "background_memory",
                                                 "stochastic", "s0_dim", "beta", "sigma_floor")}}
    rows: list[dict] = []
    task_seconds: list[dict] = []
    if args.resume and Path(args.json).is_file():
        prev = json.loads(Path(args.json).read_text())
        if prev.get("protocol") != protocol or prev.get("test_episodes") != test_eps \
                or prev.get("train_episodes") != train_eps:
            raise SystemExit(f"--resume: {args.json} was written with another protocol or episode selection")
        rows = prev["rows"]
        task_seconds = prev["tasks"]
        done = {_task_key(t) for t in task_seconds}
        specs = [sp for sp in specs if _task_key(sp) not in done]
        print(f"resuming: {len(task_seconds)} tasks done, {len(specs)} to go", file=sys.stderr, flush=True)
    t_start = time.perf_counter()
    t_before = sum(t["seconds"] for t in task_seconds) / max(args.jobs, 1) if args.resume else 0.0

    def write(done: bool) -> None:
        summary = summarise(rows) if rows else []
        atomic_write_json(args.json, {
            "complete": done, "protocol": protocol, "test_episodes": test_eps, "train_episodes": train_eps,
            "runs": runs_info, "jobs": args.jobs, "threads_per_job": args.threads,
            "batch_episodes": args.batch_episodes, "wall_seconds": time.perf_counter() - t_start + t_before,
            "tasks": task_seconds, "summary": summary, "table": table(summary) if summary else "",
            "comparisons": {m: comparisons(rows, m) for m in ("dtw", "rmse")} if rows else {}, "rows": rows,
        })

    def record(spec: dict, rs: list[dict], sec: float) -> None:
        rows.extend(rs)
        task_seconds.append({"run": spec["name"], "kind": spec["kind"], "split": spec.get("split"),
                             "episodes": spec.get("episodes", []), "seconds": sec})
        print(f"[{time.perf_counter() - t_start:6.0f} s] {spec['name']} {spec['kind']} "
              f"{spec.get('split', '')} {len(spec.get('episodes', []))} done in {sec:.0f} s",
              file=sys.stderr, flush=True)
        write(False)

    print(f"{len(specs)} tasks over {args.jobs} process(es); protocol {protocol}; "
          f"{len(test_eps)} test + {len(train_eps)} train episodes per run", file=sys.stderr, flush=True)
    if args.jobs > 1:
        # a worker that dies makes the pool raise (BrokenProcessPool) instead of waiting forever;
        # rerun with --resume to do only the missing tasks
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(_run_task, sp) for sp in specs]
            for fut in as_completed(futures):
                record(*fut.result())
    else:
        for spec in specs:
            record(*_run_task(spec))
    write(True)
    print(table(summarise(rows)))
    print("\npaired differences of DTW (a - b; negative = a closer to the demonstration), bootstrap 95 % CI:")
    for c in comparisons(rows, "dtw"):
        print(f"  {c['split']:5s} {c['a']:>28s} - {c['b']:<28s} {c['mean_diff']:+.3f} "
              f"[{c['ci95'][0]:+.3f}, {c['ci95'][1]:+.3f}]  a better on {100 * c['a_better_fraction']:.0f}% (n={c['n']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
