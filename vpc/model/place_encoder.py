r"""An intention made of the places alone, in any role order (``encoder="places"``).

A model that infers its roles (``role_inference``) reads the blocks' places from the scene in
the dataset's block order (R, G, B), and training or planning gives them to the roles (base,
middle, top). With the keypoint encoder (:class:`vpc.model.intention.KeypointEncoder`) the
intention is a code of its K keypoints, and a role order moves it only along the layout
read-out's six directions (:meth:`vpc.model.layout.LayoutHead.role_orders`, the least change);
the other dimensions still describe the scene in block order. This encoder makes a role order an
exact permutation of everything the intention carries:

.. math::

    P = A\,\mathrm{kp}(v_{T_g}) + a \in \mathbb{R}^{3 \times 2}, \qquad
    P^\pi_r = P_{\pi(r)}, \qquad
    (\mu, \tilde\sigma) = \mathrm{MLP}([P^\pi, m_{1:T_g}])

with :math:`\mathrm{kp}` the K spatial soft-argmax keypoints of the last observed frame (as in
the keypoint encoder), :math:`P` the three blocks' places in block order, in the layout
read-out's standardised units (:class:`vpc.model.layout.LayoutHead`), :math:`\pi` a role order
of :data:`vpc.model.layout.ROLE_ORDERS` and :math:`m` the prefix's sparse motor codes. The MLP is
the role encoder's (Linear -> LayerNorm -> ReLU -> Linear(2 S), the last layer zero-initialised),
so the intention is in the position of the shipped model's, whose s0 is a function of the
role-ordered places and the prefix joints (:class:`vpc.model.role_encoder.RoleEncoder`), with
no task rule: the places come from the scene, the order from the demonstration (training) or
from the goal image by L_p (planning). :math:`P` is supervised by the layout loss in block order
(:meth:`place_loss`), besides the read-out of s0.

Why (docs/planning_quality.md, "The rule-free model's imagination does not carry the colours"):
the keypoint model's imagination did not paint the tower with the blocks its motion carried,
also for its own intention, while the role encoder's did once trained with hue jitter.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from ..config import VPCConfig
from .intention import KeypointEncoder
from .layout import ROLE_ORDERS

N_PLACES = 3


class PlaceEncoder(KeypointEncoder):
    """``encoder="places"`` (module docstring); needs ``role_inference``. Interface of
    :class:`vpc.model.intention.IntentionEncoder` plus ``order``: ``forward(prefix_frame,
    goal_frame, prefix_motor, order=None) -> (mu, raw)``; the goal frame is not read."""

    def __init__(self, config: VPCConfig) -> None:
        super().__init__(config)
        k = config.encoder_channels[1]
        motor = config.prefix_len * config.n_joints * config.n_refs
        self.read = nn.Linear(2 * k, 2 * N_PLACES)
        self.mlp = nn.Sequential(
            nn.Linear(2 * N_PLACES + motor, config.encoder_hidden),
            nn.LayerNorm(config.encoder_hidden),
            nn.ReLU(),
            nn.Linear(config.encoder_hidden, 2 * config.s0_dim),
        )
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)
        self.register_buffer("orders", torch.tensor(ROLE_ORDERS), persistent=False)  # (6, 3)

    def places(self, prefix_frame: Tensor) -> Tensor:
        """``(B, 3, H, W)`` -> P ``(B, 3, 2)``: the blocks' places in block order (read-out units)."""
        return self.read(self.keypoints(prefix_frame)).view(-1, N_PLACES, 2)

    def forward(self, prefix_frame: Tensor, goal_frame: Tensor, prefix_motor: Tensor,
                order: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """(mu, raw) with the places given to the roles by ``order`` ``(B,)`` (indices into
        :data:`~vpc.model.layout.ROLE_ORDERS`; None: the identity, block order)."""
        p = self.places(prefix_frame)
        if order is not None:
            idx = self.orders[order.to(p.device)]  # (B, 3): role r takes block idx[b, r]'s place
            p = torch.gather(p, 1, idx[..., None].expand(-1, -1, 2))
        return self._encode(p, prefix_motor)

    def all_orders(self, prefix_frame: Tensor, prefix_motor: Tensor) -> Tensor:
        """The means of :meth:`forward` in all six orders, ``(B, 6, S)`` (the identity first),
        the places read once."""
        p = self.places(prefix_frame)[:, self.orders]  # (B, 6, 3, 2)
        B, O = p.shape[:2]
        motor = prefix_motor.flatten(1).repeat_interleave(O, 0)
        mu, _ = self._encode(p.reshape(B * O, N_PLACES, 2), motor)
        return mu.view(B, O, -1)

    def _encode(self, p: Tensor, prefix_motor: Tensor) -> tuple[Tensor, Tensor]:
        """Role-ordered places ``(B, 3, 2)`` and motor codes -> (mu, raw)."""
        return self.mlp(torch.cat([p.flatten(1), prefix_motor.flatten(1)], -1)).chunk(2, -1)

    def place_loss(self, prefix_frame: Tensor, xy_std: Tensor) -> Tensor:
        """Per sequence ``(B,)``: the squared error of P against block-ordered standardised xy
        ``(B, 3, 2)`` (the layout loss's units, :meth:`LayoutHead.standardise`)."""
        return ((self.places(prefix_frame) - xy_std) ** 2).sum((1, 2))
