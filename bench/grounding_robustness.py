"""Robustness of contact-pose grounding (issue 11): the expert's plans, perturbed the way a
learned plan is wrong, executed with and without grounding.

For N test scenes (all six goal combos in turn) the scripted expert's run is downsampled to
the model's 50-step joint format (the plan a perfect model would decode; its first 5 steps are
the observed ones). Per perturbation size L (cm) it is perturbed (:func:`kinematics.perturb.perturb_plan`):
grasp and release points shifted up to L cm in xy and L/2 cm in z, gripper keyframes moved
up to floor(L/2) waypoints, smooth joint noise of 0.0025 L rad (L = 4: 4 cm, 2 cm, 2 steps,
0.01 rad, the issue's largest). The same perturbed plan is then executed through
:func:`executor.execution.pipeline.execute_planned` without grounding (the raw plan, made feasible) and
with it (contact poses from the blocks localised in the first camera image, closed-loop
correction while it executes). Seeds: ``[--perturb-seed, scene, level]`` per plan, listed in
the JSON. Also reports the time of grounding + make_feasible per plan (one thread).

    python bench/grounding_robustness.py [--scenes 30] [--levels 0,1,2,3,4] [--json out.json]

The last line reads ``grounded X/N, ungrounded Y/N (largest perturbation)``.

The measured table, with its command and timings, is in docs/executed.md.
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
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from executor.sim.collect import episode_scene_goal  # noqa: E402
from executor.sim.env import Env  # noqa: E402
from executor.sim.expert import Expert, stored_ticks, stored_trajectory  # noqa: E402
from executor.execution.pipeline import ExecuteOptions, execute_planned, observe  # noqa: E402
from kinematics.perturb import perturb_plan  # noqa: E402

T, TG = 50, 5


def level_params(L: float) -> dict:
    """Perturbation of size L (cm of xy shift)."""
    return {"xy": L / 100, "z": L / 200, "steps": int(L // 2), "noise": 0.0025 * L}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", type=int, default=30)
    ap.add_argument("--seed", type=int, default=7, help="scene seed (test split)")
    ap.add_argument("--perturb-seed", type=int, default=0)
    ap.add_argument("--levels", default="0,1,2,3,4", help="perturbation sizes, cm of xy shift")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    levels = [float(x) for x in a.levels.split(",")]
    expert, env = Expert(Env()), Env()
    rows, t0 = [], time.perf_counter()
    for i in range(a.scenes):
        scene, goal = episode_scene_goal("test", a.seed, i, 0)
        demo = expert.run(scene, goal, render=False)
        frames, joints = observe(env, scene, T, TG)
        plan = stored_trajectory(demo.joints[stored_ticks(T)], observed=joints)
        for li, L in enumerate(levels):
            seed = [a.perturb_seed, i, li]
            p, drawn = (plan, {}) if L == 0 else perturb_plan(plan, np.random.default_rng(seed),
                                                              **level_params(L), prefix=TG)
            row = {"scene": i, "goal": goal, "level_cm": L, "seed": seed, "perturbation": drawn}
            for ground in (False, True):
                ts, laps, last = time.perf_counter(), {}, [time.perf_counter()]

                def lap(name, laps=laps, last=last):
                    now = time.perf_counter()
                    laps[name], last[0] = now - last[0], now

                ex = execute_planned(p, scene, goal, env, frames[0], prefix=TG, lap=lap,
                                     options=ExecuteOptions(ground=ground, render_every=0))
                if ground:
                    row["ground_feasible_s"] = round(laps["ground"] + laps["feasible"], 3)
                key = "grounded" if ground else "ungrounded"
                row[key] = bool(ex.outcome.success)
                row[key + "_reason"] = ex.outcome.reason
                row[key + "_feasible"] = bool(ex.report.ok)
                row[key + "_s"] = round(time.perf_counter() - ts, 2)
                if ground and ex.grounding is not None:
                    row["grounding"] = ex.grounding.summary()
            rows.append(row)
            print(f"scene {i:2d} {goal} L={L:g} cm: grounded {row['grounded']!s:5} "
                  f"ungrounded {row['ungrounded']!s:5}  {row['grounded_reason'] if not row['grounded'] else ''}",
                  file=sys.stderr, flush=True)
    table = []
    for L in levels:
        rs = [r for r in rows if r["level_cm"] == L]
        g, u = sum(r["grounded"] for r in rs), sum(r["ungrounded"] for r in rs)
        table.append({"level_cm": L, **level_params(L), "n": len(rs), "grounded": g, "ungrounded": u})
    summary = {"scenes": a.scenes, "seed": a.seed, "perturb_seed": a.perturb_seed,
               "seconds": round(time.perf_counter() - t0, 1), "levels": table,
               "failures": [r for r in rows if not r["grounded"]]}
    gf = np.array([r["ground_feasible_s"] for r in rows if "ground_feasible_s" in r])
    summary["ground_feasible_s"] = {"median": float(np.median(gf)), "max": float(gf.max())}
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, {**summary, "rows": rows})
    print(f"{'L cm':>5} {'xy cm':>6} {'z cm':>5} {'steps':>5} {'noise rad':>9} {'grounded':>9} {'ungrounded':>10}")
    for t in table:
        print(f"{t['level_cm']:>5g} {100 * t['xy']:>6.1f} {100 * t['z']:>5.1f} {t['steps']:>5d} "
              f"{t['noise']:>9.4f} {t['grounded']:>5d}/{t['n']:<3d} {t['ungrounded']:>6d}/{t['n']:<3d}")
    print(f"grounding + make_feasible per 50-step plan: median {np.median(gf):.2f} s, max "
          f"{gf.max():.2f} s (one thread; the machine's load included)")
    print(f"{summary['seconds']} s; seeds [perturb_seed, scene, level] = [{a.perturb_seed}, 0..{a.scenes - 1}, 0..{len(levels) - 1}]")
    last = table[-1]
    print(f"grounded {last['grounded']}/{last['n']}, ungrounded {last['ungrounded']}/{last['n']} (largest perturbation)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
