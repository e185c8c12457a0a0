r"""The role encoder: an amortised intention that reads *which block plays which role* by rules
that are the same for every colour (``encoder="roles"``).

A stacking plan is fixed by three places: the base block's, the middle block's and the top
block's (:mod:`vpc.model.layout`). The training split shows only four of the six colour orders
(blue is never the base), so an encoder that maps "colour features -> role" learns a table of
four rows and cannot fill in the other two (the keypoint encoder reads the unseen orders' places
no better than guessing; docs/training.md). This encoder gives every feature channel the same
treatment: a channel that finds the blue block is scored exactly like one that finds the red
block, so blue can be read as the base although it never was one in training. *Can*, not
*will*: the colour detectors are learnt, and on the demonstrations alone nothing asks a blue
detector to serve the base's or the middle's rule. So the warm start shows every colour in
every role, by permuting the frames' colour channels (``layout_pretrain_permute``,
:mod:`vpc.training.augment`; docs/training.md, "The shipped recipe in one command").

**Points.** Both frames (the last observed prefix frame and the goal frame), with the frame's mean
colour subtracted (the table -> 0), pass through two 1x1 convolutions (a per-pixel colour
detector, 3 -> e1 -> K = ``encoder_channels``) at full resolution; each of the K maps becomes a
spatial soft-argmax point and its spread (Levine et al., JMLR 2016):

.. math::

    p_k(u) = \mathrm{softmax}_u\, h_k(u), \qquad
    m_k = \sum_u p_k(u)\, x_u, \qquad
    s_k = \Big(\sum_u p_k(u)\, (x_u - m_k)^2\Big)^{1/2}

per frame (:math:`x_u \in [-1, 1]^2`; :math:`m^0, s^0` in the prefix frame, :math:`m^g, s^g` in
the goal frame, :math:`d_k = m^g_k - m^0_k` the channel's move). A channel that sees one block has
a small spread in both frames; :math:`c_k = \lambda (|s^0_k|_1 + |s^g_k|_1)` (``spread_penalty``,
learned) keeps channels that see several blocks or the table out of every role.

**Roles**, each an attention over channels (softmax over k), decided in order, read off the goal
frame alone:

.. math::

    a^{base}_k &\propto \exp(\beta\, y^g_k - c_k)
        && \text{the base is the lowest block of the goal's tower} \\
    r_k &= m^g_k - \textstyle\sum_j a^{base}_j m^g_j
        && \text{goal point relative to the base's} \\
    a^{top}_k &\propto \exp(g_{top}(f_k, r_k) - c_k) \\
    a^{mid}_k &\propto \exp\big(g_{mid}(f_k, r_k) - c_k - \eta \textstyle\sum_{r \in
        \{base, top\}} e^{-|m^g_k - M^g_r|^2 / w^2}\big)
        && \text{the middle is the block left over}

with :math:`M^g_r = \sum_j a^r_j m^g_j` the role's goal point, so that every channel that sees
the base's or the top's cube is out of the middle's softmax, not only the one the role attends
to (several channels detect the same colour: the channel-wise exclusion let the middle take a
second detector of the top in every probed episode), :math:`w` = ``SAME_PLACE``,
:math:`y^g_k` the goal point's image row (down is positive: the camera looks down at the
table, so of three stacked cubes the base projects lowest), :math:`f_k = [m^g_k, s^g_k]`,
:math:`\beta` learned (init ``LOW_LOG_SCALE``), :math:`\eta` = ``EXCLUSION``, and :math:`g`
small MLPs (Linear -> ReLU -> Linear) shared by all channels. Role r's place in the observed
frame is :math:`P_r = \sum_k a^r_k m^0_k`: *which* block plays a role comes from the goal,
*where* it stands from the scene, so the roles are right also when the goal image was taken
over another layout than the observed one (the probe's prefix swap; docs/training.md).

**Intention.** ``P`` (3 x 2) and the prefix's sparse motor codes go through
Linear -> LayerNorm -> ReLU -> Linear(2 S) (zero-initialised last layer, as in the other encoders)
to (mu, raw sigma). The intention carries the roles' places, not the colours: the motor program it
drives is the same for every colour order, which is what the unseen orders need.

Why these rules and not one learned scorer: a single channel-shared MLP over (8 numbers per
channel) plateaued with the base or the middle at chance for thousands of steps, seed-dependent;
"the base stays" and "the middle is the one left over" are facts of the task (every demonstration
stacks onto the block it leaves in place), and with them the supervised read-out converged in
~1,000 steps on the seeds first tried (docs/training.md). Not on every one: with the batches of
``pretrain_layout``'s seed 0 the channel-wise exclusion left the middle at chance (8.4 cm on
the validation split after 2,000 steps, the middle 13.9 cm), because the middle took a second
detector of a colour already taken. The goal cues' exclusion by place reads 0.96 cm there
(1.83 cm with the batches of seed 1), and the same places whichever layout the goal image was
taken over (docs/training.md, finding 8).

Warm start of the goal cues: :func:`vpc.training.loop.pretrain_layout` spends its first half
with ``base_cue = "still"`` (on a goal image of the observed scene both cues name the same
block, and "the base stays" teaches the colour detectors from the first steps), then switches
to ``"low"``, which the encoder keeps.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..config import VPCConfig

N_ROLES = 3
LOGIT_SCALE = 40.0  # the colour detector's initial gain: a block's 16 pixels must outweigh the table's 4,000
SPREAD_PENALTY = 10.0  # lambda's initial value
EXCLUSION = 20.0  # eta: a channel taken by the base or the top is out of the middle's softmax
STILL_LOG_SCALE = 5.0  # log kappa's initial value: a move of 0.1 (3 px) costs 1.5 in logit
SAME_PLACE = 0.05  # w: goal points closer than ~w (1.6 px) are one cube (stacked cubes are ~0.14 apart)
LOW_LOG_SCALE = 4.0  # log beta's initial value: a cube's height (~0.14, 4.5 px) is worth 7.6 in logit


class RoleEncoder(nn.Module):
    """Amortised posterior by channel-symmetric role attention (see the module docstring).

    Same interface as :class:`vpc.model.intention.IntentionEncoder`:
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
        self.register_buffer("grid", xy, persistent=False)  # (H*W, 2)
        hidden = config.encoder_hidden
        #: the base's cue now: "low" (the lowest of the goal's tower), or "still" (the block that
        #: stays) during the first half of the warm start (:func:`vpc.training.loop.pretrain_layout`)
        self.base_cue = "low"
        #: trained only while the "still" cue is in use: every other forward pass leaves it without
        #: a gradient, which data-parallel training refuses in a parameter that requires one
        self.log_still = nn.Parameter(torch.tensor(STILL_LOG_SCALE), requires_grad=False)
        self.log_low = nn.Parameter(torch.tensor(LOW_LOG_SCALE))
        n_in = 6  # f_k and r_k
        self.score_top = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.score_middle = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, 1))
        self.spread_penalty = nn.Parameter(torch.tensor(SPREAD_PENALTY))
        motor = config.prefix_len * config.n_joints * config.n_refs
        self.mlp = nn.Sequential(
            nn.Linear(2 * N_ROLES + motor, hidden),
            nn.LayerNorm(hidden),
            nn.ReLU(),
            nn.Linear(hidden, 2 * config.s0_dim),
        )
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def warm_start_stage(self, progress: float) -> None:
        """The base's cue at ``progress`` in [0, 1] of the supervised warm start
        (:func:`vpc.training.loop.pretrain_layout`): "the base stays" for the first half, then
        "the lowest of the tower", which the encoder keeps. ``log_still`` requires a gradient
        exactly while its cue is in use."""
        self.base_cue = "still" if progress < 0.5 else "low"
        self.log_still.requires_grad_(self.base_cue == "still")

    def points(self, frame: Tensor) -> tuple[Tensor, Tensor]:
        """``(B, 3, H, W)`` -> soft-argmax points and spreads, ``(B, K, 2)`` each."""
        x = frame - frame.mean((2, 3), keepdim=True)  # the table's colour -> 0: blocks stand out
        p = self.conv(x).flatten(2).softmax(-1)  # (B, K, H*W)
        m = p @ self.grid
        var = p @ self.grid**2 - m**2
        return m, var.clamp_min(1e-8).sqrt()

    def roles(self, prefix_frame: Tensor, goal_frame: Tensor) -> tuple[Tensor, Tensor]:
        """The roles' places ``P`` (B, 3, 2) in the prefix frame and their attention ``a`` (B, 3, K)."""
        m, s = self.points(torch.cat([prefix_frame, goal_frame], 0))
        (m0, mg), (s0, sg) = m.chunk(2, 0), s.chunk(2, 0)
        diffuse = self.spread_penalty * (s0 + sg).sum(-1, keepdim=True)  # (B, K, 1)
        d = mg - m0
        f = torch.cat([mg, sg], -1)  # (B, K, 4): the roles come from the goal frame only
        if self.base_cue == "still":
            base = -self.log_still.exp() * (d**2).sum(-1, keepdim=True)  # the base is the block that stays
        else:
            base = self.log_low.exp() * mg[..., 1:]  # the base is the lowest block of the tower
        a_base = (base - diffuse).transpose(1, 2).softmax(-1)  # (B, 1, K)
        rel = mg - a_base @ mg  # each channel's goal point relative to the base's
        a_top = (self.score_top(torch.cat([f, rel], -1)) - diffuse).transpose(1, 2).softmax(-1)  # (B, 1, K)
        # the middle is the block left over: every channel that sees the base's or the top's cube
        # is out of its softmax (several channels may detect the same colour)
        on = torch.cat([a_base, a_top], 1) @ mg  # (B, 2, 2): the base's and the top's goal points
        near = torch.exp(-((mg.unsqueeze(2) - on.unsqueeze(1)) ** 2).sum(-1) / SAME_PLACE**2)  # (B, K, 2)
        taken = EXCLUSION * near.sum(-1, keepdim=True)
        a_mid = (self.score_middle(torch.cat([f, rel], -1)) - diffuse - taken).transpose(1, 2).softmax(-1)
        a = torch.cat([a_base, a_mid, a_top], 1)
        return a @ m0, a

    def forward(self, prefix_frame: Tensor, goal_frame: Tensor, prefix_motor: Tensor) -> tuple[Tensor, Tensor]:
        places, _ = self.roles(prefix_frame, goal_frame)
        mu, raw = self.mlp(torch.cat([places.flatten(1), prefix_motor.flatten(1)], -1)).chunk(2, -1)
        return mu, raw
