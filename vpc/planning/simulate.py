"""The mental simulation of one given intention, without error regression."""

from __future__ import annotations

import time

import numpy as np
import torch
from torch import Tensor

from ..errors import PlanningError
from ..model.intention import Gaussian
from ..model.network import VPCNetwork
from .plan import Plan
from .problem import generate, loss_terms, prepare, total
from .protocol import Protocol


def simulate(
    model: VPCNetwork,
    s0: np.ndarray | Tensor,
    frames: np.ndarray,
    joints: np.ndarray,
    goal_image: np.ndarray | None = None,
    *,
    prefix_len: int | None = None,
    steps: int | None = None,
    beta: float | None = None,
    colour_weight: float | None = None,
    mu: np.ndarray | Tensor | None = None,
    sigma: np.ndarray | Tensor | None = None,
) -> Plan:
    """The mental simulation of one given intention ``s0`` ``(S,)`` after the observed prefix, as
    a :class:`Plan` (no error regression: ``loss_history`` is empty). Used for the bounds of
    the planning measurement: a random prior sample, a training sequence's own posterior, a
    posterior after another episode's prefix.

    ``loss`` is L_p of this s0 for ``goal_image`` (the goal term is 0 without one; the block pixels
    weighed by ``colour_weight``, as in :class:`Protocol`: None is the model's training weight), with the KL
    of (``mu``, ``sigma``) (default: a point at s0 with the prior's sigma, i.e. only the mean term).
    """
    cfg = model.config
    goal = np.zeros((cfg.image_size,) * 2 + (3,), np.uint8) if goal_image is None else goal_image
    pb, p = prepare(model, [frames], [joints], [goal], Protocol(epochs=1, beta=beta, prefix_len=prefix_len,
                                                              steps=steps, colour_weight=colour_weight))
    dev = pb.goal.device
    s = torch.as_tensor(np.asarray(s0, dtype=np.float32)).reshape(1, -1).to(dev)
    if s.shape[1] != cfg.s0_dim:
        raise PlanningError(f"s0 must have {cfg.s0_dim} values for this model, got {s.shape[1]}")
    t0 = time.perf_counter()
    ep = torch.zeros(1, dtype=torch.long, device=dev)
    with torch.no_grad():
        ro = generate(model, s, pb, ep, record=None)
        terms = loss_terms(ro, pb, ep)
        if goal_image is None:
            terms["goal_vision"] = terms["goal_colour"] = torch.zeros(1)
        prior = model.intention.prior()
        m = s if mu is None else torch.as_tensor(np.asarray(mu, np.float32)).reshape(1, -1).to(dev)
        sg = prior.sigma if sigma is None else torch.as_tensor(np.asarray(sigma, np.float32)).reshape(1, -1).to(dev)
        kl = model.intention.kl(Gaussian(m, sg.expand_as(m)))
        loss = float(total(terms, kl, p.beta, p.colour_weight)[0])
    t = {k: float(v[0]) for k, v in terms.items()}
    t["kl"] = float(kl[0])
    return Plan.from_rollout(
        model, ro, loss=loss, loss_terms=t, loss_history=np.zeros(0), restart_loss_history=np.zeros((0, 1)),
        mu=m[0].cpu().numpy(), sigma=sg.expand_as(m)[0].cpu().numpy(), s0=s[0].cpu().numpy(),
        seconds=time.perf_counter() - t0, prefix_len=pb.prefix_len,
        protocol={"start": "given",
                  **{k: v for k, v in p.to_dict().items() if k in ("prefix_len", "steps", "beta", "colour_weight")}},
    )
