"""The ``train`` subcommand (registered into ``vpc-stack`` by ``executor.cli``).

    vpc-stack train --data train.h5 --preset cpu --epochs 100 --out runs/cpu
        [--resume] [--no-background-memory] [--deterministic] [--device cpu|cuda] [--seed S]
        [--observe-prefix | --no-observe-prefix] [--intention free|amortised]
        [--s0-dim N] [--sigma-floor X] [--beta X] [--batch-size N] [--set KEY=VALUE ...]

``--epochs`` is the total: ``--epochs 4 --resume`` continues a 2-epoch run for 2 more epochs.
``--deterministic`` is the paper's deterministic ablation (``stochastic=False``: s0 = mu, no
sampling). Data-parallel: ``torchrun --nproc_per_node N -m vpc train ...``.

Without the lead's CLI: ``python -m vpc train ...``.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from .config import PRESETS, VPCConfig, parse_overrides
from .errors import VPCError


def add_train_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``train`` on an ``argparse`` subparsers object; its handler returns an exit code."""
    p = subparsers.add_parser(
        "train",
        help="train the VPC network on a dataset",
        description="Train the variational predictive-coding network (Jung, Matsumoto & Tani 2019).",
    )
    p.add_argument("--data", required=True, help="training dataset (.h5) written by `vpc-stack collect`")
    p.add_argument("--preset", default="cpu", choices=list(PRESETS), help="layer sizes (default: cpu)")
    p.add_argument("--epochs", type=int, required=True, help="total number of epochs")
    p.add_argument("--out", required=True, help="run directory (checkpoint.pt, config.json, metrics.jsonl)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out up to --epochs")
    p.add_argument("--no-background-memory", action="store_true", help="ablation: no background memory")
    p.add_argument("--deterministic", action="store_true", help="ablation: deterministic intention (no sampling)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--observe-prefix",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="feed the first Tg observed frames/joints as input (default: on); "
        "--no-observe-prefix = paper-exact (prefix only in the loss)",
    )
    p.add_argument("--intention", choices=["free", "amortised"], default=None,
                   help="free per-sequence posteriors (paper, default) or an amortised encoder")
    p.add_argument("--s0-dim", type=int, default=None, help="dimension of the intention s0")
    p.add_argument("--sigma-floor", type=float, default=None, help="lower bound on the intention's sigma")
    p.add_argument("--beta", type=float, default=None, help="KL weight (paper: 1e-5)")
    p.add_argument("--batch-size", type=int, default=None, help="sequences per batch (preset's by default)")
    p.add_argument("--set", dest="overrides", action="append", metavar="KEY=VALUE", default=[],
                   help="override any config field, e.g. --set lr_posterior=0.03 (repeatable)")
    p.add_argument("--checkpoint-every", type=int, default=1, metavar="K", help="write the checkpoint every K epochs")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: torch's choice); on a machine whose cores other jobs share, "
                   "--threads 1 (or torchrun with 1 thread per process) avoids OpenMP stalls")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_train)
    return p


def config_from_args(args: argparse.Namespace) -> VPCConfig:
    """The config a ``train`` command line asks for (before the data-derived fields)."""
    overrides: dict[str, Any] = parse_overrides(args.overrides)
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
    overrides.update({k: v for k, v in flags.items() if v is not None})
    return VPCConfig.from_preset(args.preset, **overrides)


def run_train(args: argparse.Namespace) -> int:
    """Handler of ``vpc-stack train``: 0 on success; raises :class:`VPCError` on bad input."""
    from .train import train  # deferred: keeps `vpc-stack --help` fast

    config = config_from_args(args)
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
        threads=args.threads,
    )
    if result.metrics and not args.no_progress:
        last = result.metrics[-1]
        print(
            f"done: {result.epochs} epochs, loss {last['loss']:.4g} (vision {last['vision']:.4g}, "
            f"motor {last['motor']:.4g}, kl {last['kl']:.4g}) -> {result.run_dir}",
            file=sys.stderr,
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m vpc train ...``: the vpc subcommands on their own."""
    parser = argparse.ArgumentParser(prog="python -m vpc")
    sub = parser.add_subparsers(dest="command", required=True)
    add_train_parser(sub)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except VPCError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
