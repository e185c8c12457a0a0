"""vpc: the variational predictive-coding network of Jung, Matsumoto & Tani (IROS 2019).

Goal-directed visuomotor planning with a dual-stream (dorsal / ventral) network, visual
attention through a spatial transformer, a background (working) memory and a latent
intention inferred by error regression. This package knows tensors and the dataset format,
nothing about MuJoCo or Pinocchio.

The paper, part by part, and where each part lives (equation and figure numbers are the
paper's)::

    dorsal and ventral streams (visual ConvLSTM     model/streams.py, model/convlstm.py,
      + motor LSTM pathways, deconvolution heads)     model/deconv.py, model/resample.py
    visual attention (spatial transformer)          model/stn.py; its head in model/heads.py
    visual working memory, eqs. 13-16               model/memory.py
    the integration of the two streams              model/integration.py
    one time step, rollouts, the initial state      model/network.py
    motor prediction (softmax motor encoding)       model/motor.py; its head in model/heads.py
    the intention s0: prior, posterior, KL          model/intention.py
    training (L_v + L_m + beta KL)                  training/loop.py
    goal-directed planning by error regression      planning/ (problem.py: the loss L_p,
                                                      search.py, protocol.py, plan.py, simulate.py)
    the evaluation of planning (test episodes       evaluation/evaluate.py, evaluation/metrics.py
      planned from their first Tg steps and goal
      image; seen / unseen goal combos)
    mental simulation and motor plots, Figs. 3-4    evaluation/figures.py

Not from the paper: the amortised intention encoders (model/intention.py, model/role_encoder.py;
the paper's free posteriors are ``intention="free"``) and the layout read-out (model/layout.py);
config.py says which fields and values are the paper's. Shared by all of them: config.py (the
config and its presets), data.py (the HDF5 dataset format and its fingerprints), errors.py,
files.py (atomic writes for the whole project), synthetic.py (small datasets for tests and
benchmarks), cli.py (the ``train``, ``plan`` and ``eval`` subcommands of ``vpc-stack``),
model/checkpoint.py (saving, and :func:`load`), model/migrate.py (upgrading saved runs of
older formats), training/export.py (a run's weights for
shipping).

Quick start::

    import vpc
    cfg = vpc.VPCConfig.from_preset("tiny")
    vpc.train("data/train.h5", "runs/tiny", cfg, epochs=5)
    model, config = vpc.load("runs/tiny")
    p = vpc.plan(model, frames[:5], joints[:5], goal_image)   # error regression -> vpc.Plan
"""

from .config import PRESETS, VPCConfig
from .data import EpisodeSet, Fingerprint, frames_to_tensor, read_dataset, tensor_to_frames
from .errors import (
    CheckpointError,
    ConfigError,
    DatasetError,
    NonFiniteLossError,
    RunDirError,
    UnmigratableRunError,
    VPCError,
)
from .model import (
    Gaussian,
    Intention,
    LoadedRun,
    Losses,
    Rollout,
    SparseMotorEncoding,
    VPCNetwork,
    kl_normal,
    load,
    save_checkpoint,
)
from .planning import Plan, PlanningError, Protocol, episode_seeds, paper_protocol, plan, plan_batch, simulate
from .training import TrainResult, train

__all__ = [
    "PRESETS",
    "CheckpointError",
    "ConfigError",
    "DatasetError",
    "EpisodeSet",
    "Fingerprint",
    "Gaussian",
    "Intention",
    "LoadedRun",
    "Losses",
    "NonFiniteLossError",
    "Plan",
    "PlanningError",
    "Rollout",
    "RunDirError",
    "SparseMotorEncoding",
    "TrainResult",
    "UnmigratableRunError",
    "VPCConfig",
    "VPCError",
    "VPCNetwork",
    "episode_seeds",
    "frames_to_tensor",
    "kl_normal",
    "load",
    "plan",
    "plan_batch",
    "read_dataset",
    "save_checkpoint",
    "simulate",
    "tensor_to_frames",
    "train",
]
