"""The paper's comparison, paired: the proposed model against its ablations on the same episodes.

Each run plans every selected episode with the protocol it is meant for: its own
:class:`vpc.Protocol` defaults (``NAME=RUN``; for an amortised model the encoder's intention), or
the paper's search (``NAME=RUN@paper``, :func:`vpc.paper_protocol`: 6 x 16 x 50, and 6 x 1 x 500
without sampling for a deterministic model). One run may appear twice under two names, once per
protocol. The episodes are planned ``--batch-episodes`` at a time (:func:`vpc.plan_batch`).
Per episode and run:

- ``dtw``: DTW of the planned joints to the demonstration (:func:`vpc.evaluation.plan_metrics`);
- ``ssim``, ``psnr``: of the mental simulation to the recorded frames;
- ``block_distance``: the perceptual distance, :func:`block_mask_distance` (LPIPS needs
  ImageNet weights that no package ships; the paper's point about the background memory is
  whether blocks stay in the mental simulation, which this measures directly);
- ``colours_kept``: :func:`executor.evaluation.probe.colour_kept` of the mental simulation;
- ``order``, ``grasp_xy_cm``: the plan's pick-and-place order and grasp error
  (:func:`executor.evaluation.probe.plan_metrics`, against the simulator's initial blocks: verification);
- ``attention_px`` and ``centre_px``: the attention centre's and the image centre's mean
  distance to the projected TCP (:func:`executor.execution.reading.attention_vs_tcp`);
- with ``--execute``: executed success, grounded and raw (the fair raw ablation), of the same plans.

The summary gives mean and standard deviation per run, and for every run after the first the
paired difference to the first with a bootstrap 95 % interval (episodes resampled with
replacement, the same resample for both runs). ``--figure`` draws the paper's qualitative
comparison: for a few episodes, the recorded frames and each run's mental simulation, row by row.
``--json`` is written after every batch; ``--reuse`` takes the rows it already holds (per run and
episode), so an interrupted report (the paper's search takes most of an hour) goes on where it
stopped, and a report can grow by runs or episodes. ``--rows-from`` unites the rows of reports run
as shards (``--episode-ids``, one process per core) and summarises them without planning.

    MUJOCO_GL=egl python bench/ablations.py proposed=runs/A no_memory=runs/B deterministic=runs/C \\
        deterministic_er=runs/C@paper --data data/test.h5 --episodes 45 --execute \\
        --json runs/ablations_test.json --figure docs/ablations.png
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

METRICS = ("dtw", "ssim", "psnr", "block_distance", "colours_kept", "order", "grasp_xy_cm",
           "attention_px", "centre_px", "success_grounded", "success_raw")


def block_mask_distance(pred: np.ndarray, true: np.ndarray) -> float:
    r"""1 - the mean intersection over union of the blocks' colour masks (R, G, B of
    :func:`executor.perception.localise.colour_masks`) between predicted and recorded frames, over the
    frames and colours visible in the recorded frame: 0 when every block is drawn where it is,
    1 when none is (a block left out, smeared or drawn at its old place). ``pred``, ``true``:
    uint8 ``(T, H, W, 3)``."""
    from executor.perception.localise import colour_masks

    ious = []
    for p, t in zip(np.asarray(pred), np.asarray(true)):
        for mp, mt in zip(colour_masks(p), colour_masks(t)):
            if mt.any():
                ious.append(np.count_nonzero(mp & mt) / np.count_nonzero(mp | mt))
    return 1.0 - float(np.mean(ious)) if ious else float("nan")


def paired_interval(a: np.ndarray, b: np.ndarray, resamples: int = 10_000, seed: int = 0) -> dict:
    """Mean of ``b - a`` over the episodes both have, with its bootstrap 95 % interval."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ok = np.isfinite(a) & np.isfinite(b)
    d = b[ok] - a[ok]
    if d.size == 0:
        return {"n": 0, "mean": math.nan, "lo": math.nan, "hi": math.nan}
    idx = np.random.default_rng(seed).integers(0, d.size, size=(resamples, d.size))
    means = d[idx].mean(axis=1)
    return {"n": int(d.size), "mean": float(d.mean()), "lo": float(np.percentile(means, 2.5)),
            "hi": float(np.percentile(means, 97.5))}


PROTOCOLS = ("default", "paper")


def parse_runs(specs: list[str]) -> list[tuple[str, str, str]]:
    """``NAME=RUN`` or ``NAME=RUN@paper`` -> (name, run directory, protocol); ValueError naming
    the spec and the fix."""
    out = []
    for spec in specs:
        name, eq, rest = spec.partition("=")
        run, at, protocol = rest.partition("@")
        protocol = protocol if at else "default"
        if not eq or not name or not run or protocol not in PROTOCOLS:
            raise ValueError(f"{spec!r}: each run is NAME=RUN or NAME=RUN@paper (the paper's search), "
                             "e.g. proposed=runs/recipe_late_colour")
        out.append((name, run, protocol))
    if len({n for n, _, _ in out}) != len(out):
        raise ValueError("run names must differ (a run planned two ways needs two names)")
    return out


def plan_rows(name: str, run: str, ds, episodes: list[int], paper: bool, seed: int,
              batch: int) -> tuple[list[dict], dict]:
    """Plan ``episodes`` with ``run``, ``batch`` at a time; per-episode rows and the plans (by episode)."""
    import vpc
    from executor.execution.reading import attention_vs_tcp
    from executor.evaluation.probe import colour_kept, plan_metrics as task_metrics
    from tqdm import tqdm
    from vpc.evaluation.evaluate import plan_metrics

    model = vpc.load(run, data=ds).model.eval()
    protocol = vpc.paper_protocol(model) if paper else None
    rows, plans = [], {}
    for k in tqdm(range(0, len(episodes), batch), desc=f"plan {name}", unit="batch", leave=False):
        chunk = episodes[k:k + batch]
        out = vpc.plan_batch(model, [ds.images[i] for i in chunk], [ds.joints[i] for i in chunk],
                             [ds.images[i, -1] for i in chunk], protocol, seed=seed)
        plans.update(zip(chunk, out))
    for i in episodes:
        p = plans[i]
        frames = np.asarray(p.frames)
        task = task_metrics(p.joints, ds.blocks0[i], ds.goals[i])
        att = attention_vs_tcp(np.asarray(p.attention_px) + 0.5, p.joints)
        rows.append({"episode": int(i), "goal": ds.goals[i],
                     **{k: v for k, v in plan_metrics(p, ds.images[i], ds.joints[i]).items() if k in METRICS},
                     "block_distance": block_mask_distance(frames, ds.images[i][: len(frames)]),
                     "colours_kept": colour_kept(frames, ds.images[i][: len(frames)]),
                     "order": float(task["order"]), "grasp_xy_cm": float(np.nanmean(task["grasp_xy_cm"])),
                     "attention_px": att["mean_px"], "centre_px": att["centre_baseline_mean_px"],
                     "plan_seconds": p.seconds})
    return rows, plans


def execute_rows(run: str, data: str, rows: list[dict], plans: dict) -> None:
    """Add executed success, grounded and raw, of the same plans to ``rows``, and the executor's
    reason for each verdict."""
    from executor.evaluation.evaluate import execute_episodes

    out = execute_episodes(run, data, [r["episode"] for r in rows], grounds=(True, False), plans=plans)
    for res in out:
        key = "success_grounded" if res["ground"] else "success_raw"
        by_ep = {r["episode"]: r for r in res["rows"]}
        for r in rows:
            r[key] = float(by_ep[r["episode"]]["success"])
            r[key.replace("success", "reason")] = by_ep[r["episode"]]["reason"]


def summary(results: dict[str, list[dict]]) -> dict:
    """Per run: mean and std of each metric; after the first run: the paired difference to it,
    over the episodes both have (rows are paired by their ``episode``)."""
    names = list(results)
    base = {r["episode"]: r for r in results[names[0]]} if names else {}
    out: dict = {}
    for n in names:
        out[n] = {"episodes": len(results[n])}
        for m in METRICS:
            v = np.array([r.get(m, math.nan) for r in results[n]], float)
            if np.isfinite(v).any():
                out[n][m] = {"mean": float(np.nanmean(v)), "std": float(np.nanstd(v))}
                if n != names[0]:
                    ref = np.array([base.get(r["episode"], {}).get(m, math.nan) for r in results[n]], float)
                    out[n][m]["minus_" + names[0]] = paired_interval(ref, v)
    return out


def table(s: dict) -> str:
    """The summary as a markdown table: mean +- std, and [lo, hi] of the paired difference."""
    names = list(s)
    metrics = [m for m in METRICS if m in s[names[0]]]
    lines = ["metric | " + " | ".join(f"{n} ({s[n]['episodes']} episodes)" for n in names),
             "--- |" + " --- |" * len(names)]
    for m in metrics:
        cells = []
        for n in names:
            c = s[n].get(m)
            if c is None:
                cells.append("")
                continue
            cell = f"{c['mean']:.3g} +- {c['std']:.2g}"
            d = c.get("minus_" + names[0])
            if d and d["n"]:
                cell += f" (diff {d['mean']:+.3g} [{d['lo']:+.3g}, {d['hi']:+.3g}])"
            cells.append(cell)
        lines.append(f"{m} | " + " | ".join(cells))
    return "\n".join(lines)


def save(path: str, data: str, episodes: list[int], seed: int, specs: list[tuple[str, str, str]],
         results: dict[str, list[dict]]) -> None:
    """Write the rows and the summary of the runs measured so far to ``path``, atomically."""
    from vpc.files import atomic_write_json

    measured = [s for s in specs if s[0] in results]
    atomic_write_json(path, {"data": data, "episodes": episodes, "seed": seed,
                             "runs": {n: r for n, r, _ in measured}, "protocols": {n: p for n, _, p in measured},
                             "rows": results, "summary": summary(results)})


def reusable(path: str, data: str, seed: int, execute: bool) -> dict[str, tuple[tuple[str, str], dict]]:
    """The rows of an earlier report at ``path`` that this one may reuse: name -> ((run, protocol),
    {episode: row}), for the same data and seed, only rows executed where ``execute`` asks for it."""
    if not os.path.exists(path):
        return {}
    with open(path) as f:
        old = json.load(f)
    if old.get("data") != data or old.get("seed", 0) != seed:
        return {}
    return {n: ((old["runs"][n], old["protocols"][n]),
                {r["episode"]: r for r in rows if not execute or "success_raw" in r})
            for n, rows in old["rows"].items()}


def figure(plans: dict[str, dict], ds, episodes: list[int], path: str, columns: int = 8) -> None:
    """The paper's qualitative comparison: per episode, the recorded frames, then each run's
    mental simulation, one row each, at ``columns`` steps."""
    from vpc.evaluation.figures import pyplot, save_png, shown_steps

    plt = pyplot()
    names = list(plans)
    T = len(next(iter(plans[names[0]].values())).frames)
    steps = shown_steps(T, columns)
    rows = len(episodes) * (1 + len(names))
    fig, axes = plt.subplots(rows, len(steps), figsize=(1.1 * len(steps), 1.15 * rows), squeeze=False)
    r = 0
    for i in episodes:
        for label, frames in [(f"ep {i} {ds.goals[i]}\nrecorded", ds.images[i])] + [
                (n, np.asarray(plans[n][i].frames)) for n in names]:
            for c, t in enumerate(steps):
                ax = axes[r, c]
                ax.imshow(frames[t])
                ax.set_xticks([]), ax.set_yticks([])
                if r == 0:
                    ax.set_title(f"t={t}", fontsize=7)
                if c == 0:
                    ax.set_ylabel(label, fontsize=7)
            r += 1
    fig.tight_layout(pad=0.2)
    save_png(fig, path)


def select(a, ds, ap) -> list[int]:
    """The report's episodes: ``--episode-ids``, or ``--episodes`` round-robin over the goals."""
    from vpc.evaluation.evaluate import select_episodes

    if not a.episode_ids:
        return select_episodes(ds.goals, min(a.episodes, len(ds)))
    try:
        episodes = sorted({int(x) for x in a.episode_ids.split(",")})
    except ValueError:
        ap.error(f"--episode-ids {a.episode_ids!r}: give comma-separated integers, e.g. 0,3,7")
    if not all(0 <= i < len(ds) for i in episodes):
        ap.error(f"--episode-ids: {a.data} has episodes 0-{len(ds) - 1}")
    return episodes


def merged(paths: list[str], data: str, seed: int, execute: bool) -> dict:
    """:func:`reusable` of several reports, their rows united per run (same run and protocol)
    and episode; ValueError where two reports give one name two runs."""
    out: dict = {}
    for path in paths:
        for name, (key, rows) in reusable(path, data, seed, execute).items():
            if name in out and out[name][0] != key:
                raise ValueError(f"{name} is {out[name][0]} in one report and {key} in {path}")
            out.setdefault(name, (key, {}))[1].update(rows)
    return out


def measure(name: str, run: str, protocol: str, ds, episodes: list[int], old: dict, a, save_rows) -> tuple[list, dict]:
    """One run's rows on ``episodes``: those in ``old`` (episode -> row) as they are, the others
    planned ``--batch-episodes`` at a time (and executed with ``--execute``), ``save_rows(rows)``
    after every batch; and the plans made, by episode."""
    todo = [i for i in episodes if i not in old]
    new, plans = {}, {}
    for k in range(0, len(todo), a.batch_episodes):
        rows, chunk = plan_rows(name, run, ds, todo[k:k + a.batch_episodes], protocol == "paper", a.seed,
                                a.batch_episodes)
        if a.execute:
            execute_rows(run, a.data, rows, chunk)
        new.update((r["episode"], r) for r in rows)
        plans.update(chunk)
        save_rows([r for i in episodes if (r := new.get(i, old.get(i))) is not None])
    return [new[i] if i in new else old[i] for i in episodes], plans


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", metavar="NAME=RUN[@paper]",
                    help="the first is the reference (proposed); @paper plans with the paper's search")
    ap.add_argument("--data", required=True, help="the split to evaluate on (.h5)")
    ap.add_argument("--episodes", type=int, default=45, help="how many, taken round-robin over the goals")
    ap.add_argument("--episode-ids", default=None,
                    help="comma-separated episode indices instead of --episodes (e.g. one shard of a report)")
    ap.add_argument("--batch-episodes", type=int, default=15, help="episodes planned in one batch (default 15)")
    ap.add_argument("--execute", action="store_true", help="also execute the plans, grounded and raw")
    ap.add_argument("--figure", default=None, help="write the qualitative comparison here (.png)")
    ap.add_argument("--figure-episodes", default=None,
                    help="comma-separated episodes for the figure (default: the first three selected)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the rows and the summary here, after every batch")
    ap.add_argument("--reuse", action="store_true",
                    help="take the rows --json already holds (same name, run, protocol, data, seed; "
                         "per episode) and plan only the others")
    ap.add_argument("--rows-from", nargs="+", default=None, metavar="JSON",
                    help="summarise the rows of these earlier reports (shards: same data and seed, "
                         "united per run and episode); plans nothing, a run has the episodes they hold")
    a = ap.parse_args(argv)
    try:
        specs = parse_runs(a.runs)
    except ValueError as e:
        ap.error(str(e))
    if a.batch_episodes < 1:
        ap.error("--batch-episodes must be >= 1")
    if a.reuse and not a.json:
        ap.error("--reuse reads the rows of --json; give --json")
    if a.rows_from and (a.figure or a.reuse):
        ap.error("--rows-from plans nothing: it cannot draw --figure or --reuse; drop them")
    import torch

    import vpc

    torch.set_num_threads(a.threads)
    ds = vpc.read_dataset(a.data)
    if len(ds.blocks0) != len(ds):
        ap.error(f"{a.data} stores no initial block poses; re-collect it with vpc-stack collect")
    episodes = select(a, ds, ap)
    shown = ([int(x) for x in a.figure_episodes.split(",")] if a.figure_episodes else episodes[:3])
    try:
        done = merged(a.rows_from or ([a.json] if a.reuse else []), a.data, a.seed, a.execute)
    except ValueError as e:
        ap.error(str(e))
    results, plans, t0 = {}, {}, time.perf_counter()
    for name, run, protocol in specs:
        old = done[name][1] if done.get(name, (None,))[0] == (run, protocol) else {}
        if old:
            print(f"{name}: {sum(i in old for i in episodes)} episodes' rows reused")
        if a.rows_from:
            results[name] = [old[i] for i in episodes if i in old]
            continue

        def save_rows(rows, name=name):
            results[name] = rows
            if a.json:  # a long report interrupted keeps what it measured
                save(a.json, a.data, episodes, a.seed, specs, results)

        results[name], plans[name] = measure(name, run, protocol, ds, episodes, old, a, save_rows)
        missing = [i for i in shown if i not in plans[name]] if a.figure else []
        if missing:  # the frames are not stored: re-plan the figure's reused episodes
            plans[name].update(plan_rows(name, run, ds, missing, protocol == "paper", a.seed, a.batch_episodes)[1])
    s = summary(results)
    print(table(s))
    print(f"({len(episodes)} episodes of {a.data}, {time.perf_counter() - t0:.0f} s)")
    if a.figure:
        figure(plans, ds, shown, a.figure)
    if a.json:
        save(a.json, a.data, episodes, a.seed, specs, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
