r"""Colour augmentations: the permutation of the encoder's warm start, the hue jitter of training.

A frame's colour channels are permuted, ``x'[c] = x[pi(c)]`` for one of the 3! permutations
``pi``, the same one for every frame of a sequence. The role encoder's warm-start target
(:mod:`vpc.model.layout`) is where the base, middle and top blocks stand at t = 0: a role is a
place in the goal's tower, so a permutation that recolours the blocks of both frames alike maps
an episode of goal order ``o`` to one of order ``pi(o)`` with the *same* targets. Demonstrations
cover only some of the orders (the training split lacks every order with blue at the base); the
permuted frames show every colour in every role. The table changes colour too; the role encoder
subtracts each channel's mean (:meth:`vpc.model.role_encoder.RoleEncoder.points`), so the table
reads as 0 in every order.

**Hue jitter** (``hue_jitter_deg``, the network's training): every frame of a sequence, the goal
frame included, is rotated in RGB space about the grey axis u = (1, 1, 1)/sqrt(3) by one angle
theta ~ U(-h, h) (Rodrigues' formula; the table's and the arm's greys stay as they are, the
blocks change hue), then clipped to the colour cube:

.. math::

    x' = \mathrm{clip}_{[0, 1]}\big(R_\theta x\big), \qquad
    R_\theta = \cos\theta\, I + (1 - \cos\theta)\, u u^\top + \sin\theta\, [u]_\times

on colours in [0, 1]. A 120-degree rotation maps red to green to blue (it is a cyclic channel
permutation), so it maps the training orders onto the unseen ones (GBR -> BRG, GRB -> BGR):
every unseen order is a training order turned by 120 or 240 degrees. A jitter of theta brings a
training sequence to within 120 - |theta| degrees of hue of an unseen order's colours, so ``h``
says how far the unseen orders stay from anything trained: ``h <= 60`` keeps every jittered
sequence at least as near its own order as any unseen one (45: a margin of 30 degrees), while
``h = 90`` trains on colours 30 degrees from the unseen orders'. Why: in the demonstrations the goal order fixes the colours of the moved blocks,
so the mental simulation can paint the tower from the intention's order instead of carrying the
colours it observed; a random hue per sequence makes the observed frames the only source of the
colours (docs/planning_quality.md).
"""

from __future__ import annotations

import itertools

import torch
from torch import Tensor

#: The 3! orders of the colour channels, ``(6, 3)``; row 0 is the identity.
PERMUTATIONS = torch.tensor(list(itertools.permutations(range(3))))


def random_permutations(batch: int, generator: torch.Generator) -> Tensor:
    """``(batch, 3)`` channel orders, each one of :data:`PERMUTATIONS` with probability 1/6."""
    return PERMUTATIONS[torch.randint(0, len(PERMUTATIONS), (batch,), generator=generator)]


def permute_colours(frames: Tensor, perm: Tensor) -> Tensor:
    """``frames`` ``(B, 3, H, W)`` with sequence b's channels reordered by ``perm[b]`` ``(B, 3)``:
    ``out[b, c] = frames[b, perm[b, c]]``."""
    if frames.dim() != 4 or frames.shape[1] != 3 or perm.shape != (frames.shape[0], 3):
        raise ValueError(f"permute_colours needs frames (B, 3, H, W) and perm (B, 3); got {tuple(frames.shape)} "
                         f"and {tuple(perm.shape)}")
    index = perm.to(frames.device)[:, :, None, None].expand(-1, -1, *frames.shape[2:])
    return frames.gather(1, index)


def hue_rotations(theta_deg: Tensor) -> Tensor:
    """``(B,)`` angles in degrees -> ``(B, 3, 3)`` rotations about the grey axis (module docstring)."""
    t = torch.deg2rad(theta_deg.double())
    u = torch.full((3,), 3 ** -0.5, dtype=torch.float64)
    cross = torch.tensor([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]], dtype=torch.float64)
    eye, outer = torch.eye(3, dtype=torch.float64), torch.outer(u, u)
    c, s = torch.cos(t)[:, None, None], torch.sin(t)[:, None, None]
    return (c * eye + (1 - c) * outer + s * cross).float()


def jitter_hue(frames: Tensor, theta_deg: Tensor) -> Tensor:
    """``frames`` ``(B, ..., 3, H, W)`` in [-1, 1], sequence b rotated by ``theta_deg[b]`` degrees
    about the grey axis (module docstring), clipped to the colour cube."""
    if frames.dim() < 4 or frames.shape[-3] != 3 or theta_deg.shape != (frames.shape[0],):
        raise ValueError(f"jitter_hue needs frames (B, ..., 3, H, W) and one angle per sequence (B,); got "
                         f"{tuple(frames.shape)} and {tuple(theta_deg.shape)}")
    rot = hue_rotations(theta_deg).to(frames)  # (B, 3, 3)
    x = (frames + 1) / 2
    shape = (frames.shape[0],) + (1,) * (frames.dim() - 4) + (3, 3)
    out = torch.einsum("b...ij,b...jhw->b...ihw", rot.view(shape), x)
    return out.clamp(0, 1) * 2 - 1
