"""Does the role encoder read a swapped scene right? Role places for (episode j's prefix, episode
i's goal image) against j's own reading, and the layout read-out after a warm start.

The probe's encoder swap gives the amortised encoder episode j's last observed frame with the goal
image of episode i (the same goal order, another layout). A plan then follows j's layout only if
each role's place is read where that cube stands in j's frame. This bench reports, per role (base,
middle, top), how far the swapped reading's place is from j's own reading (px of the 64 px frame)
and how often it is more than 3 px off.

    python bench/role_swap.py runs/shipped --data data/test.h5
    python bench/role_swap.py --pretrain --seed 0 --train data/train.h5 --data data/val.h5

With ``--pretrain``, a fresh ``cpu``-preset model gets only the layout warm
start (:func:`vpc.training.loop.pretrain_layout`, the preset's 2,000 steps at lr 5e-3) and is
judged on ``--data``: the layout read-out's RMS error per role (cm) and the swap above.
Measured numbers: docs/training.md (finding 8).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

import numpy as np  # noqa: E402
import torch  # noqa: E402

PX = 32.0  # the points' grid spans [-1, 1] over 64 px


def swap_errors(model, ps) -> np.ndarray:
    """(K, 3) px between each role's place read from (j's prefix, i's goal) and from j's own frames."""
    import vpc
    from executor.evaluation.probe import _swap_partner

    enc = model.intention.encoder
    Tg = model.config.prefix_len
    j = _swap_partner(ps.goals)
    with torch.no_grad():
        own, _ = enc.roles(vpc.frames_to_tensor(ps.images[j, Tg - 1]), vpc.frames_to_tensor(ps.images[j, -1]))
        mixed, _ = enc.roles(vpc.frames_to_tensor(ps.images[j, Tg - 1]), vpc.frames_to_tensor(ps.images[:, -1]))
    return PX * np.linalg.norm((mixed - own).numpy(), axis=-1)


def layout_rms(model, ps) -> np.ndarray:
    """(3,) RMS error (cm) of the places read off the encoder's intention, per role."""
    import vpc
    from vpc.model.layout import role_targets

    Tg = model.config.prefix_len
    with torch.no_grad():
        mu, _ = model.intention.encoder(
            vpc.frames_to_tensor(ps.images[:, Tg - 1]), vpc.frames_to_tensor(ps.images[:, -1]),
            model.encode_joints(torch.as_tensor(ps.joints[:, :Tg])))
        y = model.layout.to_metres(model.layout(mu)).numpy()
    return 100 * np.sqrt(((y - role_targets(ps.blocks0, ps.goals)) ** 2).sum(-1).mean(0))


def report(name: str, err: np.ndarray, extra: str = "") -> None:
    print(f"{name}: {extra}swap place error px (base / middle / top) mean "
          f"{' / '.join(f'{e:.1f}' for e in err.mean(0))}, share > 3 px "
          f"{' / '.join(f'{100 * e:.0f} %' for e in (err > 3).mean(0))}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", help="a run directory with the role encoder (not with --pretrain)")
    ap.add_argument("--data", default="data/test.h5", help="the episodes to judge on")
    ap.add_argument("--episodes", type=int, default=45)
    ap.add_argument("--pretrain", action="store_true", help="warm-start a fresh model instead of reading a run")
    ap.add_argument("--train", default="data/train.h5", help="training split for --pretrain")
    ap.add_argument("--seed", type=int, default=0, help="seed of the model and of the warm start's batches")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    if (args.run is None) != args.pretrain:
        ap.error("give a run directory, or --pretrain (not both)")
    torch.set_num_threads(args.threads)

    import vpc
    from executor.evaluation.probe import ProbeSet
    from vpc.config import VPCConfig
    from vpc.training.loop import config_for_data, layout_targets, pretrain_layout

    ps = ProbeSet.from_dataset(vpc.read_dataset(args.data), args.episodes)
    if args.run:
        model = vpc.load(args.run).model.eval()
        if model.config.encoder != "roles":
            ap.error(f"{args.run} has encoder={model.config.encoder!r}; this bench needs the role encoder")
        report(str(args.run), swap_errors(model, ps))
        return
    train = vpc.read_dataset(args.train)
    torch.manual_seed(args.seed)
    cfg = config_for_data(VPCConfig.from_preset("cpu"), train)
    model = vpc.VPCNetwork(cfg)
    lay = layout_targets(model, train)
    model.layout.fit(lay)
    t = time.perf_counter()
    pretrain_layout(model, train, lay, cfg.layout_pretrain_steps, cfg.layout_pretrain_lr, args.seed, progress=False)
    rms = layout_rms(model, ps)
    report(f"warm start, seed {args.seed}", swap_errors(model, ps),
           f"{time.perf_counter() - t:.0f} s; layout RMS {np.sqrt((rms ** 2).mean()):.2f} cm "
           f"(base / middle / top {' / '.join(f'{r:.2f}' for r in rms)}); ")


if __name__ == "__main__":
    main()
