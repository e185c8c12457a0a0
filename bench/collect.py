"""Benchmark of data collection: expert success rate per split (all six combos, no resampling)
and collection speed (episodes per minute) with 1 and N worker processes.

    python bench/collect.py [--success 120] [--speed 24] [--workers 2]
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time

# the repository first: this folder's kinematics.py must not shadow the kinematics package
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

from tqdm import tqdm  # noqa: E402

from executor.sim.collect import collect, episode_scene_goal  # noqa: E402
from executor.sim.expert import Expert  # noqa: E402


def success_rate(split: str, n: int, seed: int = 123) -> dict:
    expert = Expert()
    fails = []
    per = collections.Counter()
    for i in tqdm(range(n), desc=f"expert {split}"):
        scene, goal = episode_scene_goal(split, seed, i, 0)
        demo = expert.run(scene, goal)
        per[goal] += demo.outcome.success
        if not demo.outcome.success:
            fails.append((i, goal, demo.outcome.reason))
    return {"split": split, "episodes": n, "success": n - len(fails),
            "rate": (n - len(fails)) / n, "per_combo": dict(per), "failures": fails}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--success", type=int, default=120, help="episodes per split for the rate")
    ap.add_argument("--speed", type=int, default=24, help="episodes for the speed measurement")
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    a = ap.parse_args()
    for split in ("train", "test"):
        r = success_rate(split, a.success)
        print(f"expert success {split}: {r['success']}/{r['episodes']} = {100 * r['rate']:.1f}% "
              f"per combo {r['per_combo']} failures {r['failures']}")
    with tempfile.TemporaryDirectory() as d:
        for w in sorted({1, a.workers}):
            t = time.time()
            collect("train", a.speed, 0, f"{d}/w{w}.h5", workers=w, progress=False)
            dt = time.time() - t
            print(f"collect {a.speed} train episodes, {w} worker(s): {dt:.1f} s = "
                  f"{60 * a.speed / dt:.0f} episodes/min (incl. process start and HDF5 write)")


if __name__ == "__main__":
    main()
