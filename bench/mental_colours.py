"""Does the mental simulation keep the three block colours? (issue 10, "the paper's picture")

For each run: the closed-loop rollouts of K episodes of ``--data`` from where planning starts
(the encoder's intention of an amortised model, the prior mean of free posteriors; the observed
5-frame prefix as input), scored by :func:`executor.evaluation.probe.colour_kept`: the mean over the
closed-loop frames and the visible colours of min(1, predicted pixels of that colour within
2 px of the true ones / true pixels). 1 keeps every block's colour where the block is, 0 keeps
none (grey or dark blobs, or a colour left where a moved block stood).

    python bench/mental_colours.py runs/shipped runs/sweep_recipe/* --data data/val.h5 [--episodes 10]
    python bench/mental_colours.py runs/shipped --data data/val.h5 --layers docs/mental_layers.png

``--layers PNG`` also draws, for the first episode and the first run, rows of steps 2, 4, 6, 20
and 40 with columns: the true frame, the prediction v, the peripheral image up(pv), the memory
bg and the read memory r (paper eqs. 13-16), so one sees which layer loses the colours.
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
    from executor.evaluation.probe import ProbeSet, _own_intentions, _rollout_joints

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--data", required=True, help="episodes to simulate (e.g. data/val.h5)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--layers", type=Path, help="PNG of the first episode's prediction layers")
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
        if a.layers is not None:
            _layers(model, s0[:1], ps, a.layers)
            print(f"layers of {run}, episode {ps.index[0]}: {a.layers}")
            a.layers = None
    return 0


def _layers(model, s0, ps, out: Path, steps: tuple[int, ...] = (2, 4, 6, 20, 40)) -> None:
    """Save rows (steps) x columns (true, v, up(pv), bg, r) of one closed-loop rollout."""
    import numpy as np
    import torch
    from PIL import Image

    import vpc

    if not model.config.background_memory:
        raise SystemExit("--layers needs a model with background memory (bg and r are drawn)")
    Tg, T = model.config.prefix_len, ps.images.shape[1]
    with torch.no_grad():
        ro = model.generate(torch.as_tensor(s0, dtype=torch.float32), T, vpc.frames_to_tensor(ps.images[:1, :Tg]),
                            model.encode_joints(torch.as_tensor(ps.joints[:1]))[:, :Tg])
    layers = [ro.frame, ro.peripheral, ro.background, ro.read_memory]
    rows = [np.concatenate([ps.images[0, t]] + [vpc.tensor_to_frames(x[:, t:t + 1])[0, 0] for x in layers], 1)
            for t in steps if t < T]
    im = np.concatenate(rows, 0)
    out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(im).resize((im.shape[1] * 3, im.shape[0] * 3), Image.NEAREST).save(out)


if __name__ == "__main__":
    sys.exit(main())
