r"""Colour permutation: the augmentation of the encoder's warm start.

A frame's colour channels are permuted, ``x'[c] = x[pi(c)]`` for one of the 3! permutations
``pi``, the same one for every frame of a sequence. The role encoder's warm-start target
(:mod:`vpc.model.layout`) is where the base, middle and top blocks stand at t = 0: a role is a
place in the goal's tower, so a permutation that recolours the blocks of both frames alike maps
an episode of goal order ``o`` to one of order ``pi(o)`` with the *same* targets. Demonstrations
cover only some of the orders (the training split lacks every order with blue at the base); the
permuted frames show every colour in every role. The table changes colour too; the role encoder
subtracts each channel's mean (:meth:`vpc.model.role_encoder.RoleEncoder.points`), so the table
reads as 0 in every order.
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
