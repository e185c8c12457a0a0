"""The visual prediction module and the background memory (paper eqs. 13-16).

With ``up`` the bilinear upsampling from the view (32) to the image resolution (64) and ``f_w``
the STN write at the next step's attention alpha_{t+1}:

    w_{t+1}  = (1 - f_w(g_w)) * up(pv) + f_w(g_w) * f_w(cv)       (13)  write image
    r_{t+1}  = (1 - up(g_f)) * bg_t                                (14)  read memory
    v_{t+1}  = r_{t+1} + up(g_f) * w_{t+1}                          (15)  visual prediction
    bg_{t+1} = (1 - up(g_b)) * bg_t + up(g_b) * w_{t+1}              (16)  memory update

Without background memory (the ablation) the prediction is the write image, v_{t+1} = w_{t+1},
and there is neither a read memory nor a memory state. With a coarser periphery
(the config's ``periphery_factor`` f > 1) ``up(pv)`` is
``up(down_f(pv))``: the peripheral image carries no detail finer than f view pixels, which the
central image written into the window can add. Neither class has parameters: the
images and gates come from the streams' heads.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .resample import downsample, upsample
from .stn import stn_write


class BackgroundMemory(nn.Module):
    """The occlusion-free memory image bg and its two gates (eqs. 14 and 16)."""

    @staticmethod
    def read(bg: Tensor, g_f: Tensor) -> Tensor:
        """r = (1 - g_f) * bg: the memory where the foreground does not cover it."""
        return torch.addcmul(bg, g_f, bg, value=-1.0)  # bg - g_f * bg, one pass

    @staticmethod
    def update(bg: Tensor, g_b: Tensor, w: Tensor) -> Tensor:
        """bg' = (1 - g_b) * bg + g_b * w: write the new image where g_b is open."""
        return torch.lerp(bg, w.to(bg.dtype), g_b.to(bg.dtype))  # one dtype under bf16 autocast


@dataclass
class VisualPrediction:
    """Outputs of one step of the visual prediction module (all ``(B, C, H, W)`` at image size)."""

    frame: Tensor  # v_{t+1}
    write: Tensor  # w_{t+1}
    peripheral: Tensor  # up(pv)
    write_mask: Tensor  # f_w(g_w)
    read: Tensor | None  # r_{t+1}
    background: Tensor | None  # bg_{t+1}
    foreground: Tensor | None  # up(g_f)


class VisualPredictionModule(nn.Module):
    """Combine peripheral and central predictions with the background memory (eqs. 13-16)."""

    def __init__(self, image_size: int, background_memory: bool = True, periphery_factor: int = 1) -> None:
        super().__init__()
        self.image_size = image_size
        self.periphery_factor = periphery_factor
        self.memory = BackgroundMemory() if background_memory else None

    def up(self, x: Tensor) -> Tensor:
        """Bilinear upsampling from the view resolution to the image resolution."""
        return upsample(x, self.image_size)

    def forward(self, pv: Tensor, cv: Tensor, g_w: Tensor, alpha: Tensor, g_f: Tensor | None = None,
                g_b: Tensor | None = None, bg: Tensor | None = None) -> VisualPrediction:
        """One prediction from the heads' outputs at step t for step t+1.

        Args:
            pv: peripheral image (B, 3, V, V); cv: central image (B, 3, V, V).
            g_w: central write gate (B, 1, V, V); alpha: attention alpha_{t+1} (B, 3).
            g_f, g_b: foreground and memory gates (B, 1, V, V); bg: memory bg_t (B, 3, H, W).
                Required with background memory, ignored without.
        """
        # One upsampling and one STN write for all maps (same result as one call per map).
        central = stn_write(torch.cat([cv, g_w], 1), alpha, self.image_size)
        f_w_cv, write_mask = central.split([3, 1], 1)
        # Image-resolution maps are the cost of planning on a CPU (memory-bound): each equation
        # is one fused pass (lerp / addcmul) instead of 3-4 elementwise ops.
        coarse = self.periphery_factor > 1
        if self.memory is None:
            peripheral = self.up(downsample(pv, self.periphery_factor) if coarse else pv)
            w = torch.lerp(peripheral, f_w_cv.to(peripheral.dtype), write_mask.to(peripheral.dtype))
            return VisualPrediction(w, w, peripheral, write_mask, None, None, None)
        assert g_f is not None and g_b is not None and bg is not None
        if coarse:
            peripheral = self.up(downsample(pv, self.periphery_factor))
            fg, gb = self.up(torch.cat([g_f, g_b], 1)).split([1, 1], 1)
        else:
            peripheral, fg, gb = self.up(torch.cat([pv, g_f, g_b], 1)).split([3, 1, 1], 1)
        w = torch.lerp(peripheral, f_w_cv.to(peripheral.dtype), write_mask.to(peripheral.dtype))
        r = self.memory.read(bg, fg.to(bg.dtype))
        v = torch.addcmul(r, fg.to(r.dtype), w.to(r.dtype))  # r + up(g_f) * w
        return VisualPrediction(v, w, peripheral, write_mask, r, self.memory.update(bg, gb, w), fg)
