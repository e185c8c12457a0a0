"""The role encoder's warm start, alone: does it read the goal orders the demonstrations lack?

For each seed and each setting of ``layout_pretrain_permute``, the warm start that ``vpc-stack
train`` runs before its first epoch (the same seed, model initialisation and batches: the
``--recipe`` config, :func:`vpc.training.loop.pretrain_layout`), then the layout read-out of the
warm-started encoder on the training split and on a validation split: the RMS distance (cm) of
the read places of the base, the middle and the top to the true ones, for the validation
episodes of the goal orders the training split has ("seen") and of those it lacks ("unseen";
BRG and BGR for the collector's training split), and the episodes read more than 5 cm off.

    python bench/warm_start.py --data data/train.h5 --val data/val.h5 --seeds 0 1 2 3 --json runs/warm_start.json

With ``--runs`` it reads trained runs' (or checkpoint files') encoders the same way instead, and
warms nothing: ``python bench/warm_start.py --runs runs/recipe_grey /tmp/goal_roles.pt``.

This is the first thing a training run does and its encoder stays frozen afterwards
(``lr_encoder`` 1e-6), so a warm start that misreads the unseen orders caps every plan of them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import numpy as np  # noqa: E402
import torch  # noqa: E402

BAD_CM = 5.0  # an episode whose worst role is read farther off than this is misread


def read_out_cm(model, ds) -> np.ndarray:
    """``(N, 3)`` distance (cm) of the read base / middle / top places to the true ones."""
    from vpc.data import frames_to_tensor
    from vpc.training.loop import layout_targets

    enc, head, Tg = model.intention.encoder, model.layout, model.config.prefix_len
    with torch.no_grad():
        mu, _ = enc(frames_to_tensor(ds.images[:, Tg - 1]), frames_to_tensor(ds.images[:, -1]),
                    model.encode_joints(torch.from_numpy(ds.joints[:, :Tg])))
        xy = head.to_metres(head(mu))
    return (xy - layout_targets(model, ds)).norm(dim=-1).numpy() * 100


def warm_start(config, ds, seed: int):
    """The model after the warm start ``train`` runs for ``seed`` (before its first epoch)."""
    from vpc.model.network import VPCNetwork
    from vpc.training.loop import layout_start

    torch.manual_seed(seed)
    model = VPCNetwork(config)
    layout_start(model, ds, warm_start=True, seed=seed, progress=False)
    return model.eval()


def summarise(err: np.ndarray) -> dict:
    if len(err) == 0:
        return {"n": 0, "rms_cm": float("nan"), "base_middle_top_cm": [float("nan")] * 3, "misread": 0}
    rms = np.sqrt((err**2).mean(0))
    return {"n": int(len(err)), "rms_cm": float(np.sqrt((err**2).mean())),
            "base_middle_top_cm": [round(float(x), 2) for x in rms],
            "misread": int((err.max(1) > BAD_CM).sum())}


def read_outs(model, ds, val, unseen: np.ndarray) -> dict:
    """A row's read-outs: the training split, and the validation split's seen and unseen orders."""
    ev = read_out_cm(model, val)
    return {"train": summarise(read_out_cm(model, ds)), "val_seen": summarise(ev[~unseen]),
            "val_unseen": summarise(ev[unseen])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/train.h5", help="the training split")
    ap.add_argument("--val", default="data/val.h5", help="the validation split")
    ap.add_argument("--recipe", default="shipped", help="the preset whose warm start is measured")
    ap.add_argument("--set", dest="overrides", action="append", metavar="KEY=VALUE", default=[],
                    help="a config field on top of the recipe, as train's --set (e.g. encoder=keypoints)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--steps", type=int, help="warm-start steps (default: the recipe's layout_pretrain_steps)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", nargs="+", help="read these runs' (or checkpoints') encoders instead of warm-starting")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args(argv)

    from tqdm import tqdm

    from vpc.config import VPCConfig, parse_overrides
    from vpc.data import read_dataset
    from vpc.training.loop import config_for_data

    torch.set_num_threads(args.threads)
    ds, val = read_dataset(args.data), read_dataset(args.val)
    seen_orders = set(ds.goals)
    unseen = np.array([g not in seen_orders for g in val.goals])
    rows = []
    for run in args.runs or []:
        import vpc

        model = vpc.load(run, data=args.data).model
        rows.append({"run": run, "permute": model.config.layout_pretrain_permute, "seed": None, "seconds": 0.0,
                     **read_outs(model, ds, val, unseen)})
    runs = [] if args.runs else [(p, s) for p in (False, True) for s in args.seeds]
    for permute, seed in tqdm(runs, desc="warm starts", unit="run"):
        steps = {} if args.steps is None else {"layout_pretrain_steps": args.steps}
        fields = {**parse_overrides(args.overrides), **steps, "layout_pretrain_permute": permute}
        cfg = config_for_data(VPCConfig.from_preset(args.recipe, **fields), ds)
        t0 = time.perf_counter()
        model = warm_start(cfg, ds, seed)
        seconds = time.perf_counter() - t0
        rows.append({"permute": permute, "seed": seed, "seconds": round(seconds, 1),
                     **read_outs(model, ds, val, unseen)})
    print(f"recipe {args.recipe}{''.join(' --set ' + o for o in args.overrides)}; training orders {', '.join(sorted(seen_orders))}; validation: "
          f"{int((~unseen).sum())} episodes of them, {int(unseen.sum())} of {', '.join(sorted({str(g) for g, u in zip(val.goals, unseen) if u}))}")
    print("run | permute | seed | train RMS | val seen RMS (base / middle / top) | val unseen RMS (base / middle / top) "
          f"| val episodes misread (> {BAD_CM:g} cm): seen, unseen | s")
    print("--- | --- | --- | --- | --- | --- | --- | ---")
    for r in rows:
        s, u = r["val_seen"], r["val_unseen"]
        print(f"{r.get('run', 'warm start')} | {'on' if r['permute'] else 'off'} | {'-' if r['seed'] is None else r['seed']} | {r['train']['rms_cm']:.2f} cm | "
              f"{s['rms_cm']:.2f} cm ({' / '.join(f'{x:.2f}' for x in s['base_middle_top_cm'])}) | "
              f"{u['rms_cm']:.2f} cm ({' / '.join(f'{x:.2f}' for x in u['base_middle_top_cm'])}) | "
              f"{s['misread']}/{s['n']}, {u['misread']}/{u['n']} | {r['seconds']:.0f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
