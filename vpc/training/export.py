"""Export a trained run for shipping: weights only (no optimiser state), optionally float16.

The exported checkpoint loads with :func:`vpc.load` like any other (weights are cast back to
the model's float32 on load); it cannot be resumed (no optimiser state).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch

from ..config import VPCConfig
from ..files import atomic_write, atomic_write_json
from ..model.checkpoint import checkpoint_path, read_checkpoint
from ..model.migrate import config_file_dict


def export_run(run: str | Path, out: str | Path, half: bool = True) -> Path:
    """Write ``out/checkpoint.pt`` from the run ``run`` (in the current format), its
    ``config.json``, and the run's metrics.jsonl, probe.jsonl and branch.json where it has them."""
    src = checkpoint_path(run)
    ck = read_checkpoint(src)
    ck["optimizer"] = None
    if half:
        ck["model"] = {k: (v.half() if v.is_floating_point() else v) for k, v in ck["model"].items()}
    ck["exported_from"] = {"run": str(Path(run)), "epoch": int(ck["epoch"]), "half": bool(half)}
    return write_weights_run(ck, src.parent, out)


def write_weights_run(ck: dict, history: Path, out: str | Path) -> Path:
    """Write the checkpoint dict ``ck`` (weights, no optimiser state) as the run directory
    ``out``: ``checkpoint.pt``, its ``config.json``, and the metrics.jsonl, probe.jsonl and
    branch.json of the run directory ``history`` where it has them. Returns the checkpoint's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = atomic_write(out / "checkpoint.pt", lambda tmp: torch.save(ck, tmp))
    atomic_write_json(out / "config.json", config_file_dict(VPCConfig.from_dict(ck["config"])))
    for name in ("metrics.jsonl", "probe.jsonl", "branch.json"):
        if (history / name).exists():
            shutil.copyfile(history / name, out / name)
    return path


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("run")
    ap.add_argument("out")
    ap.add_argument("--fp32", action="store_true", help="keep float32 weights")
    a = ap.parse_args()
    p = export_run(a.run, a.out, half=not a.fp32)
    print(json.dumps({"checkpoint": str(p), "bytes": p.stat().st_size}))
