"""Weight averaging over a run's snapshots (stochastic weight averaging, Izmailov et al. 2018).

A run trained with ``snapshot_every=K`` (``vpc-stack train --snapshot-every K``) keeps the
weights of every K-th epoch in ``RUN_DIR/snapshots/epoch_NNNN.pt`` (weights only). Their
uniform mean

    theta_avg = (1 / n) * sum_{i=1..n} theta_{e_i}

over the snapshots of the last epochs is a model of its own: where the planning quality of
single checkpoints moves from epoch to epoch under a constant learning rate (the iterates
circle a minimum), the mean lies nearer its centre. Only the network's parameters are
averaged; its buffers (the layout read-out's fit, the motor encoding) are the newest
snapshot's. There are no batch-norm statistics to recompute: the network has none.

The average is written as a weights-only run directory (:func:`vpc.training.export.write_weights_run`) that
plans, evaluates and branches like any run.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from ..config import VPCConfig
from ..errors import CheckpointError, RunDirError
from ..model.checkpoint import read_checkpoint
from ..model.network import VPCNetwork

SNAPSHOT_DIR = "snapshots"
__all__ = ["SNAPSHOT_DIR", "average_run", "snapshot_epochs", "snapshot_path"]
_NAME = re.compile(r"epoch_(\d+)\.pt")


def snapshot_path(run: str | Path, epoch: int) -> Path:
    """``RUN_DIR/snapshots/epoch_NNNN.pt``: the weights after ``epoch`` epochs."""
    return Path(run) / SNAPSHOT_DIR / f"epoch_{epoch:04d}.pt"


def snapshot_epochs(run: str | Path) -> list[int]:
    """The epochs whose snapshots ``run`` holds, ascending."""
    d = Path(run) / SNAPSHOT_DIR
    found = (_NAME.fullmatch(p.name) for p in d.glob("epoch_*.pt")) if d.is_dir() else ()
    return sorted(int(m.group(1)) for m in found if m)


def _chosen(run: Path, epochs: Sequence[int] | None, last: int | None) -> list[int]:
    """The snapshot epochs to average: ``epochs`` as given, or the ``last`` ones."""
    have = snapshot_epochs(run)
    if not have:
        raise RunDirError(f"{run} has no weight snapshots ({run / SNAPSHOT_DIR}/epoch_NNNN.pt); train it with "
                          "--snapshot-every K (vpc-stack train --resume --snapshot-every 1 continues it with them)")
    if (epochs is None) == (last is None):
        raise ValueError("give the snapshot epochs or the number of last snapshots, not both and not neither")
    if last is not None:
        if last < 1:
            raise ValueError(f"--last must be >= 1, not {last}")
        return have[-last:]
    missing = sorted(set(epochs) - set(have))
    if missing:
        raise RunDirError(f"{run} has no snapshot of epoch(s) {', '.join(map(str, missing))}; it has "
                          f"{', '.join(map(str, have))}")
    return sorted(set(epochs))


def average_run(run: str | Path, out: str | Path, *, epochs: Sequence[int] | None = None,
                last: int | None = None) -> Path:
    """Write ``out/checkpoint.pt``: the uniform mean of ``run``'s snapshots of ``epochs`` (or of
    its ``last`` ones), weights only, with ``averaged_from`` naming them; ``out/config.json``
    and the run's metrics.jsonl, probe.jsonl and branch.json beside it. Its ``epoch`` is the
    newest snapshot's.

    Raises:
        RunDirError: the run has no snapshots, or not the ones asked for.
        CheckpointError: snapshots of different configs or training data (not one run).
        ValueError: both or neither of ``epochs`` and ``last``.
    """
    run, out = Path(run), Path(out)
    if out.resolve() == run.resolve():
        raise RunDirError(f"--out {out} is the run itself; write the average to another directory")
    chosen = _chosen(run, epochs, last)
    cks = [read_checkpoint(snapshot_path(run, e)) for e in chosen]
    newest = cks[-1]
    for e, ck in zip(chosen, cks):
        if ck["config"] != newest["config"] or ck["fingerprint"] != newest["fingerprint"]:
            raise CheckpointError(f"snapshot {snapshot_path(run, e)} has another config or training data than "
                                  f"{snapshot_path(run, chosen[-1])}: average the snapshots of one run only")
    cfg = VPCConfig.from_dict(newest["config"])
    params = {name for name, _ in VPCNetwork(cfg).named_parameters()}
    state: dict[str, Any] = dict(newest["model"])
    for name in params:
        state[name] = torch.stack([ck["model"][name].float() for ck in cks]).mean(0)
    avg = dict(newest, model=state, optimizer=None,
               averaged_from={"run": str(run), "epochs": chosen, "rule": "uniform mean of the parameters"})
    from .export import write_weights_run  # here: the package must not import the export command's module

    return write_weights_run(avg, run, out)
