"""The VPC network of Jung, Matsumoto & Tani (2019): one time step and whole rollouts.

State and prediction, per step t (see the modules for each equation):

    x_d = downsample([v_t, r_t])        x_v = read([v_t, r_t], alpha_t)        (stream inputs)
    dorsal_t  = DorsalStream(x_d, m_t, dorsal_{t-1}, a_{t-1})
    ventral_t = VentralStream(x_v, m_t, ventral_{t-1}, a_{t-1})
    a_t = IntegrationLSTM(top layers of dorsal_t and ventral_t, a_{t-1})
    alpha_{t+1} = MLP(m^1_d, m^1_v),    m_{t+1} = softmax_K(MLP(m^1_d, m^1_v))
    pv, g_f, g_b <- dorsal visual layer 1;   cv, g_w <- ventral visual layer 1
    v_{t+1}, r_{t+1}, bg_{t+1} = VisualPredictionModule(pv, cv, g_w, alpha_{t+1}, g_f, g_b, bg_t)

Initial state: s0 initialises *every* recurrent cell state through one linear map,
c_0 = W_0 s0 + b_0 and h_0 = tanh(c_0), for all ConvLSTM and LSTM layers of both streams and
the integration LSTM (with only the integration LSTM, s0 would need three steps to reach the
heads). bg_0 = 0 (grey; with ``memory_init="observed"`` the first observed frame when a prefix is
given, so the memory holds the scene's colours from the start) and the heads applied to the initial state give the model's own
prediction of the first step (v_0, m_0, alpha_0).

Inputs (``rollout``): for t < len(prefix) the observed frame/joints; otherwise, when teacher
targets are given (training), the closed-loop blend ``(1 - w) * own + w * target`` with w = 0.1;
otherwise (planning / free generation) the model's own prediction.

Planning (error regression) uses the same pieces on a batch of intentions, e.g.::

    q = model.intention_start(obs_frames, obs_motor, goal)       # prior, or amortised posterior
    s0 = q.mu + torch.randn(R * S, dim) * q.sigma                 # restarts x samples at once
    ro = model.generate(s0, T, obs_frames, obs_motor)             # prefix as input iff observe_prefix
    vision, motor = model.step_losses(ro, target_frames, target_motor)   # (R * S, T) each
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor, nn

from ..config import VPCConfig
from ..errors import ConfigError, ModelInputError
from .heads import AttentionHead, MotorHead
from .integration import IntegrationLSTM
from .intention import Gaussian, Intention
from .layout import LayoutHead
from .memory import VisualPredictionModule
from .pixel_weight import change_weights, colour_weights
from .place_encoder import PlaceEncoder
from .motor import SparseMotorEncoding, encoding_from_data
from .stn import stn_read
from .streams import DorsalStream, StreamState, VentralStream, layer_sizes


@dataclass
class NetworkState:
    """All recurrent states at one step."""

    dorsal: StreamState
    ventral: StreamState
    a: Tensor  # integration LSTM output a_t
    c: Tensor  # integration LSTM cell


@dataclass
class StepPrediction:
    """The model's prediction for one step (``(B, ...)``)."""

    frame: Tensor  # v, (B, 3, H, W)
    peripheral: Tensor  # up(pv), (B, 3, H, W)
    central: Tensor  # cv, (B, 3, V, V)
    write_mask: Tensor  # f_w(g_w), (B, 1, H, W)
    background: Tensor | None  # bg, (B, 3, H, W)
    read_memory: Tensor | None  # r, (B, 3, H, W)
    foreground: Tensor | None  # up(g_f), (B, 1, H, W)
    attention: Tensor  # alpha = (s, tx, ty), (B, 3)
    motor_logp: Tensor  # log m, (B, J, K)


@dataclass
class Rollout:
    """A whole predicted sequence, every field stacked over time: ``(B, T, ...)``.

    ``inputs``/``input_motor`` are what the network was fed at steps 0..T-2 (``(B, T-1, ...)``).
    Fields the rollout was not asked to ``record`` are None, as are the memory fields
    (``background``, ``read_memory``, ``foreground``) without background memory.
    """

    frame: Tensor
    peripheral: Tensor
    central: Tensor
    write_mask: Tensor
    background: Tensor | None
    read_memory: Tensor | None
    foreground: Tensor | None
    attention: Tensor
    motor_logp: Tensor
    inputs: Tensor
    input_motor: Tensor

    @property
    def motor_probs(self) -> Tensor:
        """Per-joint motor probabilities, ``(B, T, J, K)``."""
        return self.motor_logp.exp()

    def float(self) -> Rollout:
        """Every floating-point field in float32 (a rollout made under bfloat16 autocast)."""
        return Rollout(**{f.name: (v.float() if isinstance(v := getattr(self, f.name), Tensor)
                                   and v.is_floating_point() else v) for f in fields(self)})

    def __getitem__(self, index: int | slice | Tensor) -> Rollout:
        """Select along the batch dimension (e.g. the best of many samples)."""
        return Rollout(**{f.name: (None if (v := getattr(self, f.name)) is None else v[index]) for f in fields(self)})


#: The rollout fields the training loss needs.
LOSS_FIELDS = ("frame", "peripheral", "motor_logp")


class Losses(NamedTuple):
    """Batch-mean training terms (per sequence: summed over steps and pixels/joints)."""

    loss: Tensor  # L_v + lambda_m L_m + beta * KL (+ lambda_b L_b) (+ lambda_g L_g)
    vision: Tensor  # L_v
    motor: Tensor  # L_m (unweighted)
    kl: Tensor  # KL(q || p)
    layout: Tensor | None = None  # L_b of the layout read-out (None when it is off or not given)
    central: Tensor | None = None  # L_g of the central image (None when central_weight is 0)


class InitialState(nn.Module):
    """s0 -> every recurrent cell state: c_0 = W_0 s0 + b_0, h_0 = tanh(c_0)."""

    def __init__(self, s0_dim: int, sizes: list[int]) -> None:
        super().__init__()
        self.sizes = sizes
        self.linear = nn.Linear(s0_dim, sum(sizes))

    def forward(self, s0: Tensor) -> list[Tensor]:
        return list(self.linear(s0).split(self.sizes, -1))


class VPCNetwork(nn.Module):
    """The dual-stream visuomotor predictive-coding network with its intention.

    Build it from a config whose data-derived fields are filled (:meth:`VPCConfig.with_data`);
    :meth:`VPCNetwork.for_data` does that from joint trajectories.
    """

    def __init__(self, config: VPCConfig) -> None:
        super().__init__()
        if not config.motor_range or not config.motor_sigma:
            raise ConfigError(
                "the config has no motor encoding ranges; fill them from the data "
                "(VPCConfig.with_data or VPCNetwork.for_data)"
            )
        self.config = config
        self.motor_encoding = SparseMotorEncoding(
            config.motor_range, config.motor_sigma, config.n_refs, config.motor_margin
        )
        self.dorsal = DorsalStream(config)
        self.ventral = VentralStream(config)
        sizes = layer_sizes(config)
        self.integration = IntegrationLSTM(
            config.visual_channels[2] * sizes[2] ** 2, config.motor_units[2], config.integration_units
        )
        m1 = 2 * config.motor_units[0]
        self.attention_head = AttentionHead(m1, config.head_hidden, config.min_zoom, config.max_zoom,
                                            config.attention_place)
        self.motor_head = MotorHead(m1, config.head_hidden, config.n_joints, config.n_refs)
        self.prediction = VisualPredictionModule(config.image_size, config.background_memory,
                                                 config.periphery_factor)
        self.initial_state = InitialState(
            config.s0_dim,
            self.dorsal.state_numel() + self.ventral.state_numel() + [config.integration_units],
        )
        self.intention = Intention(config)
        self.layout = LayoutHead(config.s0_dim) if config.layout_weight > 0 else None

    @classmethod
    def for_data(cls, config: VPCConfig, joints: np.ndarray) -> VPCNetwork:
        """Build for training on joint trajectories ``(N, T, J)``: fills the data-derived fields."""
        ranges, sigma = encoding_from_data(joints, config.n_refs, config.motor_margin)
        return cls(config.with_data(joints.shape[0], joints.shape[1], ranges, sigma))

    # ------------------------------------------------------------------ one step
    def initial(self, s0: Tensor) -> NetworkState:
        """The recurrent state at t = 0 from s0 ``(B, S)``."""
        cells = self.initial_state(s0)
        d, v = cells[:6], cells[6:12]
        c = cells[12]
        return NetworkState(self.dorsal.state_from(d), self.ventral.state_from(v), torch.tanh(c), c)

    def predict(self, state: NetworkState, background: Tensor | None) -> StepPrediction:
        """Heads + visual prediction module: the prediction for the next step."""
        d = self.dorsal.predict(state.dorsal)  # [pv, g_f, g_b]
        v = self.ventral.predict(state.ventral)  # [cv, g_w]
        pv, g_f, g_b = d.split([3, 1, 1], 1) if d.shape[1] == 5 else (d, None, None)
        cv, g_w = v.split([3, 1], 1)
        m1 = torch.cat([state.dorsal.mh[0], state.ventral.mh[0]], -1)
        alpha = self.attention_head(m1)
        vp = self.prediction(pv, cv, g_w, alpha, g_f, g_b, background)
        return StepPrediction(
            frame=vp.frame,
            peripheral=vp.peripheral,
            central=cv,
            write_mask=vp.write_mask,
            background=vp.background,
            read_memory=vp.read,
            foreground=vp.foreground,
            attention=alpha,
            motor_logp=self.motor_head(m1),
        )

    def step(self, state: NetworkState, frame: Tensor, read_memory: Tensor | None, motor: Tensor,
             attention: Tensor) -> NetworkState:
        """Advance the recurrent state by one step on the input (v_t, r_t, m_t) and alpha_t."""
        if not self.config.background_memory:
            read_memory = None
        m = motor.flatten(1)
        maps = (frame,) if read_memory is None else (frame, read_memory)  # [v_t, r_t]
        dorsal = self.dorsal(self.dorsal.view(maps), m, state.dorsal, state.a)
        ventral = self.ventral(self.ventral.view(maps, attention), m, state.ventral, state.a)
        a, c = self.integration(
            (dorsal.vh[2], dorsal.mh[2]), (ventral.vh[2], ventral.mh[2]), (state.a, state.c)
        )
        return NetworkState(dorsal, ventral, a, c)

    # ------------------------------------------------------------------ sequences
    def rollout(self, s0: Tensor, steps: int, prefix_frames: Tensor | None = None,
                prefix_motor: Tensor | None = None, teacher_frames: Tensor | None = None,
                teacher_motor: Tensor | None = None, teacher_weight: float | None = None,
                record: Collection[str] | None = None, keep_steps: Collection[int] | None = None,
                detach_feedback: bool = False) -> Rollout:
        """Generate ``steps`` predicted steps from a batch of intentions ``s0`` ``(B, S)``.

        Args:
            s0: initial states, one per rollout (e.g. restarts x samples in planning).
            steps: T, the number of predicted steps (t = 0..T-1).
            prefix_frames, prefix_motor: observed ``(B or 1, P, 3, H, W)`` frames in [-1, 1] and
                ``(B or 1, P, J, K)`` motor codes fed as the input for t < P.
            teacher_frames, teacher_motor: targets ``(B or 1, T, ...)``; for t >= P the input is
                ``(1 - w) * own + w * target`` (training). Without them: closed loop, own predictions.
            teacher_weight: w (default: ``config.teacher_weight`` = 0.1).
            record: the :class:`Rollout` fields to keep (default: all); the others are None.
                Training keeps only what the loss needs, which saves memory and time.
            keep_steps: keep the predictions of these steps only (sorted, in ``0..steps-1``;
                the Rollout's time axis is then ``len(keep_steps)`` long). Planning's selection
                pass keeps the steps its loss reads (the prefix and the goal step), which saves
                the copies and the memory of 50 full-resolution frames per rollout. The
                ``inputs``/``input_motor`` fields cannot be recorded with it.
            detach_feedback: cut the gradient through the model's own predictions where they
                are fed back as the next input (training's ``feedback_grad=False``).
        """
        B = s0.shape[0]
        w = self.config.teacher_weight if teacher_weight is None else teacher_weight
        P = 0 if prefix_frames is None else prefix_frames.shape[1]
        if (prefix_frames is None) != (prefix_motor is None):
            raise ModelInputError("give both prefix_frames and prefix_motor, or neither")
        if (teacher_frames is None) != (teacher_motor is None):
            raise ModelInputError("give both teacher_frames and teacher_motor, or neither")
        if P > steps:
            raise ModelInputError(f"the prefix ({P} steps) is longer than the rollout ({steps} steps)")
        keep = lambda name: record is None or name in record  # noqa: E731
        keep_step = _kept_steps(keep_steps, steps, keep("inputs") or keep("input_motor"))
        keep_inputs = keep("inputs") or keep("input_motor")
        state = self.initial(s0)
        pred = self.predict(state, self._initial_memory(s0, prefix_frames))
        preds, inputs, input_motor = [pred] if keep_step(0) else [], [], []
        for t in range(steps - 1):
            if t < P:
                v_in = prefix_frames[:, t].expand(B, -1, -1, -1)
                m_in = prefix_motor[:, t].expand(B, -1, -1)
            else:
                own_v, own_m = pred.frame, pred.motor_logp.exp()
                if detach_feedback:
                    own_v, own_m = own_v.detach(), own_m.detach()
                if teacher_frames is not None:
                    v_in = torch.lerp(own_v, teacher_frames[:, t].to(own_v.dtype), w)  # (1 - w) own + w target
                    m_in = torch.lerp(own_m, teacher_motor[:, t].to(own_m.dtype), w)
                else:
                    v_in, m_in = own_v, own_m
            if keep_inputs:
                inputs.append(v_in)
                input_motor.append(m_in)
            state = self.step(state, v_in, pred.read_memory, m_in, pred.attention)
            pred = self.predict(state, pred.background)
            if keep_step(t + 1):
                preds.append(pred)
        return _stacked(preds, {"inputs": inputs, "input_motor": input_motor}, keep, B)

    def _initial_memory(self, s0: Tensor, prefix_frames: Tensor | None) -> Tensor | None:
        """bg_0 for a batch of ``s0``: the first observed frame (``memory_init="observed"`` with
        a prefix), else grey (0); None without the background memory."""
        if not self.config.background_memory:
            return None
        if self.config.memory_init == "observed" and prefix_frames is not None and prefix_frames.shape[1] > 0:
            return prefix_frames[:, 0].to(s0.dtype).expand(s0.shape[0], -1, -1, -1).contiguous()
        size = self.config.image_size
        return s0.new_zeros(s0.shape[0], 3, size, size)

    def generate(self, s0: Tensor, steps: int, observed_frames: Tensor | None = None,
                 observed_motor: Tensor | None = None) -> Rollout:
        """A closed-loop rollout as in planning: the observed prefix (``(B or 1, Tg, ...)``) is the
        input for t < Tg if the model was trained with ``observe_prefix``, and ignored otherwise
        (paper-exact: the whole sequence comes from s0)."""
        if self.config.observe_prefix and observed_frames is not None:
            return self.rollout(s0, steps, observed_frames, observed_motor)
        return self.rollout(s0, steps)

    def training_rollout(self, s0: Tensor, frames: Tensor, motor: Tensor,
                         record: Collection[str] | None = None,
                         teacher_weight: float | None = None) -> Rollout:
        """The training rollout: observed prefix as input (if ``observe_prefix``), then the
        closed-loop blend ``(1 - w) own + w target`` (w: ``teacher_weight``, default the config's
        0.1); the fed-back predictions are detached unless ``config.feedback_grad``."""
        P = self.config.prefix_len if self.config.observe_prefix else 0
        prefix = (frames[:, :P], motor[:, :P]) if P else (None, None)
        return self.rollout(
            s0, frames.shape[1], *prefix, teacher_frames=frames, teacher_motor=motor, record=record,
            teacher_weight=teacher_weight, detach_feedback=not self.config.feedback_grad,
        )

    # ------------------------------------------------------------------ losses
    @staticmethod
    def pixel_errors(rollout: Rollout, frames: Tensor) -> Tensor:
        """``(B, T, 3, H, W)`` per-pixel vision errors (v_t - v~_t)^2 + (up(pv_t) - v~_t)^2."""
        return (rollout.frame - frames) ** 2 + (rollout.peripheral - frames) ** 2

    @staticmethod
    def step_losses(rollout: Rollout, frames: Tensor, motor: Tensor) -> tuple[Tensor, Tensor]:
        """Per-step loss terms ``(B, T)`` each (targets may have batch 1):

            L_v,t = sum_px (v_t - v~_t)^2 + (up(pv_t) - v~_t)^2      (:meth:`pixel_errors`)
            L_m,t = sum_joints KL(m~_t || m_t) = sum p~ (log p~ - log p)
        """
        vision = VPCNetwork.pixel_errors(rollout, frames).sum((2, 3, 4))
        return vision, VPCNetwork.motor_kl(rollout, motor).expand_as(vision)

    @staticmethod
    def motor_kl(rollout: Rollout, motor: Tensor) -> Tensor:
        """``(B, T)`` L_m,t = sum_joints KL(m~_t || m_t)."""
        return (torch.special.xlogy(motor, motor) - motor * rollout.motor_logp).sum((2, 3))

    @staticmethod
    def central_errors(central: Tensor, attention: Tensor, frames: Tensor, colour_weight: float = 0.0,
                       moves_window: bool = False) -> Tensor:
        """``(B, T)`` L_g,t = sum_view w (cv_t - STN_read(v~_t, alpha_t))^2: the central image's own
        error in its window, at the view's resolution. ``central`` ``(B, T, 3, V, V)`` and
        ``attention`` ``(B, T, 3)`` of a rollout, ``frames`` the targets ``(B, T, 3, H, W)``.
        The paper's L_v gives the periphery a term of its own, (up(pv) - v~)^2, and the central
        image none; this is that term for the ventral stream (``central_weight``). ``w``: the
        colour weights of the target glimpse (1 everywhere for ``colour_weight = 0``).
        ``moves_window`` False: the target is read at ``attention.detach()``, so the term's
        gradient reaches the central image only (the config's ``central_moves_window``)."""
        B, T = central.shape[:2]
        cv = central.flatten(0, 1)
        place = attention if moves_window else attention.detach()
        glimpse = stn_read(frames.flatten(0, 1), place.flatten(0, 1), cv.shape[-1])
        err = (cv - glimpse) ** 2
        if colour_weight > 0:
            err = colour_weights(glimpse, colour_weight) * err
        return err.sum((1, 2, 3)).reshape(B, T)

    @property
    def loss_start(self) -> int:
        """First step in the training loss: 0 (paper: v_0 is generated from s0) or 1 with
        ``observe_prefix`` (the first frame is an input, not a prediction)."""
        return 1 if self.config.observe_prefix else 0

    def intention_start(self, observed_frames: Tensor | None = None,
                        observed_motor: Tensor | None = None,
                        goal_frame: Tensor | None = None) -> Gaussian:
        """Where error regression starts, ``(B, S)``: the prior (``intention="free"``), or the
        amortised encoder's posterior for (the last observed frame ``observed_frames[:, -1]``,
        ``goal_frame`` (B, 3, H, W), ``observed_motor`` (B, Tg, J, K))."""
        if not self.intention.amortised:
            return self.intention.prior()
        if observed_frames is None or observed_motor is None or goal_frame is None:
            raise ModelInputError("the amortised intention needs the observed frames and joints and the goal frame")
        return self.intention.posterior(
            prefix_frame=observed_frames[:, -1], goal_frame=goal_frame, prefix_motor=observed_motor
        )

    def posterior(self, frames: Tensor, motor: Tensor, index: Tensor | None = None) -> Gaussian:
        """q(s0) of training sequences: free posteriors by ``index`` or the amortised encoder."""
        Tg = self.config.prefix_len
        return self.intention.posterior(index, frames[:, Tg - 1], frames[:, -1], motor[:, :Tg])

    def in_role_order(self, q: Gaussian, prefix_frame: Tensor, goal_frame: Tensor, prefix_motor: Tensor,
                      order: Tensor) -> Gaussian:
        """A ``role_inference`` model's posterior ``q`` (its places in block order) with the places
        given to the roles by ``order`` ``(B,)`` (indices into :data:`vpc.model.layout.ROLE_ORDERS`).
        An encoder of places re-encodes them permuted, with its own sigma
        (:class:`vpc.model.place_encoder.PlaceEncoder`); otherwise the least change of mu
        (:meth:`LayoutHead.in_role_order`), sigma kept. The inputs are the encoder's, as for
        :meth:`intention_start` (``prefix_frame`` the last observed frame)."""
        if isinstance(self.intention.encoder, PlaceEncoder):
            return self.intention.posterior(prefix_frame=prefix_frame, goal_frame=goal_frame,
                                            prefix_motor=prefix_motor, order=order)
        return Gaussian(self.layout.in_role_order(q.mu, order), q.sigma)

    def role_orders(self, q: Gaussian, prefix_frame: Tensor, goal_frame: Tensor, prefix_motor: Tensor) -> Tensor:
        """The means of :meth:`in_role_order` for all six orders, ``(B, 6, S)`` (the identity first)."""
        if isinstance(self.intention.encoder, PlaceEncoder):
            return self.intention.encoder.all_orders(prefix_frame, prefix_motor)
        return self.layout.role_orders(q.mu)

    def layout_loss(self, mu: Tensor, prefix_frame: Tensor, xy: Tensor) -> Tensor:
        """L_b per sequence ``(B,)`` (:mod:`vpc.model.layout`) of the read-out of ``mu`` against the
        initial block xy ``xy`` ``(B, 3, 2)`` (m), plus, for an encoder of places, the same error
        of its places P (:meth:`PlaceEncoder.place_loss`), both in block order there."""
        lb = self.layout.loss(mu.float(), xy)
        if isinstance(self.intention.encoder, PlaceEncoder):
            lb = lb + self.intention.encoder.place_loss(prefix_frame, self.layout.standardise(xy)).float()
        return lb

    def forward(self, frames: Tensor, motor: Tensor, index: Tensor | None = None,
                layout_xy: Tensor | None = None, teacher_weight: float | None = None,
                colour_weight: float | None = None, encoder_frames: Tensor | None = None,
                role_order: Tensor | None = None) -> Losses:
        """Training objective L = L_v + lambda_m L_m + beta KL(q || p) [+ lambda_b L_b] [+ lambda_g L_g]
        (L_g: :meth:`central_errors`, weighted like L_v's colours, where ``central_weight > 0``).
        L_v's objective weighs each pixel by the colour weights and, where ``vision_change_weight
        > 0``, by the change weights (:mod:`vpc.model.pixel_weight`); the reported L_v is unweighted.

        Args:
            frames: ``(B, T, 3, H, W)`` in [-1, 1]; motor: ``(B, T, J, K)`` target codes;
            index: ``(B,)`` training-sequence indices (free posteriors).
            layout_xy: ``(B, 3, 2)`` role-ordered initial block xy (m,
                :func:`vpc.model.layout.role_targets`) for the layout read-out; needed when
                ``config.layout_weight > 0``.
            teacher_weight: the closed-loop blend's target weight (default: the config's).
            colour_weight: the block pixels' extra weight lambda_c in L_v (default: the config's
                ``vision_colour_weight``; training passes :meth:`VPCConfig.colour_weight_at`).
            encoder_frames: the frames the amortised encoder reads (default ``frames``; the hue
                jitter passes the recorded ones, ``hue_jitter_deg``).
            role_order: ``(B,)`` each sequence's goal order as an index into
                :data:`vpc.model.layout.ROLE_ORDERS`, needed with ``role_inference``: the
                encoder's block-ordered places go to the roles in that order
                (:meth:`in_role_order`), and L_b reads the encoder's own output
                (``layout_xy`` then in block order; :meth:`layout_loss`).
        """
        cfg = self.config
        seen = frames if encoder_frames is None else encoder_frames
        Tg = cfg.prefix_len
        q = read = self.posterior(seen, motor, index)
        if cfg.role_inference:
            if role_order is None:
                raise ModelInputError("role_inference needs role_order, each sequence's goal order "
                                      "(vpc.model.layout.role_order_index)")
            q = self.in_role_order(q, seen[:, Tg - 1], seen[:, -1], motor[:, :Tg], role_order)
        s0 = self.intention.sample(q)
        record = LOSS_FIELDS + (("central", "attention") if cfg.central_weight > 0 else ())
        ro = self.training_rollout(s0, frames, motor, record=record, teacher_weight=teacher_weight)
        k = self.loss_start
        err = self.pixel_errors(ro, frames)[:, k:].float()  # the terms of step_losses, computed once
        lv = err.sum((1, 2, 3, 4)).mean()
        lm = self.motor_kl(ro, motor)[:, k:].float().sum(1).mean()
        kl = self.intention.kl(q).mean()
        lv_objective = lv
        colour = cfg.vision_colour_weight if colour_weight is None else colour_weight
        if colour > 0 or cfg.vision_change_weight > 0:  # the reported L_v stays unweighted
            w = colour_weights(frames[:, k:], colour)
            if cfg.vision_change_weight > 0:
                w = w * change_weights(frames, cfg.vision_change_weight)[:, k:]
            lv_objective = (w * err).sum((1, 2, 3, 4)).mean()
        loss = lv_objective + cfg.motor_weight * lm + cfg.beta * kl
        lc = None
        if cfg.central_weight > 0:
            lc = self.central_errors(ro.central[:, k:], ro.attention[:, k:], frames[:, k:], colour,
                                     cfg.central_moves_window).float().sum(1).mean()
            loss = loss + cfg.central_weight * lc
        lb = None
        if self.layout is not None:
            if layout_xy is None:
                raise ModelInputError("layout_weight > 0 needs layout_xy (the role-ordered initial block positions)")
            lb = self.layout_loss(read.mu, seen[:, Tg - 1], layout_xy).mean()
            loss = loss + cfg.layout_weight * lb
        return Losses(loss, lv, lm, kl, lb, lc)

    # ------------------------------------------------------------------ conversions
    def encode_joints(self, joints: Tensor) -> Tensor:
        """Joints ``(..., J)`` -> sparse motor codes ``(..., J, K)``."""
        return self.motor_encoding.encode(joints)

    def decode_motor(self, probs: Tensor) -> Tensor:
        """Motor probabilities ``(..., J, K)`` -> joints ``(..., J)``."""
        return self.motor_encoding.decode(probs)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def _kept_steps(keep_steps: Collection[int] | None, steps: int, keeps_inputs: bool) -> Callable[[int], bool]:
    """Whether :meth:`VPCNetwork.rollout` keeps step t's prediction (every step without
    ``keep_steps``); ``keep_steps`` must be non-empty steps in ``0..steps-1``, and cannot go
    with recorded inputs."""
    if keep_steps is None:
        return lambda t: True
    kept = {int(t) for t in keep_steps}
    if not kept or min(kept) < 0 or max(kept) >= steps:
        raise ModelInputError(f"keep_steps must be non-empty steps in 0..{steps - 1}, got {sorted(kept)}")
    if keeps_inputs:
        raise ModelInputError("keep_steps keeps predictions only: pass a record without inputs/input_motor")
    return kept.__contains__


def _stacked(preds: list[StepPrediction], inputs: dict[str, list[Tensor]], keep: Callable[[str], bool],
             B: int) -> Rollout:
    """The :class:`Rollout` of the kept steps' predictions and the fed inputs, each stacked on
    the time axis (dim 1); a field not kept is None, inputs of a rollout without fed steps are
    empty ``(B, 0, ...)``."""
    stack = lambda xs: None if xs[0] is None else torch.stack(xs, 1)  # noqa: E731
    out = {f.name: stack([getattr(p, f.name) for p in preds]) if keep(f.name) else None
           for f in fields(StepPrediction)}
    last = preds[-1] if preds else None
    for name, like_field in (("inputs", "frame"), ("input_motor", "motor_logp")):
        xs = inputs[name]
        if not keep(name):
            out[name] = None
        elif xs:
            out[name] = torch.stack(xs, 1)
        else:
            like = getattr(last, like_field)
            out[name] = like.new_zeros(B, 0, *like.shape[1:])
    return Rollout(**out)
