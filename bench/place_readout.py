"""How exactly does a places encoder read the blocks, and does it decide the role choice? (issue 24)

For an ``encoder="places"`` run: the encoder's places P (its keypoint read-out of the last
prefix frame, in block order, :meth:`vpc.model.place_encoder.PlaceEncoder.places`) against the
blocks' recorded initial xy, per block in cm (RMS, median, 90th percentile, worst). With
``--perm-json`` (a ``bench/planning_loss.py --perm`` result on the same run, data and episodes)
it also splits the episodes by their worst block's error and gives, per bin, how often the
argmin of the colour-weighted L_p over the six role orders is in the goal order: if the places'
precision decided the role choice, the right share would fall with the error.

    MUJOCO_GL=egl python bench/place_readout.py runs/rfp_more --data data/val135.h5 --episodes 135 \\
        [--perm-json runs/planning_loss/rfp_more_e340_perm_val135.json] [--json FILE]
"""

from __future__ import annotations

import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import _episodes  # noqa: E402  (bench/_episodes.py, beside this script)
from planning_loss import candidate_values  # noqa: E402  (bench/planning_loss.py, beside it)

#: The planning loss whose argmin is the role choice: the default, colour-weighted L_p, as the
#: ``--perm-json`` file's own ``candidates`` define it.
LOSS = "colour 20"
BINS_CM = ((0.0, 2.0), (2.0, 4.0), (4.0, float("inf")))


def main() -> int:
    ap = _episodes.parser(__doc__, episodes=135)
    ap.add_argument("--perm-json", default=None, help="a planning_loss.py --perm JSON of the same episodes")
    a = ap.parse_args()

    import numpy as np
    import torch

    import vpc
    from vpc.model.place_encoder import PlaceEncoder

    model, ps = _episodes.model_and_episodes(a)
    enc = model.intention.encoder
    if not isinstance(enc, PlaceEncoder):
        sys.exit(f"{a.run} has encoder={model.config.encoder!r}; this bench reads an encoder='places' run's places")
    with torch.no_grad():
        frame = vpc.frames_to_tensor(ps.images[:, : model.config.prefix_len])[:, -1]
        places = model.layout.to_metres(enc.places(frame)).numpy()
    err = 100 * np.linalg.norm(places - np.asarray(ps.blocks0)[:, :, :2], axis=-1)  # (K, 3) cm
    out: dict = {"run": a.run, "data": a.data, "episodes": ps.index,
                 "rms_cm": float(np.sqrt(np.mean(err ** 2))), "median_cm": float(np.median(err)),
                 "p90_cm": float(np.percentile(err, 90)), "max_cm": float(err.max())}
    print(f"{a.run} on {len(ps.index)} episodes of {a.data}: places {out['rms_cm']:.2f} cm RMS, median "
          f"{out['median_cm']:.2f}, 90th percentile {out['p90_cm']:.2f}, worst {out['max_cm']:.1f} cm")
    if a.perm_json:
        out["by_worst_block"] = _by_worst_block(err.max(-1), ps.index, json.load(open(a.perm_json)))
        for b in out["by_worst_block"]:
            right = "-" if b["argmin_right"] is None else f"{100 * b['argmin_right']:.0f} %"
            print(f"worst block {b['from_cm']:g}-{b['to_cm']:g} cm: {b['episodes']} episodes, the role orders' "
                  f"argmin right in {right}")
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, out)
    return 0


def _by_worst_block(worst, index: list[int], perm: dict) -> list[dict]:
    """Per error bin of the episodes' worst block: the share whose lowest-L_p role order (the
    encoder's intention and its 5 permutations, ``perm``'s rows; L_p its candidate :data:`LOSS`)
    builds the goal tower."""
    import numpy as np

    if perm["episodes"] != list(index):
        sys.exit("--perm-json holds other episodes; run both benches with the same --data and --episodes")
    rows: dict[int, list] = {}
    for r in perm["rows"]:
        if r["kind"] in ("encoder", "perm"):
            rows.setdefault(r["episode"], []).append(r)
    weights = perm["candidates"][LOSS]
    best = [rows[i][int(np.argmin(candidate_values(rows[i], weights)))] for i in index]
    right = np.array([b["motor_tower"] == b["goal"] for b in best])
    out = []
    for lo, hi in BINS_CM:
        sel = (worst >= lo) & (worst < hi)
        out.append({"from_cm": lo, "to_cm": hi, "episodes": int(sel.sum()),
                    "argmin_right": float(right[sel].mean()) if sel.any() else None})
    return out


if __name__ == "__main__":
    sys.exit(main())
