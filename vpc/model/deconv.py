"""The paper's 6x6 / stride 2 / pad 2 deconvolution, computed as a sub-pixel convolution.

A transposed convolution with kernel 6, stride 2 and padding 2 doubles the resolution. Each of
its four output phases (even/odd row, even/odd column) is an ordinary 3x3 convolution of the
input with every second tap of the 6x6 kernel, flipped:

    y[o, 2i + a, 2j + b] = sum_{c, u, v} x[c, i + u - 1, j + v - 1] * w[c, o, a + 4 - 2u, b + 4 - 2v]

so ``deconv(x) = pixel_shuffle(conv3x3(x, W'), 2)`` with ``W'`` a re-arrangement of the same
weights. :class:`Deconv` keeps ``nn.ConvTranspose2d``'s parameters (``weight`` is
``(C_in, C_out, 6, 6)``, as in the paper and in every checkpoint) and only computes it this
way: oneDNN's direct convolution is faster on CPU than PyTorch's transposed convolution for
these small maps (docs/measurements.md; ``tests/test_vpc_deconv.py`` checks the numbers are
the same). Other kernel/stride/padding combinations fall back to the transposed convolution.

When no gradient can flow to the weights (planning freezes them; evaluation runs under
``no_grad``), the re-arranged weights are computed once and reused until the parameters change
(their in-place version counter, storage, dtype or device): a rollout calls each deconvolution
once per step, and re-arranging the 6x6 kernels each time was 4 of the ~25 operators per call
and a quarter of the winners' pass at planning's batch of 6 (docs/planning_quality.md).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class Deconv(nn.ConvTranspose2d):
    """``nn.ConvTranspose2d`` (same parameters, same output) with a fast path for k=6, s=2, p=2."""

    def _subpixel(self) -> bool:
        return (
            self.kernel_size == (6, 6)
            and self.stride == (2, 2)
            and self.padding == (2, 2)
            and self.output_padding == (0, 0)
            and self.dilation == (1, 1)
            and self.groups == 1
        )

    def subpixel_weight(self) -> tuple[Tensor, Tensor | None]:
        """The 3x3 convolution ``(4 C_out, C_in, 3, 3)`` and bias ``(4 C_out,)`` of the four phases."""
        c_in, c_out = self.weight.shape[:2]
        # k = 2 q + a with a the output phase; tap u of the 3x3 conv is q = 2 - u.
        w = self.weight.view(c_in, c_out, 3, 2, 3, 2).flip(2, 4)  # (c, o, u, a, v, b)
        w = w.permute(1, 3, 5, 0, 2, 4).reshape(4 * c_out, c_in, 3, 3)  # (o, a, b) major
        bias = None if self.bias is None else self.bias.repeat_interleave(4)
        return w, bias

    def _phase_weight(self) -> tuple[Tensor, Tensor | None]:
        """:meth:`subpixel_weight`, cached while no gradient can reach the parameters."""
        params = [self.weight] + ([] if self.bias is None else [self.bias])
        if torch.is_grad_enabled() and any(p.requires_grad for p in params):
            return self.subpixel_weight()  # training: the re-arrangement is part of the graph
        key = tuple((p._version, p.data_ptr(), p.dtype, p.device) for p in params)
        cached = self.__dict__.get("_phase_cache")
        if cached is None or cached[0] != key:
            with torch.no_grad():
                cached = (key, self.subpixel_weight())
            self.__dict__["_phase_cache"] = cached  # not a buffer: never saved, rebuilt on change
        return cached[1]

    def forward(self, x: Tensor, output_size: list[int] | None = None) -> Tensor:
        if output_size is not None or not self._subpixel():
            return super().forward(x, output_size)
        w, b = self._phase_weight()
        return F.pixel_shuffle(F.conv2d(x, w, b, padding=1), 2)
