"""Checkpoints: atomic saving, and :func:`load` with config and dataset-fingerprint checks.

A checkpoint (``RUN_DIR/checkpoint.pt``) is a ``torch.save`` dict::

    format       "vpc-checkpoint"        format_version  FORMAT_VERSION (vpc.model.migrate)
    config       VPCConfig.to_dict()     fingerprint     Fingerprint.to_dict() of the training data
    epoch        completed epochs        model           state_dict
    optimizer    Adam state_dict         seed            training seed

Reading one upgrades it from the format it was written in (:func:`vpc.model.migrate.upgrade_checkpoint`).
"""

from __future__ import annotations

import pickle
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import torch

from ..config import VPCConfig
from ..data import EpisodeSet, Fingerprint, read_dataset
from ..errors import CheckpointError, ConfigError, first_line
from ..files import atomic_write
from .migrate import FORMAT_VERSION, upgrade_checkpoint
from .network import VPCNetwork

FORMAT = "vpc-checkpoint"
__all__ = ["FORMAT", "FORMAT_VERSION", "CHECKPOINT_NAME", "LoadedRun", "checkpoint_path", "load", "read_checkpoint",
           "save_checkpoint"]
CHECKPOINT_NAME = "checkpoint.pt"


def checkpoint_path(run: str | Path) -> Path:
    """``RUN_DIR/checkpoint.pt`` for a run directory, the path itself for a file."""
    run = Path(run)
    return run / CHECKPOINT_NAME if run.is_dir() else run


def save_checkpoint(
    path: str | Path,
    model: VPCNetwork,
    config: VPCConfig,
    fingerprint: Fingerprint,
    epoch: int,
    optimizer: torch.optim.Optimizer | None = None,
    seed: int = 0,
) -> Path:
    """Write a checkpoint atomically (``*.tmp`` + ``os.replace``)."""
    obj = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config.to_dict(),
        "fingerprint": fingerprint.to_dict(),
        "epoch": int(epoch),
        "model": model.state_dict(),
        "optimizer": None if optimizer is None else optimizer.state_dict(),
        "seed": int(seed),
        "torch": str(torch.__version__),
    }
    return atomic_write(path, lambda tmp: torch.save(obj, tmp))


def read_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The checkpoint dict, validated (format, config) and upgraded to the current format."""
    p = checkpoint_path(path)
    if not p.is_file():
        raise CheckpointError(f"no checkpoint at {p}; train one first (vpc-stack train --out RUN_DIR)")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of foreign files
            warnings.simplefilter("ignore")
            ck = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # corrupt / truncated / not a torch file
        raise CheckpointError(
            f"checkpoint {p} cannot be read ({_load_failure(e)}): it is damaged or not a vpc checkpoint; "
            "retrain it (vpc-stack train --out RUN_DIR) or restore it from a copy"
        ) from e
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise CheckpointError(f"{p} is not a vpc checkpoint")
    try:
        ck = upgrade_checkpoint(ck, p)
    except ConfigError as e:
        raise CheckpointError(f"checkpoint {p} has a config this code cannot rebuild: {e}") from e
    return ck


def _load_failure(e: Exception) -> str:
    """One short reason for a failed ``torch.load`` (torch's own message is many lines of advice)."""
    if isinstance(e, pickle.UnpicklingError):
        return "not a tensor-only torch file"
    return first_line(e)[:160]


@dataclass
class LoadedRun:
    """A loaded model with its config; unpacks as ``model, config = vpc.load(...)``."""

    model: VPCNetwork
    config: VPCConfig
    fingerprint: Fingerprint
    epoch: int
    path: Path

    def __iter__(self) -> Iterator[Any]:
        return iter((self.model, self.config))


def load(
    run: str | Path,
    data: str | Path | EpisodeSet | Fingerprint | None = None,
    config: VPCConfig | None = None,
    device: str | torch.device = "cpu",
    same_episodes: bool = False,
) -> LoadedRun:
    """Load a trained model from a run directory or a checkpoint file.

    Args:
        run: ``RUN_DIR`` or ``RUN_DIR/checkpoint.pt``.
        data: the dataset (path, :class:`EpisodeSet` or :class:`Fingerprint`) the model will be
            used with; refused if its format (T, image size, joint names and ranges) differs from
            the training data's.
        config: the config the caller expects; refused if any field differs.
        device: where to put the model.
        same_episodes: also require the very same training episodes (as ``--resume`` does).

    Returns:
        A :class:`LoadedRun` (``model`` in eval mode, ``config``, ``fingerprint``, ``epoch``).

    Raises:
        CheckpointError: a missing/corrupt checkpoint, or a config/fingerprint mismatch (the
            message names the differing fields).
    """
    p = checkpoint_path(run)
    ck = read_checkpoint(p)
    cfg = VPCConfig.from_dict(ck["config"])
    fp = Fingerprint.from_dict(ck["fingerprint"])
    if config is not None:
        diff = cfg.diff(config)
        if diff:
            raise CheckpointError(
                f"checkpoint {p} was trained with another config ({'; '.join(diff)}; checkpoint vs expected)"
            )
    if data is not None:
        if isinstance(data, Fingerprint):
            other = data
        elif isinstance(data, EpisodeSet):
            other = data.fingerprint
        else:
            other = read_dataset(data, images=False).fingerprint
        diff = fp.diff(other, "episodes" if same_episodes else "format")
        if diff:
            raise CheckpointError(
                f"checkpoint {p} does not fit this dataset ({'; '.join(diff)}; training data vs given data)"
            )
    model = VPCNetwork(cfg)
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint {p}: weights do not match its config ({e})") from e
    model.to(device).eval()
    return LoadedRun(model, cfg, fp, int(ck["epoch"]), p)
