"""The :class:`Plan` value: a planned visuomotor sequence, with its ``.npz`` I/O."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..data import tensor_to_frames
from ..files import atomic_write
from ..model.stn import window_pixels

if TYPE_CHECKING:
    from ..model.network import Rollout, VPCNetwork

#: npz keys of :meth:`Plan.save` that hold arrays; the rest of the fields go into ``meta``.
_ARRAY_FIELDS = (
    "frames",
    "peripheral",
    "central",
    "background",
    "attention",
    "attention_px",
    "motor_probs",
    "joints",
    "loss_history",
    "restart_loss_history",
    "mu",
    "sigma",
    "s0",
)


@dataclass
class Plan:
    """A planned visuomotor sequence (the mental simulation of the best intention found).

    Images are uint8 ``(T, H, W, 3)``; ``central`` is the ventral stream's prediction in view
    coordinates ``(T, V, V, 3)``; ``background`` is None for a model without background memory.
    ``attention`` holds alpha = (s, tx, ty) in normalised coordinates, ``attention_px`` the window
    centre (u, v) in image pixels (pixel (0, 0) = the top-left pixel's centre; u to the right,
    v down) and ``attention_half_px`` the window's half-side in pixels.

    ``loss_history[e]`` is the lowest L_p of epoch e over all restarts and samples;
    ``restart_loss_history[e, r]`` that of restart r. ``loss`` is the plan's own L_p (the lowest
    of everything the search evaluated: the start's mean and every sample), ``loss_terms`` its
    parts, ``start_loss`` L_p of the start's mean (``loss <= start_loss``). ``mu, sigma`` are the
    intention of the restart that produced the plan at the epoch it was drawn, ``s0`` the drawn
    initial state itself; ``best_epoch = -1``: the plan is the start's mean.
    """

    frames: np.ndarray
    peripheral: np.ndarray
    central: np.ndarray
    background: np.ndarray | None
    attention: np.ndarray
    attention_px: np.ndarray
    attention_half_px: np.ndarray
    motor_probs: np.ndarray
    joints: np.ndarray
    loss_history: np.ndarray
    restart_loss_history: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    s0: np.ndarray
    loss: float
    loss_terms: dict[str, float] = field(default_factory=dict)
    best_epoch: int = -1
    best_restart: int = -1
    start_loss: float = float("nan")
    seconds: float = 0.0
    prefix_len: int = 0
    protocol: dict[str, Any] = field(default_factory=dict)

    @property
    def intention(self) -> tuple[np.ndarray, np.ndarray]:
        """(mu, sigma) of the plan's intention, ``(S,)`` each."""
        return self.mu, self.sigma

    @property
    def T(self) -> int:
        return self.frames.shape[0]

    @classmethod
    def from_rollout(cls, model: VPCNetwork, ro: Rollout, **kw: Any) -> Plan:
        """A one-rollout :class:`Rollout` (every field recorded) -> :class:`Plan` (numpy);
        ``kw`` are the search's fields (loss, histories, intention, ...)."""
        size = model.config.image_size
        att = ro.attention[0].detach().float()
        px = window_pixels(att, size)
        probs = ro.motor_probs[0].detach()
        return cls(
            frames=tensor_to_frames(ro.frame[0]),
            peripheral=tensor_to_frames(ro.peripheral[0]),
            central=tensor_to_frames(ro.central[0]),
            background=None if ro.background is None else tensor_to_frames(ro.background[0]),
            attention=att.cpu().numpy(),
            attention_px=px[:, :2].cpu().numpy(),
            attention_half_px=px[:, 2].cpu().numpy(),
            motor_probs=probs.cpu().numpy(),
            joints=model.decode_motor(probs).cpu().numpy(),
            **kw,
        )

    def save(self, path: str | Path) -> Path:
        """Write the plan as a compressed ``.npz`` (atomically). The background of a model
        without memory is stored as an empty ``(0, H, W, 3)`` array."""
        arrays: dict[str, np.ndarray] = {}
        for name in _ARRAY_FIELDS:
            v = getattr(self, name)
            if v is None:
                v = np.zeros((0, *self.frames.shape[1:]), np.uint8)
            arrays[name] = np.asarray(v)
        arrays["attention_half_px"] = np.asarray(self.attention_half_px)
        meta = {
            "loss": self.loss,
            "loss_terms": self.loss_terms,
            "best_epoch": self.best_epoch,
            "best_restart": self.best_restart,
            "start_loss": self.start_loss,
            "seconds": self.seconds,
            "prefix_len": self.prefix_len,
            "protocol": self.protocol,
        }
        arrays["meta"] = np.asarray(json.dumps(meta))

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, **arrays)

        return atomic_write(Path(path), write)

    @classmethod
    def load(cls, path: str | Path) -> Plan:
        """Read a plan written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        meta = json.loads(str(arrays.pop("meta")))
        if arrays["background"].shape[0] == 0:
            arrays["background"] = None
        return cls(**arrays, **meta)
