"""Timing of contact-pose grounding + make_feasible for one 50-step plan (issue 11: <= 1 s on
one core). The expert's plans for N test scenes, perturbed at the largest size of
``bench/grounding_robustness.py``; each grounded and made feasible ``--repeats`` times (the
first call of a process, which builds the models, is excluded and reported apart).

    taskset -c 0 python bench/grounding_timing.py [--scenes 6] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# the repository first: this folder's kinematics.py must not shadow the kinematics package
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from executor.sim.collect import episode_scene_goal  # noqa: E402
from executor.execution.contact import ground_contacts  # noqa: E402
from executor.sim.env import Env  # noqa: E402
from executor.sim.expert import Expert, stored_ticks, stored_trajectory  # noqa: E402
from executor.perception.localise import perceive_scene  # noqa: E402
from executor.execution.pipeline import grasp_windows, make_trajectory, observe  # noqa: E402
from kinematics.perturb import perturb_plan  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    expert, env = Expert(Env()), Env()
    first, ground_s, feasible_s, total = None, [], [], []
    for i in range(a.scenes):
        scene, goal = episode_scene_goal("test", a.seed, i, 0)
        demo = expert.run(scene, goal, render=False)
        frames, joints = observe(env, scene, 50, 5)
        plan = stored_trajectory(demo.joints[stored_ticks(50)], observed=joints)
        plan, _ = perturb_plan(plan, np.random.default_rng([0, i, 4]), xy=0.04, z=0.02, steps=2,
                               noise=0.01)
        perceived = perceive_scene(frames[0])  # what the robot knows, as in the pipeline
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            g, info = ground_contacts(plan, perceived.blocks)
            t1 = time.perf_counter()
            # as executor.execution.pipeline.execute_planned calls it: the grasps' finger contacts exempt
            make_trajectory(g, perceived, grasp_windows=grasp_windows(g, perceived, info))
            t2 = time.perf_counter()
            if first is None:
                first = t2 - t0
                continue
            ground_s.append(t1 - t0)
            feasible_s.append(t2 - t1)
            total.append(t2 - t0)
    gs, fs, ts = (np.array(x) for x in (ground_s, feasible_s, total))
    print(f"first call (builds the models): {first:.2f} s")
    print(f"grounding: median {np.median(gs):.3f} s, max {gs.max():.3f} s")
    print(f"make_feasible: median {np.median(fs):.3f} s, max {fs.max():.3f} s")
    print(f"grounding + make_feasible of one 50-step plan: median {np.median(ts):.2f} s, "
          f"max {ts.max():.2f} s over {len(ts)} runs ({a.scenes} plans)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
