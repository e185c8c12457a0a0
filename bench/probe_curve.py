"""Runs' planning-probe curves side by side, epoch by epoch (validation rows of probe.jsonl).

For the one-command recipe against the run chain it replaces (``runs/goal_colour/probe.jsonl``
holds the chain's whole history: ``goal_roles`` to epoch 130, ``goal_memory`` to 188, then
``goal_colour``): the encoder's intention on the validation episodes, order right (all, and on
the unseen orders), grasp xy error, colours kept in the closed-loop frames, and the encoder
swap, and the layout read off the encoder's intention on the unseen orders (RMS, cm; a
frozen encoder that misreads them caps every plan of them), and the attention window's mean
distance to the projected TCP over a window fixed at the image centre's (the issue-25 gate is
<= 0.6; rows written before the probe stored the distances show -). The epochs are the first run's;
each cell lists the runs in the order given.

    python bench/probe_curve.py runs/recipe_grey runs/recipe_observed runs/goal_colour
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

KEYS = (("val_start_order", "order", 100, "{:.0f} %"),
        ("val_start_order_unseen", "unseen orders", 100, "{:.0f} %"),
        ("val_start_grasp_xy_cm", "grasp xy", 1, "{:.2f} cm"),
        ("val_start_colour_kept", "colours kept", 1, "{:.2f}"), ("swap_encoder_follows", "encoder swap", 100, "{:.0f} %"),
        ("val_start_layout_cm_unseen", "layout read, unseen orders", 1, "{:.2f} cm"),
        ("attention_ratio", "window / centre to TCP", 1, "{:.2f}"))


def unseen_layout_cm(row: dict) -> float | None:
    """The read-out's RMS on the unseen orders: the row's own, or (rows written before the probe
    stored it) from the RMS over all and over the seen episodes, an exact identity of the RMS
    over a partition: n u^2 = N a^2 - n_s s^2."""
    if row.get("val_start_layout_cm_unseen") is not None:
        return row["val_start_layout_cm_unseen"]
    a, s = row.get("val_start_layout_cm"), row.get("val_start_layout_cm_seen")
    n, ns, nu = row.get("val_start_n"), row.get("val_start_n_seen"), row.get("val_start_n_unseen")
    if None in (a, s, n, ns, nu) or not nu:
        return None
    return max(n * a**2 - ns * s**2, 0.0) ** 0.5 / nu**0.5


def rows(run: str) -> dict[int, dict]:
    path = Path(run) / "probe.jsonl"
    if not path.is_file():
        raise SystemExit(f"{path} does not exist: train the run with --probe-every N --probe-data VAL.h5")
    out = {}
    for r in map(json.loads, path.read_text().splitlines()):
        a, c = r.get("val_start_attention_px"), r.get("val_start_centre_px")
        out[r["epoch"]] = {**r, "val_start_layout_cm_unseen": unseen_layout_cm(r),
                           "attention_ratio": a / c if a is not None and c else None}
    return out


def table(runs: list[str]) -> list[str]:
    """The markdown lines: a header naming the runs, then one row per epoch of the first run."""
    curves = [rows(r) for r in runs]
    names = " / ".join(Path(r).name for r in runs)
    lines = ["epoch | " + " | ".join(f"{n}: {names}" for _, n, _, _ in KEYS), "--- |" + " --- |" * len(KEYS)]
    for e in sorted(curves[0]):
        cells = []
        for key, _, scale, fmt in KEYS:
            values = [c.get(e, {}).get(key) for c in curves]
            cells.append(" / ".join("-" if v is None else fmt.format(scale * v) for v in values))
        lines.append(f"{e} | " + " | ".join(cells))
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", metavar="RUN", help="run directories with a probe.jsonl (two or more)")
    a = ap.parse_args(argv)
    if len(a.runs) < 2:
        ap.error("give two or more runs to compare")
    print("\n".join(table(a.runs)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
