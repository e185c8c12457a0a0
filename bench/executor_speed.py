"""How fast one grounded plan executes, against another commit's executor in the same run.

The shipped model plans a test episode once per tree; the grounded plan is then executed
``--repeats`` times (closed loop on, no figure frames: ``render_every=0``, the kinematics' full
smoothing) and the execution stage's wall time (``Result.timings["execute"]``: tracking, physics,
the closed loop's renders and corrections) is compared with the motion's length. The other
commit is checked out into a temporary worktree and run the same way, alternating with this
tree, so that both see the same machine load; the ratio of the medians is printed.

    MUJOCO_GL=egl python bench/executor_speed.py --against fcb225f [--episode 0] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: run in a child process with the tree to time first on sys.path (its API may be older)
CHILD = r"""
import json, math, os, sys, time
os.environ.setdefault("MUJOCO_GL", "egl")
import h5py, torch
torch.set_num_threads(int(sys.argv[3]))
try:
    from executor.execution.pipeline import ExecuteOptions, load_model, plan_then_execute
    from executor.sim.env import Env
    opts = dict(options=ExecuteOptions(kinematics_budget=math.inf, render_every=0))
except ImportError:  # an executor from before the rooms and ExecuteOptions
    from executor.env import Env
    from executor.pipeline import load_model, plan_then_execute
    opts = dict(kinematics_budget=math.inf, render_every=0)
from robots.scene import Scene
with h5py.File(sys.argv[1]) as f:
    ep = f["episodes"][sys.argv[2]]
    scene, goal = Scene(cells=ep.attrs["cells"][()], split=str(f.attrs["split"])), str(ep.attrs["goal"])
model, env = load_model(None), Env()
first = plan_then_execute(scene, goal=goal, model=model, env=env, **opts)  # plans; warms the renderers
res = plan_then_execute(scene, goal=goal, model=model, env=env, plan=first.plan, **opts)
print(json.dumps({"execute_s": res.timings["execute"], "success": bool(res.outcome.success),
                  "motion_s": float(res.trajectory.times[-1] - res.trajectory.times[0])}))
"""


def time_tree(tree: Path, data: str, episode: int, threads: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run([sys.executable, "-c", CHILD, str(Path(data).resolve()), str(episode), str(threads)],
                         cwd=tree, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"timing {tree} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--against", required=True, metavar="COMMIT", help="the executor to compare with")
    ap.add_argument("--data", default="data/test.h5")
    ap.add_argument("--episode", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "old"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(old), a.against], check=True)
        try:
            runs: dict[str, list[dict]] = {"this tree": [], a.against: []}
            for _ in range(a.repeats):  # alternate, so that both see the same load
                runs["this tree"].append(time_tree(ROOT, a.data, a.episode, a.threads))
                runs[a.against].append(time_tree(old, a.data, a.episode, a.threads))
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], check=False)
    med = {k: statistics.median(r["execute_s"] for r in v) for k, v in runs.items()}
    motion = runs["this tree"][0]["motion_s"]
    for k, v in runs.items():
        print(f"{k}: execution {med[k]:.2f} s (median of {len(v)}) for {motion:.1f} s of motion = "
              f"{motion / med[k]:.1f}x real time; stacked {[r['success'] for r in v]}")
    print(f"ratio: this tree is {med[a.against] / med['this tree']:.2f}x faster than {a.against}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
