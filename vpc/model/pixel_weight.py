r"""Per-pixel weights of the vision loss that make the blocks' colours count.

The vision term sums squared errors over every pixel, and the three blocks cover ~1.4 % of a
64 x 64 frame (measured on the first 5 training episodes, docs/training.md). A predicted video that
draws each block as the *mean* of the three colours (a dark blob at the right place) therefore
costs almost nothing more than one that keeps the colours, which is what the grey-memory runs
learnt (docs/training.md, "colours kept"). Weighting the target's saturated pixels

.. math::

    L_{v,t} = \sum_{px} w_{px} \left[(v_t - \tilde v_t)^2 + (\mathrm{up}(pv_t) - \tilde v_t)^2\right],
    \qquad w_{px} = 1 + \lambda_c \, \mathrm{clip}\!\left(\frac{\chi(\tilde v_{t,px}) - a}{b - a}, 0, 1\right)

with the chroma :math:`\chi = (\max_c \tilde v - \min_c \tilde v) / 2` of the target pixel
(frames in [-1, 1], so :math:`\chi \in [0, 1]`) gives the block pixels the share of the loss
that their role in the task has. :math:`a = 0.25, b = 0.5`: outside the blocks the 99.9th
percentile of the chroma is 0.25 (beige table, grey arm) and inside it the median is 0.58, so
the ramp selects the blocks without a colour model. :math:`\lambda_c = 0` is the paper's loss.

Training weighs its vision loss with it (``vision_colour_weight``; the reported vision loss
stays unweighted), and so does error regression's planning loss (``Protocol.colour_weight``,
by default the model's training weight; :mod:`vpc.planning.problem`).

:func:`change_weights` singles out the block pixels that changed since the previous frame,

.. math::

    w^\Delta_{t,px} = 1 + \lambda_\Delta \, \mathrm{clip}\!\left(\frac{\chi(\tilde v_{t,px}) - a}{b - a}, 0, 1\right)
    \left[\textstyle\sum_c |\tilde v_{t,px} - \tilde v_{t-1,px}| > 0.3\right]

(``vision_change_weight``): in the demonstrations those are the carried cube's pixels, at the
hand, where the moving pixels as a whole are mostly the arm (docs/attention.md,
``experiments/glimpse_source.py``). It is read from the recorded frames, like the colour ramp.
"""

from __future__ import annotations

import torch
from torch import Tensor


def colour_weights(frames: Tensor, weight: float, lo: float = 0.25, hi: float = 0.5) -> Tensor:
    """``w_px`` of the target ``frames`` ``(..., 3, H, W)`` in [-1, 1]: ``(..., 1, H, W)``, 1 on
    unsaturated pixels and ``1 + weight`` on pixels of chroma >= ``hi``."""
    if weight < 0:
        raise ValueError(f"the colour weight must be >= 0, not {weight}")
    if not 0 <= lo < hi:
        raise ValueError(f"need 0 <= lo < hi for the chroma ramp, not lo={lo}, hi={hi}")
    chroma = (frames.amax(-3, keepdim=True) - frames.amin(-3, keepdim=True)) / 2
    return 1 + weight * torch.clamp((chroma - lo) / (hi - lo), 0, 1)


def change_weights(frames: Tensor, weight: float, threshold: float = 0.3) -> Tensor:
    """``w^Delta`` of the target sequences ``frames`` ``(B, T, 3, H, W)`` in [-1, 1]: ``(B, T, 1, H, W)``,
    ``1 + weight`` on block-coloured pixels (the chroma ramp of :func:`colour_weights`) whose
    channels changed by more than ``threshold`` in sum since the previous frame, 1 elsewhere and
    at t = 0 (no previous frame)."""
    if weight < 0:
        raise ValueError(f"the change weight must be >= 0, not {weight}")
    step = (frames[:, 1:] - frames[:, :-1]).abs().sum(-3, keepdim=True) > threshold
    changed = torch.cat([torch.zeros_like(step[:, :1]), step], 1).to(frames.dtype)
    return 1 + weight * (colour_weights(frames, 1.0) - 1) * changed
