"""Where the kinematics time of raw (ungrounded) plans goes: each test episode's plan from a
run, made feasible with every smoothing round (as ``vpc-stack eval --execute`` does), with the
wall time, the verdict, make_feasible's notes and every QP solve of a round with collision
cuts (cuts, the solver's status, seconds).

    MUJOCO_GL=egl python bench/raw_plan_kinematics.py --run runs/shipped --data data/test.h5 --episodes 6 10

Measured 2026-12-18 (idle; docs/kinematics_speed.md): episode 6 took 251.7 s, 249 s of it one
PROXQP solve with 565 cuts run to 2,000 iterations; with 200 (``_PROXQP_ITERATIONS``) 24-28 s
(that solve 22 s), the same verdict.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, nargs="+", required=True)
    a = ap.parse_args()

    import h5py

    from executor.sim.env import Env
    from executor.execution.pipeline import ExecuteOptions, load_model, plan_then_execute
    from robots.scene import Scene

    smooth_module = importlib.import_module("kinematics.smooth")  # the module, not the function
    solve_qp = smooth_module.solve_qp

    def logged(P, cuts=None, **kw):
        t0 = time.perf_counter()
        r = solve_qp(P, cuts, **kw)
        if cuts:
            print(f"    cut QP: {len(cuts)} cuts, {r.status}, {time.perf_counter() - t0:.2f} s", flush=True)
        return r

    smooth_module.solve_qp = logged
    model, env = load_model(a.run), Env()
    with h5py.File(a.data, "r") as f:
        split = str(f.attrs["split"])
        for ep in a.episodes:
            g = f["episodes"][str(ep)]
            print(f"episode {ep} ({g.attrs['goal']}):", flush=True)
            t0 = time.perf_counter()
            res = plan_then_execute(Scene(cells=g.attrs["cells"][()], split=split), goal=str(g.attrs["goal"]),
                                    model=model, env=env,
                                    options=ExecuteOptions(ground=False, seed=0, kinematics_budget=math.inf))
            print(f"  {time.perf_counter() - t0:.1f} s, feasible {res.report.ok}: {res.outcome.reason[:120]}")
            for note in res.report.notes:
                print(f"  {note[:150]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
