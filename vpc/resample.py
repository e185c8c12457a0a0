"""Fixed resampling between the image (64) and the view (32) resolutions.

``downsample`` is the mean over k x k blocks (``avg_pool2d``); ``upsample`` is bilinear
interpolation with ``align_corners=False``. For the factor 2 used here the bilinear weights are
the separable stencil (1/4, 3/4, 3/4, 1/4) with edge replication, which we apply as one
depthwise transposed convolution: the same numbers as ``F.interpolate`` (tested), about
twice as fast forward+backward on CPU.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

_STENCIL = torch.tensor([0.25, 0.75, 0.75, 0.25])


def downsample(x: Tensor, factor: int) -> Tensor:
    """Mean over ``factor x factor`` blocks: (B, C, H, W) -> (B, C, H/f, W/f)."""
    if factor == 1:
        return x
    if factor == 2:
        return (x[..., ::2, ::2] + x[..., 1::2, ::2] + x[..., ::2, 1::2] + x[..., 1::2, 1::2]) * 0.25
    return F.avg_pool2d(x, factor)


def upsample(x: Tensor, size: int) -> Tensor:
    """Bilinear (align_corners=False) upsampling of (B, C, h, h) to (B, C, size, size)."""
    h = x.shape[-1]
    if h == size:
        return x
    if size != 2 * h:
        return F.interpolate(x, size=size, mode="bilinear", align_corners=False)
    C = x.shape[1]
    k = _STENCIL.to(device=x.device, dtype=x.dtype)
    kernel = (k[:, None] * k[None]).expand(C, 1, 4, 4)
    return F.conv_transpose2d(F.pad(x, (1, 1, 1, 1), mode="replicate"), kernel, stride=2, padding=3, groups=C)
