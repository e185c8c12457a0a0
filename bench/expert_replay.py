"""Sanity check of the executor: the expert's own trajectories, replayed through closed-loop
``executor.sim.track`` and ``executor.sim.verify`` (issue 6: >= 98 % expected).

For N test scenes (all six goal combos in turn) the scripted expert runs once to produce its
commanded joint targets; a fresh environment then tracks them as a 50 Hz JointTrajectory
(position actuators, gripper at its keyframes, stop on tracking error / contact force) and the
final block poses are verified.

    python bench/expert_replay.py [--scenes 20] [--seed 7] [--json runs/expert_replay.json]

The measured figures are in docs/history.md's results table and docs/measurements.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# the repository first: this folder's kinematics.py must not shadow the kinematics package
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

from tqdm import tqdm  # noqa: E402

from executor.sim.collect import episode_scene_goal  # noqa: E402
from executor.sim.env import Env  # noqa: E402
from executor.sim.expert import Expert  # noqa: E402
from executor.sim.track import track  # noqa: E402
from executor.sim.verify import verify  # noqa: E402
from kinematics.trajectory import JointTrajectory  # noqa: E402
from robots.scene import CONTROL_DT  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=20)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    expert, env = Expert(), Env()
    rows, t0 = [], time.perf_counter()
    for i in tqdm(range(a.scenes), desc="expert replay"):
        scene, goal = episode_scene_goal("test", a.seed, i, 0)
        demo = expert.run(scene, goal, render=False)
        env.reset(demo.scene)
        r = track(env, JointTrajectory.uniform(demo.targets, CONTROL_DT), render_every=0)
        out = verify(env.blocks(), goal, env.block_velocities())
        rows.append({"scene": i, "goal": goal, "expert_success": bool(demo.outcome.success),
                     "replay_success": bool(out.success and not r.stopped_early),
                     "reason": r.stop_reason if r.stopped_early else out.reason})
    ok = sum(r["replay_success"] for r in rows)
    summary = {"scenes": a.scenes, "replay_success": ok, "rate": ok / a.scenes,
               "expert_success": sum(r["expert_success"] for r in rows),
               "seconds": time.perf_counter() - t0, "failures": [r for r in rows if not r["replay_success"]]}
    print(json.dumps(summary))
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, {**summary, "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
