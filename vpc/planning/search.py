"""Error regression of the intention (the paper's planning): :func:`plan` and :func:`plan_batch`.

Only the intention (mu, sigma) of s0 is optimised, by Adam, with the network's weights frozen.
Every epoch of a restart draws ``samples`` s0 = mu + eps sigma; the one with the lowest L_p
(:mod:`vpc.planning.problem`) drives that restart's update.

**The plan is the best of everything the search evaluated.** The start's mean s0 = mu_0 is
evaluated first and is a candidate like every sample: the plan is the lowest-L_p s0 among the
start's mean and all samples of all epochs and restarts (ties keep the earlier one). So
L_p(plan) <= L_p(start) always, and a search that finds nothing better returns its start
(``best_epoch = -1``). ``start_loss`` is L_p of the start's mean, ``loss`` that of the plan.

Where it starts: the prior (``intention="free"``, the paper), or the amortised encoder's output
for (observed prefix, goal image) (``intention="amortised"``: semi-amortised inference). Every
stochastic restart starts at that same (mu, sigma) (the samples make them differ); a
deterministic model's restarts 1..R-1 start at mu + N(0, 1) noise, restart 0 at mu itself.
With ``epochs=0`` the plan is the start's mean, evaluated once.

``anchor`` (:class:`Protocol`): the search's objective becomes L_p(s0) + lambda_a KL(q || q_start),
q_start its start, so that the refinement stays near the intention it starts from; every
comparison above (the start's mean, with KL 0, included) is under that objective.

``role_orders`` (:class:`Protocol`): before the search, the start's mean and its 5 role orders
(:meth:`vpc.model.network.VPCNetwork.role_orders`) are evaluated under L_p, and the lowest is
the start of every restart (and the first candidate). ``start_loss`` stays the start's own mean's;
the plan's protocol records the order chosen (``role_order``, e.g. ``[0, 2, 1]``: middle and
top swapped).

One epoch is one of two passes:

- the winners' pass: one forward pass over all episodes x restarts x samples without a graph
  (the selection), then a forward + backward pass over the R winners only: the gradient of the
  "lowest sample drives the update" objective (back-propagating through all R x S rollouts,
  masked to the winners, gives the same gradient) at a fraction of the memory and time;
- one sample per restart (a deterministic model, or ``samples=1``): no selection.

Several episodes can be planned in one batch (:func:`plan_batch`), which is what ``vpc-stack
eval`` does. **A plan does not depend on its batch:** each episode draws its noise from a
generator of its own seed (``s + n`` for episode n of a batch planned with ``seed=s``, or the
n-th of a sequence of seeds), so it is the plan of that episode planned alone with that seed, up
to floating-point rounding. The evaluations key the seed by the dataset's episode index
(:func:`episode_seeds`), so a batched and an executed evaluation plan each episode alike.
"""

from __future__ import annotations

import contextlib
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Unpack

import numpy as np
import torch
from torch import Tensor

from ..model.checkpoint import LoadedRun
from ..errors import PlanningError
from ..model.intention import Gaussian
from ..model.layout import ROLE_ORDERS
from ..model.network import VPCNetwork
from .plan import Plan
from .problem import Problem, generate, loss_terms, prepare, restart_losses, sample_losses
from .protocol import Protocol, ProtocolFields


class SearchOptions(ProtocolFields, total=False):
    """The keywords of :func:`plan` and :func:`plan_batch` besides ``protocol``."""

    seed: int | Sequence[int]
    progress: bool
    callback: Callable[[int, float], None] | None


def plan(
    model: VPCNetwork | LoadedRun,
    frames: np.ndarray,
    joints: np.ndarray,
    goal_image: np.ndarray,
    protocol: Protocol | None = None,
    **options: Unpack[SearchOptions],
) -> Plan:
    """Plan one episode: :func:`plan_batch` of one (its arguments, its :class:`Plan`)."""
    return plan_batch(model, [frames], [joints], [goal_image], protocol, **options)[0]


def plan_batch(
    model: VPCNetwork | LoadedRun,
    frames: Sequence[np.ndarray],
    joints: Sequence[np.ndarray],
    goal_images: Sequence[np.ndarray],
    protocol: Protocol | None = None,
    *,
    seed: int | Sequence[int] = 0,
    progress: bool = False,
    callback: Callable[[int, float], None] | None = None,
    **fields: Unpack[ProtocolFields],
) -> list[Plan]:
    """Plan N visuomotor sequences, each starting like its ``frames``/``joints`` and ending at its
    goal image, in one batch of N x restarts x samples rollouts per epoch. The episodes are
    planned independently: the result equals N calls of :func:`plan` up to floating-point
    rounding and the draw of the noise.

    Args:
        model: a trained :class:`VPCNetwork` (``vpc.load(run).model``, or the :class:`LoadedRun`
            itself); its weights are not changed.
        frames: per episode the observed frames, uint8 ``(P, H, W, 3)`` with P >= Tg (only the
            first Tg are used).
        joints: per episode the observed joint readings ``(P, 8)`` (rad; gripper opening in m).
        goal_images: per episode the goal, uint8 ``(H, W, 3)``; compared with the predicted frame
            at Te = T - 1.
        protocol: the numbers of the search (default :class:`Protocol`: the paper's, with the
            epochs of :func:`~vpc.planning.protocol.default_epochs`).
        seed: seeds the samples, per episode (the plans are reproducible and independent of
            the batch): an int ``s`` seeds episode n with ``s + n``; a sequence gives each
            episode its own seed (:func:`episode_seeds`).
        progress: show a tqdm bar with the epoch and the mean over episodes of the best loss.
        callback: called as ``callback(epoch, mean best loss)`` after every epoch (from 1).
        **fields: :class:`Protocol` fields that replace ``protocol``'s (``epochs=10``).

    Returns:
        One :class:`Plan` per episode, of the lowest-loss intention found.

    Raises:
        PlanningError: wrong image size/dtype, Tg larger than the given prefix or not shorter than
            the sequence, non-finite joints, non-positive or unknown protocol numbers.
    """
    t_start = time.perf_counter()
    if isinstance(model, LoadedRun):
        model = model.model
    pb, p = prepare(model, frames, joints, goal_images, (protocol or Protocol()).with_fields(**fields))
    was_training = model.training
    model.eval()
    frozen = [q for q in model.parameters() if q.requires_grad]
    for q in frozen:
        q.requires_grad_(False)
    try:
        return _search(model, pb, p, seed, progress, callback, t_start)
    finally:
        for q in frozen:
            q.requires_grad_(True)
        model.train(was_training)


# ---------------------------------------------------------------------------- one epoch's passes
@dataclass
class _Step:
    """What one epoch's pass gives, per episode n and restart r."""

    loss: Tensor  # (N, R) L_p of the winners, with the graph to (mu, raw)
    s0: Tensor  # (N, R, D) the winners
    sample_losses: Tensor  # (N, R, S) L_p of every sample, no graph


def _winners_pass(model: VPCNetwork, pb: Problem, q: Gaussian, eps: Tensor, kl: Tensor) -> _Step:
    """Select without a graph, then forward + backward through the R winners only."""
    N, R, _, D = eps.shape
    with torch.no_grad():
        losses = sample_losses(model, pb, q.mu[:, :, None] + eps * q.sigma[:, :, None], kl)
    winner = losses.argmin(-1)  # (N, R)
    eps_w = torch.gather(eps, 2, winner[..., None, None].expand(N, R, 1, D))[:, :, 0]
    s0_w = q.mu + eps_w * q.sigma  # differentiable
    return _Step(restart_losses(model, pb, s0_w, kl), s0_w, losses)


def _single_pass(model: VPCNetwork, pb: Problem, q: Gaussian, eps: Tensor, kl: Tensor) -> _Step:
    """One sample per restart (a deterministic model, or ``samples=1``): no selection."""
    s0_w = q.mu + eps[:, :, 0] * q.sigma
    loss = restart_losses(model, pb, s0_w, kl)
    return _Step(loss, s0_w, loss.detach()[..., None])


# ---------------------------------------------------------------------------- the search
@dataclass
class _Best:
    """The lowest-loss sample seen so far, per episode (on the CPU)."""

    loss: Tensor  # (N,)
    s0: Tensor  # (N, D)
    mu: Tensor
    sigma: Tensor
    epoch: Tensor  # (N,) long
    restart: Tensor

    @classmethod
    def start(cls, model: VPCNetwork, pb: Problem, q0: Gaussian) -> _Best:
        """The start's mean s0 = mu_0 of each episode, evaluated under L_p (with the KL of q_0):
        the first candidate of every search (``epoch = -1``, restart 0)."""
        N, D = pb.N, q0.mu.shape[-1]
        mu, sigma = q0.mu.expand(N, D), q0.sigma.expand(N, D)
        with torch.no_grad():
            kl0 = model.intention.kl(Gaussian(mu, sigma))
            loss = restart_losses(model, pb, mu[:, None], kl0[:, None])[:, 0].float().cpu()
        never = torch.full((N,), -1, dtype=torch.long)
        return cls(loss, mu.cpu().clone(), mu.cpu().clone(), sigma.cpu().clone(), never, torch.zeros(N, dtype=torch.long))

    def update(self, restart_best: Tensor, step: _Step, q: Gaussian, epoch: int) -> None:
        """Keep each episode's best of ``restart_best`` ``(N, R)`` where it beats the best so far."""
        ep_min, ep_arg = restart_best.min(-1)
        improved = ep_min < self.loss
        if not improved.any():
            return
        s0 = step.s0.detach().cpu()
        for n in torch.nonzero(improved).flatten().tolist():
            r = int(ep_arg[n])
            self.loss[n] = ep_min[n]
            self.s0[n] = s0[n, r]
            self.mu[n] = q.mu[n, r].detach().cpu()
            self.sigma[n] = q.sigma[n, r].detach().cpu()
            self.epoch[n] = epoch
            self.restart[n] = r


def _search(
    model: VPCNetwork,
    pb: Problem,
    p: Protocol,
    seed: int | Sequence[int],
    progress: bool,
    callback: Callable[[int, float], None] | None,
    t_start: float,
) -> list[Plan]:
    intention = model.intention
    N, dev = pb.N, pb.goal.device
    seeds = [int(seed) + n for n in range(N)] if isinstance(seed, (int, np.integer)) else [int(x) for x in seed]
    if len(seeds) != N:
        raise PlanningError(f"{len(seeds)} seeds for {N} episodes: give one seed per episode, or one int")
    gens = [torch.Generator(device="cpu").manual_seed(s) for s in seeds]
    with _precision(p, dev):
        with torch.no_grad():
            q0 = model.intention_start(pb.obs_frames, pb.obs_motor, pb.goal)  # (1 or N, D)
            q0 = Gaussian(q0.mu.float(), q0.sigma.float())  # the intention stays float32
        start_loss = None
        order = torch.zeros(N, dtype=torch.long)
        if p.role_orders:
            q0, order, start_loss = best_role_order(model, pb, q0)
        best = _Best.start(model, pb, q0)
        if start_loss is None:
            start_loss = best.loss.clone()  # (N,) L_p of the start's mean
        if p.epochs == 0:  # the plan is the start's mean; its loss is the history's one row
            history = start_loss.numpy()[None, :, None].repeat(p.restarts, -1)
            restart_epochs = np.zeros((N, p.restarts), dtype=int)
        else:
            history, restart_epochs = _regress(model, pb, p, q0, best, gens, progress, callback)
    seconds = (time.perf_counter() - t_start) / N
    proto = {**p.to_dict(),
             "start": "encoder" if intention.amortised else "prior", "episodes_in_batch": N,
             "epochs_run": int(history.shape[0]) if p.epochs else 0}
    ep_index = torch.arange(N, device=dev)
    with torch.no_grad(), _precision(p, dev):
        ro = generate(model, best.s0.to(dev), pb, ep_index, record=None)
        terms = loss_terms(ro, pb, ep_index)
        kl_best = intention.kl(Gaussian(best.mu.to(dev), best.sigma.to(dev)))
    ro = ro.float()  # the plan's arrays are float32 whatever the search's precision
    plans = []
    for n in range(N):
        t = {k: float(v[n]) for k, v in terms.items()}
        t["kl"] = float(kl_best[n])
        plans.append(
            Plan.from_rollout(
                model, ro[n : n + 1], loss=float(best.loss[n]), loss_terms=t, loss_history=history[:, n].min(-1),
                restart_loss_history=history[:, n], mu=best.mu[n].numpy(), sigma=best.sigma[n].numpy(),
                s0=best.s0[n].numpy(), best_epoch=int(best.epoch[n]), best_restart=int(best.restart[n]),
                start_loss=float(start_loss[n]), seconds=seconds, prefix_len=pb.prefix_len,
                protocol={**proto, "seed": seeds[n], "restart_epochs_run": restart_epochs[n].tolist(),
                          **({"role_order": list(ROLE_ORDERS[int(order[n])])} if p.role_orders else {})},
            )
        )
    return plans


def best_role_order(model: VPCNetwork, pb: Problem, q0: Gaussian) -> tuple[Gaussian, Tensor, Tensor]:
    """The lowest-L_p of each episode's start mean and its role orders (module docstring):
    the new start ``(N, D)`` with the start's sigma, the chosen order's index into
    :data:`~vpc.model.layout.ROLE_ORDERS` ``(N,)`` and L_p of the start's own mean ``(N,)``."""
    N, D = pb.N, q0.mu.shape[-1]
    mu, sigma = q0.mu.expand(N, D), q0.sigma.expand(N, D)
    with torch.no_grad():
        cands = model.role_orders(Gaussian(mu, sigma), pb.obs_frames[:, -1], pb.goal, pb.obs_motor)  # (N, 6, D)
        O = cands.shape[1]
        kl = model.intention.kl(Gaussian(cands.reshape(N * O, D), sigma.repeat_interleave(O, 0))).reshape(N, O)
        losses = restart_losses(model, pb, cands, kl).float().cpu()  # (N, 6)
    pick = losses.argmin(-1)
    chosen = cands[torch.arange(N), pick.to(cands.device)]
    return Gaussian(chosen, sigma), pick, losses[:, 0].clone()


def _precision(p: Protocol, device: torch.device) -> contextlib.AbstractContextManager:
    """bfloat16 autocast for ``precision="bfloat16"`` (a no-op context for float32). The losses
    stay float32: the targets are float32 and the differences promote to it."""
    if p.precision != "bfloat16":
        return contextlib.nullcontext()
    if device.type == "cpu":
        from ..hardware import cpu_has_native_bf16

        if cpu_has_native_bf16() is False:
            warnings.warn("precision='bfloat16' on a CPU without AMX-BF16 / AVX512-BF16: bf16 is emulated and "
                          "planning is slower than in float32 (docs/planning_quality.md)", RuntimeWarning,
                          stacklevel=4)
    return torch.autocast(device.type, dtype=torch.bfloat16)


def _regress(
    model: VPCNetwork,
    pb: Problem,
    p: Protocol,
    q0: Gaussian,
    best: _Best,
    gens: list[torch.Generator],
    progress: bool,
    callback: Callable[[int, float], None] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """The epochs of error regression from ``q0``; ``best`` (the start's mean, evaluated) is
    updated in place with every sample that beats it. Returns the history ``(E, N, R)`` (each
    restart's best sample per epoch) and the epochs each restart ran ``(N, R)``."""
    intention = model.intention
    stochastic = intention.stochastic
    N, R, S, E = pb.N, p.restarts, p.samples, p.epochs
    dev = pb.goal.device
    D = q0.mu.shape[-1]
    mu0 = q0.mu.expand(N, D)[:, None].repeat(1, R, 1)  # (N, R, D)
    if not stochastic and R > 1:
        mu0 = mu0.clone()
        mu0[:, 1:] += _draw(gens, (R - 1, D)).to(dev)
    q_start = Gaussian(q0.mu.expand(N, D)[:, None], q0.sigma.expand(N, D)[:, None])  # (N, 1, D): the anchor
    mu = mu0.clone().requires_grad_(True)
    params = [mu]
    raw = None
    if stochastic:
        raw = intention.raw(q0.sigma.expand(N, D))[:, None].repeat(1, R, 1).clone().requires_grad_(True)
        params.append(raw)
    opt = torch.optim.Adam(params, lr=p.lr)
    one_epoch = _winners_pass if S > 1 else _single_pass
    history = np.zeros((E, N, R))
    active = torch.ones((N, R), dtype=torch.bool)  # early stopping drops the restarts that stalled
    restart_epochs = np.zeros((N, R), dtype=int)
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=E, desc="planning", unit="epoch", dynamic_ncols=True)
    try:
        for epoch in range(E):
            q = Gaussian(mu, intention.sigma(raw, mu))  # (N, R, D)
            kl = intention.kl(Gaussian(q.mu.reshape(N * R, D), q.sigma.reshape(N * R, D))).reshape(N, R)
            if stochastic:
                eps = _draw(gens, (R, S, D)).to(dev)
            else:
                eps = torch.zeros((N, R, 1, D), device=dev)
            step = one_epoch(model, pb, q, eps, kl) if bool(active.all()) else \
                _active_pass(one_epoch, model, pb, q, eps, kl, active)
            anchor = p.anchor * q.kl(q_start) if p.anchor else None  # (N, R), with its graph
            if anchor is not None:  # per restart: it moves no sample choice, every comparison after it
                step = replace(step, sample_losses=step.sample_losses + anchor.detach()[..., None])
            if not torch.isfinite(step.loss).all():
                raise PlanningError(f"the planning loss became non-finite at epoch {epoch + 1}; lower lr (now {p.lr})")
            restart_best = step.sample_losses.min(-1).values.cpu()  # (N, R); inf where stopped
            history[epoch] = np.where(active.numpy(), restart_best.numpy(), history[epoch - 1])
            restart_epochs += active.numpy()
            best.update(restart_best, step, q, epoch)
            opt.zero_grad(set_to_none=True)
            (step.loss.sum() + (0 if anchor is None else anchor[active.to(anchor.device)].sum())).backward()
            opt.step()
            mean_best = float(best.loss.mean())
            if bar is not None:
                bar.update(1)
                bar.set_postfix(best_loss=f"{mean_best:.5g}", refresh=False)
            if callback is not None:
                callback(epoch + 1, mean_best)
            if p.patience:
                active &= ~torch.from_numpy(stalled_restarts(history[: epoch + 1], p.patience, p.min_improvement))
                if not active.any():
                    history = history[: epoch + 1]
                    break
    finally:
        if bar is not None:
            bar.close()
    return history, restart_epochs


def _draw(gens: list[torch.Generator], shape: tuple[int, ...]) -> Tensor:
    """Standard normal noise ``(N, *shape)``, episode n's from its own generator ``gens[n]``."""
    return torch.stack([torch.randn(shape, generator=g) for g in gens])


def episode_seeds(seed: int, episodes: Sequence[int]) -> list[int]:
    """The search's seeds for ``episodes`` (indices into a dataset) of an evaluation seeded
    with ``seed``: ``seed + i`` for episode i, whichever episodes are planned together."""
    return [int(seed) + int(i) for i in episodes]


def _active_pass(one_epoch: Callable[..., _Step], model: VPCNetwork, pb: Problem, q: Gaussian, eps: Tensor,
                 kl: Tensor, active: Tensor) -> _Step:
    """``one_epoch`` over the restarts still running only (early stopping), as one restart of
    each of A sub-episodes; the result is scattered back to ``(N, R)``, ``inf`` where stopped.
    Each restart's numbers are those of the full pass (same draws; Adam is elementwise)."""
    N, R = active.shape
    dev = pb.goal.device
    n, r = (i.to(dev) for i in torch.nonzero(active, as_tuple=True))
    sub = replace(pb, obs_frames=pb.obs_frames[n], obs_motor=pb.obs_motor[n], goal=pb.goal[n])
    part = one_epoch(model, sub, Gaussian(q.mu[n, r][:, None], q.sigma[n, r][:, None]), eps[n, r][:, None],
                     kl[n, r][:, None])
    losses = part.sample_losses.new_full((N, R, part.sample_losses.shape[-1]), float("inf"))
    losses[n, r] = part.sample_losses[:, 0]
    s0 = part.s0.new_zeros((N, R, part.s0.shape[-1]))
    s0[n, r] = part.s0[:, 0].detach()
    return _Step(part.loss, s0, losses)


def stalled_restarts(history: np.ndarray, patience: int, min_improvement: float) -> np.ndarray:
    """Early stopping, ``(N, R)`` bool: the restarts whose best loss of the last ``patience``
    epochs is not ``min_improvement`` (relative) below their best before them. ``history``
    ``(epochs so far, N, R)``: each restart's best sample per epoch.

    Per restart rather than per episode (an episode stopped when its best over all restarts
    stalls): on one paper-protocol search of 4 validation episodes
    (docs/planning_quality.md, "Early stopping") the per-restart rule saved more
    rollouts at a smaller loss cost at every patience (10: 57 % saved, best loss +1.5 %;
    per episode 48 %, +1.6 %)."""
    if history.shape[0] <= patience:
        return np.zeros(history.shape[1:], dtype=bool)
    before, recent = history[:-patience].min(0), history[-patience:].min(0)
    return recent > before - min_improvement * np.abs(before)
