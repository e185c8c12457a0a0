r"""The planning problem of N episodes and its loss L_p (the paper's planning loss).

.. math::

    L_p = \sum_{t=k}^{T_g - 1} (L^w_{v,t} + L_{m,t}) \;+\; L^w_{v,T_e} \;+\; \beta\, \mathrm{KL}(q \,\|\, p),
    \qquad L^w_{v,t} = \sum_{px} (1 + \lambda_c\, r_{px}(\tilde v_t))\, e_{t,px}

with :math:`e_{t,px}` the per-pixel vision error of training (:meth:`VPCNetwork.pixel_errors`),
:math:`r` the chroma ramp of the target image (:func:`vpc.model.pixel_weight.colour_weights`,
0 on the table and the arm, 1 on the blocks), :math:`\lambda_c` the protocol's
``colour_weight`` (0: the paper's loss), :math:`L_{m,t}` as in training, :math:`T_e = T - 1`,
:math:`k` = :attr:`VPCNetwork.loss_start` (1 for a model trained with ``observe_prefix``, whose
first frame is an input, not a prediction; 0 paper-exact) and :math:`p` the learned prior. The
goal term compares both the predicted frame and the peripheral image at :math:`T_e` with the
goal image. A model trained with ``observe_prefix`` is fed the observed prefix for
:math:`t < T_g` here too (:meth:`VPCNetwork.rollout`).

Each vision term is kept in two parts, the plain sum (``*_vision``) and its block part
:math:`\sum_{px} r_{px} e_{t,px}` (``*_colour``), so that :math:`L_p` of any
:math:`\lambda_c` and :math:`\beta` is a sum of recorded terms (:func:`total`; the planning-loss
bench ranks plans under many of them from one set of rollouts).

Only the steps the loss reads are kept in the rollouts of the search (:func:`loss_steps`):
the prefix :math:`k..T_g-1` and :math:`T_e`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ..data import frames_to_tensor
from ..errors import PlanningError
from ..model.network import Rollout, VPCNetwork
from ..model.pixel_weight import colour_weights
from .protocol import Protocol

#: The rollout fields the planning loss needs.
PLAN_LOSS_FIELDS = ("frame", "peripheral", "motor_logp")


@dataclass
class Problem:
    """Targets of N episodes, on the model's device."""

    obs_frames: Tensor  # (N, Tg, 3, H, W)
    obs_motor: Tensor  # (N, Tg, J, K)
    goal: Tensor  # (N, 3, H, W)
    steps: int
    prefix_len: int
    loss_start: int
    beta: float
    colour_weight: float = 0.0
    obs_ramp: Tensor = field(init=False)  # (N, Tg, 1, H, W) chroma ramp r of the observed frames
    goal_ramp: Tensor = field(init=False)  # (N, 1, H, W) that of the goal images

    def __post_init__(self) -> None:
        self.obs_ramp = colour_weights(self.obs_frames, 1.0) - 1
        self.goal_ramp = colour_weights(self.goal, 1.0) - 1

    @property
    def N(self) -> int:
        return self.obs_frames.shape[0]


def _images(name: str, x: Any, size: int, ndim: int) -> np.ndarray:
    if isinstance(x, Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    shape = ("T", size, size, 3) if ndim == 4 else (size, size, 3)
    if x.dtype != np.uint8:
        raise PlanningError(
            f"{name} must be uint8 images of shape {shape} (the dataset's layout), got dtype {x.dtype}; "
            "convert with vpc.tensor_to_frames or np.uint8"
        )
    if x.ndim != ndim or x.shape[-3:] != (size, size, 3):
        raise PlanningError(f"{name} must have shape {shape} for this model, got {x.shape}")
    return x


def _joints(joints: Any, n_joints: int) -> np.ndarray:
    if isinstance(joints, Tensor):
        joints = joints.detach().cpu().numpy()
    try:
        j = np.asarray(joints, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise PlanningError(f"joints must be a numeric (T, {n_joints}) array ({e})") from e
    if j.ndim != 2 or j.shape[1] != n_joints:
        raise PlanningError(f"joints must have shape (T, {n_joints}), got {j.shape}")
    if not np.isfinite(j).all():
        raise PlanningError("joints contain non-finite values")
    return j


def prepare(
    model: VPCNetwork,
    frames: Sequence[Any],
    joints: Sequence[Any],
    goals: Sequence[Any],
    protocol: Protocol,
) -> tuple[Problem, Protocol]:
    """Validate the inputs and the protocol; the :class:`Problem` and the resolved protocol."""
    if not isinstance(model, VPCNetwork):
        raise PlanningError(f"model must be a VPCNetwork (e.g. vpc.load(run).model), not {type(model).__name__}")
    cfg = model.config
    if not (len(frames) == len(joints) == len(goals)) or len(frames) == 0:
        raise PlanningError("give one set of frames, joints and goal image per episode (and at least one)")
    p = protocol.resolved(model)
    S = cfg.image_size
    fr = [_images("frames", f, S, 4) for f in frames]
    js = [_joints(j, cfg.n_joints) for j in joints]
    gs = [_images("goal_image", g, S, 3) for g in goals]
    for f, j in zip(fr, js):
        p.validate(model, f.shape[0], j.shape[0])
    Tg = p.prefix_len
    dev = next(model.parameters()).device
    obs_frames = frames_to_tensor(np.stack([f[:Tg] for f in fr])).to(dev)
    with torch.no_grad():
        obs_motor = model.encode_joints(torch.from_numpy(np.stack([j[:Tg] for j in js])).to(dev))
    goal = frames_to_tensor(np.stack(gs)).to(dev)
    return Problem(obs_frames, obs_motor, goal, p.steps, Tg, model.loss_start, p.beta, p.colour_weight), p


def loss_steps(pb: Problem) -> list[int]:
    """The steps L_p reads: the prefix k..Tg-1 and the goal step Te = T - 1."""
    return sorted(set(range(pb.loss_start, pb.prefix_len)) | {pb.steps - 1})


def generate(
    model: VPCNetwork, s0: Tensor, pb: Problem, episode: Tensor, record: Any, loss_only: bool = False
) -> Rollout:
    """Rollouts of s0 ``(B, S)``, each after the prefix of its episode ``episode`` ``(B,)``.
    ``loss_only`` keeps only the steps of :func:`loss_steps` (the search's passes)."""
    keep = loss_steps(pb) if loss_only else None
    if model.config.observe_prefix:
        return model.rollout(
            s0, pb.steps, pb.obs_frames[episode], pb.obs_motor[episode], record=record, keep_steps=keep
        )
    return model.rollout(s0, pb.steps, record=record, keep_steps=keep)


def prediction_steps(ro: Rollout, a: int, b: int) -> Rollout:
    """The predictions L_p reads (frame, peripheral, motor) of the rollout's time steps
    ``a..b-1``; the other fields None."""
    return Rollout(
        frame=ro.frame[:, a:b], peripheral=ro.peripheral[:, a:b], central=None, write_mask=None,
        background=None, read_memory=None, foreground=None, attention=None,
        motor_logp=ro.motor_logp[:, a:b], inputs=None, input_motor=None,
    )


def loss_terms(ro: Rollout, pb: Problem, episode: Tensor) -> dict[str, Tensor]:
    """Per-rollout planning-loss terms ``(B,)`` (without the KL), from a whole rollout or one
    that kept only the :func:`loss_steps`: ``prefix_vision``, ``prefix_colour``,
    ``prefix_motor``, ``goal_vision`` and ``goal_colour`` (module docstring)."""
    k, Tg = pb.loss_start, pb.prefix_len
    steps = loss_steps(pb)
    pos = (lambda t: t) if ro.frame.shape[1] == pb.steps else steps.index  # noqa: E731
    terms: dict[str, Tensor] = {}
    if Tg > k:
        a, b = pos(k), pos(Tg - 1) + 1
        sub = prediction_steps(ro, a, b)
        err = VPCNetwork.pixel_errors(sub, pb.obs_frames[episode, k:Tg])
        terms["prefix_vision"] = err.sum((1, 2, 3, 4))
        terms["prefix_colour"] = (pb.obs_ramp[episode, k:Tg] * err).sum((1, 2, 3, 4))
        terms["prefix_motor"] = VPCNetwork.motor_kl(sub, pb.obs_motor[episode, k:Tg]).sum(1)
    else:
        zero = ro.frame.new_zeros(ro.frame.shape[0])
        terms["prefix_vision"], terms["prefix_colour"], terms["prefix_motor"] = zero, zero, zero
    goal = pb.goal[episode]
    err = (ro.frame[:, -1] - goal) ** 2 + (ro.peripheral[:, -1] - goal) ** 2
    terms["goal_vision"] = err.sum((1, 2, 3))
    terms["goal_colour"] = (pb.goal_ramp[episode] * err).sum((1, 2, 3))
    return terms


def total(terms: dict[str, Tensor], kl: Tensor, beta: float, colour_weight: float = 0.0) -> Tensor:
    """L_p from its terms and the KL (module docstring): ``beta`` the KL weight, ``colour_weight``
    lambda_c of the block pixels in both vision terms."""
    vision = terms["prefix_vision"] + terms["goal_vision"]
    if colour_weight:
        vision = vision + colour_weight * (terms["prefix_colour"] + terms["goal_colour"])
    return vision + terms["prefix_motor"] + beta * kl


def sample_losses(model: VPCNetwork, pb: Problem, s0: Tensor, kl: Tensor) -> Tensor:
    """L_p of every sample ``s0`` ``(N, R, S, D)`` -> ``(N, R, S)``, all in one forward pass
    (with the graph when ``s0`` has one)."""
    N, R, S, D = s0.shape
    episode = torch.arange(N, device=s0.device)[:, None, None].expand(N, R, S).reshape(-1)
    kl_all = kl[:, :, None].expand(N, R, S).reshape(-1)
    ro = generate(model, s0.reshape(-1, D), pb, episode, PLAN_LOSS_FIELDS, loss_only=True)
    return total(loss_terms(ro, pb, episode), kl_all, pb.beta, pb.colour_weight).reshape(N, R, S)


def restart_losses(model: VPCNetwork, pb: Problem, s0: Tensor, kl: Tensor) -> Tensor:
    """L_p of one sample per restart ``s0`` ``(N, R, D)`` -> ``(N, R)``."""
    return sample_losses(model, pb, s0[:, :, None], kl)[..., 0]
