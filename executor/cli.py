"""The ``vpc-stack`` command line: collect, train, plan, eval, run, view, demo."""

from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line (``vpc-stack <cmd>: error: ...``) with exit code 2."""

    def error(self, message):  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _cmd_collect(args) -> int:
    from executor.collect import collect

    stats = collect(args.split, args.episodes, args.seed, args.out, T=args.T, workers=args.workers,
                    resume=args.resume, overwrite=args.overwrite, progress=not args.quiet)
    reasons = stats.pop("failure_reasons")
    print(json.dumps(stats))
    if reasons:
        print(f"resampled {len(reasons)} failed expert attempt(s): {reasons}", file=sys.stderr)
    return 0


def _cmd_not_yet(args) -> int:
    print(f"vpc-stack {args.command}: not yet available (the pipeline is still being built)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="vpc-stack", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    c = sub.add_parser("collect", help="collect expert demonstrations into an HDF5 split")
    c.add_argument("--split", required=True, help="train (10x10 grid, 4 combos) or test (8x8, 6)")
    c.add_argument("--episodes", type=int, required=True, help="number of successful episodes")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", required=True, help="output FILE.h5")
    c.add_argument("--T", type=int, default=50, help="stored steps per episode (default 50)")
    c.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    c.add_argument("--resume", action="store_true", help="continue an interrupted collection")
    c.add_argument("--overwrite", action="store_true", help="replace an existing output")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    c.set_defaults(func=_cmd_collect)

    try:
        from vpc.cli import add_train_parser
    except ImportError:
        add_train_parser = None
    if add_train_parser is not None:
        add_train_parser(sub)
    for name in ("plan", "eval", "run", "view", "demo"):
        if name not in sub.choices:
            s = sub.add_parser(name, help=f"{name} (not yet)")
            s.set_defaults(func=_cmd_not_yet)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileExistsError, FileNotFoundError, PermissionError) as e:
        print(f"vpc-stack {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vpc-stack {args.command}: interrupted (rerun with --resume to continue)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
