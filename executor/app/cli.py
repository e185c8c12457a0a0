"""The vpc-stack command line: collect, train, plan, eval, run, demo, probe, view."""

from __future__ import annotations

import argparse
import errno
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported (headless rendering)

# the imports below come after it (E402)
import numpy as np  # noqa: E402

import vpc  # noqa: E402
from executor.app import viewer  # noqa: E402
from executor.app.figures import save_result_figures  # noqa: E402
from executor.app.meshcat_server import LOCALHOST  # noqa: E402
from executor.errors import ExecutorError  # noqa: E402
from executor.evaluation import evaluate, probe  # noqa: E402
from executor.execution import pipeline  # noqa: E402
from executor.sim import collect  # noqa: E402
from kinematics.errors import KinematicsError  # noqa: E402
from robots import panda  # noqa: E402
from robots.errors import RobotsError  # noqa: E402
from robots.scene import Scene  # noqa: E402
from vpc.cli import (add_average_parser, add_eval_parser, add_plan_parser, add_progress_flag,  # noqa: E402
                     add_search_flags, add_subcommand, add_train_parser, check_out,
                     protocol_from_args, setup_torch)
from vpc.errors import VPCError, first_line  # noqa: E402
from vpc.files import (NAME_MAX, atomic_write_json, is_disk_full, probe_writable,  # noqa: E402
                       replace_directory_set)


def error_roots() -> tuple[type[Exception], ...]:
    """The errors the command prints as one line (``vpc-stack CMD: error: ...``, exit code 2):
    the root error of each package, and the file-system errors about the paths given (an
    output that exists, an input that does not). Anything else is a bug and keeps its
    traceback."""

    return (RobotsError, KinematicsError, VPCError, ExecutorError, FileExistsError,
            FileNotFoundError, PermissionError)


def error_message(e: Exception, args: argparse.Namespace) -> str | None:
    """The one line printed for ``e`` (None: a bug, which keeps its traceback): the message of
    an :func:`error_roots` error; for a name over the system's limit, or a full disk (or a hit
    file-size limit) that a library reported in its own words, a line naming the cause, what
    was kept and the fix."""

    if isinstance(e, OSError) and e.errno == errno.ENAMETOOLONG:
        name = max(Path(str(e.filename or "")).parts or [""], key=len)
        return (f"a file name is too long ({len(name.encode())} bytes, over the system's limit of "
                f"{NAME_MAX}): {name[:40]}...; choose a shorter name")
    if is_disk_full(e) and not isinstance(e, error_roots()):
        again = "run it again with --resume to continue" if hasattr(args, "resume") else "run it again"
        return (f"the disk is full or the file-size limit (ulimit -f) was hit ({first_line(e)[:120]}); "
                f"the files written before are kept whole, none is half-written; free some space and {again}")
    if isinstance(e, error_roots()):
        return str(e)
    return None


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line (``vpc-stack <cmd>: error: ...``) with exit code 2."""

    def error(self, message):  # noqa: D401
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _cmd_collect(args) -> int:
    """Collect expert demonstrations into an HDF5 split.

    Run the scripted expert on sampled scenes and write its successful episodes (frames,
    joints, block poses) into one HDF5 file; failed attempts are resampled. Interrupted runs
    continue with --resume; one collect per --out at a time.
    """

    stats = collect.collect(args.split, args.episodes, args.seed, args.out, T=args.T, workers=args.workers,
                            resume=args.resume, overwrite=args.overwrite, progress=not args.no_progress,
                            goals_per_scene=args.goals_per_scene)
    reasons = stats.pop("failure_reasons")
    print(json.dumps(stats))
    if reasons:
        print(f"resampled {len(reasons)} failed expert attempt(s): {reasons}", file=sys.stderr)
    return 0


def save_result_set(res, out) -> None:
    """Write ``res``'s result.json, replay.html and figures/ into ``out`` as one set
    (:func:`vpc.files.replace_directory_set`): a kill leaves the old set or, during the final
    renames, a set without result.json; never new figures beside an old result.json."""

    def write(d) -> None:
        save_result_figures(res, d / "figures")
        viewer.save_replay(res, d / "replay.html")
        res.save_json(d / "result.json")

    replace_directory_set(out, write, last="result.json")


def _run_and_save(scene, args, out) -> int:
    out = check_out(args.command, out, "--out", "dir")  # before the minutes of planning
    if out.exists():  # its new set is written beside it, then renamed in (save_result_set)
        probe_writable(out.parent, "--out", out)
    setup_torch(args)
    options = pipeline.ExecuteOptions(ground=args.ground, refine=not args.no_refine,
                                      smooth=not args.no_smooth,
                                      execute_infeasible=args.execute_infeasible, seed=args.seed,
                                      progress=not args.no_progress)
    res = pipeline.plan_then_execute(scene, goal=args.goal, model=args.run, options=options,
                                     protocol=protocol_from_args(args))
    save_result_set(res, out)
    j = res.to_json()
    print(f"goal {res.goal}: {'SUCCESS' if res.outcome.success else 'FAILED'} - {res.outcome.reason}")
    if res.report is not None:
        print(res.report.summary(max_items=2))
    if res.goal_identification:
        gi = res.goal_identification
        print(f"plan picks {gi['picks']} onto {gi['places']} (goal order right: {gi['order_right']})")
    print("timings (s): " + ", ".join(f"{k} {v}" for k, v in j["timings_s"].items()))
    print(f"wrote {out / 'result.json'}, {out / 'replay.html'}, {out / 'figures'}/")
    return 0


def _cmd_run(args) -> int:
    """Plan with VPC and execute in MuJoCo on a sampled scene.

    Sample a scene, plan the goal stack with the VPC network from the camera image, check
    and refine the plan's kinematics, execute it in MuJoCo, and write result.json,
    replay.html and figures/ into --out.
    """

    if args.seed < 0:
        raise ExecutorError(f"--seed must be an integer >= 0 (it seeds the scene and the planning), "
                            f"not {args.seed}")
    return _run_and_save(Scene.sample(args.split, seed=args.seed), args, args.out)


DEMO_SCENE = {"split": "test", "seed": 3, "goal": "GBR"}


def _cmd_demo(args) -> int:
    """Run on one fixed test scene with the shipped checkpoint.

    The run subcommand on one fixed test scene (seed 3, goal GBR unless --goal) with the
    shipped checkpoint unless --run; writes into --out (default out/demo).
    """

    args.goal = args.goal or DEMO_SCENE["goal"]
    scene = Scene.sample(DEMO_SCENE["split"], seed=DEMO_SCENE["seed"])
    return _run_and_save(scene, args, args.out)


def result_blocks(path: Path) -> np.ndarray:
    """The (3, 3) start positions of the blocks (``scene.blocks``) of a run's result.json.

    Raises:
        ExecutorError: the file is unreadable, no JSON, or has no finite (3, 3) ``scene.blocks``.
    """

    fix = f"run `vpc-stack run ... --out {path.parent}` again to rewrite it"
    try:
        res = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:

        raise ExecutorError(f"{path} is not a readable result ({first_line(e)}); {fix}") from None
    blocks = res.get("scene", {}).get("blocks") if isinstance(res, dict) and isinstance(
        res.get("scene"), dict) else None
    try:
        a = np.asarray(blocks, dtype=float)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if blocks is None or a.shape != (3, 3) or not np.isfinite(a).all():
        raise ExecutorError(f"{path} has no scene.blocks of 3 finite (x, y, z) positions; {fix}")
    return a


def _cmd_view(args) -> int:
    """Show a run's result in meshcat.

    Point to the standalone replay page of a run/demo output directory, or with --serve show
    the scene in a live meshcat server.
    """

    d = Path(args.result_dir)
    page = d / "replay.html"
    if not page.exists():
        raise ExecutorError(f"{page} not found: run `vpc-stack run ... --out {d}` first")
    if not (d / "result.json").exists():
        raise ExecutorError(f"{d} holds no result.json: its run was interrupted while saving; run "
                            f"`vpc-stack run ... --out {d}` again")
    if not args.serve:
        print(f"open {page.resolve().as_uri()} in a browser (standalone page), or pass --serve")
        return 0

    blocks = np.zeros((3, 7))
    blocks[:, :3] = result_blocks(d / "result.json")
    blocks[:, 3] = 1
    v = viewer.Viewer(host=args.host)
    v.display(np.asarray(panda.home()), blocks)
    print(f"meshcat server at {v.url} (Ctrl-C to stop); the full replay is in {page}")
    try:
        while True:
            time.sleep(1)
    except KeyboardInterrupt:
        v.close()
    return 0


def _eval_with_execute(vpc_eval):
    def handler(args) -> int:
        rc = vpc_eval(args)
        if rc or not args.execute:
            return rc

        doc = json.loads(open(args.json).read())
        grounds = {"off": [False], "on": [True], "both": [False, True]}[args.ground]
        say = None if args.no_progress else (lambda m: print(m, file=sys.stderr, flush=True))
        doc["executed"] = [res for run in args.run
                           for res in evaluate.execute_episodes(run, args.data, doc["episodes"], grounds=tuple(grounds),
                                                       protocol=protocol_from_args(args), seed=args.seed,
                                                       progress=say)]
        atomic_write_json(args.json, doc)
        print(evaluate.executed_table(doc["executed"]))
        return 0

    return handler


def _train_with_probe(vpc_train):
    def handler(args) -> int:
        if args.probe_every and not args.probe_data:
            raise ExecutorError("--probe-every needs --probe-data VAL.h5 (a validation split, e.g. "
                             "`vpc-stack collect --split test --episodes 45 --seed 2 --out data/val.h5`)")
        if args.probe_every < 0:
            raise ExecutorError(f"--probe-every must be >= 0, not {args.probe_every}; pass 0 (no probe) "
                                "or a number of epochs")
        if args.probe_episodes < 1:
            raise ExecutorError(f"--probe-episodes must be >= 1, not {args.probe_episodes} (the training and "
                                "validation episodes each probe plans)")
        if args.probe_every:

            args.probe = probe.make_probe(args.data, args.probe_data, episodes=args.probe_episodes)
        return vpc_train(args)

    return handler


def _cmd_probe(args) -> int:
    """Planning quality of a trained run (own intention, prefix swap, cheap ER).

    Measure how well a trained run plans: roll out its own intentions, swap prefixes, and
    run a cheap error regression on validation episodes; print (and with --json write) one
    row.
    """

    if args.json:
        check_out("probe", args.json, "--json")  # before the planning
    setup_torch(args)
    run = vpc.load(args.run)
    model = run.model
    model.eval()
    row = probe.make_probe(args.train, args.val, episodes=args.episodes, protocol=protocol_from_args(args),
                     seed=args.seed)(model, 0)
    row = {"run": str(args.run), "epoch": run.epoch, **row}
    if args.json:
        atomic_write_json(args.json, row)
    print(json.dumps(row, indent=1))
    return 0


def _add_run_args(s, need_goal: bool) -> None:
    s.add_argument("--goal", required=need_goal, default=None,
                   help="goal order, base first: RGB RBG GRB GBR BRG BGR")
    s.add_argument("--run", default=None, help="run directory (default: the shipped checkpoint)")
    s.add_argument("--no-ground", dest="ground", action="store_false",
                   help="execute the raw plan (made feasible), without contact-pose grounding on "
                        "the blocks seen in the image: measures the plan itself")
    s.add_argument("--ground", dest="ground", action="store_true", help=argparse.SUPPRESS)
    s.set_defaults(ground=True)
    s.add_argument("--no-refine", action="store_true", help="skip the mink refinement")
    s.add_argument("--no-smooth", action="store_true", help="skip the casadi smoothing")
    s.add_argument("--execute-infeasible", action="store_true",
                   help="execute even when the kinematics report is not ok")
    add_search_flags(s)
    add_progress_flag(s)


def _add_collect_parser(sub) -> None:
    c = add_subcommand(sub, "collect", _cmd_collect)
    c.add_argument("--split", required=True, help="train (10x10 grid, 4 combos) or test (8x8, 6)")
    c.add_argument("--episodes", type=int, required=True, help="number of successful episodes (the total)")
    c.add_argument("--seed", type=int, default=0,
                   help="seeds every episode's scene (episode i, attempt a: rng([seed, i // K, a]), K of "
                        "--goals-per-scene); default 0")
    c.add_argument("--goals-per-scene", type=int, default=1, metavar="K",
                   help="show each scene with K different goal orders, in consecutive episodes (episode i: "
                        "scene i // K), so that a scene's tower cannot be recalled from the scene; default 1")
    c.add_argument("--out", required=True, help="output FILE.h5")
    c.add_argument("--T", type=int, default=50, help="stored steps per episode (default 50)")
    c.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    c.add_argument("--resume", action="store_true", help="continue an interrupted collection")
    c.add_argument("--overwrite", action="store_true", help="replace an existing output")
    add_progress_flag(c)


def _add_train_parser(sub) -> None:
    """vpc's train, with the planning-quality probe (it needs the FK: it lives here)."""

    t = add_train_parser(sub)
    t.add_argument("--probe-every", type=int, default=0, metavar="N",
                   help="run the planning-quality probe every N epochs (and after the last); rows in RUN/probe.jsonl")
    t.add_argument("--probe-data", default=None, metavar="VAL.h5", help="validation split for the probe")
    t.add_argument("--probe-episodes", type=int, default=20, metavar="K",
                   help="training and validation episodes the probe plans (default 20)")
    t.set_defaults(func=_train_with_probe(t.get_default("func")))


def _add_eval_parser(sub) -> None:
    """vpc's eval, with --execute (it needs the simulator: it lives here)."""

    e = add_eval_parser(sub)
    e.add_argument("--execute", action="store_true",
                   help="also execute every plan in MuJoCo: success, goal identification, "
                        "attention vs TCP (written under 'executed' in the JSON)")
    e.add_argument("--ground", choices=["off", "on", "both"], default="both",
                   help="with --execute: grounding switch (default both: each plan executed raw "
                        "and grounded)")
    e.set_defaults(func=_eval_with_execute(e.get_default("func")), task_metrics=probe.task_metrics)


def _add_run_parser(sub) -> None:
    r = add_subcommand(sub, "run", _cmd_run)
    _add_run_args(r, need_goal=True)
    r.add_argument("--split", default="test", help="scene grid: train or test (default test)")
    r.add_argument("--seed", type=int, default=0, help="scene seed (and planning seed)")
    r.add_argument("--out", required=True, help="output directory")


def _add_demo_parser(sub) -> None:
    d = add_subcommand(sub, "demo", _cmd_demo, seed=0)
    _add_run_args(d, need_goal=False)
    d.add_argument("--out", default="out/demo", help="output directory (default out/demo)")


def _add_probe_parser(sub) -> None:
    pr = add_subcommand(sub, "probe", _cmd_probe)
    pr.add_argument("--run", required=True, help="run directory")
    pr.add_argument("--train", required=True, help="the run's training split (.h5)")
    pr.add_argument("--val", default=None, help="validation split (.h5)")
    pr.add_argument("--episodes", type=int, default=20, help="episodes per split (default 20)")
    add_search_flags(pr, probe.PROBE_PROTOCOL)  # the cheap error regression
    pr.add_argument("--seed", type=int, default=0, help="seeds the error regression's samples (default 0)")
    pr.add_argument("--json", default=None, help="also write the row to this file")
    add_progress_flag(pr)  # every subcommand takes it (the probe prints no progress)


def _add_view_parser(sub) -> None:
    v = add_subcommand(sub, "view", _cmd_view)
    v.add_argument("result_dir", help="directory written by vpc-stack run or demo")
    v.add_argument("--serve", action="store_true", help="start a live meshcat server (on --host)")
    v.add_argument("--host", default=LOCALHOST,
                   help=f"interface the live server binds (default {LOCALHOST}: this machine only; "
                        "0.0.0.0 exposes it to the network)")


def build_parser() -> argparse.ArgumentParser:
    """The whole ``vpc-stack`` parser tree (vpc's train, plan and eval parsers included)."""

    p = OneLineParser(prog="vpc-stack", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    _add_collect_parser(sub)
    _add_train_parser(sub)
    add_average_parser(sub)
    add_plan_parser(sub)
    _add_eval_parser(sub)
    _add_run_parser(sub)
    _add_demo_parser(sub)
    _add_probe_parser(sub)
    _add_view_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except Exception as e:
        message = error_message(e, args)
        if message is None:
            raise
        print(f"vpc-stack {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        again = "rerun with --resume to continue" if hasattr(args, "resume") else "nothing half-written is left"
        print(f"vpc-stack {args.command}: interrupted ({again})", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
