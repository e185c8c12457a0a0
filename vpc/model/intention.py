"""The intention: the initial state s0 of the network and its prior and posteriors.

    s0 = mu + eps * sigma,  eps ~ N(0, I)                                 (reparameterised)
    KL(q || p) = sum_i log(sigma_p,i / sigma_q,i)
                 + (sigma_q,i^2 + (mu_q,i - mu_p,i)^2) / (2 sigma_p,i^2) - 1/2

Every sigma is ``sigma_floor + exp(raw)`` (``sigma_floor = 0`` in the paper), which both keeps
it positive and, with a floor, bounds how much information s0 can carry.

Two ways to get the posterior q of a sequence:

- ``intention="free"`` (the paper): one learned (mu, sigma) per training sequence, looked up by
  the sequence's index; a new sequence starts from the prior (error regression).
- ``intention="amortised"``: an :class:`IntentionEncoder` maps (the last observed prefix frame,
  the observed prefix joints, the sequence's last frame = the goal) to (mu, sigma); trained
  with the rest, its output is where error regression starts at planning time.

``stochastic=False`` (the paper's deterministic ablation): s0 = mu, no noise is drawn, and the
KL term uses sigma fixed to 1 on both sides: KL = 1/2 ||mu_q - mu_p||^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config import VPCConfig
from ..errors import ModelInputError
from .role_encoder import RoleEncoder


def kl_normal(mu_q: Tensor, sigma_q: Tensor, mu_p: Tensor, sigma_p: Tensor) -> Tensor:
    """KL(N(mu_q, sigma_q^2) || N(mu_p, sigma_p^2)) summed over the last dim."""
    var_q, var_p = sigma_q**2, sigma_p**2
    kl = torch.log(sigma_p / sigma_q) + (var_q + (mu_q - mu_p) ** 2) / (2 * var_p) - 0.5
    return kl.sum(-1)


@dataclass
class Gaussian:
    """A diagonal Gaussian over s0: ``mu, sigma`` of shape ``(B, S)``."""

    mu: Tensor
    sigma: Tensor

    def rsample(self, generator: torch.Generator | None = None) -> Tensor:
        """mu + eps * sigma with eps ~ N(0, I) (differentiable in mu and sigma)."""
        eps = torch.randn(self.mu.shape, generator=generator, device=self.mu.device, dtype=self.mu.dtype)
        return self.mu + eps * self.sigma

    def kl(self, other: Gaussian) -> Tensor:
        """KL(self || other), ``(B,)``."""
        return kl_normal(self.mu, self.sigma, other.mu, other.sigma)


class IntentionEncoder(nn.Module):
    """Amortised posterior: (last prefix frame, goal frame, prefix joints) -> (mu, raw sigma).

    Both frames are averaged down to the view resolution and stacked (6 channels), then two
    5x5 stride-2 convolutions + ReLU, flattened and joined with the prefix's sparse motor codes,
    then Linear -> LayerNorm -> ReLU -> Linear(2 S). The last layer starts at zero, so the
    encoder starts at mu = 0 and sigma = ``posterior_sigma_init``.
    """

    def __init__(self, config: VPCConfig) -> None:
        super().__init__()
        e1, e2 = config.encoder_channels
        self.view_size = config.view_size
        self.conv = nn.Sequential(
            nn.Conv2d(6, e1, 5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(e1, e2, 5, stride=2, padding=2),
            nn.ReLU(),
        )
        feat = e2 * (config.view_size // 4) ** 2
        motor = config.prefix_len * config.n_joints * config.n_refs
        self.mlp = nn.Sequential(
            nn.Linear(feat + motor, config.encoder_hidden),
            nn.LayerNorm(config.encoder_hidden),
            nn.ReLU(),
            nn.Linear(config.encoder_hidden, 2 * config.s0_dim),
        )
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, prefix_frame: Tensor, goal_frame: Tensor, prefix_motor: Tensor) -> tuple[Tensor, Tensor]:
        """``prefix_frame, goal_frame`` (B, 3, H, W); ``prefix_motor`` (B, Tg, J, K) -> (mu, raw) (B, S) each."""
        x = torch.cat([prefix_frame, goal_frame], 1)
        x = F.adaptive_avg_pool2d(x, self.view_size)
        z = torch.cat([self.conv(x).flatten(1), prefix_motor.flatten(1)], -1)
        mu, raw = self.mlp(z).chunk(2, -1)
        return mu, raw


class KeypointEncoder(nn.Module):
    """Amortised posterior through spatial-softmax keypoints (``encoder="keypoints"``).

    Each frame (the last prefix frame, the goal frame) is averaged down to the view resolution
    and passed through the same two convolutions (3 -> e1, 5x5; e1 -> K = e2, 3x3; stride 1), and
    every one of the K maps becomes the image point it puts its mass on (a spatial soft-argmax,
    Levine et al., JMLR 2016):

        p_k(u) = softmax_u(h_k(u)),    kp_k = sum_u p_k(u) [x_u, y_u]  in [-1, 1]^2

    The 2 x 2K keypoint coordinates and the prefix's sparse motor codes go through
    Linear -> LayerNorm -> ReLU -> Linear(2 S) (last layer zero-initialised, as in
    :class:`IntentionEncoder`). Why: the plain convolutional encoder memorised the 300 training
    layouts (block places read back from its output at 0.6 cm on training and 10 cm on validation
    scenes), while keypoints locate the blocks by construction, wherever they stand (2 cm on
    validation scenes of the training combos after the same 1,500 supervised steps;
    docs/training.md).

    With ``role_inference`` the goal frame is not read: the MLP takes the prefix frame's 2K
    coordinates and the motor codes, and the intention holds the places in block order (the
    roles are inferred by planning; :class:`vpc.config.Architecture`).
    """

    def __init__(self, config: VPCConfig) -> None:
        super().__init__()
        e1, k = config.encoder_channels
        self.view_size = config.view_size
        self.conv = nn.Sequential(nn.Conv2d(3, e1, 5, padding=2), nn.ReLU(), nn.Conv2d(e1, k, 3, padding=1))
        grid = torch.linspace(-1.0, 1.0, config.view_size)
        self.register_buffer("grid_x", grid.repeat(config.view_size), persistent=False)
        self.register_buffer("grid_y", grid.repeat_interleave(config.view_size), persistent=False)
        motor = config.prefix_len * config.n_joints * config.n_refs
        self.reads_goal = not config.role_inference
        self.mlp = nn.Sequential(
            nn.Linear((4 if self.reads_goal else 2) * k + motor, config.encoder_hidden),
            nn.LayerNorm(config.encoder_hidden),
            nn.ReLU(),
            nn.Linear(config.encoder_hidden, 2 * config.s0_dim),
        )
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def keypoints(self, frame: Tensor) -> Tensor:
        """``(B, 3, H, W)`` -> ``(B, 2K)``: the K soft-argmax points, x then y."""
        p = self.conv(F.adaptive_avg_pool2d(frame, self.view_size)).flatten(2).softmax(-1)  # (B, K, V*V)
        return torch.cat([p @ self.grid_x, p @ self.grid_y], -1)

    def forward(self, prefix_frame: Tensor, goal_frame: Tensor, prefix_motor: Tensor) -> tuple[Tensor, Tensor]:
        """Same interface as :class:`IntentionEncoder`."""
        frames = torch.cat([prefix_frame, goal_frame], 0) if self.reads_goal else prefix_frame
        points = self.keypoints(frames).chunk(2 if self.reads_goal else 1, 0)
        mu, raw = self.mlp(torch.cat([*points, prefix_motor.flatten(1)], -1)).chunk(2, -1)
        return mu, raw


def _encoder_classes() -> dict[str, type[nn.Module]]:
    from .place_encoder import PlaceEncoder  # it builds on KeypointEncoder, above

    return {"conv": IntentionEncoder, "keypoints": KeypointEncoder, "roles": RoleEncoder, "places": PlaceEncoder}


class Intention(nn.Module):
    """Prior and posteriors over the initial state s0 (see the module docstring).

    Attributes:
        prior_mu, prior_raw: the shared prior (learned if ``learn_prior``; init mu 0, sigma init).
        posterior_mu, posterior_raw: ``(n_sequences, S)`` free posteriors (``intention="free"``).
        encoder: the amortised posterior (``intention="amortised"``).
    """

    def __init__(self, config: VPCConfig) -> None:
        super().__init__()
        S = config.s0_dim
        self.s0_dim = S
        self.stochastic = config.stochastic
        self.sigma_floor = config.sigma_floor
        self.amortised = config.intention == "amortised"
        raw0 = math.log(config.posterior_sigma_init - config.sigma_floor)
        self.raw_init = raw0
        if config.learn_prior:
            self.prior_mu = nn.Parameter(torch.zeros(S))
            self.prior_raw = nn.Parameter(torch.full((S,), raw0)) if self.stochastic else None
        else:
            self.register_buffer("prior_mu", torch.zeros(S))
            self.register_buffer("prior_raw", torch.full((S,), raw0))
        if self.amortised:
            self.encoder = _encoder_classes()[config.encoder](config)
            self.posterior_mu = self.posterior_raw = None
        else:
            self.encoder = None
            n = max(config.n_sequences, 1)
            self.posterior_mu = nn.Parameter(torch.zeros(n, S))
            self.posterior_raw = nn.Parameter(torch.full((n, S), raw0)) if self.stochastic else None

    # -------------------------------------------------------------- parametrisation
    def sigma(self, raw: Tensor | None, like: Tensor) -> Tensor:
        """sigma = floor + exp(raw); 1 everywhere for the deterministic model."""
        if not self.stochastic or raw is None:
            return torch.ones_like(like)
        return self.sigma_floor + torch.exp(raw)

    def raw(self, sigma: Tensor) -> Tensor:
        """Inverse of :meth:`sigma`: raw = log(sigma - floor)."""
        return torch.log(sigma - self.sigma_floor)

    # -------------------------------------------------------------- distributions
    def prior(self) -> Gaussian:
        """The shared prior p(s0), ``(1, S)``."""
        mu = self.prior_mu[None]
        raw = None if self.prior_raw is None else self.prior_raw[None]
        return Gaussian(mu, self.sigma(raw, mu))

    def posterior(
        self,
        index: Tensor | None = None,
        prefix_frame: Tensor | None = None,
        goal_frame: Tensor | None = None,
        prefix_motor: Tensor | None = None,
        order: Tensor | None = None,
    ) -> Gaussian:
        """q(s0 | sequence): the free posterior of training sequences ``index`` (B,), or the
        amortised encoder's output for (prefix frame, goal frame, prefix motor); ``order``
        ``(B,)``: the role order an encoder of places gives them in
        (:class:`vpc.model.place_encoder.PlaceEncoder`; None: its block order)."""
        if self.amortised:
            if prefix_frame is None or goal_frame is None or prefix_motor is None:
                raise ModelInputError("the amortised intention needs prefix_frame, goal_frame and prefix_motor")
            extra = {} if order is None else {"order": order}
            mu, raw = self.encoder(prefix_frame, goal_frame, prefix_motor, **extra)
            return Gaussian(mu, self.sigma(raw + self.raw_init, mu))
        if index is None:
            raise ModelInputError("the free intention needs the training sequences' index")
        mu = self.posterior_mu[index]
        raw = None if self.posterior_raw is None else self.posterior_raw[index]
        return Gaussian(mu, self.sigma(raw, mu))

    def sample(self, q: Gaussian, generator: torch.Generator | None = None) -> Tensor:
        """s0 ~ q (reparameterised); the mean, with no noise drawn, when not stochastic."""
        return q.rsample(generator) if self.stochastic else q.mu

    def kl(self, q: Gaussian) -> Tensor:
        """KL(q || prior) per sequence, ``(B,)`` (sigma fixed to 1 when not stochastic)."""
        return q.kl(self.prior())

    def posterior_parameters(self) -> list[nn.Parameter]:
        """The free posteriors (their own learning rate); empty when amortised."""
        return [p for p in (self.posterior_mu, self.posterior_raw) if isinstance(p, nn.Parameter)]

    def prior_parameters(self) -> list[nn.Parameter]:
        return [p for p in (self.prior_mu, self.prior_raw) if isinstance(p, nn.Parameter)]
