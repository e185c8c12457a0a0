"""The role encoder: an amortised intention that reads *which block plays which role* by a rule
that is the same for every colour (``encoder="roles"``).

A stacking plan is fixed by three places: the base block's, the middle block's and the top
block's (:mod:`vpc.layout`). The training split shows only four of the six colour orders (blue is
never the base), so an encoder that maps "colour features -> role" learns a table of four rows and
cannot fill in the other two (the keypoint encoder reads unseen orders' places at 16 cm, no better
than guessing). This encoder decides roles *per feature channel, with weights shared across
channels*, from where the channel's block stands in the goal image, so a channel that finds the
blue block is treated exactly like one that finds the red block:

Both frames (the last observed prefix frame and the goal frame) pass through the same two
convolutions (3 -> e1, 5x5, ReLU; e1 -> K = e2, 3x3) at the view resolution; each of the K maps
becomes a spatial soft-argmax point and its spread (Levine et al., JMLR 2016):

    p_k(u)   = softmax_u(h_k(u)),   m_k = sum_u p_k(u) x_u,   s_k = sqrt(sum_u p_k(u) (x_u - m_k)^2)

per channel and frame (x_u in [-1, 1]^2). Channel k's description is
``f_k = [m_k, s_k (prefix); m_k, s_k (goal)]`` (8 numbers, nothing that names the channel). One
small network ``g`` (Linear(8, H) -> ReLU -> Linear(H, 3)), shared by all channels, scores how
well channel k fits each role r; the roles attend over channels:

    a_rk = softmax_k(g(f_k)_r),     P_r = sum_k a_rk m_k^prefix      (r = base, middle, top)

``P`` (3 x 2, image coordinates of the role's block in the observed frame) and the prefix's sparse
motor codes go through Linear -> LayerNorm -> ReLU -> Linear(2 S) (zero-initialised last layer, as
in the other encoders) to (mu, raw sigma). The intention sees the roles' places, not the colours:
the motor program it drives is the same for every colour order, which is what the unseen orders
need. A colour-selective channel has a small spread in both frames; ``s_k`` lets ``g`` ignore
channels that respond to several blocks.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .config import VPCConfig

N_ROLES = 3
LOGIT_SCALE = 10.0


class RoleEncoder(nn.Module):
    """Amortised posterior by channel-symmetric role attention (see the module docstring).

    Same interface as :class:`vpc.intention.IntentionEncoder`:
    ``forward(prefix_frame, goal_frame, prefix_motor) -> (mu, raw)``.
    """

    def __init__(self, config: VPCConfig) -> None:
        super().__init__()
        e1, k = config.encoder_channels
        n = config.image_size
        self.conv = nn.Sequential(nn.Conv2d(3, e1, 1), nn.ReLU(), nn.Conv2d(e1, k, 1))
        with torch.no_grad():  # sharp maps from the start: a colour match should win the softmax
            self.conv[-1].weight.mul_(LOGIT_SCALE)
            self.conv[-1].bias.mul_(LOGIT_SCALE)
        grid = torch.linspace(-1.0, 1.0, n)
        xy = torch.stack([grid.repeat(n), grid.repeat_interleave(n)], -1)
        self.register_buffer("grid", xy, persistent=False)  # (V*V, 2)
        hidden = config.encoder_hidden
        self.score_base = nn.Sequential(nn.Linear(8, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.score_upper = nn.Sequential(nn.Linear(10, hidden), nn.ReLU(), nn.Linear(hidden, N_ROLES - 1))
        motor = config.prefix_len * config.n_joints * config.n_refs
        self.mlp = nn.Sequential(
            nn.Linear(2 * N_ROLES + motor, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(),
            nn.Linear(hidden, 2 * config.s0_dim),
        )
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def points(self, frame: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, 3, H, W)`` -> soft-argmax points and spreads, ``(B, K, 2)`` each."""
        p = self.conv(frame).flatten(2).softmax(-1)  # (B, K, H*W)
        m = p @ self.grid
        var = p @ self.grid**2 - m**2
        return m, var.clamp_min(1e-8).sqrt()

    def roles(self, prefix_frame: Tensor, goal_frame: Tensor) -> tuple[Tensor, Tensor]:
        """The roles' places ``P`` (B, 3, 2) in the prefix frame and their attention ``a`` (B, 3, K)."""
        m, s = self.points(torch.cat([prefix_frame, goal_frame], 0))
        (m0, mg), (s0, sg) = m.chunk(2, 0), s.chunk(2, 0)
        f = torch.cat([m0, s0, mg, sg], -1)  # (B, K, 8)
        a_base = self.score_base(f).transpose(1, 2).softmax(-1)  # (B, 1, K)
        rel = mg - a_base @ mg  # each channel's goal point relative to the base's
        a_upper = self.score_upper(torch.cat([f, rel], -1)).transpose(1, 2).softmax(-1)  # (B, 2, K)
        a = torch.cat([a_base, a_upper], 1)
        return a @ m0, a

    def forward(self, prefix_frame: Tensor, goal_frame: Tensor, prefix_motor: Tensor) -> tuple[Tensor, Tensor]:
        places, _ = self.roles(prefix_frame, goal_frame)
        mu, raw = self.mlp(torch.cat([places.flatten(1), prefix_motor.flatten(1)], -1)).chunk(2, -1)
        return mu, raw
