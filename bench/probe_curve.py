"""Two runs' planning-probe curves side by side, epoch by epoch (validation rows of probe.jsonl).

For the one-command recipe against the run chain it replaces (``runs/goal_colour/probe.jsonl``
holds the chain's whole history: ``goal_roles`` to epoch 130, ``goal_memory`` to 188, then
``goal_colour``): the encoder's intention on the validation episodes, order right, grasp xy
error, colours kept in the closed-loop frames, and the encoder swap.

    python bench/probe_curve.py runs/recipe_shipped runs/goal_colour
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

KEYS = (("val_start_order", "order", 100, "{:.0f} %"), ("val_start_grasp_xy_cm", "grasp xy", 1, "{:.2f} cm"),
        ("val_start_colour_kept", "colours kept", 1, "{:.2f}"), ("swap_encoder_follows", "encoder swap", 100, "{:.0f} %"))


def rows(run: str) -> dict[int, dict]:
    path = Path(run) / "probe.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} does not exist: train the run with --probe-every N --probe-data VAL.h5")
    return {r["epoch"]: r for r in map(json.loads, path.read_text().splitlines())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run")
    ap.add_argument("against")
    a = ap.parse_args(argv)
    mine, theirs = rows(a.run), rows(a.against)
    names = (Path(a.run).name, Path(a.against).name)
    print("epoch | " + " | ".join(f"{n}: {names[0]} / {names[1]}" for _, n, _, _ in KEYS))
    print("--- |" + " --- |" * len(KEYS))
    for e in sorted(mine):
        cells = []
        for key, _, scale, fmt in KEYS:
            x, y = mine[e].get(key), theirs.get(e, {}).get(key)
            cells.append(" / ".join("-" if v is None else fmt.format(scale * v) for v in (x, y)))
        print(f"{e} | " + " | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
