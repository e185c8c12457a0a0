"""Does the mental simulation keep the three block colours? (issue 10, "the paper's picture")

For each run: the closed-loop rollouts of K episodes of ``--data`` from where planning starts
(the encoder's intention of an amortised model, the prior mean of free posteriors; the observed
5-frame prefix as input), scored by :func:`executor.probe.colour_kept`: the mean over the
closed-loop frames and the visible colours of min(1, predicted / true pixels of that colour).
1 keeps every block's colour area, 0 keeps none (grey or dark blobs).

    python bench/mental_colours.py runs/shipped runs/sweep_recipe/* --data data/val.h5 [--episodes 10]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    import torch

    import vpc
    from executor.probe import ProbeSet, _own_intentions, _rollout_joints

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--data", required=True, help="episodes to simulate (e.g. data/val.h5)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--threads", type=int, default=None)
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    ps = ProbeSet.from_dataset(vpc.read_dataset(a.data), a.episodes)
    print(f"run | colours kept ({len(ps.goals)} episodes of {a.data}, from where planning starts)")
    print("--- | ---")
    for run in a.runs:
        if not (run / "checkpoint.pt").is_file():
            continue
        model = vpc.load(run).model.eval()
        s0 = _own_intentions(model, ps, None)
        _, _, kept = _rollout_joints(model, s0, ps.images, ps.joints, colours=True)
        print(f"{run} | {kept:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
