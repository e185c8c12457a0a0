"""The model/training config and its presets.

:class:`VPCConfig` holds everything that defines a trained model, in three frozen parts: the
network's :class:`Architecture` (layer sizes, the encoder, geometry, the intention and the
behaviour flags of the paper's ablations and of our intention variants), the training
:class:`Recipe` (optimiser, loss weights, schedule) and the :class:`DataFields` that
:func:`vpc.train` fills in from the dataset (number of training sequences, sequence length, the
motor encoding's ranges and sigmas). Every field also reads as an attribute of the config, and
it is stored flat (one key per field): the checkpoint stores it (``config.json`` beside it), and
:func:`vpc.load` rebuilds the same network from it.

A preset is a recipe: it sets the sizes (:data:`SIZE_FIELDS`) and the encoder recipe
(:data:`ENCODER_FIELDS`), and may set other fields; :data:`PRESETS` holds them, one row per
preset, and the fields' defaults are the row of :data:`DEFAULT_PRESET` (``cpu``), so that
``VPCConfig()`` is ``VPCConfig.from_preset("cpu")``. The ``cpu`` row carries the shipped model's
encoder recipe (:data:`SHIPPED_ENCODER`), ``paper`` and ``tiny`` the plain convolutional
encoder (:data:`CONV_ENCODER`).

The ``cpu`` preset doubles the paper's batch: on 2 CPU cores a training step is dominated by a
per-time-step cost that does not grow with the batch (small convolutions' backward passes), so
the larger batch trains more sequence-steps per second (``bench/train_throughput.py``; figures
in docs/measurements.md). ``--set batch_size=10`` restores the paper's.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from .errors import ConfigError

#: The fields every preset sets, in the order of a :data:`PRESETS` row.
SIZE_FIELDS = (
    "visual_channels",
    "recurrent_kernel",
    "motor_units",
    "integration_units",
    "head_hidden",
    "encoder_channels",
    "encoder_hidden",
    "batch_size",
)

#: The encoder recipe's fields, which every preset sets too.
ENCODER_FIELDS = ("encoder", "layout_pretrain_steps", "layout_pretrain_lr", "layout_pretrain_permute", "lr_encoder")

#: Fields filled from the training data by :meth:`VPCConfig.with_data`.
DATA_FIELDS = ("n_sequences", "seq_len", "motor_range", "motor_sigma")

#: The encoder recipe of the shipped model (docs/training.md, finding 7), part of the ``cpu``
#: preset: the role encoder, warm-started on the layout read-out for 2,000 steps on frames whose
#: colour channels are permuted at random (so that every colour plays every role, also the orders
#: the demonstrations lack), then frozen (a tiny lr keeps it the layout reader it was warm-started as).
SHIPPED_ENCODER: dict[str, Any] = dict(
    encoder="roles", layout_pretrain_steps=2000, layout_pretrain_lr=5e-3, layout_pretrain_permute=True,
    lr_encoder=1e-6,
)
#: The plain convolutional encoder, trained with the network (no warm start): the ``paper`` and
#: ``tiny`` presets' (``tiny`` for the tests' speed).
CONV_ENCODER: dict[str, Any] = dict(encoder="conv", layout_pretrain_steps=0, layout_pretrain_lr=2e-3,
                                     layout_pretrain_permute=False, lr_encoder=0.0)


def _row(*sizes: Any, **recipe: Any) -> dict[str, Any]:
    """One preset: the values of :data:`SIZE_FIELDS` in their order, then the encoder recipe
    (every one of :data:`ENCODER_FIELDS`) and other fields."""
    missing = [k for k in ENCODER_FIELDS if k not in recipe]
    if missing:
        raise ConfigError(f"a preset row needs every encoder field; missing {', '.join(missing)}")
    return {**dict(zip(SIZE_FIELDS, sizes, strict=True)), **recipe}


#: The presets, one row each. ``paper`` = the exact sizes of Jung, Matsumoto & Tani (2019).
PRESETS: dict[str, dict[str, Any]] = {
    # SIZE_FIELDS: visual_channels, recurrent_kernel, motor_units, integration_units,
    #              head_hidden, encoder_channels, encoder_hidden, batch_size
    "paper": _row((16, 32, 64), 5, (512, 256, 128), 512, 256, (32, 64), 256, 10, **CONV_ENCODER),
    "cpu": _row((4, 8, 16), 3, (64, 32, 32), 64, 64, (16, 16), 64, 20, **SHIPPED_ENCODER),
    # the shipped model's recipe in one run instead of a chain of branches: the cpu row (the
    # permuted warm start; the background memory starting from the first observed frame, the
    # default) with the block pixels weighted in the vision loss after 130 epochs of the
    # unweighted loss (weighted from the first epoch, the grasp error learns more slowly:
    # docs/training.md)
    "shipped": _row((4, 8, 16), 3, (64, 32, 32), 64, 64, (16, 16), 64, 20, **SHIPPED_ENCODER,
                    vision_colour_weight=20.0, vision_colour_after_epochs=130, memory_init="observed"),
    "tiny": _row((4, 4, 8), 3, (16, 16, 16), 16, 16, (4, 4), 16, 10, **CONV_ENCODER),
}

#: The preset of ``VPCConfig()`` and ``vpc-stack train``; its row gives the fields' defaults.
DEFAULT_PRESET = "cpu"
_DEFAULT_ROW = PRESETS[DEFAULT_PRESET]


@dataclass(frozen=True)
class Range:
    """The valid values of a numeric config field (of each entry of a tuple field): finite,
    ``lo <= x`` (``lo < x`` where ``open_lo``) and ``x <= hi``; ``hint`` says what the field
    does where its name does not."""

    lo: float = -math.inf
    hi: float = math.inf
    open_lo: bool = False
    hint: str = ""

    def holds(self, x: float) -> bool:
        return math.isfinite(x) and (x > self.lo if self.open_lo else x >= self.lo) and x <= self.hi

    def __str__(self) -> str:
        if self.hi < math.inf:
            return f"in {'(' if self.open_lo else '['}{self.lo:g}, {self.hi:g}]"
        return f"{'>' if self.open_lo else '>='} {self.lo:g}"


_POSITIVE, _COUNT, _NON_NEGATIVE, _FRACTION = Range(0, open_lo=True), Range(1), Range(0), Range(0, 1)

#: The valid range of every numeric field of :class:`VPCConfig`, checked whenever a config is
#: built (a config that trains must also load and plan: a negative KL weight, for one, trains
#: and then fails every plan). A bad value is refused before any work, with the field named.
RANGES: dict[str, Range] = {
    **dict.fromkeys(("visual_channels", "recurrent_kernel", "motor_units", "integration_units", "head_hidden",
                     "encoder_channels", "encoder_hidden", "batch_size", "n_joints", "s0_dim", "prefix_len",
                     "seq_len"), _COUNT),
    "lr_encoder": Range(0, hint="0: the network's lr"),
    "image_size": Range(8),
    "view_size": Range(8),
    "periphery_factor": Range(1, hint="the peripheral image is averaged over f x f view pixels; 1: the paper's"),
    "n_refs": Range(2, hint="reference points per joint: the sparse motor encoding needs two at least"),
    "min_zoom": Range(0, 1, open_lo=True, hint="the smallest attention window, a fraction of the image"),
    "max_zoom": Range(0, 1, open_lo=True, hint="the largest attention window, a fraction of the image"),
    "sigma_floor": _NON_NEGATIVE,
    "posterior_sigma_init": _POSITIVE,
    "beta": Range(0, hint="the KL weight; the paper's is 1e-5"),
    "teacher_weight": _FRACTION,
    "lr": _POSITIVE,
    "lr_posterior": _POSITIVE,
    "weight_decay": _NON_NEGATIVE,
    "grad_clip": Range(0, open_lo=True, hint="the gradient-norm clip; 0 would stop every update"),
    "motor_weight": _POSITIVE,
    "vision_colour_weight": Range(0, hint="0: the paper's unweighted vision loss"),
    "central_weight": Range(0, hint="0: the paper's loss, no term for the central image"),
    "vision_change_weight": Range(0, hint="0: the block pixels weigh alike, moving or not"),
    "vision_colour_after_epochs": _NON_NEGATIVE,
    "attention_restart_epoch": _NON_NEGATIVE,
    "hue_jitter_deg": Range(0, 119, hint="0: off; at most 119, so that no rotation maps the block colours onto "
                                         "each other (vpc.training.augment)"),
    "layout_weight": Range(0, hint="0: no layout read-out"),
    "layout_pretrain_steps": _NON_NEGATIVE,
    "layout_pretrain_lr": _POSITIVE,
    "warmup_updates": _NON_NEGATIVE,
    "teacher_weight_start": _FRACTION,
    "teacher_anneal_epochs": _NON_NEGATIVE,
    "n_sequences": _NON_NEGATIVE,
    "motor_range": Range(),
    "motor_margin": _NON_NEGATIVE,
    "motor_sigma": _POSITIVE,
}

def range_problem(name: str, value: Any, flag: str | None = None) -> str | None:
    """Why ``value`` is no valid value of the numeric field ``name`` (None where it is one):
    ``"need <name> <range>, not <value>"``, or with the command line's ``flag`` for it,
    ``"<flag> must be <a number|an integer> <range>, not <value>"``."""
    rng = RANGES[name]
    entries = value if isinstance(value, (tuple, list)) else (value,)
    flat = [x for e in entries for x in (e if isinstance(e, (tuple, list)) else (e,))]
    if all(isinstance(x, (int, float)) and not isinstance(x, bool) and rng.holds(x) for x in flat):
        return None
    what = str(rng) if rng.lo > -math.inf else "finite"
    hint = f" ({rng.hint})" if rng.hint else ""
    if flag:
        kind = "an integer" if name in INT_FIELDS else "a number"
        return f"{flag} must be {kind} {what}, not {_short(value)}{hint}"
    every = "every entry of " if isinstance(value, (tuple, list)) else ""
    return f"need {every}{name} {what}, not {_short(value)}{hint}"


@dataclass(frozen=True)
class Architecture:
    """The network's architecture: what its parameters' shapes and its forward pass depend on
    (besides :class:`DataFields`). Validated as part of a :class:`VPCConfig`.

    Sizes (per preset):
        visual_channels: feature maps of the 3 ConvLSTM layers of each stream's visual pathway.
        recurrent_kernel: kernel of the ConvLSTM recurrent convolution (not given in the paper).
        motor_units: units of the 3 LSTM layers of each stream's motor pathway.
        integration_units: units of the integration LSTM over both streams' top layers.
        head_hidden: hidden width of the attention and motor MLP heads.
        encoder_channels, encoder_hidden: the amortised intention encoder (unused if ``intention="free"``).
        encoder: ``"conv"`` (two strided convolutions,
            :class:`vpc.model.intention.IntentionEncoder`), ``"keypoints"`` (spatial-softmax
            keypoints, :class:`vpc.model.intention.KeypointEncoder`), ``"roles"`` (keypoints
            with channel-symmetric role attention, :class:`vpc.model.role_encoder.RoleEncoder`)
            or ``"places"`` (with ``role_inference``: the intention made of the blocks' places
            alone, given to the roles exactly, :class:`vpc.model.place_encoder.PlaceEncoder`).

    Fixed geometry:
        image_size: side of the input/predicted frames (64 in the paper and the datasets).
        view_size: side of the peripheral (dorsal) and central (ventral) views (half: 32).
        periphery_factor: f, the peripheral image ``pv`` that reaches the prediction is averaged
            over f x f view pixels before it is upsampled (1: the paper's, the view's
            resolution). Less detail in the periphery than in the window (read at ``view_size``)
            leaves the glimpse something to add, which gives its placement a gradient (the
            paper's central vision is the high-resolution part; docs/attention.md).
        n_joints, n_refs: motor dimensions (7 arm joints + gripper) and reference points per joint (K=10).
        min_zoom: smallest attention scale s; the window's side is ``s * image_size``.
        max_zoom: largest attention scale (1, the default: the whole image). Below the size of
            what moves, the window cannot frame the whole arm and has to choose the part of it
            where the glimpse pays most (docs/attention.md).
        attention_place: how the head's raw outputs place the window, ``t = (1 - s) p(a)``:
            ``"tanh"`` (p = tanh, the default: every run before the field; the window stays
            inside the image, and its place's gradient vanishes where the tanh saturates at
            the border) or ``"linear"`` (p = identity, as DRAW places its glimpse: no
            saturation; the window may reach past the border, where it reads the border's
            pixels repeated and writes nothing). What each does to a trained window:
            docs/attention.md.

    Intention (initial state s0 = mu + eps * sigma):
        intention: ``"amortised"`` (default: an encoder from the observed prefix and the last
            frame to the posterior, also the starting point of planning) or ``"free"`` (the
            paper: one learned posterior per training sequence; planning starts at the prior).
        s0_dim: dimension of s0 (an information bottleneck when small).
        stochastic: False = the paper's deterministic ablation (s0 = mu, KL with sigma fixed to 1).
        sigma_floor: lower bound on every sigma (sigma = floor + exp(raw)).
        learn_prior: learn the shared prior's mu and sigma (paper) or keep N(0, I).
        role_inference: True: the roles are inferred, not encoded. The amortised keypoint
            (or places) encoder reads the last observed frame alone (no goal frame), and its
            layout read-out gives the blocks' places in the dataset's block order (R, G, B): what
            the scene shows, no roles and no task rules. Training gives those places to the roles
            (base, middle, top) by the demonstration's goal order
            (:meth:`vpc.model.network.VPCNetwork.in_role_order`); planning infers the order from
            the goal image (``Protocol.role_orders`` is always on: the best of the six under
            L_p). False (default): the encoder maps (scene, goal) to role-ordered places.

    Behaviour:
        background_memory: False = the paper's ablation (no memory, no read-memory input).
        memory_init: the background memory's initial image bg_0: ``"observed"`` (default: the
            first observed frame when a prefix is given, grey without one), so that the memory
            holds the scene's colours from the first step, which the streams' prediction of
            2-pixel blocks does not keep; or ``"grey"`` (0 in [-1, 1], the paper's, what
            ``--paper-training`` uses). Measured as a
            30-epoch branch of a grey-memory run: colours kept 0.00 -> 0.21, vision loss -8 %,
            plans as good (docs/training.md).
        observe_prefix: True = the first ``prefix_len`` observed frames/joints are the network's
            input (blending starts at t = prefix_len); False = paper-exact (prefix only in the loss).
        prefix_len: Tg, the number of observed steps (5).

    Motor encoding: motor_margin (fraction of the range the reference points extend beyond the
    training data's on each side).

    Not from the paper (it does not state them): ``s0_dim`` (16), ``recurrent_kernel``,
    ``min_zoom`` and the initial-state map (see :mod:`vpc.model.network`).
    ``observe_prefix=True`` and ``intention="amortised"`` are the defaults because that variant
    planned best of the three trained with the same budget (prefix as input or only in the loss
    with free posteriors, amortised; docs/planning_quality.md and docs/history.md, "Which
    variant is the default").
    """

    # sizes (and the encoder): the default preset's row of PRESETS
    visual_channels: tuple[int, ...] = _DEFAULT_ROW["visual_channels"]
    recurrent_kernel: int = _DEFAULT_ROW["recurrent_kernel"]
    motor_units: tuple[int, ...] = _DEFAULT_ROW["motor_units"]
    integration_units: int = _DEFAULT_ROW["integration_units"]
    head_hidden: int = _DEFAULT_ROW["head_hidden"]
    encoder_channels: tuple[int, ...] = _DEFAULT_ROW["encoder_channels"]
    encoder_hidden: int = _DEFAULT_ROW["encoder_hidden"]
    encoder: str = _DEFAULT_ROW["encoder"]
    # geometry
    image_size: int = 64
    view_size: int = 32
    periphery_factor: int = 1
    n_joints: int = 8
    n_refs: int = 10
    min_zoom: float = 0.25
    max_zoom: float = 1.0
    attention_place: str = "tanh"
    # intention
    intention: str = "amortised"
    s0_dim: int = 16
    stochastic: bool = True
    sigma_floor: float = 0.0
    learn_prior: bool = True
    role_inference: bool = False
    # behaviour
    background_memory: bool = True
    memory_init: str = "observed"
    observe_prefix: bool = True
    prefix_len: int = 5
    # motor encoding
    motor_margin: float = 0.2


@dataclass(frozen=True)
class Recipe:
    """How the network is trained: the optimiser, the loss weights and the schedule (the
    training levers). Validated as part of a :class:`VPCConfig`.

    Training: batch_size, lr (weights and prior), lr_posterior (free posteriors), lr_encoder
    (the amortised encoder and the layout read-out; 0: ``lr``), weight_decay (network weights
    only), grad_clip (global gradient-norm clip), posterior_sigma_init (initial sigma of the
    prior and of the free posteriors; paper: 1), beta (KL weight of L = L_v + L_m + beta KL),
    teacher_weight (weight of the target in the closed-loop input blend; 0.1: 0.9 own + 0.1
    target).

    Training levers (docs/training.md; each field's paper setting is in :data:`PAPER_TRAINING`).
    The defaults are the recipe that learnt in the comparison of docs/training.md (motor weight
    100, layout read-out 1000, AdamW, lr 2e-3 with a 40-update warm-up, posterior sigma 0.1);
    :data:`PAPER_RECIPE` (``vpc-stack train --paper-training``) restores the paper's:
        motor_weight: lambda_m in L = L_v + lambda_m L_m + beta KL (paper: 1). L_v sums 2 x 3 x 64 x 64
            squared pixel errors per step, L_m 8 per-joint KLs, so unweighted the vision term's
            gradient dwarfs the motor term's (the measured norms: docs/training.md, finding 1).
        vision_colour_weight: lambda_c, extra weight of the target's saturated (block) pixels in
            L_v (:mod:`vpc.model.pixel_weight`; 0 = the paper's unweighted sum). The blocks cover
            ~1.4 % of a frame, so unweighted a dark blob of the mean colour costs almost nothing.
            The reported vision loss stays unweighted.
        vision_colour_after_epochs: the number of epochs trained on the unweighted vision loss
            before ``vision_colour_weight`` applies (0: from the first epoch). Weighted from the
            start, the block pixels' gradient shares the clipped update with the motor term while
            the motor pathway is still learning where to reach (docs/training.md, the one-command
            recipe); after it, the weight buys the mental simulation's colours.
        central_weight: lambda_g, weight of the central image's own error in its window,
            L_g = sum_t |cv_t - STN_read(v~_t, alpha_t)|^2 at the view's resolution, colour-weighted
            like L_v (:meth:`vpc.model.network.VPCNetwork.central_errors`; 0 = the paper's loss).
            The paper trains the periphery with a term of its own and the central image only
            through the composite frame (docs/attention.md).
        attention_restart_epoch: N > 0: after N epochs the attention head starts afresh (its
            initial, centred window; fresh weights drawn from the run's seed and N) and its
            optimiser moments are dropped, as ``--reinit attention_head`` does for a branch.
            For a window whose tanh place saturated at a border early in training, where it
            passes no gradient: the restart places it afresh once the streams predict (what it
            does with ``max_zoom`` below the arm's size: docs/attention.md). 0: never.
        hue_jitter_deg: h > 0: every training sequence's frames are hue-rotated by one angle
            theta ~ U(-h, h) degrees about the grey axis (:mod:`vpc.training.augment`), while the
            intention's encoder reads them as recorded. So the intention says where and in which
            role, and the colours the mental simulation paints must come from the frames it
            observes, not from the goal order (in the demonstrations the order fixes the moved
            blocks' colours). At most 119: a 120-degree rotation maps the colours onto each
            other and the training orders onto the unseen ones; h brings them within 120 - h
            degrees of hue, so at most 60 keeps the unseen orders unseen in the strict sense
            (:mod:`vpc.training.augment`). 0: off (the paper).
        central_moves_window: whether L_g's gradient reaches the window's place alpha through the
            target glimpse STN_read(v~, alpha). False (the default): the target is read at a
            detached alpha, so L_g's gradient reaches the place only through the central
            image's input (the ventral stream's read), as the periphery's term reaches the
            periphery. True: also through the target's read, which rewards a window on content
            that is easy to predict; the behaviour of runs of format <= 9. What each does to a
            trained window: docs/attention.md.
        vision_change_weight: lambda_d, extra weight in L_v (the composite frame's term, where the
            attention window's write competes with the periphery) on the target's block-coloured
            pixels that changed since the previous step: w_px (1 + lambda_d d_t,px) with
            d_t = ramp(chroma(v~_t)) [sum_c |v~_t - v~_{t-1}| > 0.3] (the chroma ramp of
            :func:`vpc.model.pixel_weight.colour_weights`). In these frames those pixels are the
            carried cube's, at the hand, where motion alone points at the arm (docs/attention.md). Read from the recorded frames, in the loss only; it names no robot
            part. From the first epoch, on top of the colour weight where that applies. 0: off.
        layout_weight: weight of an auxiliary loss that reads the goal-ordered initial block
            positions (base, middle, top; xy, standardised) linearly off the intention's mean
            (:class:`vpc.model.layout.LayoutHead`); 0 = off (paper). It asks s0 to *be* the plan's
            parameters: where to pick and where to place, independent of the colours.
        layout_pretrain_steps: supervised steps of the amortised encoder and the read-out on L_b
            alone before the joint training (:func:`vpc.training.loop.pretrain_layout`; 0: none),
            at ``layout_pretrain_lr``. With a tiny ``lr_encoder`` after it, the encoder stays the
            layout reader it was warm-started as (joint training otherwise turns it back into a
            per-episode code: docs/training.md). Nothing to warm (skipped) with free posteriors or
            ``layout_weight=0``.
        layout_pretrain_permute: in the warm start, permute each sequence's colour channels (both
            frames, the same one of the 3! orders, drawn at random) before the encoder reads them.
            L_b's targets are the blocks' places in role order, which a colour permutation leaves
            unchanged: the warm start then sees every colour in every role, also in the goal
            orders the demonstrations lack, which the encoder may misread without it
            (docs/training.md, "The shipped recipe in one command").
        optimizer: ``"adam"`` (paper: Adam with L2 weight decay in the gradient) or ``"adamw"``
            (decoupled weight decay, which clipping cannot inflate relative to the gradient).
        warmup_updates: linear learning-rate warm-up over this many updates (0: none).
        feedback_grad: backpropagate through the model's own predictions fed back as the next
            input (paper, as far as it says) or detach them (False).
        teacher_weight_start, teacher_anneal_epochs: the closed-loop blend's target weight starts
            at ``teacher_weight_start`` and falls linearly to ``teacher_weight`` over that many
            epochs (0 epochs: fixed ``teacher_weight``, the paper).
        autocast_bf16: run the training forward/backward under CPU/CUDA bfloat16 autocast. It pays
            only where the CPU computes bf16 natively (AMX / AVX512-BF16) or on a GPU: on an AVX2
            CPU it is emulated, 4.3x slower than float32 (training warns; docs/training.md).
    """

    # training (batch_size and the encoder's rates: the default preset's row of PRESETS)
    batch_size: int = _DEFAULT_ROW["batch_size"]
    lr: float = 2e-3
    lr_encoder: float = _DEFAULT_ROW["lr_encoder"]
    lr_posterior: float = 0.015
    weight_decay: float = 1e-4
    grad_clip: float = 0.2
    posterior_sigma_init: float = 0.1
    beta: float = 1e-5
    teacher_weight: float = 0.1
    # training levers (docs/training.md; see PAPER_TRAINING)
    motor_weight: float = 100.0
    vision_colour_weight: float = 0.0
    central_weight: float = 0.0
    central_moves_window: bool = False
    vision_change_weight: float = 0.0
    vision_colour_after_epochs: int = 0
    attention_restart_epoch: int = 0
    hue_jitter_deg: float = 0.0
    layout_weight: float = 1000.0
    layout_pretrain_steps: int = _DEFAULT_ROW["layout_pretrain_steps"]
    layout_pretrain_lr: float = _DEFAULT_ROW["layout_pretrain_lr"]
    layout_pretrain_permute: bool = _DEFAULT_ROW["layout_pretrain_permute"]
    optimizer: str = "adamw"
    warmup_updates: int = 40
    feedback_grad: bool = True
    teacher_weight_start: float = 0.1  # read only when teacher_anneal_epochs > 0
    teacher_anneal_epochs: int = 0
    autocast_bf16: bool = False


@dataclass(frozen=True)
class DataFields:
    """What comes from the training data (:meth:`VPCConfig.with_data`): n_sequences (training
    sequences, one free posterior each), seq_len (T), motor_range (per-joint [lo, hi] of the
    training data), motor_sigma (per-joint sigma of the sparse encoding)."""

    n_sequences: int = 0
    seq_len: int = 50
    motor_range: tuple[tuple[float, float], ...] = field(default=())
    motor_sigma: tuple[float, ...] = field(default=())


#: The config's three parts: attribute of :class:`VPCConfig` -> its dataclass.
PARTS: dict[str, type] = {"architecture": Architecture, "recipe": Recipe, "data": DataFields}
#: Every part's field, in the order of :meth:`VPCConfig.to_dict` (which puts ``preset`` first).
FIELDS: tuple[dataclasses.Field, ...] = tuple(
    f for part in PARTS.values() for f in dataclasses.fields(part))
_PART_OF: dict[str, str] = {f.name: name for name, part in PARTS.items() for f in dataclasses.fields(part)}
#: The names of a stored config's keys: ``preset`` and every part's field.
FIELD_NAMES: tuple[str, ...] = ("preset", *(f.name for f in FIELDS))


@dataclass(frozen=True)
class VPCConfig:
    """Everything that defines a VPC network and its training, in three parts: the network's
    :class:`Architecture`, the training :class:`Recipe` and the :class:`DataFields`, plus the
    name of the ``preset`` it started from. Every field of a part reads as an attribute of the
    config too (``config.lr`` is ``config.recipe.lr``), and :meth:`to_dict` is flat: one key per
    field, the format of a saved config.
    """

    preset: str = DEFAULT_PRESET
    architecture: Architecture = field(default_factory=Architecture)
    recipe: Recipe = field(default_factory=Recipe)
    data: DataFields = field(default_factory=DataFields)

    def __getattr__(self, name: str) -> Any:
        """A part's field (called only where ``name`` is no attribute of the config itself)."""
        part = _PART_OF.get(name)
        if part is None:
            raise AttributeError(f"VPCConfig has no field {name!r}")
        return getattr(object.__getattribute__(self, part), name)

    # ------------------------------------------------------------------ construction
    def __post_init__(self) -> None:
        """Check every field: each numeric one against its :data:`RANGES` entry, then the
        choices, the layer counts and the relations between fields (a relation is checked only
        when its fields are in range, so that e.g. ``view_size=0`` is one clear problem)."""
        wrong = [f"{name} must be a {part.__name__}, not {type(getattr(self, name)).__name__}"
                 for name, part in PARTS.items() if not isinstance(getattr(self, name), part)]
        if wrong:
            raise ConfigError("invalid config: " + "; ".join(wrong))
        checked = {name: range_problem(name, getattr(self, name)) for name in RANGES}
        problems = [p for p in checked.values() if p]
        bad = {name for name, p in checked.items() if p}
        if self.intention not in ("free", "amortised"):
            problems.append(f"intention must be 'free' or 'amortised', not {self.intention!r}")
        for name, n in (("visual_channels", 3), ("motor_units", 3), ("encoder_channels", 2)):
            if len(getattr(self, name)) != n:
                problems.append(f"{name} needs {n} layers, not {len(getattr(self, name))}")
        if not {"view_size", "image_size"} & bad and (self.view_size % 8 != 0 or self.image_size % self.view_size != 0):
            problems.append("view_size must be a multiple of 8 that divides image_size")
        if not {"view_size", "periphery_factor"} & bad and self.view_size % self.periphery_factor != 0:
            problems.append(f"periphery_factor must divide view_size ({self.view_size}), not {self.periphery_factor}")
        if not {"min_zoom", "max_zoom"} & bad and not self.min_zoom <= self.max_zoom:
            problems.append(f"need min_zoom <= max_zoom, not {self.min_zoom:g} > {self.max_zoom:g}")
        if not {"sigma_floor", "posterior_sigma_init"} & bad and not self.sigma_floor < self.posterior_sigma_init:
            problems.append("need sigma_floor < posterior_sigma_init")
        if self.motor_range and len(self.motor_range) != self.n_joints:
            problems.append(f"motor_range needs {self.n_joints} [lo, hi] pairs")
        if "motor_range" not in bad and any(not lo < hi for lo, hi in self.motor_range):
            problems.append("motor_range needs lo < hi for every joint")
        if self.motor_sigma and len(self.motor_sigma) != self.n_joints:
            problems.append(f"motor_sigma needs {self.n_joints} values")
        if self.encoder not in ("conv", "keypoints", "roles", "places"):
            problems.append(f"encoder must be 'conv', 'keypoints', 'roles' or 'places', not {self.encoder!r}")
        if self.encoder == "places" and not self.role_inference:
            problems.append("encoder='places' reads the places in block order and needs role_inference=true "
                            "(the roles are inferred)")
        if self.attention_place not in ("tanh", "linear"):
            problems.append(f"attention_place must be 'tanh' or 'linear', not {self.attention_place!r}")
        if self.memory_init not in ("grey", "observed"):
            problems.append(f"memory_init must be 'grey' or 'observed', not {self.memory_init!r}")
        if self.role_inference and not (self.intention == "amortised" and self.encoder in ("keypoints", "places")
                                        and self.layout_weight > 0 and not self.layout_pretrain_permute):
            problems.append("role_inference needs intention='amortised', encoder='keypoints' or 'places', "
                            "layout_weight > 0 and "
                            "layout_pretrain_permute=false (the places are read in block order, which a colour "
                            "permutation would scramble)")
        if self.optimizer not in ("adam", "adamw"):
            problems.append(f"optimizer must be 'adam' or 'adamw', not {self.optimizer!r}")
        if "recurrent_kernel" not in bad and self.recurrent_kernel % 2 == 0:
            problems.append("recurrent_kernel must be odd")
        if problems:
            raise ConfigError("invalid config: " + "; ".join(problems))

    @classmethod
    def from_preset(cls, name: str, **overrides: Any) -> VPCConfig:
        """The preset's row of :data:`PRESETS` (the defaults elsewhere) plus ``overrides`` (any
        field of any part; unknown names are an error)."""
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
        unknown = sorted(set(overrides) - set(FIELD_NAMES))
        if unknown:
            raise ConfigError(f"unknown config field(s): {', '.join(unknown)}")
        values = {**PRESETS[name], "preset": name}
        return cls.from_dict({**cls().fields(), **values, **overrides})

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VPCConfig:
        """Rebuild a config from :meth:`to_dict` output (lists become tuples): every field, no
        other. A config saved by an older version of this code is read through
        :mod:`vpc.model.migrate`, which upgrades it to this one."""
        unknown = sorted(set(d) - set(FIELD_NAMES))
        missing = [n for n in FIELD_NAMES if n not in d]
        if unknown or missing:
            problems = ([f"unknown config field(s): {', '.join(unknown)}"] if unknown else []) + (
                [f"missing config field(s): {', '.join(missing)}"] if missing else [])
            raise ConfigError(
                "; ".join(problems) + " (a saved config is read with vpc.model.migrate.upgrade_config, which "
                "upgrades older formats; a config from some fields is VPCConfig.from_preset(name, **fields))"
            )
        values = {k: _coerce(k, v) for k, v in d.items() if k != "preset"}
        parts = {name: part(**{f.name: values[f.name] for f in dataclasses.fields(part)})
                 for name, part in PARTS.items()}
        return cls(preset=str(d["preset"]), **parts)

    def teacher_weight_at(self, epoch: int) -> float:
        """The closed-loop blend's target weight in (0-based) ``epoch``: linear from
        ``teacher_weight_start`` to ``teacher_weight`` over ``teacher_anneal_epochs``."""
        if self.teacher_anneal_epochs <= 0:
            return self.teacher_weight
        f = min(1.0, epoch / self.teacher_anneal_epochs)
        return self.teacher_weight_start + f * (self.teacher_weight - self.teacher_weight_start)

    def colour_weight_at(self, epoch: int) -> float:
        """The block pixels' extra weight in the vision loss in (0-based) ``epoch``: 0 for the
        first ``vision_colour_after_epochs`` epochs, ``vision_colour_weight`` from then on."""
        return self.vision_colour_weight if epoch >= self.vision_colour_after_epochs else 0.0

    def fields(self) -> dict[str, Any]:
        """Every field's value, flat (``preset`` and each part's fields), as stored."""
        return {"preset": self.preset, **{f.name: getattr(self, f.name) for f in FIELDS}}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly flat dict of every field (the format of ``config.json``)."""
        return json.loads(json.dumps(self.fields()))

    def replace(self, **changes: Any) -> VPCConfig:
        """A copy with some fields (of any part) changed (validated, lists coerced)."""
        return self.from_dict({**self.fields(), **changes})

    def with_data(
        self,
        n_sequences: int,
        seq_len: int,
        motor_range: Any,
        motor_sigma: Any,
    ) -> VPCConfig:
        """Fill in the fields that come from the training data."""
        return self.replace(
            n_sequences=int(n_sequences),
            seq_len=int(seq_len),
            motor_range=[[float(lo), float(hi)] for lo, hi in motor_range],
            motor_sigma=[float(s) for s in motor_sigma],
        )

    # ------------------------------------------------------------------ comparison
    def diff(self, other: VPCConfig, ignore: tuple[str, ...] = ()) -> list[str]:
        """Human-readable ``"field: mine -> theirs"`` lines for every differing field."""
        a, b = self.to_dict(), other.to_dict()
        return [
            f"{k}: {_short(a[k])} vs {_short(b[k])}"
            for k in a
            if k not in ignore and a[k] != b[k]
        ]

    @property
    def has_data(self) -> bool:
        """True once :meth:`with_data` has filled in the data-derived fields."""
        return bool(self.motor_range) and bool(self.motor_sigma) and self.n_sequences > 0


#: The integer fields (their own and their entries' values): a fraction is refused, not truncated.
INT_FIELDS = frozenset(f.name for f in FIELDS if f.type in ("int", "tuple[int, ...]"))


def _short(v: Any) -> str:
    s = json.dumps(v)
    return s if len(s) <= 60 else s[:57] + "..."


_TUPLE_FIELDS = {"visual_channels", "motor_units", "encoder_channels", "motor_sigma"}


def _coerce(name: str, value: Any) -> Any:
    """``value`` as field ``name``'s type (a list or a ``"4,8,16"`` string for a tuple field, a
    ``"true"`` for a bool, ...); a value of another type, or a fraction for an integer field, is
    a :class:`ConfigError` naming the field."""
    if name == "motor_range":
        try:
            return tuple(tuple(float(x) for x in pair) for pair in value)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"config field motor_range needs [lo, hi] pairs of numbers, not {_short(value)}") from e
    if name in _TUPLE_FIELDS:
        given = value
        if isinstance(value, str):
            value = [x for x in value.replace("(", "").replace(")", "").split(",") if x.strip()]
        kind = "numbers" if name == "motor_sigma" else "integers"
        try:
            return tuple(_number(name, x) for x in value)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"config field {name} needs a list of {kind} (e.g. [4, 8, 16]), not {_short(given)}") from e
    default = {f.name: f.default for f in FIELDS}.get(name, "")
    if isinstance(default, bool):
        if isinstance(value, str):
            if value.lower() in ("1", "true", "yes", "on"):
                return True
            if value.lower() in ("0", "false", "no", "off"):
                return False
            raise ConfigError(f"config field {name} needs true/false, not {value!r}")
        return bool(value)
    if isinstance(default, (int, float)):
        try:
            return _number(name, value)
        except (TypeError, ValueError) as e:
            kind = "an integer" if name in INT_FIELDS else "a number"
            raise ConfigError(f"config field {name} needs {kind}, not {_short(value)}") from e
    if isinstance(default, str):
        return str(value)
    return value


def _number(name: str, value: Any) -> int | float:
    """``value`` as a number of field ``name`` (an int for :data:`INT_FIELDS`, where a fraction
    raises ValueError instead of being truncated)."""
    if isinstance(value, (list, tuple, dict)) or value is None:
        raise TypeError(f"not a number: {value!r}")
    x = float(value)
    if name not in INT_FIELDS:
        return x
    if not x.is_integer():
        raise ValueError(f"not an integer: {value!r}")
    return int(x)


#: The paper's setting of every training lever (docs/training.md): ``vpc-stack train
#: --paper-training`` trains with all of them (plus the paper's lr 5e-4 and posterior sigma 1).
PAPER_TRAINING: dict[str, Any] = dict(
    encoder="conv",
    lr_encoder=0.0,
    motor_weight=1.0,
    vision_colour_weight=0.0,
    vision_colour_after_epochs=0,
    layout_weight=0.0,
    layout_pretrain_steps=0,
    layout_pretrain_lr=2e-3,
    layout_pretrain_permute=False,
    optimizer="adam",
    warmup_updates=0,
    feedback_grad=True,
    teacher_weight_start=0.1,
    teacher_anneal_epochs=0,
    autocast_bf16=False,
    memory_init="grey",
)

#: ``--paper-training``: PAPER_TRAINING and the two older fields whose default changed with it.
PAPER_RECIPE: dict[str, Any] = {**PAPER_TRAINING, "lr": 5e-4, "posterior_sigma_init": 1.0}

def parse_overrides(items: list[str] | None) -> dict[str, Any]:
    """Parse ``KEY=VALUE`` strings (the CLI's ``--set``) into config overrides.

    VALUE is read as JSON when it parses (``0.1``, ``true``, ``[8, 16, 16]``), else as a string,
    then as the field's type and against its :data:`RANGES` entry: a bad value is a
    :class:`ConfigError` that quotes the ``--set`` item, before any work.
    """
    out: dict[str, Any] = {}
    names = set(FIELD_NAMES)
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set needs KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip().replace("-", "_")
        if key not in names:
            raise ConfigError(f"unknown config field {key!r} in --set {item!r}")
        if key in DATA_FIELDS or key == "preset":
            raise ConfigError(f"{key} is set from the data or --preset, not with --set")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        try:
            out[key] = _coerce(key, value)
        except ConfigError as e:
            raise ConfigError(f"--set {item}: {e}") from None
        problem = range_problem(key, out[key]) if key in RANGES else None
        if problem:
            raise ConfigError(f"--set {item}: {problem}")
    return out
