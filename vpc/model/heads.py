"""Read-out heads on the motor pathways' first layers: attention and motor prediction.

Both are MLPs with one hidden layer, LayerNorm and ReLU over [m^1_d, m^1_v] (the first motor
layer of the dorsal and of the ventral stream):

    alpha_{t+1} = MLP_alpha([m^1_d, m^1_v])     attention (s, tx, ty) of the next step
    m_{t+1}     = softmax_K(MLP_m([m^1_d, m^1_v]))  per-joint sparse motor prediction
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class MLPHead(nn.Module):
    """Linear -> LayerNorm -> ReLU -> Linear."""

    def __init__(self, in_features: int, hidden: int, out_features: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(in_features, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(),
            nn.Linear(hidden, out_features),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class AttentionHead(MLPHead):
    """MLP -> attention parameters (the scale within [s_min, s_max], the place through p):

        s  = s_min + (s_max - s_min) sigmoid(a_0)
        tx = (1 - s) p(a_1),      ty = (1 - s) p(a_2)

    with ``p = tanh`` (``place="tanh"``: the window stays inside the image, and its place's
    gradient vanishes where tanh saturates at the border) or ``p`` the identity
    (``place="linear"``: no saturation; for |a| > 1 the window reaches past the border).

    The output bias starts at s = min(0.5, (s_min + s_max) / 2) (0.5: the central view at
    native resolution), centred.
    """

    def __init__(self, in_features: int, hidden: int, min_zoom: float, max_zoom: float = 1.0,
                 place: str = "tanh") -> None:
        super().__init__(in_features, hidden, 3)
        self.min_zoom, self.max_zoom, self.place = min_zoom, max_zoom, place
        span = max_zoom - min_zoom
        s0 = min(0.5, (min_zoom + max_zoom) / 2)
        start = min(max((s0 - min_zoom) / span, 1e-3), 1 - 1e-3) if span > 0 else 0.5
        with torch.no_grad():
            self.net[-1].bias.copy_(torch.tensor([math.log(start / (1 - start)), 0.0, 0.0]))

    def constrain(self, a: Tensor) -> Tensor:
        """Raw outputs ``(B, 3)`` -> alpha = (s, tx, ty)."""
        a_s, a_t = a.split([1, 2], -1)
        s = self.min_zoom + (self.max_zoom - self.min_zoom) * torch.sigmoid(a_s)
        return torch.cat([s, (1 - s) * (torch.tanh(a_t) if self.place == "tanh" else a_t)], -1)

    def forward(self, x: Tensor) -> Tensor:
        return self.constrain(self.net(x))


class MotorHead(MLPHead):
    """MLP -> per-joint log-probabilities over the K reference points, ``(B, J, K)``."""

    def __init__(self, in_features: int, hidden: int, n_joints: int, n_refs: int) -> None:
        super().__init__(in_features, hidden, n_joints * n_refs)
        self.n_joints, self.n_refs = n_joints, n_refs

    def forward(self, x: Tensor) -> Tensor:
        logits = self.net(x).view(-1, self.n_joints, self.n_refs)
        return torch.log_softmax(logits, dim=-1)
