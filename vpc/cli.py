"""The ``train``, ``plan`` and ``eval`` subcommands and the flags every subcommand spells alike;
``executor.app.cli`` builds the one ``vpc-stack`` parser tree from them (vpc has no command line
of its own: it may not import the simulation layers that the tree's other subcommands need).

    vpc-stack train --data train.h5 --preset cpu --epochs 100 --out runs/cpu
        [--resume | --branch-from RUN [--reinit PART]] [--no-background-memory] [--deterministic]
        [--device cpu|cuda] [--seed S]
        [--observe-prefix | --no-observe-prefix] [--intention free|amortised]
        [--s0-dim N] [--sigma-floor X] [--beta X] [--batch-size N] [--set KEY=VALUE ...]

``--epochs`` is the total: ``--epochs 4 --resume`` continues a 2-epoch run for 2 more epochs.
``--branch-from RUN`` starts ``--out`` from RUN's last checkpoint under the config given here
(e.g. ``--set memory_init=observed``): a fine-tune that keeps RUN's epoch count and history;
``--reinit attention_head`` (or ``motor_head``) starts that head afresh in the branch. RUN may
be an export with weights only (``runs/shipped``): the branch's optimiser then starts afresh.
The branch's ``--data`` may hold other episodes in the same format (more scenes) where RUN's
intention is amortised; it keeps RUN's motor encoding.
``--deterministic`` is the paper's deterministic ablation (``stochastic=False``: s0 = mu, no
sampling). Data-parallel: ``torchrun --nproc_per_node N --no-python vpc-stack train ...``.

Planning and the paper's evaluation::

    vpc-stack plan --run RUN_DIR --data FILE.h5 --episode I --out PLAN.npz [--figures DIR]
        [--plan-epochs E] [--samples S] [--restarts R] [--lr X] [--seed S] [--threads N]
    vpc-stack eval --run RUN_DIR [--run RUN_DIR ...] --data test.h5 [--episodes K] --json OUT.json
        [--plan-epochs E] [--samples S] [--restarts R] [--batch-episodes N] ...

``plan`` uses the episode's first Tg frames and joints as the observed prefix and its last frame
as the goal image. Without ``--plan-epochs`` an amortised model plans from its encoder's
intention as it is (0 epochs: measured better than error regression, see
:func:`vpc.planning.default_epochs`) and a model with free posteriors runs the paper's 50 epochs
(500 and no sampling for a deterministic model); ``--plan-epochs 50 --samples 16 --restarts 6``
is the paper's protocol for any model. The outputs record the protocol used.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .config import DEFAULT_PRESET, PRESETS, RANGES, VPCConfig, parse_overrides, range_problem
from .errors import ConfigError, VPCError
from .planning.protocol import PAPER_EPOCHS, PRECISIONS, Protocol
from .training.loop import REINIT


def add_subcommand(subparsers: Any, name: str, func: Callable[[argparse.Namespace], int],
                   **defaults: Any) -> argparse.ArgumentParser:
    """Register one subcommand on an ``argparse`` subparsers object; ``func`` handles it
    (``args -> exit code``). The first line of its docstring is the subcommand's help, the
    paragraph after it the description."""
    first, _, rest = inspect.cleandoc(func.__doc__ or "").partition("\n\n")
    p = subparsers.add_parser(name, help=first[:1].lower() + first[1:].rstrip("."),
                              description=" ".join(rest.split()) or first)
    p.set_defaults(func=func, **defaults)
    return p


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``train`` on an ``argparse`` subparsers object."""
    p = add_subcommand(subparsers, "train", run_train)
    p.add_argument("--data", required=True, help="training dataset (.h5) written by vpc-stack collect")
    p.add_argument("--recipe", "--preset", dest="preset", default=None, choices=list(PRESETS),
                   help=f"the preset: layer sizes and training recipe; 'shipped' trains the shipped model's "
                        f"recipe from scratch (default: {DEFAULT_PRESET}; with --resume or --branch-from: "
                        "that run's)")
    p.add_argument("--epochs", type=int, required=True, help="total number of epochs")
    p.add_argument("--out", required=True, help="run directory (checkpoint.pt, config.json, metrics.jsonl)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out up to --epochs, under the run's own config (flags that "
                        "are given must agree with it; to change it, --branch-from the run)")
    p.add_argument("--branch-from", metavar="RUN", default=None,
                   help="start --out from RUN's last checkpoint (weights, optimiser, epochs, metrics) under "
                        "RUN's config with this command's flags on top, e.g. --set memory_init=observed; the "
                        "changes go to OUT/branch.json; from an export with weights only (runs/shipped) the "
                        "optimiser starts afresh; --data may hold other episodes (more scenes) of an amortised RUN")
    p.add_argument("--reinit", metavar="PART", action="append", default=[], choices=list(REINIT),
                   help="with --branch-from: start this part of the network from a fresh initialisation, "
                        "its optimiser state dropped (repeatable), e.g. attention_head for a window whose "
                        "place saturated")
    p.add_argument("--no-background-memory", action="store_true", help="ablation: no background memory")
    p.add_argument("--deterministic", action="store_true", help="ablation: deterministic intention (no sampling)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where to train (default cpu)")
    p.add_argument("--seed", type=int, default=0, help="seeds the weights, the shuffling and the noise (default 0)")
    p.add_argument(
        "--observe-prefix",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="feed the first Tg observed frames/joints as input (default: on); "
        "--no-observe-prefix = paper-exact (prefix only in the loss)",
    )
    p.add_argument("--intention", choices=["free", "amortised"], default=None,
                   help="amortised: an encoder from (prefix, goal image) to the posterior, also "
                        "planning's starting point (default: it planned best); free: per-sequence "
                        "posteriors (the paper)")
    p.add_argument("--s0-dim", type=int, default=None, help="dimension of the intention s0")
    p.add_argument("--sigma-floor", type=float, default=None, help="lower bound on the intention's sigma")
    p.add_argument("--beta", type=float, default=None, help="KL weight (paper: 1e-5)")
    p.add_argument("--batch-size", type=int, default=None, help="sequences per batch (preset's by default)")
    p.add_argument("--paper-training", action="store_true",
                   help="the paper's training settings (Adam + L2, lr 5e-4, no motor weight, no layout read-out, "
                        "posterior sigma 1) instead of the recipe that learnt (docs/training.md)")
    p.add_argument("--set", dest="overrides", action="append", metavar="KEY=VALUE", default=[],
                   help="override any config field, e.g. --set lr_posterior=0.03 (repeatable)")
    p.add_argument("--checkpoint-every", type=int, default=1, metavar="K", help="write the checkpoint every K epochs")
    p.add_argument("--snapshot-every", type=at_least(0), default=0, metavar="K",
                   help="also keep every K-th epoch's weights in OUT/snapshots/ for vpc-stack average "
                        "(weight averaging); default 0: none")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's choice; more than the CPU cores is capped there, with "
                   "a warning); on a machine whose cores other jobs share, --threads 1 (or torchrun with 1 "
                   "thread per process) avoids OpenMP stalls")
    add_progress_flag(p)
    return p


def add_progress_flag(p: argparse.ArgumentParser) -> None:
    """``--no-progress`` (every subcommand's spelling; ``--quiet`` is a hidden alias)."""
    p.add_argument("--no-progress", dest="no_progress", action="store_true", help="no progress output")
    p.add_argument("--quiet", dest="no_progress", action="store_true", help=argparse.SUPPRESS)


def at_least(low: float, kind: type = int, why: str = "") -> Callable[[str], Any]:
    """An argparse ``type``: the flag's value as ``kind``, refused below ``low`` (argparse then
    names the flag: ``argument --samples: must be >= 1, not 0``)."""

    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, "
                                             f"not {text!r}") from None
        if not value >= low:
            raise argparse.ArgumentTypeError(f"must be >= {low:g}{why}, not {text}")
        return value

    return parse


def add_search_flags(p: Any, defaults: Protocol | None = None) -> None:
    """The error-regression flags of every subcommand that plans (plan, eval, run, demo,
    probe): ``--plan-epochs`` (``--epochs`` is a hidden alias where it is not the training
    epochs), ``--samples``, ``--restarts`` and ``--threads``, defaulting to ``defaults``'
    fields (None: :class:`~vpc.planning.Protocol`'s, the model's own protocol, whose epochs
    come from :func:`vpc.planning.default_epochs`). :func:`protocol_from_args` reads them back."""
    base = defaults or Protocol()

    def default(v: int | None, paper: int) -> str:
        if v is None:
            return f"default: the model's protocol; paper: {paper}"
        return f"default {v}" + ("" if v == paper else f"; paper: {paper}")

    protocol = ("0 = the amortised encoder's intention as it is, 50 for free posteriors, 500 "
                "deterministic" if base.epochs is None else "0: the encoder's intention as it is, no search")
    epochs = at_least(0, why=" (0: the intention's start)")
    p.add_argument("--plan-epochs", dest="plan_epochs", type=epochs, default=base.epochs, metavar="E",
                   help=f"error-regression epochs ({default(base.epochs, PAPER_EPOCHS)}; {protocol})")
    p.add_argument("--epochs", dest="plan_epochs", type=epochs, default=base.epochs, help=argparse.SUPPRESS)
    p.add_argument("--samples", type=at_least(1), default=base.samples,
                   help=f"samples of s0 per restart and epoch ({default(base.samples, Protocol.samples)})")
    p.add_argument("--restarts", type=at_least(1), default=base.restarts,
                   help=f"independent restarts ({default(base.restarts, Protocol.restarts)})")
    p.add_argument("--patience", type=at_least(0, why=" (0: no early stopping)"), default=base.patience,
                   metavar="E",
                   help=f"early stopping: a restart stops once its best loss has not fallen by "
                        f"{Protocol.min_improvement:g} (relative) for E epochs, the search when all have "
                        f"(default {base.patience}: off, the paper's fixed epochs)")
    p.add_argument("--precision", choices=PRECISIONS, default=base.precision,
                   help=f"arithmetic of the rollouts (default {base.precision}); bfloat16 autocast pays only "
                        "on AMX / AVX512-BF16 CPUs and GPUs, elsewhere it is emulated and slower")
    p.add_argument("--colour-weight", dest="colour_weight",
                   type=at_least(0, float, " (0: the paper's unweighted vision loss)"), default=base.colour_weight,
                   metavar="W", help="weight of the block pixels in the planning loss's vision terms "
                                     "(default: the model's training vision_colour_weight; paper: 0)")
    p.add_argument("--role-orders", dest="role_orders", action="store_true", default=base.role_orders,
                   help="start from the best, under the planning loss, of the intention and its 5 role orders "
                        "(its layout read-out's places given to base, middle and top in every order): the goal "
                        "image decides which place plays which role; needs a model with the layout read-out")
    p.add_argument("--anchor", type=at_least(0, float, " (0: no anchor)"), default=base.anchor, metavar="W",
                   help="weight of KL(q || start) in the search's objective: error regression refines its start "
                        f"instead of leaving it (default {base.anchor:g}: none, the paper's objective)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads for planning (default: torch's choice, all cores; 1 when other "
                        "jobs share the cores; more than the cores is capped there, with a warning)")


def protocol_from_args(args: argparse.Namespace) -> Protocol:
    """The :class:`~vpc.planning.Protocol` of the flags of :func:`add_search_flags` (and
    ``--lr``/``--beta`` where the subcommand has them)."""
    fields = {"epochs": args.plan_epochs, "samples": args.samples, "restarts": args.restarts,
              "patience": getattr(args, "patience", 0), "precision": getattr(args, "precision", "float32"),
              "colour_weight": getattr(args, "colour_weight", None), "role_orders": getattr(args, "role_orders", False),
              "anchor": getattr(args, "anchor", 0.0)}
    fields.update({k: getattr(args, k) for k in ("lr", "beta") if hasattr(args, k)})
    return Protocol(**fields)


def config_from_args(args: argparse.Namespace, base: VPCConfig | None = None) -> VPCConfig:
    """The config a ``train`` command line asks for (before the data-derived fields): the
    preset's (``--preset``, default :data:`DEFAULT_PRESET`) with the flags on top, or, given
    ``base`` (the run's own config on ``--resume``, the source's on ``--branch-from``), ``base``
    with the flags that were given on top."""
    from .config import PAPER_RECIPE

    overrides: dict[str, Any] = {**(PAPER_RECIPE if getattr(args, "paper_training", False) else {}),
                                 **parse_overrides(args.overrides)}
    flags = {
        "background_memory": False if args.no_background_memory else None,
        "stochastic": False if args.deterministic else None,
        "observe_prefix": args.observe_prefix,
        "intention": args.intention,
        "s0_dim": args.s0_dim,
        "sigma_floor": args.sigma_floor,
        "beta": args.beta,
        "batch_size": args.batch_size,
    }
    for name, value in flags.items():  # refused under the flag's own name, before any work
        problem = value is not None and name in RANGES and range_problem(name, value, "--" + name.replace("_", "-"))
        if problem:
            raise ConfigError(problem)
    overrides.update({k: v for k, v in flags.items() if v is not None})
    if base is None:
        return VPCConfig.from_preset(args.preset or DEFAULT_PRESET, **overrides)
    if args.preset is not None and args.preset != base.preset:  # another preset: train names the differences
        overrides = {**PRESETS[args.preset], "preset": args.preset, **overrides}
    return base.replace(**overrides)


def warn(command: str, message: str) -> None:
    """One ``vpc-stack <command>: warning: ...`` line on stderr."""
    print(f"vpc-stack {command}: warning: {message}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def warnings_as_lines(command: str) -> Iterator[None]:
    """Inside: every library warning (``warnings.warn``: a thread count capped at the cores, a
    dataset's unsuccessful episodes, emulated bfloat16, ...) is one :func:`warn` line, not
    Python's file:line report."""
    shown = warnings.showwarning
    warnings.showwarning = lambda message, *_, **__: warn(command, str(message))
    try:
        yield
    finally:
        warnings.showwarning = shown


def check_out(command: str, path: str | Path, flag: str, kind: str = "file") -> Path:
    """Check an output path before any work (see :func:`vpc.files.check_writable`); say when an
    existing one will be replaced."""
    from .files import check_writable

    path = Path(path)
    if check_writable(path, flag, kind) and (kind == "file" or any(path.iterdir())):
        what = "exists and will be replaced" if kind == "file" else "is not empty: its files will be replaced"
        print(f"vpc-stack {command}: {flag} {path} {what}", file=sys.stderr, flush=True)
    return path


def run_train(args: argparse.Namespace) -> int:
    """Train the VPC network on a dataset.

    Train the variational predictive-coding network (Jung, Matsumoto & Tani 2019). --epochs is
    the total: --epochs 4 --resume continues a 2-epoch run for 2 more epochs.
    """
    from .data import dataset_split
    from .files import check_writable
    from .training.loop import run_config, train  # deferred: keeps `vpc-stack --help` fast

    check_writable(args.out, "--out", "dir")  # before the minutes of the layout warm start
    # --resume continues under the run's own config, --branch-from starts from the source's; the
    # flags given go on top (a resume then checks they change nothing)
    source = args.out if args.resume else args.branch_from
    config = config_from_args(args, None if source is None else run_config(source))
    if dataset_split(args.data) == "test":
        warn("train", f"--data {args.data} is a test split; train on the train split and keep the test "
                      "split for eval")
    with warnings_as_lines("train"):
        result = train(
            args.data,
            args.out,
            config,
            args.epochs,
            resume=args.resume,
            device=args.device,
            seed=args.seed,
            progress=not args.no_progress,
            checkpoint_every=args.checkpoint_every,
            snapshot_every=args.snapshot_every,
            threads=args.threads,
            probe=getattr(args, "probe", None),  # set by executor's CLI (--probe-every/--probe-data)
            probe_every=getattr(args, "probe_every", 0) or 0,
            branch_from=args.branch_from,
            reinit=args.reinit,
        )
    if result.start_epoch >= result.epochs:
        print(f"nothing to train: {result.run_dir} already has {result.start_epoch} epochs (--epochs is the "
              "total; pass a larger --epochs to train more)", file=sys.stderr)
    elif result.metrics and not args.no_progress:
        last = result.metrics[-1]
        print(
            f"done: {result.epochs} epochs, loss {last['loss']:.4g} (vision {last['vision']:.4g}, "
            f"motor {last['motor']:.4g}, kl {last['kl']:.4g}) -> {result.run_dir}",
            file=sys.stderr,
        )
    return 0


def _add_protocol_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("planning protocol")
    add_search_flags(g)
    g.add_argument("--lr", type=float, default=Protocol.lr,
                   help=f"Adam learning rate of the intention (default {Protocol.lr})")
    g.add_argument("--beta", type=float, default=None, help="KL weight (default: the model's)")
    g.add_argument("--seed", type=int, default=0, help="seeds the samples")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where to plan (default cpu)")
    add_progress_flag(p)


def setup_torch(args: argparse.Namespace) -> None:
    """Apply ``--threads`` (refused below 1, capped at the cores with a warning:
    :func:`vpc.hardware.thread_count`) and check ``--device`` (where the subcommand has it)
    before any work."""
    import torch

    from .hardware import thread_count

    if args.threads is not None:
        command = getattr(args, "command", None) or "vpc"
        torch.set_num_threads(thread_count(args.threads, warn=lambda message: warn(command, message)))
    if getattr(args, "device", "cpu") == "cuda" and not torch.cuda.is_available():
        raise VPCError("--device cuda was asked for but no CUDA device is available; use --device cpu")


def add_average_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``average`` on an ``argparse`` subparsers object."""
    p = add_subcommand(subparsers, "average", run_average)
    p.add_argument("--run", required=True, help="run directory trained with --snapshot-every")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--last", type=at_least(1), default=None, metavar="K", help="average the last K snapshots")
    which.add_argument("--snapshots", type=int, nargs="+", default=None, metavar="EPOCH",
                       help="average the snapshots of these epochs")
    p.add_argument("--out", required=True, help="output run directory (weights only: it plans and branches, "
                                                "it does not resume)")
    add_progress_flag(p)
    return p


def run_average(args: argparse.Namespace) -> int:
    """Average a run's weight snapshots into a new run (stochastic weight averaging).

    The uniform mean of the network's parameters over the snapshots that training kept
    (vpc-stack train --snapshot-every K), written as a weights-only run directory that plans,
    evaluates and branches like any run.
    """
    from .training.average import average_run

    check_out("average", args.out, "--out", "dir")
    path = average_run(args.run, args.out, epochs=args.snapshots, last=args.last)
    if not args.no_progress:
        print(f"averaged -> {path}", file=sys.stderr)
    return 0


def add_plan_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``plan`` on an ``argparse`` subparsers object."""
    p = add_subcommand(subparsers, "plan", run_plan)
    p.add_argument("--run", required=True, help="run directory (or checkpoint.pt) of a trained model")
    p.add_argument("--data", required=True, help="dataset (.h5) holding the episode")
    p.add_argument("--episode", type=int, required=True, help="episode index (0-based, file order)")
    p.add_argument("--out", required=True, help="output PLAN.npz")
    p.add_argument("--figures", default=None, metavar="DIR", help="also write the PNG figures into DIR")
    _add_protocol_args(p)
    return p


def run_plan(args: argparse.Namespace) -> int:
    """Plan one episode by error regression (goal = its last frame).

    Infer the intention whose mental simulation starts like the episode's first Tg steps and
    ends at its last frame; write the plan (.npz) and optionally its figures.
    """
    import json

    from .data import read_dataset
    from .evaluation.evaluate import SEEN_COMBOS, plan_metrics
    from .model.checkpoint import load
    from .planning import plan

    setup_torch(args)
    out = Path(args.out)
    if out.suffix != ".npz":
        raise VPCError(f"--out must be a .npz file, not {out}")
    check_out("plan", out, "--out")
    if args.figures:
        check_out("plan", args.figures, "--figures", "dir")
    loaded = load(args.run, data=args.data, device=args.device)
    ds = read_dataset(args.data, expect_image_size=loaded.config.image_size)
    if not 0 <= args.episode < len(ds):
        raise VPCError(f"--episode {args.episode} is out of range: {args.data} has episodes 0..{len(ds) - 1}")
    i = args.episode
    p = plan(loaded.model, ds.images[i], ds.joints[i], ds.images[i, -1], protocol_from_args(args),
             seed=args.seed, progress=not args.no_progress)
    p.save(out)
    summary = {"episode": i, "goal": ds.goals[i], "seen": ds.goals[i] in SEEN_COMBOS, "out": str(out),
               **plan_metrics(p, ds.images[i], ds.joints[i]), "loss": p.loss, "start_loss": p.start_loss,
               "seconds": p.seconds}
    if args.figures:
        from .evaluation.figures import save_plan_figures

        refs = loaded.model.motor_encoding.refs.cpu().numpy()
        paths = save_plan_figures(p, args.figures, ds.images[i], ds.joints[i], refs)
        summary["figures"] = [str(x) for x in paths]
    print(json.dumps(summary))
    return 0


def add_eval_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``eval`` on an ``argparse`` subparsers object."""
    p = add_subcommand(subparsers, "eval", run_eval)
    p.add_argument("--run", action="append", required=True, help="run directory (repeat to compare runs)")
    p.add_argument("--data", required=True, help="test dataset (.h5)")
    p.add_argument("--episodes", type=int, default=None, metavar="K",
                   help="plan K episodes, round-robin over the goal combos (default: all)")
    p.add_argument("--json", required=True, help="output JSON (written atomically)")
    p.add_argument("--batch-episodes", type=int, default=1, metavar="N",
                   help="plan N episodes in one batch (faster per episode; seconds are then per-episode "
                   "shares of the batch)")
    _add_protocol_args(p)
    return p


def run_eval(args: argparse.Namespace) -> int:
    """Plan every test episode and score the plans (DTW, RMSE, SSIM, PSNR; with the executor's
    command line also the pick-and-place order and the grasp error).

    The paper's evaluation: plan each episode from its first Tg steps and its last frame;
    per-episode and aggregate scores (seen / unseen goal combos) per run, and a comparison
    table of several runs.
    """
    from .data import Fingerprint, not_held_out, read_dataset
    from .evaluation.evaluate import comparison_table, evaluate_run, select_episodes
    from .files import atomic_write_json
    from .model.checkpoint import checkpoint_path, read_checkpoint

    setup_torch(args)
    out = check_out("eval", args.json, "--json")
    trained_on = {run: Fingerprint.from_dict(read_checkpoint(checkpoint_path(run))["fingerprint"])
                  for run in args.run}  # fail on a bad run before any planning
    ds = read_dataset(args.data)
    for run, fp in trained_on.items():
        why = not_held_out(fp, ds.fingerprint)
        if why:
            warn("eval", f"--data {args.data} is no held-out test of {run}: {why}; its scores flatter the model")
    episodes = select_episodes(ds.goals, args.episodes)
    say = None if args.no_progress else (lambda msg: print(msg, file=sys.stderr, flush=True))
    scorer = getattr(args, "task_metrics", None)  # set by executor's CLI: it has the FK
    task_metrics = scorer(ds) if scorer is not None else None
    if scorer is not None and task_metrics is None:
        warn("eval", f"--data {args.data} stores no block poses: no order or grasp scores (re-collect it for them)")
    results = [
        evaluate_run(run, ds, episodes, protocol_from_args(args), seed=args.seed,
                     batch_episodes=args.batch_episodes, progress=say, device=args.device,
                     task_metrics=task_metrics)
        for run in args.run
    ]
    names = [r["name"] for r in results]
    if len(set(names)) < len(names):
        for r in results:
            r["name"] = r["run"]
    table = comparison_table(results)
    atomic_write_json(out, {"data": str(args.data), "episodes": episodes, "table": table, "runs": results})
    print(table)
    return 0

