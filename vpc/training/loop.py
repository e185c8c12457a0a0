"""Training: L = L_v + L_m + beta KL(q || p), Adam, gradient-norm clipping, resumable, DDP-ready.

    for epoch:                                    (shuffled with a per-epoch seed)
        for batch of sequences i:
            q_i = posterior(i)  ;  s0 = mu + eps sigma
            rollout with the observed prefix as input (observe_prefix) and then the
                closed-loop blend 0.9 * own prediction + 0.1 * target
            L = sum_t L_v,t + L_m,t  +  beta KL(q || p)
            Adam step (lr 5e-4 weights + prior, 0.015 free posteriors, weight decay 1e-4 on
                the weights), gradient norm clipped to 0.2
        write RUN_DIR/metrics.jsonl, then checkpoint.pt (each atomically; the checkpoint's
            epoch is the commit point: on resume, metrics rows after it are dropped)

Reproducibility and resume: the shuffling and the noise of every epoch are seeded from
(seed, epoch[, rank]), and the checkpoint holds the weights and the optimiser state, so
training 2 epochs and then resuming to 4 gives the same weights as 4 epochs in one go.

Data-parallel: launched by ``torchrun --nproc_per_node N``, each process takes its share of
every batch and gradients are averaged with ``torch.distributed`` (gloo on CPU, nccl on GPU);
rank 0 alone writes the run directory.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch
import torch.distributed as dist
from tqdm.auto import tqdm

from ..config import VPCConfig
from ..data import EpisodeSet, Fingerprint, frames_to_tensor, read_dataset
from ..errors import ConfigError, NonFiniteLossError, RunDirError
from ..hardware import cpu_has_native_bf16, thread_count
from ..files import atomic_write_json, atomic_write_text, remove_stale_tmp
from ..model.checkpoint import CHECKPOINT_NAME, read_checkpoint, save_checkpoint
from ..model.layout import BLOCK_ORDER, role_order_index, role_targets
from ..model.migrate import config_file_dict, read_config_file
from ..model.motor import encoding_from_data
from ..model.network import Losses, VPCNetwork
from .augment import jitter_hue, permute_colours, random_permutations
from .average import snapshot_path

METRICS_NAME = "metrics.jsonl"
PROBE_NAME = "probe.jsonl"
BRANCH_NAME = "branch.json"  # --branch-from: the source run, its epoch and the config changes
CONFIG_NAME = "config.json"


@dataclass
class TrainResult:
    """What a training run produced."""

    run_dir: Path
    config: VPCConfig
    epochs: int
    metrics: list[dict[str, Any]] = field(default_factory=list)
    model: VPCNetwork | None = None
    start_epoch: int = 0  # epochs the run had before this call (resume)


def make_optimizer(model: VPCNetwork, config: VPCConfig) -> torch.optim.Optimizer:
    """Adam (paper: L2 weight decay added to the gradient) or AdamW (decoupled weight decay,
    ``config.optimizer``), with the paper's parameter groups:

    - network weights: lr ``config.lr``, weight decay ``config.weight_decay``;
    - with ``config.lr_encoder``: the amortised encoder and the layout read-out at that lr;
    - the shared prior: lr ``config.lr``, no weight decay;
    - the free per-sequence posteriors: lr ``config.lr_posterior``, no weight decay.
    """
    encoder = [] if model.intention.encoder is None else list(model.intention.encoder.parameters())
    if model.layout is not None:
        encoder += list(model.layout.parameters())
    if not config.lr_encoder:
        encoder = []  # lr_encoder 0: the encoder trains in the weights' group
    special = {id(p) for p in model.intention.prior_parameters() + model.intention.posterior_parameters() + encoder}
    groups = [
        {"params": [p for p in model.parameters() if id(p) not in special], "lr": config.lr,
         "weight_decay": config.weight_decay, "name": "weights"},
        {"params": encoder, "lr": config.lr_encoder, "weight_decay": config.weight_decay, "name": "encoder"},
        {"params": model.intention.prior_parameters(), "lr": config.lr, "weight_decay": 0.0, "name": "prior"},
        {"params": model.intention.posterior_parameters(), "lr": config.lr_posterior, "weight_decay": 0.0,
         "name": "posteriors"},
    ]
    for g in groups:
        g["base_lr"] = g["lr"]
    opt = torch.optim.AdamW if config.optimizer == "adamw" else torch.optim.Adam
    return opt([g for g in groups if g["params"]])


def set_learning_rate(optimizer: torch.optim.Optimizer, config: VPCConfig, update: int) -> float:
    """Linear warm-up: lr = base_lr * min(1, (update + 1) / warmup_updates); the warm-up factor."""
    f = 1.0 if config.warmup_updates <= 0 else min(1.0, (update + 1) / config.warmup_updates)
    for g in optimizer.param_groups:
        g["lr"] = g.get("base_lr", g["lr"]) * f
    return f


def pretrain_layout(
    model: VPCNetwork, data: EpisodeSet, layout_all: torch.Tensor, steps: int, lr: float, seed: int,
    progress: bool = True,
) -> float:
    """Supervised warm start of the amortised encoder and the layout read-out (``layout_pretrain_steps``).

    Minimises only L_b (:mod:`vpc.model.layout`) over random batches of the training set with its
    own AdamW, before the joint training starts, so that the intention already holds the block
    places when the motor pathway starts learning from it. With ``layout_pretrain_permute`` each
    sequence's frames are colour-permuted (:mod:`vpc.training.augment`), which leaves L_b's
    role-ordered targets unchanged. Returns the last batch's L_b.
    """
    enc, head = model.intention.encoder, model.layout
    if enc is None or head is None:
        raise ConfigError("layout_pretrain_steps needs intention='amortised' and layout_weight > 0")
    dev = next(model.parameters()).device
    Tg = model.config.prefix_len
    last = frames_to_tensor(data.images[:, Tg - 1]).to(dev)
    goal = frames_to_tensor(data.images[:, -1]).to(dev)
    motor = model.encode_joints(torch.from_numpy(data.joints[:, :Tg]).to(dev))
    opt = torch.optim.AdamW(list(enc.parameters()) + list(head.parameters()), lr=lr,
                            weight_decay=model.config.weight_decay)
    gen = torch.Generator().manual_seed(_epoch_seed(seed, -1))
    loss = torch.zeros(())
    stage = getattr(enc, "warm_start_stage", None)  # an encoder whose cues change during the warm start
    permute = model.config.layout_pretrain_permute
    for step in tqdm(range(steps), desc="layout warm start", unit="step", disable=not progress, dynamic_ncols=True):
        if stage is not None:
            stage(step / steps)
        idx = torch.randint(0, len(data), (model.config.batch_size,), generator=gen).to(dev)
        lf, gf = last[idx], goal[idx]
        if permute:  # the same colours' order for both frames of a sequence: the targets stay
            perm = random_permutations(len(idx), gen)
            lf, gf = permute_colours(lf, perm), permute_colours(gf, perm)
        mu, _ = enc(lf, gf, motor[idx])
        loss = model.layout_loss(mu, lf, layout_all[idx].to(dev)).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    if stage is not None:
        stage(1.0)
    return float(loss.detach())


def layout_targets(model: VPCNetwork, data: EpisodeSet) -> torch.Tensor | None:
    """Role-ordered initial block xy ``(N, 3, 2)`` (m) for the layout read-out (in block order
    for a ``role_inference`` model, whose encoder reads the places without the roles), or None
    when it is off.

    Raises:
        ConfigError: ``layout_weight > 0`` but the dataset stores no block poses.
    """
    if model.layout is None:
        return None
    if len(data.blocks0) != len(data):
        raise ConfigError(
            "layout_weight > 0 needs the episodes' block poses (episodes/<i>/blocks), which this dataset "
            "lacks; re-collect it with `vpc-stack collect` or set layout_weight=0"
        )
    goals = [BLOCK_ORDER] * len(data) if model.config.role_inference else data.goals
    return torch.from_numpy(role_targets(data.blocks0, goals))


def role_order_targets(model: VPCNetwork, data: EpisodeSet) -> torch.Tensor | None:
    """Each episode's goal order as an index into :data:`~vpc.model.layout.ROLE_ORDERS` ``(N,)``
    for a ``role_inference`` model (None otherwise)."""
    if not model.config.role_inference:
        return None
    return torch.tensor([role_order_index(g) for g in data.goals], dtype=torch.long)


def config_for_data(config: VPCConfig, data: EpisodeSet) -> VPCConfig:
    """Fill the config's data-derived fields from a training set."""
    if data.T <= config.prefix_len:
        raise ConfigError(f"episodes have {data.T} steps, not more than the observed prefix ({config.prefix_len})")
    ranges, sigma = encoding_from_data(data.joints, config.n_refs, config.motor_margin)
    return config.with_data(len(data), data.T, ranges, sigma)


def _epoch_seed(seed: int, epoch: int, rank: int = 0) -> int:
    return (int(seed) * 1_000_003 + epoch * 7919 + rank * 104_729) % (2**63 - 1)


@dataclass
class _Dist:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


def _init_distributed(device: str) -> tuple[_Dist, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if device not in ("cpu", "cuda"):
        raise ConfigError(f"unknown device {device!r}; use cpu or cuda")
    if device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for but no CUDA device is available; use --device cpu")
    if world <= 1:
        return _Dist(), torch.device(device if device == "cpu" else "cuda")
    d = _Dist(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    if device == "cuda":
        torch.cuda.set_device(d.local_rank)
        return d, torch.device("cuda", d.local_rank)
    return d, torch.device("cpu")


def _read_metrics(path: Path, upto: int) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in rows if r.get("epoch", 0) <= upto]


def run_config(out: str | Path) -> VPCConfig | None:
    """The config a run directory was trained with (its ``config.json``), where ``--resume``
    and ``--branch-from`` start; None where there is none (a new or empty directory:
    :func:`train` says what is missing)."""
    path = Path(out) / CONFIG_NAME
    if not path.is_file():
        return None
    try:
        return read_config_file(json.loads(path.read_text()), path.parent)
    except (json.JSONDecodeError, ConfigError) as e:
        raise RunDirError(f"{path} is not a readable run config ({e}); restore it from the commit that "
                          f"holds the run (git show REV:{path})") from None


def _check_counts(low: int = 1, **counts: int | None) -> None:
    """Every given count (``epochs=...``, ``threads=...``) is an int >= ``low`` (None: not given)."""
    for name, v in counts.items():
        if v is not None and (not isinstance(v, int) or v < low):
            raise ConfigError(f"--{name.replace('_', '-')} must be an integer >= {low}, not {v}")


def _check_run_dir(
    out: Path, config: VPCConfig, fingerprint: Fingerprint, resume: bool, epochs: int,
    branch: bool = False,
) -> dict[str, Any] | None:
    """Validate the run directory before anything is written; the checkpoint dict on resume.

    ``branch``: ``out`` is the source run of ``--branch-from``: same checks, except that the
    config may differ (the caller checks that the weights still fit).
    """
    flag = "--branch-from" if branch else "--resume"
    ck_path = out / CHECKPOINT_NAME
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{'--branch-from' if branch else '--out'} {out} exists and is not a directory")
    if not resume:
        if ck_path.exists():
            raise RunDirError(
                f"{out} already holds a trained run ({ck_path.name}); pass --resume to continue it "
                "or choose another --out"
            )
        return None
    if not ck_path.exists():
        raise RunDirError(f"--branch-from: {out} has no {CHECKPOINT_NAME} to branch from; train it first"
                          if branch else
                          f"--resume: {out} has no {CHECKPOINT_NAME} to resume; drop --resume to start a new run")
    ck = read_checkpoint(ck_path)
    trained_on = Fingerprint.from_dict(ck["fingerprint"])
    fp_diff = trained_on.diff(fingerprint, "episodes")
    if fp_diff and not branch:
        raise RunDirError(
            f"--resume: {out} was trained on other data ({'; '.join(fp_diff)}; run vs given); "
            "resume with the same --data, or --branch-from the run into another --out to go on with new episodes"
        )
    if fp_diff:
        _check_new_episodes(out, ck, trained_on, fingerprint, fp_diff)
    # the motor encoding is the run's own (:func:`_run_encoding`), whatever the data's ranges
    diff = VPCConfig.from_dict(ck["config"]).diff(config, ignore=ENCODING_FIELDS)
    if diff and not branch:
        raise RunDirError(
            f"--resume: {out} was trained with another config ({'; '.join(diff)}; run vs requested); "
            "--resume continues under the run's own config: drop the flags that differ, or --branch-from "
            "the run into another --out to train under the changed config"
        )
    if int(ck["epoch"]) > epochs:
        raise RunDirError(
            f"{flag}: {out} already has {ck['epoch']} epochs, more than --epochs {epochs}; --epochs is the "
            f"total, not the number to add: pass --epochs {int(ck['epoch']) + epochs} to train {epochs} more"
        )
    return ck


#: The config's data-derived motor encoding: fixed by a run's first epoch, kept by every resume and branch.
ENCODING_FIELDS = ("motor_range", "motor_sigma")


def _check_new_episodes(source: Path, ck: dict[str, Any], trained_on: Fingerprint, given: Fingerprint,
                        fp_diff: list[str]) -> None:
    """A branch onto other episodes than its source's (e.g. more scenes of the same task): allowed
    where the weights do not depend on which episodes they were: the same data format, and an
    amortised intention (free posteriors are one parameter row per training episode)."""
    fmt = trained_on.diff(given, "format")
    if fmt:
        raise RunDirError(f"--branch-from: {source} was trained on data of another format ({'; '.join(fmt)}; "
                          "run vs given); a model fits one format: collect the data in the source's format")
    if ck["config"].get("intention") == "free":
        raise RunDirError(f"--branch-from: {source} was trained on other episodes ({'; '.join(fp_diff)}; run vs "
                          "given) and its free posteriors are one parameter row per training episode; branch with "
                          "the same --data, or train an amortised run for new episodes")


def _run_encoding(cfg: VPCConfig, ck: dict[str, Any], ds: EpisodeSet, source: Path) -> VPCConfig:
    """``cfg`` (fitted to ``ds``) with the motor encoding (:data:`ENCODING_FIELDS`) of the run it continues: the
    network's motor layers are trained on those reference points, so a resume or a branch onto
    new episodes keeps them rather than refitting them to the data. The data's joints must lie
    within the span the reference points cover, ``[lo - m w, hi + m w]`` per joint (``m`` the
    run's ``motor_margin``, ``w = hi - lo``), else their codes would be clipped.

    Raises:
        RunDirError: a joint of the data outside that span (names the joint and the fix).
    """
    run = VPCConfig.from_dict(ck["config"])
    rng = np.asarray(run.motor_range, dtype=np.float64)
    w = rng[:, 1] - rng[:, 0]
    lo, hi = rng[:, 0] - run.motor_margin * w, rng[:, 1] + run.motor_margin * w
    dmin, dmax = np.asarray(cfg.motor_range, dtype=np.float64).T  # the data's own, fitted by config_for_data
    names = [str(n) for n in ds.attrs.get("joint_names", range(rng.shape[0]))]
    out = [f"{names[j]} [{dmin[j]:.3f}, {dmax[j]:.3f}] vs [{lo[j]:.3f}, {hi[j]:.3f}]"
           for j in range(rng.shape[0]) if dmin[j] < lo[j] or dmax[j] > hi[j]]
    if out:
        raise RunDirError(f"{source}: the data's joints leave the span of the run's motor encoding "
                          f"({'; '.join(out)}; data vs encoded); train a new run on this data")
    return cfg.replace(motor_range=run.motor_range, motor_sigma=run.motor_sigma)


#: The parts of the network a branch may re-initialise (``train(reinit=...)``): its output heads.
REINIT = ("attention_head", "motor_head")


def _branch(model: VPCNetwork, optimizer: torch.optim.Optimizer, ck: dict[str, Any], cfg: VPCConfig,
            source: Path, reinit: Sequence[str] = ()) -> list[str]:
    """Load the source run's weights and optimiser state into a branch with config ``cfg``; the
    learning rates and weight decays are the branch's; the submodules named in ``reinit`` keep
    their fresh initialisation (:func:`_reinit`). A source with weights only (an export) gives
    the branch fresh optimiser moments throughout. Returns the config changes."""
    changes = VPCConfig.from_dict(ck["config"]).diff(cfg)
    fresh_modules = {n: {k: v.clone() for k, v in getattr(model, n).state_dict().items()} for n in reinit}
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        first = str(e).splitlines()[1].strip() if len(str(e).splitlines()) > 1 else str(e)
        raise RunDirError(
            f"--branch-from {source}: the config change ({'; '.join(changes) or 'none'}) changes the network's "
            f"parameters ({first}); a branch may only change what keeps the weights (recipe, memory_init, "
            "...): start a new run for another architecture"
        ) from None
    fresh = {g["name"]: (g["base_lr"], g["weight_decay"]) for g in optimizer.param_groups}
    if ck.get("optimizer") is None:  # an export (weights only): every moment starts afresh
        changes.append("optimiser: started afresh (the source has weights only)")
    else:
        try:
            optimizer.load_state_dict(ck["optimizer"])
        except (ValueError, KeyError) as e:
            raise RunDirError(f"--branch-from {source}: its optimiser state does not fit this config ({e}); "
                              "start a new run") from None
    for g in optimizer.param_groups:
        g["base_lr"], g["weight_decay"] = fresh[g["name"]]
        g["lr"] = g["base_lr"]
    for name, state in fresh_modules.items():
        _reinit(getattr(model, name), state, optimizer)
    changes += [f"{name}: re-initialised" for name in fresh_modules]
    return changes


def _reinit(module: torch.nn.Module, state: dict[str, torch.Tensor], optimizer: torch.optim.Optimizer) -> None:
    """Put ``module`` back to its initial ``state`` and drop its parameters' optimiser moments
    (AdamW starts them afresh at the next step, as for a new parameter)."""
    module.load_state_dict(state)
    for p in module.parameters():
        optimizer.state.pop(p, None)


def restart_attention_head(model: VPCNetwork, optimizer: torch.optim.Optimizer, seed: int, epoch: int) -> None:
    """The config's ``attention_restart_epoch``: put the attention head back to a fresh
    initialisation (:class:`vpc.model.heads.AttentionHead`'s centred window; weights drawn from
    ``seed`` and ``epoch``, so every process and every resume draws the same) and drop its
    optimiser moments (:func:`_reinit`). The global random state is left as it was."""
    head = model.attention_head
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(_epoch_seed(seed, epoch) + 1)
        fresh = type(head)(head.net[0].in_features, head.net[0].out_features, head.min_zoom, head.max_zoom,
                           head.place)
    _reinit(head, fresh.to(head.net[0].weight.device).state_dict(), optimizer)


def _check_reinit(names: Sequence[str], branch_from: str | Path | None) -> tuple[str, ...]:
    """The submodule names a branch may re-initialise (:data:`REINIT`); one error naming the fix
    for an unknown name or for a re-initialisation without a branch."""
    names = tuple(names)
    if names and branch_from is None:
        raise RunDirError("--reinit re-initialises part of a branch: give --branch-from RUN (or drop --reinit)")
    bad = [n for n in names if n not in REINIT]
    if bad:
        raise RunDirError(f"--reinit {', '.join(bad)}: not a part a branch can re-initialise; choose from "
                          f"{', '.join(REINIT)}")
    return names


def train(
    data: str | Path | EpisodeSet,
    out: str | Path,
    config: VPCConfig,
    epochs: int,
    *,
    resume: bool = False,
    device: str = "cpu",
    seed: int = 0,
    progress: bool = True,
    checkpoint_every: int = 1,
    snapshot_every: int = 0,
    threads: int | None = None,
    probe: Callable[[VPCNetwork, int], dict[str, Any]] | None = None,
    probe_every: int = 0,
    branch_from: str | Path | None = None,
    reinit: Sequence[str] = (),
) -> TrainResult:
    """Train (or resume training) a VPC network and write the run directory.

    Args:
        data: the training dataset (path or loaded :class:`EpisodeSet`).
        out: the run directory (``checkpoint.pt``, ``config.json``, ``metrics.jsonl``).
        config: preset sizes and flags; the data-derived fields are filled here.
        epochs: the total number of epochs (with ``resume``: continue up to this many; a run
            that has as many already trains nothing, one that has more is refused).
        resume: continue the run in ``out`` (same config and data required).
        device: ``"cpu"`` or ``"cuda"``.
        seed: seeds the initial weights, the shuffling and the noise.
        progress: show a tqdm progress bar (rank 0).
        checkpoint_every: write the checkpoint every k epochs (and always after the last).
        snapshot_every: keep every k-th epoch's weights too (0: none), for :mod:`vpc.training.average`.
        threads: ``torch.set_num_threads`` (default: leave torch's choice; 1 per process under DDP on CPU);
            more than the cores (per process) is capped there, with a warning (:func:`vpc.hardware.thread_count`).
        probe: ``probe(model, epoch) -> row`` (e.g. :func:`executor.evaluation.probe.make_probe`: planning
            quality), called on rank 0 every ``probe_every`` epochs and after the last one, with
            the model in eval mode; its rows (plus ``epoch`` and ``probe_seconds``) go to
            ``RUN_DIR/probe.jsonl``, written with the checkpoint.
        branch_from: start the new run ``out`` from another run's last checkpoint (weights,
            optimiser state, epoch count, metrics and probe rows) under a changed ``config``
            (e.g. a recipe or ``memory_init`` change; not one that changes the parameters): a
            fine-tune whose history stays one line of epochs; on new episodes if amortised
            (:func:`_check_new_episodes`); ``RUN_DIR/branch.json`` says what changed. Not with ``resume``.
        reinit: with ``branch_from``, heads (:data:`REINIT`) that start the branch freshly
            initialised, their optimiser moments dropped (e.g. a saturated attention head).

    Warns (RuntimeWarning): the dataset has episodes marked unsuccessful (they are trained on).

    Raises:
        DatasetError, ConfigError, RunDirError: bad input; nothing is written.
        NonFiniteLossError: a NaN/inf loss or gradient; the last good checkpoint is kept.
    """
    _check_counts(epochs=epochs, checkpoint_every=checkpoint_every, threads=threads, batch_size=config.batch_size)
    _check_counts(0, snapshot_every=snapshot_every)
    d, dev = _start_processes(config, device, threads)
    ds = _training_data(data, config, d.main)
    cfg, out, source = config_for_data(config, ds), Path(out), None if branch_from is None else Path(branch_from)
    reinit = _check_reinit(reinit, branch_from)
    ck, cfg = _starting_checkpoint(out, source, cfg, ds, resume, epochs)
    torch.manual_seed(seed)
    model = VPCNetwork(cfg).to(dev)
    layout_all = layout_start(model, ds, warm_start=ck is None, seed=seed, progress=progress and d.main, world=d.world)
    run = _Run(out, cfg, ds, model, model, make_optimizer(model, cfg), layout_all, d, dev, seed)
    start = _restore(run, ck, source, reinit)
    if d.main:
        _write_start(run, source, start, progress)
    if d.world > 1:
        run.net = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[dev.index] if dev.type == "cuda" else None)
    if d.main and progress:
        _announce(run)
    bar = tqdm(total=(epochs - start) * math.ceil(len(ds) / cfg.batch_size), disable=not (progress and d.main),
               unit="batch", dynamic_ncols=True)
    try:
        _train_epochs(run, start, epochs, ck is not None, bar, probe, probe_every, checkpoint_every, snapshot_every)
    finally:
        bar.close()
        if d.world > 1 and dist.is_initialized():
            dist.barrier()
    return TrainResult(out, cfg, epochs, run.metrics, model, start)


def _announce(run: _Run) -> None:
    """Say on stderr what trains: the preset, its size, the data, the processes."""
    model, cfg, ds = run.model, run.cfg, run.ds
    err = model.motor_encoding.roundtrip_error().max().item()
    print(f"training {cfg.preset} preset ({model.num_parameters():,} parameters) on {len(ds)} episodes x "
          f"{ds.T} steps, batch {cfg.batch_size}, {run.d.world} process(es) on {run.dev}; motor round-trip error "
          f"<= {err:.1e} of range", file=sys.stderr)


@dataclass
class _Run:
    """What one :func:`train` call works on, in this process."""

    out: Path
    cfg: VPCConfig
    ds: EpisodeSet
    model: VPCNetwork
    net: torch.nn.Module  # the model, or its DistributedDataParallel wrapper
    optimizer: torch.optim.Optimizer
    layout_all: torch.Tensor | None
    d: _Dist
    dev: torch.device
    seed: int
    metrics: list[dict[str, Any]] = field(default_factory=list)
    probe_rows: list[dict[str, Any]] = field(default_factory=list)
    roles_all: torch.Tensor | None = None  # the goal orders of a role_inference model (role_order_targets)

    def __post_init__(self) -> None:
        self.roles_all = role_order_targets(self.model, self.ds)
    changes: list[str] = field(default_factory=list)  # a branch's config changes
    data_changes: list[str] = field(default_factory=list)  # a branch's new episodes (source vs branch)


def _start_processes(config: VPCConfig, device: str, threads: int | None) -> tuple[_Dist, torch.device]:
    """Join the process group (under torchrun), pick the device and the thread count; warn where
    ``autocast_bf16`` would be emulated."""
    d, dev = _init_distributed(device)
    if config.autocast_bf16 and dev.type == "cpu" and cpu_has_native_bf16() is False:
        warnings.warn("autocast_bf16 on a CPU without AMX-BF16 / AVX512-BF16: bfloat16 is emulated and "
                      "training runs several times slower than float32 (4.3x measured on an AVX2 CPU); "
                      "set autocast_bf16=false here", RuntimeWarning, stacklevel=3)
    if threads is not None:
        torch.set_num_threads(thread_count(threads, processes=d.world if dev.type == "cpu" else 1))
    elif d.world > 1 and dev.type == "cpu" and "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // d.world))
    return d, dev


def _training_data(data: str | Path | EpisodeSet, config: VPCConfig, main: bool) -> EpisodeSet:
    """The training set, checked against the config's image size; warns (on rank 0) about
    episodes marked unsuccessful."""
    ds = data if isinstance(data, EpisodeSet) else read_dataset(data, expect_image_size=config.image_size)
    if ds.image_size != config.image_size:
        raise ConfigError(f"dataset frames are {ds.image_size}x{ds.image_size}; the model needs {config.image_size}")
    failed = [name for name, ok in zip(ds.names, ds.success) if not ok]
    if failed and main:
        warnings.warn(f"dataset {ds.path}: {len(failed)} of {len(ds)} episode(s) are marked unsuccessful "
                      f"(success=False: episode(s) {', '.join(failed[:5])}{', ...' if len(failed) > 5 else ''}); "
                      "training imitates them like the successful demonstrations; re-collect the data "
                      "(vpc-stack collect keeps successful episodes only)", RuntimeWarning, stacklevel=3)
    return ds


def _starting_checkpoint(out: Path, source: Path | None, cfg: VPCConfig, ds: EpisodeSet, resume: bool,
                         epochs: int) -> tuple[dict[str, Any] | None, VPCConfig]:
    """The checkpoint training continues from (``out``'s on resume, ``source``'s for a branch;
    None for a new run) and the config to train under (with the checkpoint's motor encoding,
    :func:`_run_encoding`); every run directory is checked before anything is written."""
    if source is not None and resume:
        raise RunDirError("--branch-from starts a new run from another one; drop --resume (or --branch-from)")
    ck = _check_run_dir(out, cfg, ds.fingerprint, resume, epochs)
    if source is not None:
        if source.resolve() == out.resolve():
            raise RunDirError(f"--branch-from {source} is --out itself; choose another --out for the branch")
        ck = _check_run_dir(source, cfg, ds.fingerprint, True, epochs, branch=True)
    return ck, (cfg if ck is None else _run_encoding(cfg, ck, ds, out if source is None else source))


def warm_starts(model: VPCNetwork) -> bool:
    """Whether the model's config asks for the encoder's supervised warm start (an encoder, a
    layout read-out and ``layout_pretrain_steps > 0``)."""
    return (model.config.layout_pretrain_steps > 0 and model.intention.encoder is not None
            and model.layout is not None)


def layout_start(model: VPCNetwork, ds: EpisodeSet, warm_start: bool, seed: int,
                 progress: bool, world: int = 1) -> torch.Tensor | None:
    """The layout read-out's targets (None when it is off), with the read-out fitted to them;
    the encoder's supervised warm start where the config asks for one (:func:`warm_starts`)
    and ``warm_start`` (a fresh run, not a resumed one). What ``train`` runs before its first
    epoch, and what ``bench/warm_start.py`` measures.

    Raises:
        ConfigError: a config that warm-starts, in ``world > 1`` processes (it runs in one).
    """
    if world > 1 and warm_starts(model):
        raise ConfigError("layout_pretrain_steps runs in one process; train without torchrun, or set it to 0")
    cfg = model.config
    layout_all = layout_targets(model, ds)
    if layout_all is not None:
        model.layout.fit(layout_all)
    if warm_starts(model) and warm_start:
        pretrain_layout(model, ds, layout_all, cfg.layout_pretrain_steps, cfg.layout_pretrain_lr, seed, progress)
    return layout_all


def _restore(run: _Run, ck: dict[str, Any] | None, source: Path | None, reinit: Sequence[str] = ()) -> int:
    """Load the checkpoint's weights and optimiser state (a branch's under its own rates, its
    ``reinit`` parts fresh) and the committed metrics and probe rows; the epochs done."""
    if ck is None:
        return 0
    if source is not None:
        run.changes = _branch(run.model, run.optimizer, ck, run.cfg, source, reinit)
        run.data_changes = Fingerprint.from_dict(ck["fingerprint"]).diff(run.ds.fingerprint, "episodes")
    else:
        if ck.get("optimizer") is None:
            raise RunDirError(f"--resume {run.out}: its checkpoint has weights only (an export, no optimiser "
                              f"state), so it cannot be resumed; branch from it instead (--branch-from {run.out} "
                              "--out NEW_RUN), which starts the optimiser afresh")
        run.model.load_state_dict(ck["model"])
        run.optimizer.load_state_dict(ck["optimizer"])
    start = int(ck["epoch"])
    history = run.out if source is None else source
    run.metrics = _read_metrics(history / METRICS_NAME, start)
    run.probe_rows = _read_metrics(history / PROBE_NAME, start)
    return start


def _write_rows(path: Path, rows: list[dict[str, Any]]) -> None:
    atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in rows))


def _write_start(run: _Run, source: Path | None, start: int, progress: bool) -> None:
    """Rank 0: create the run directory and write its config; a branch also gets its source's
    history and a first checkpoint, and ``branch.json``."""
    out = run.out
    out.mkdir(parents=True, exist_ok=True)
    remove_stale_tmp(out)  # left by a kill during a write
    atomic_write_json(out / CONFIG_NAME, config_file_dict(run.cfg))
    if source is None:
        return
    atomic_write_json(out / BRANCH_NAME, {"from": str(source), "epoch": start, "config_changes": run.changes,
                                          "data_changes": run.data_changes})
    _write_rows(out / METRICS_NAME, run.metrics)
    if run.probe_rows:
        _write_rows(out / PROBE_NAME, run.probe_rows)
    save_checkpoint(out / CHECKPOINT_NAME, run.model, run.cfg, run.ds.fingerprint, start, run.optimizer, run.seed)
    if progress:
        print(f"branch of {source} at epoch {start}; config changes (source vs branch): "
              f"{'; '.join(run.changes) or 'none'}"
              + (f"; on other episodes ({'; '.join(run.data_changes)}), under the source's motor encoding"
                 if run.data_changes else ""), file=sys.stderr)


def _train_epochs(run: _Run, start: int, epochs: int, has_checkpoint: bool, bar: tqdm,
                  probe: Callable[[VPCNetwork, int], dict[str, Any]] | None, probe_every: int,
                  checkpoint_every: int, snapshot_every: int = 0) -> None:
    """Epochs ``start`` .. ``epochs - 1``: each appends its metrics row; the probe, the weight
    snapshot and the checkpoint (metrics first: the checkpoint's epoch commits them) follow on
    their schedule."""
    model, out, d = run.model, run.out, run.d
    motor_all = model.encode_joints(torch.from_numpy(run.ds.joints).to(run.dev)).cpu()
    saved = start if has_checkpoint else None
    restart = run.cfg.attention_restart_epoch
    if d.main and restart >= max(epochs, start) and restart > 0:
        warnings.warn(f"attention_restart_epoch={restart} is not below --epochs {epochs}: the attention head does "
                      f"not restart in this run; train to more than {restart} epochs", UserWarning, stacklevel=3)
    for epoch in range(start, epochs):
        if epoch == restart > 0:
            restart_attention_head(model, run.optimizer, run.seed, epoch)
            if d.main and not bar.disable:
                bar.write(f"epoch {epoch + 1}: the attention head starts afresh (attention_restart_epoch={epoch})")
        try:
            row = _train_epoch(run, motor_all, epoch, epochs, bar)
        except NonFiniteLossError as e:
            kept = (f"the last good checkpoint (epoch {saved}) is kept in {out / CHECKPOINT_NAME}"
                    if saved is not None else "no checkpoint had been written yet")
            raise NonFiniteLossError(
                f"{e}; training stopped, {kept}; lower the learning rate (--set lr=...) or check the data"
            ) from None
        run.metrics.append(row)
        done = epoch + 1
        if probe is not None and d.main and probe_every > 0 and (done % probe_every == 0 or done == epochs):
            t_probe = time.perf_counter()
            model.eval()
            prow = dict(probe(model, done))
            model.train()
            prow.update(epoch=done, probe_seconds=time.perf_counter() - t_probe,
                        train_seconds=sum(r["seconds"] for r in run.metrics))
            run.probe_rows.append(prow)
            _write_rows(out / PROBE_NAME, run.probe_rows)
        if d.main and snapshot_every > 0 and done % snapshot_every == 0:
            snap = snapshot_path(out, done)
            snap.parent.mkdir(exist_ok=True)
            save_checkpoint(snap, model, run.cfg, run.ds.fingerprint, done, None, run.seed)
        if done % checkpoint_every == 0 or done == epochs:
            if d.main:
                _write_rows(out / METRICS_NAME, run.metrics)
                save_checkpoint(out / CHECKPOINT_NAME, model, run.cfg, run.ds.fingerprint, done, run.optimizer,
                                run.seed)
            saved = done


def _train_epoch(run: _Run, motor_all: torch.Tensor, epoch: int, epochs: int, bar: tqdm) -> dict[str, Any]:
    """One epoch over the shuffled training set (this process's share of every batch); its
    metrics row (losses averaged over all processes' sequences)."""
    cfg, ds, d, dev = run.cfg, run.ds, run.d, run.dev
    run.net.train()
    N, T, B = len(ds), ds.T, cfg.batch_size
    perm = torch.randperm(N, generator=torch.Generator().manual_seed(_epoch_seed(run.seed, epoch)))
    torch.manual_seed(_epoch_seed(run.seed, epoch, d.rank))  # the intention's noise
    sums = torch.zeros(7, dtype=torch.float64)  # loss, vision, motor, kl, sequences, layout, central
    t0 = time.perf_counter()
    teacher, colour = cfg.teacher_weight_at(epoch), cfg.colour_weight_at(epoch)
    batches = math.ceil(N / B)
    lr_factor = 1.0
    bar.set_description(f"epoch {epoch + 1}/{epochs}")
    for b, start in enumerate(range(0, N, B)):
        batch = perm[start : start + B]
        if d.world > 1:
            if len(batch) < d.world:
                bar.update(1)
                continue  # every process needs a share
            batch = batch[d.rank :: d.world]
        idx = batch.sort().values
        lr_factor = set_learning_rate(run.optimizer, cfg, epoch * batches + b)
        losses = _train_step(run, idx, motor_all, teacher, colour, f"epoch {epoch + 1}, batch {b + 1}",
                             hue_seed=(_epoch_seed(run.seed, epoch, d.rank) * 1000 + b) % (2**63 - 1))
        n = len(idx)
        lb = 0.0 if losses.layout is None else losses.layout.item()
        lg = 0.0 if losses.central is None else losses.central.item()
        sums += torch.tensor([losses.loss.item() * n, losses.vision.item() * n, losses.motor.item() * n,
                              losses.kl.item() * n, n, lb * n, lg * n], dtype=torch.float64)
        elapsed = time.perf_counter() - t0
        bar.update(1)
        bar.set_postfix(loss=f"{sums[0].item() / sums[4].item():.4g}",
                        steps_s=f"{sums[4].item() * T * d.world / max(elapsed, 1e-9):.0f}", refresh=False)
    if d.world > 1:
        sums_dev = sums.to(dev)
        dist.all_reduce(sums_dev)
        sums = sums_dev.cpu()
    seconds = time.perf_counter() - t0
    n = max(sums[4].item(), 1.0)
    row = {
        "epoch": epoch + 1,
        "loss": sums[0].item() / n,
        "vision": sums[1].item() / n,
        "motor": sums[2].item() / n,
        "kl": sums[3].item() / n,
        "seconds": seconds,
        "seq_steps_per_s": sums[4].item() * T / max(seconds, 1e-9),
        "sequences": int(sums[4].item()),
        "processes": d.world,
        "updates": (epoch + 1) * batches,
        "teacher_weight": teacher,
        "colour_weight": colour,
        "lr_factor": lr_factor,
    }
    if run.layout_all is not None:
        row["layout"] = sums[5].item() / n
    if cfg.central_weight > 0:
        row["central"] = sums[6].item() / n
    return row


def _train_step(run: _Run, idx: torch.Tensor, motor_all: torch.Tensor, teacher: float, colour: float,
                where: str, hue_seed: int = 0) -> Losses:
    """One update on the sequences ``idx``: the loss, its backward pass, the gradient-norm clip
    and the optimiser step; a non-finite loss or gradient (on any process) stops it first.
    With ``hue_jitter_deg`` the network sees hue-jittered frames (angles drawn from
    ``hue_seed``, so a resume draws the same) and the encoder the recorded ones."""
    cfg, dev = run.cfg, run.dev
    frames = frames_to_tensor(run.ds.images[idx.numpy()]).to(dev, non_blocking=True)
    recorded = None
    if cfg.hue_jitter_deg > 0:
        gen = torch.Generator().manual_seed(hue_seed)
        theta = (torch.rand(len(idx), generator=gen) * 2 - 1) * cfg.hue_jitter_deg
        recorded, frames = frames, jitter_hue(frames, theta)
    motor = motor_all[idx].to(dev, non_blocking=True)
    layout = None if run.layout_all is None else run.layout_all[idx].to(dev)
    with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cfg.autocast_bf16):
        losses = run.net(frames, motor, idx.to(dev), layout, teacher, colour, recorded,
                         None if run.roles_all is None else run.roles_all[idx])
    run.optimizer.zero_grad(set_to_none=True)
    losses.loss.backward()
    grad_norm = torch.nn.utils.clip_grad_norm_(run.model.parameters(), cfg.grad_clip)
    finite = torch.tensor(float(torch.isfinite(losses.loss) and torch.isfinite(grad_norm)), device=dev)
    if run.d.world > 1:
        dist.all_reduce(finite, op=dist.ReduceOp.MIN)
    if finite.item() < 1:
        raise NonFiniteLossError(
            f"non-finite loss or gradient at {where} "
            f"(loss {losses.loss.item():.4g}, vision {losses.vision.item():.4g}, motor {losses.motor.item():.4g}, "
            f"kl {losses.kl.item():.4g})"
        )
    run.optimizer.step()
    return losses
