"""The numbers of error regression: one :class:`Protocol` value, its defaults written once.

The paper's protocol: ``epochs = 50``; every epoch draws ``samples = 16`` initial states per
restart, of which the lowest-loss one drives that restart's update; ``restarts = 6``. A
deterministic model (``stochastic=False``) does not sample: one s0 per restart and 500 epochs.

When no ``epochs`` are given, :func:`default_epochs` chooses by the intention: an amortised
model plans from its encoder's intention as it is (0 epochs), a free one searches.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import TYPE_CHECKING, Any, TypedDict

from ..errors import PlanningError

if TYPE_CHECKING:
    from ..model.network import VPCNetwork

#: The paper's error-regression epochs (a deterministic model: ``DETERMINISTIC_EPOCHS``).
PAPER_EPOCHS, DETERMINISTIC_EPOCHS = 50, 500


def default_epochs(model: VPCNetwork) -> int:
    """Error-regression epochs when none are given.

    The amortised intention: 0, the encoder's intention as it is. Error regression from the
    encoder's start makes the plans worse, not better: near the encoder's intention the planning
    loss (observed prefix + goal frame, with or without the colour weight) does not rank plans
    by their grasp error (``bench/planning_loss.py``, docs/planning_quality.md). The free
    intention starts from the prior and must search: the paper's 50 epochs (500 for the
    deterministic model).
    :func:`paper_protocol` is the paper's protocol for any model.
    """
    cfg = model.config
    if cfg.intention == "amortised":
        return 0
    return PAPER_EPOCHS if cfg.stochastic else DETERMINISTIC_EPOCHS


class ProtocolFields(TypedDict, total=False):
    """The fields of :class:`Protocol` as keywords (``plan(..., epochs=10)``)."""

    epochs: int | None
    samples: int
    restarts: int
    lr: float
    beta: float | None
    prefix_len: int | None
    steps: int | None
    patience: int
    min_improvement: float
    precision: str
    colour_weight: float | None
    role_orders: bool
    anchor: float


#: The arithmetic a search can run in (:attr:`Protocol.precision`).
PRECISIONS = ("float32", "bfloat16")


@dataclass(frozen=True)
class Protocol:
    """The numbers of error regression (paper defaults; None = from the model).

    Attributes:
        epochs: error-regression epochs; None: :func:`default_epochs`; 0: the start's mean, no search.
        samples: s0 samples per restart and epoch; the lowest-loss one drives the update (1 for a
            deterministic model, which does not sample).
        restarts: independent restarts; the best plan over all wins.
        lr: Adam learning rate of (mu, raw sigma) (not in the paper; 0.1 as in the authors' lab's
            GLean planner).
        beta: KL weight (None: the model's ``config.beta``, paper 1e-5).
        prefix_len: Tg, the observed steps (None: the model's ``config.prefix_len``, 5).
        steps: T, the length of the planned sequence (None: the model's ``config.seq_len``; Te = T - 1).
        patience: early stopping (0: off, the paper's fixed epochs): a restart stops once its
            best loss has not fallen by more than ``min_improvement`` (relative) for this many
            epochs in a row, and its samples are no longer rolled out (in a batch of episodes
            too); the search ends when every restart has stopped. What it saves is rollouts.
        min_improvement: the relative fall of a restart's best loss that counts as progress.
        precision: ``"float32"`` (default) or ``"bfloat16"``: the rollouts run under bfloat16
            autocast (convolutions and matrix products in bf16; the losses, the intention and
            its Adam state stay float32). It pays where bf16 is native (AMX / AVX512-BF16 CPUs,
            GPUs); elsewhere it is emulated and slower (docs/planning_quality.md).
        colour_weight: lambda_c of L_p's vision terms: the block pixels (the target's chroma
            ramp, as in training) weigh ``1 + colour_weight`` (:mod:`vpc.planning.problem`);
            None: the model's training weight ``config.vision_colour_weight``, so planning
            scores the pixels as training did; 0 is the paper's unweighted loss. On the
            planning-loss bench the weighted loss ranks plans by their grasp, release and order
            errors better than the unweighted one (docs/planning_quality.md, "What the planning
            loss sees").
        role_orders: the search starts from the best, under L_p, of the start's intention and
            its 5 role orders (:meth:`vpc.model.network.VPCNetwork.role_orders`: the places its
            layout read-out gives to base, middle and top, given to the roles in every other
            order): a hypothesis test of which place plays which role, decided by the goal
            image. The planned motion follows the permuted places, so an encoder that reads the
            places but not the roles (a rule-free encoder on goal orders it never saw) can be
            corrected by inference. Needs a model with the layout read-out (``layout_weight > 0``).
            ``start_loss`` stays L_p of the start's own mean. Always on for a model that
            infers its roles (``config.role_inference``), whose start holds the places in
            block order.
        anchor: weight lambda_a of KL(q || q_start) in the search's objective,
            ``L_p(s0) + lambda_a KL(q || q_start)``, where q_start is the search's start (the
            encoder's posterior for the prefix and goal, after the role orders): the start as
            the prior of the refinement, so that error regression refines the intention it
            starts from instead of leaving it. Per restart like the prior's KL, so it steers the
            updates and the comparison of candidates across epochs, not the choice among one
            epoch's samples; the start's mean has KL 0. 0 (default): no anchor, the paper's
            objective. Measured on validation in docs/planning_quality.md ("Weight averaging").
    """

    epochs: int | None = None
    samples: int = 16
    restarts: int = 6
    lr: float = 0.1
    beta: float | None = None
    prefix_len: int | None = None
    steps: int | None = None
    patience: int = 0
    min_improvement: float = 1e-3
    precision: str = "float32"
    colour_weight: float | None = None
    role_orders: bool = False
    anchor: float = 0.0

    def with_fields(self, **changes: Any) -> Protocol:
        """This protocol with ``changes`` (field names of :class:`ProtocolFields`); an unknown
        name is a :class:`PlanningError` that lists the known ones."""
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise PlanningError(f"unknown planning protocol field(s) {', '.join(unknown)}; "
                                f"known: {', '.join(sorted(known))}")
        return replace(self, **changes)

    def resolved(self, model: VPCNetwork) -> Protocol:
        """Every None filled from ``model`` (and ``samples`` 1 for a deterministic model).

        Raises:
            PlanningError: a count (epochs, samples, restarts, patience, prefix_len, steps) that
                is no whole number (``epochs=2.5`` is refused, not truncated to 2).
        """
        import numbers

        for name in ("epochs", "samples", "restarts", "patience", "prefix_len", "steps"):
            v = getattr(self, name)
            if v is None or (isinstance(v, numbers.Integral) and not isinstance(v, bool)):
                continue
            if not (isinstance(v, numbers.Real) and not isinstance(v, bool) and float(v).is_integer()):
                raise PlanningError(f"{name} must be a whole number, not {v!r}")
        cfg = model.config
        epochs = self.epochs if self.epochs is not None else default_epochs(model)
        return Protocol(
            epochs=int(epochs),
            samples=int(self.samples) if cfg.stochastic else 1,
            restarts=int(self.restarts),
            lr=float(self.lr),
            beta=float(cfg.beta if self.beta is None else self.beta),
            prefix_len=int(cfg.prefix_len if self.prefix_len is None else self.prefix_len),
            steps=int(cfg.seq_len if self.steps is None else self.steps),
            patience=int(self.patience),
            min_improvement=float(self.min_improvement),
            precision=str(self.precision),
            colour_weight=float(cfg.vision_colour_weight if self.colour_weight is None else self.colour_weight),
            role_orders=bool(self.role_orders or cfg.role_inference),
            anchor=float(self.anchor),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def validate(self, model: VPCNetwork, n_frames: int, n_joint_steps: int) -> None:
        """Raise :class:`PlanningError` unless this (resolved) protocol can plan an episode of
        ``n_frames`` observed frames and ``n_joint_steps`` joint readings with ``model``."""
        if self.epochs < 0:
            raise PlanningError(f"epochs must be >= 0 (0: the intention's start, no search), not {self.epochs}")
        for name, low in (("samples", 1), ("restarts", 1)):
            if getattr(self, name) < low:
                raise PlanningError(f"{name} must be >= {low}, not {getattr(self, name)}")
        if not self.lr > 0:
            raise PlanningError(f"lr must be > 0, not {self.lr}")
        if self.patience < 0:
            raise PlanningError(f"patience must be >= 0 (0: no early stopping), not {self.patience}")
        if self.precision not in PRECISIONS:
            raise PlanningError(f"precision must be one of {', '.join(PRECISIONS)}, not {self.precision!r}")
        if not self.min_improvement >= 0:
            raise PlanningError(f"min_improvement must be >= 0, not {self.min_improvement}")
        if not self.colour_weight >= 0:
            raise PlanningError(f"colour_weight must be >= 0 (0: the paper's unweighted vision loss), not {self.colour_weight}")
        if not self.beta >= 0:
            raise PlanningError(f"beta must be >= 0, not {self.beta}")
        if not self.anchor >= 0:
            raise PlanningError(f"anchor must be >= 0 (0: no anchor to the start), not {self.anchor}")
        if self.role_orders and getattr(model, "layout", None) is None:
            raise PlanningError("role_orders needs a model with the layout read-out (trained with layout_weight > 0); "
                                "plan without --role-orders")
        if self.steps < 2:
            raise PlanningError(f"the rollout needs at least 2 steps, not {self.steps}")
        Tg = self.prefix_len
        if Tg < 1:
            raise PlanningError(f"the observed prefix Tg must be >= 1 step, not {Tg}")
        if Tg >= self.steps:
            raise PlanningError(
                f"the observed prefix Tg = {Tg} is not shorter than the planned sequence "
                f"({self.steps} steps); the goal step Te = {self.steps - 1} must come after it"
            )
        for n, what in ((n_frames, "frames"), (n_joint_steps, "joint readings")):
            if Tg > n:
                raise PlanningError(f"Tg = {Tg} observed steps are needed, but only {n} {what} were given")
        if model.intention.amortised and Tg != model.config.prefix_len:
            raise PlanningError(
                f"the amortised intention encoder reads exactly prefix_len = {model.config.prefix_len} "
                f"observed steps, not Tg = {Tg}"
            )


def paper_protocol(model: VPCNetwork) -> Protocol:
    """The paper's protocol for ``model``, whatever its intention: 6 restarts x 16 samples x 50
    epochs (a deterministic model: 6 x 1 x 500) of the paper's unweighted L_p."""
    return Protocol(epochs=PAPER_EPOCHS if model.config.stochastic else DETERMINISTIC_EPOCHS, colour_weight=0.0)
