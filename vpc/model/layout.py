"""The layout read-out: an auxiliary loss that makes the intention carry the plan's parameters.

A stacking plan is decided by three places: where the base block stands (the first place), where
the middle block stands (the first pick) and where the top block stands (the second pick). The
read-out is one linear map from the intention's mean to those three places, in the goal's role
order (base, middle, top) rather than by colour, so that s0 says *where to pick and where to
place* and the motor program it drives is the same for every colour order:

    y^_i  = W mu_i + b                          (6 = 3 roles x (x, y), standardised)
    y_i   = (xy of block goal_i[r] at t = 0 - center) / scale,   r = base, middle, top
    L_b   = sum_r,c (y^_i - y_i)^2              (per sequence; 6 = predicting the mean)

``center`` and ``scale`` are the training data's mean and standard deviation of the block xy
(per coordinate), so that the read-out and the intention start at the right scale: an Adam step
moves a weight by ~lr whatever its gradient, and targets in cm would need weights of ~10.

and the training loss gains ``layout_weight * L_b`` (config; 0 = off, the paper). With the
amortised intention this supervises the encoder to read the blocks from the last observed frame
and the roles from the goal image; with free posteriors it arranges the posterior means so that
nearby layouts get nearby intentions, which is what error regression needs to interpolate.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import DatasetError

BLOCK_ORDER = "RGB"  # the datasets' block order (blocks[:, 0] is R)
#: The six ways to give three places to the roles (base, middle, top), the identity first:
#: order ``pi`` gives role r the place of role ``pi[r]`` (:meth:`LayoutHead.role_orders`).
ROLE_ORDERS: tuple[tuple[int, int, int], ...] = tuple(itertools.permutations(range(3)))


def role_targets(blocks0: np.ndarray, goals: list[str]) -> np.ndarray:
    """Initial block xy (m) in the goal's role order: ``(N, 3, 2)`` from ``blocks0`` ``(N, 3, >=2)``.

    Raises:
        DatasetError: a goal is not a permutation of "RGB", or the counts disagree.
    """
    blocks0 = np.asarray(blocks0, np.float32)
    if len(goals) != len(blocks0):
        raise DatasetError(
            f"{len(goals)} goals for {len(blocks0)} block layouts: the dataset's episodes disagree; re-collect it"
        )
    out = np.empty((len(goals), 3, 2), np.float32)
    for i, g in enumerate(goals):
        if sorted(g) != sorted(BLOCK_ORDER):
            raise DatasetError(
                f"goal {g!r} of episode {i} is not an order of R, G, B; re-collect the dataset (vpc-stack collect)"
            )
        out[i] = blocks0[i, [BLOCK_ORDER.index(c) for c in g], :2]
    return out


def role_order_index(goal: str) -> int:
    """The index into :data:`ROLE_ORDERS` of the order that gives goal ``goal``'s roles (base,
    middle, top) the places of block-ordered targets (``"GBR"`` -> (1, 2, 0))."""
    if sorted(goal) != sorted(BLOCK_ORDER):
        raise DatasetError(f"goal {goal!r} is not an order of R, G, B; re-collect the dataset (vpc-stack collect)")
    return ROLE_ORDERS.index(tuple(BLOCK_ORDER.index(c) for c in goal))


class LayoutHead(nn.Module):
    """``mu (B, S) -> (B, 3, 2)``: the base, middle and top blocks' standardised xy.

    ``center`` and ``scale`` (2,) are buffers (the training data's mean and std of the block xy,
    in m; :meth:`fit`), saved with the weights.
    """

    def __init__(self, s0_dim: int) -> None:
        super().__init__()
        self.linear = nn.Linear(s0_dim, 6)
        self.register_buffer("center", torch.zeros(2))
        self.register_buffer("scale", torch.ones(2))

    def fit(self, xy: Tensor) -> None:
        """Set ``center``/``scale`` from role-ordered training xy ``(N, 3, 2)``."""
        flat = xy.reshape(-1, 2).to(self.center)
        self.center.copy_(flat.mean(0))
        self.scale.copy_(flat.std(0).clamp_min(1e-3))

    def forward(self, mu: Tensor) -> Tensor:
        return self.linear(mu).view(-1, 3, 2)

    def role_orders(self, mu: Tensor) -> Tensor:
        """``mu (B, S) -> (B, 6, S)``: for each order pi of :data:`ROLE_ORDERS` the least change
        of mu that gives the roles the read-out's places in that order,

            mu_pi = mu + W^+ (y[pi] - y),    y = W mu + b  (3 places),

        so that W mu_pi + b = y[pi] exactly (W has full row rank 6 < S) and the rest of mu is
        kept. Index 0 is mu itself. Planning uses them as hypotheses of which place plays which
        role (``Protocol.role_orders``); the decoded plans follow the permuted places
        (docs/planning_quality.md). The gradient reaches mu only: W and b are the read-out's,
        trained by L_b alone (``role_inference`` training passes through here)."""
        W, b = self.linear.weight.detach(), self.linear.bias.detach()
        y = torch.nn.functional.linear(mu, W, b).view(-1, 3, 2)
        pinv = torch.linalg.pinv(W)  # (S, 6)
        moved = torch.stack([y[:, list(pi)] - y for pi in ROLE_ORDERS], 1).flatten(2)  # (B, 6, 6)
        return mu[:, None] + moved @ pinv.T

    def in_role_order(self, mu: Tensor, order: Tensor) -> Tensor:
        """``mu (B, S)`` with its places given to the roles by ``order`` ``(B,)`` (indices into
        :data:`ROLE_ORDERS`): row b of :meth:`role_orders` at ``order[b]``."""
        return self.role_orders(mu)[torch.arange(len(mu)), order.to(mu.device)]

    def standardise(self, xy: Tensor) -> Tensor:
        """Role-ordered xy in m ``(B, 3, 2)`` -> the read-out's units."""
        return (xy - self.center) / self.scale

    def to_metres(self, y: Tensor) -> Tensor:
        return y * self.scale + self.center

    def loss(self, mu: Tensor, xy: Tensor) -> Tensor:
        """L_b per sequence ``(B,)``: squared standardised error summed over roles and coordinates."""
        return ((self(mu) - self.standardise(xy)) ** 2).sum((1, 2))
