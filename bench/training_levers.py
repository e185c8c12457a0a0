"""The training-lever table of issue 10 from run directories (their metrics.jsonl and probe.jsonl).

    python bench/training_levers.py runs/sweep/*/ [--epoch 100] [--against paper|defaults] [--json]

One row per run at its last probed epoch (or ``--epoch``): what it changes from the defaults
(config.json against the preset with the paper's training settings, ``PAPER_RECIPE``), updates, epoch wall time, the teacher-blended training
motor loss, the closed-loop motor loss of its own intentions against the three references
(time-indexed mean, copy-previous, constant), and the probe's planning numbers: own-intention
plans on training episodes (order right, grasp xy / z error, DTW), the prefix swaps, and
validation plans from where planning starts and after the probe's cheap error regression.
The runs of one comparison share data, seed and budget (updates); see docs/training.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SHOWN = ("intention", "encoder", "motor_weight", "layout_weight", "layout_pretrain_steps", "optimizer", "lr",
         "lr_encoder", "warmup_updates", "feedback_grad", "teacher_weight_start", "teacher_anneal_epochs",
         "posterior_sigma_init", "batch_size", "autocast_bf16", "encoder_channels", "role_cues", "memory_init",
         "vision_colour_weight")


def _rows(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.is_file() else []


def changes(run: Path, against: str = "paper") -> str:
    """The SHOWN fields where the run differs from the paper's training (``against="paper"``)
    or from today's defaults of its preset (``"defaults"``)."""
    from vpc.config import PAPER_RECIPE, VPCConfig
    from vpc.model.migrate import V1_BEFORE_FIELD, VERSION_KEY

    cfg = json.loads((run / "config.json").read_text())
    base = VPCConfig.from_preset(cfg.get("preset", "cpu"), **(PAPER_RECIPE if against == "paper" else {})).to_dict()
    if VERSION_KEY not in cfg:  # a version-1 config: the fields it predates as the run trained
        cfg = {**V1_BEFORE_FIELD, "teacher_weight_start": cfg.get("teacher_weight"), **cfg}
    diff = [f"{k}={cfg[k]}" for k in SHOWN if k != "n_sequences" and cfg.get(k) != base.get(k)]
    return ", ".join(diff) or ("the paper's" if against == "paper" else "the defaults")


def row_for(run: Path, epoch: int | None, against: str = "paper") -> dict | None:
    probes = _rows(run / "probe.jsonl")
    metrics = _rows(run / "metrics.jsonl")
    if not probes or not metrics:
        return None
    p = next((r for r in probes if r["epoch"] == epoch), None) if epoch else probes[-1]
    if p is None:
        return None
    m = next(r for r in metrics if r["epoch"] == p["epoch"])
    sec = [r["seconds"] for r in metrics if r["epoch"] <= p["epoch"]]
    return {"run": run.name, "changes": changes(run, against), "epoch": p["epoch"],
            "updates": m.get("updates", None), "epoch_s": sum(sec) / len(sec), "train_min": sum(sec) / 60,
            "motor_train": m["motor"], **{k: v for k, v in p.items() if not isinstance(v, (dict, list))}}


def fmt(v, nd=2) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def markdown(rows: list[dict], against: str = "paper") -> str:
    base = "the paper's training" if against == "paper" else "the defaults"
    head = (f"run | changes from {base} | epoch (updates) | train min | motor train / own closed loop "
            "(refs: time-mean / copy / const) | own: order, grasp xy / z cm, DTW | swap follows (s0 / encoder) | "
            "val start: order, grasp xy cm, DTW | val ER: order, grasp xy cm, DTW | colours kept (own / val)")
    out = [head, " | ".join(["---"] * 10)]
    for r in rows:
        out.append(" | ".join([
            r["run"], r["changes"], f"{r['epoch']} ({fmt(r['updates'])})", fmt(r["train_min"], 1),
            f"{fmt(r['motor_train'], 0)} / {fmt(r.get('motor_own_closed_loop'), 0)} "
            f"({fmt(r.get('ref_time_mean'), 0)} / {fmt(r.get('ref_copy_previous'), 0)} / {fmt(r.get('ref_constant'), 0)})",
            f"{fmt(r.get('own_order'))}, {fmt(r.get('own_grasp_xy_cm'), 1)} / {fmt(r.get('own_grasp_z_cm'), 1)}, "
            f"{fmt(r.get('own_dtw'))}",
            f"{fmt(r.get('swap_follows'))} / {fmt(r.get('swap_encoder_follows'))}",
            f"{fmt(r.get('val_start_order'))}, {fmt(r.get('val_start_grasp_xy_cm'), 1)}, {fmt(r.get('val_start_dtw'))}",
            f"{fmt(r.get('val_er_order'))}, {fmt(r.get('val_er_grasp_xy_cm'), 1)}, {fmt(r.get('val_er_dtw'))}",
            f"{fmt(r.get('own_colour_kept'))} / {fmt(r.get('val_start_colour_kept'))}",
        ]))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--epoch", type=int, default=None, help="the probe row of this epoch (default: the last)")
    ap.add_argument("--json", action="store_true", help="print JSON rows instead of the markdown table")
    ap.add_argument("--against", choices=("paper", "defaults"), default="paper",
                    help="the 'changes' column: fields that differ from the paper's training or from today's defaults")
    a = ap.parse_args(argv)
    rows = [r for r in (row_for(p, a.epoch, a.against) for p in a.runs) if r is not None]
    print(json.dumps(rows, indent=1) if a.json else markdown(rows, a.against))
    return 0


if __name__ == "__main__":
    sys.exit(main())
