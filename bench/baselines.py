"""What the learned model contributes: baselines through the same grounding and execution
(issue 26, step 3).

Each test episode is executed from a plan that needs no VPC network, through exactly the
pipeline of the shipped model's plans (``plan_then_execute`` with ``plan=``: observation, the
perceived scene, grounding, kinematics, closed-loop execution, verification):

- ``mean``: the mean demonstration trajectory of the training split (time-indexed mean of the
  joints, gripper included);
- ``nearest``: the joints of the training episode whose last frame is nearest to the test
  episode's goal image in pixels (sum of squared differences);
- ``model``: the shipped VPC model's plan (its default protocol) from the same first 5 frames and
  goal image;
- ``scripted``: the reference that knows the task's rules: the blocks localised in the first
  camera frame (:func:`executor.perception.localise.perceive_scene`) and the goal order read off the goal
  image (:func:`executor.perception.localise.read_tower`), both by the project's colour perception, then
  the scripted expert run in a simulation of that belief (not of the true scene); its joints at
  the stored steps are the plan.

``mean`` and ``nearest`` read only the training demonstrations and the goal image, ``scripted``
the first camera frame and the goal image; the robot's own stages read the camera and the
joints, as for the model.

``--radii`` sweeps the wrong-plan radius (:class:`executor.ExecuteOptions`'s
``wrong_plan_distance``: a plan with a contact farther than it from every block is executed as
planned, not grounded). Exactly, at a cost of at most one more execution per episode: a plan
whose contacts are all within r of their blocks is grounded and executed the same way under
every radius >= r (the same inputs give the same deterministic execution), and under every
smaller radius it is executed as planned, which ``wrong_plan_distance=0`` runs once.
``--plot`` draws executed success against the radius.

    MUJOCO_GL=egl python bench/baselines.py --train data/train.h5 --data data/test.h5 \\
        [--episodes 45] [--baselines mean nearest model scripted] [--radii 1 2 3 4 5] \\
        [--json runs/baselines_test.json] [--plot docs/executed_radius.png]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import replace
from types import SimpleNamespace

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

BASELINES = ("mean", "nearest", "model", "scripted")


def baseline_joints(name: str, train, goal_image, first_frame, belief_env=None):
    """The (T, 8) joint plan of baseline ``name`` for one goal image and first camera frame
    ``(H, W, 3)`` uint8 each (None: ``scripted`` sees no tower in the goal image)."""
    import numpy as np

    if name == "scripted":
        from executor.sim.expert import Expert, stored_ticks
        from executor.perception.localise import perceive_scene, read_tower

        goal = read_tower(goal_image)
        if goal is None:
            return None
        demo = Expert(belief_env).run(perceive_scene(first_frame), goal, render=False)
        return demo.joints[stored_ticks(train.joints.shape[1])]
    if name == "mean":
        return train.joints.mean(0)
    if name == "nearest":
        last = train.images[:, -1].astype(np.float32)
        d = ((last - goal_image.astype(np.float32)[None]) ** 2).sum((1, 2, 3))
        return train.joints[int(np.argmin(d))]
    raise ValueError(f"unknown baseline {name!r}; one of {', '.join(BASELINES)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=45)
    ap.add_argument("--baselines", nargs="+", default=list(BASELINES), choices=BASELINES)
    ap.add_argument("--radii", nargs="+", type=float, default=[], metavar="CM",
                    help="wrong-plan radii (cm) to sweep, e.g. 1 2 3 4 5 (the default radius is 5)")
    ap.add_argument("--plot", default=None, help="success against the radius (.png; needs --radii)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    if a.plot and not a.radii:
        ap.error("--plot draws the --radii sweep: give --radii too, e.g. --radii 1 2 3 4 5")

    import numpy as np
    from tqdm.auto import tqdm

    import vpc
    from executor.execution.contact import WRONG_PLAN_DISTANCE
    from executor.execution.pipeline import ExecuteOptions, load_model, observe, plan_then_execute
    from executor.sim.env import Env
    from robots.scene import Scene
    from vpc.evaluation.evaluate import UNSEEN_COMBOS, select_episodes

    train = vpc.read_dataset(a.train)
    test = vpc.read_dataset(a.data)
    split = str(test.attrs["split"])
    idx = select_episodes(test.goals, min(a.episodes, len(test)))
    T = train.joints.shape[1]
    cfg = SimpleNamespace(seq_len=T, prefix_len=5, n_joints=train.joints.shape[2], preset="baseline",
                          intention="none", observe_prefix=True)
    cells = _cells(a.data, idx)
    env, belief_env = Env(), Env()
    model = load_model(None) if "model" in a.baselines else None
    options = ExecuteOptions(ground=True, kinematics_budget=math.inf, render_every=0)
    out: dict = {"train": a.train, "data": a.data, "episodes": idx, "rows": {}, "summary": {}}
    for name in a.baselines:
        rows = []
        for i in tqdm(idx, desc=name, unit="ep"):
            goal_image = test.images[i, -1]
            scene = Scene(cells=cells[i], split=split)
            t0 = time.perf_counter()
            first_frame = observe(env, scene, T, 5)[0][0]  # the robot's first camera frame
            joints = None if name == "model" else baseline_joints(name, train, goal_image, first_frame,
                                                                    belief_env)
            if joints is None and name != "model":
                rows.append({"episode": int(i), "goal": test.goals[i], "seen": test.goals[i] not in UNSEEN_COMBOS,
                             "success": False, "reason": "no plan: the goal image shows no tower",
                             "executed": False, "order_right": False, "grounding": None,
                             "seconds": time.perf_counter() - t0})
                continue
            if name == "model":
                res = plan_then_execute(scene, goal=test.goals[i], goal_image=goal_image, model=model, env=env,
                                        options=options)
            else:
                plan = SimpleNamespace(joints=np.asarray(joints, np.float32), attention_px=np.full((T, 2), 31.5),
                                       attention=np.tile([1.0, 0.0, 0.0], (T, 1)), loss_history=[0.0])
                res = plan_then_execute(scene, goal=test.goals[i], model=(None, cfg), plan=plan, env=env,
                                        options=options)
            gi = res.goal_identification or {}
            row = {"episode": int(i), "goal": test.goals[i], "seen": test.goals[i] not in UNSEEN_COMBOS,
                   "success": bool(res.outcome.success), "reason": res.outcome.reason,
                   "executed": bool(res.executed), "order_right": bool(gi.get("order_right")),
                   "grounding": None if res.grounding is None else res.grounding.summary()}
            if a.radii:
                row.update(_radius_sweep(res, a.radii, WRONG_PLAN_DISTANCE, lambda: plan_then_execute(
                    scene, goal=test.goals[i], goal_image=goal_image, model=model or (None, cfg), plan=res.plan,
                    env=env, options=replace(options, wrong_plan_distance=0.0))))
            rows.append({**row, "seconds": time.perf_counter() - t0})
        succ = [r["success"] for r in rows]
        out["rows"][name] = rows
        out["summary"][name] = {
            "success": float(np.mean(succ)),
            "success_seen": float(np.mean([r["success"] for r in rows if r["seen"]])),
            "success_unseen": float(np.mean([r["success"] for r in rows if not r["seen"]])),
            "order_right": float(np.mean([r["order_right"] for r in rows])),
            "executed": float(np.mean([r["executed"] for r in rows])), "n": len(rows)}
        if a.radii:
            out["summary"][name]["success_by_radius"] = {
                f"{r:g}": float(np.mean([row.get("success_by_radius", {}).get(f"{r:g}", False) for row in rows]))
                for r in a.radii}
        s = out["summary"][name]
        print(f"{name:8s} grounded success {sum(succ)}/{len(succ)} = {100 * s['success']:.0f} % (seen "
              f"{100 * s['success_seen']:.0f} %, unseen {100 * s['success_unseen']:.0f} %), order right "
              f"{100 * s['order_right']:.0f} %, executed {100 * s['executed']:.0f} %", flush=True)
    if a.radii:
        print(radius_table(out["summary"], a.radii))
    if a.plot:
        plot_radius(out["summary"], a.radii, a.plot)
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, out)
    return 0


def _radius_sweep(res, radii: list[float], default: float, as_planned) -> dict:
    """Executed success of one plan under each wrong-plan radius (cm), from its run under the
    default radius ``default`` (m) and, only where some radius makes the plan wrong, one run
    as planned (``as_planned()``)."""
    g = res.grounding
    far = max((c.distance for c in g.contacts), default=float("inf")) if g is not None else float("inf")
    wrong_now = g is None or g.wrong_plan or not g.applied
    if not wrong_now and any(r / 100 > default for r in radii):
        raise SystemExit(f"--radii above the default {100 * default:g} cm need their own runs; sweep up to it")
    planned = None
    by_radius = {}
    for r in radii:
        if far <= r / 100 and not wrong_now:
            by_radius[f"{r:g}"] = bool(res.outcome.success)  # grounded, as under the default radius
        else:
            planned = planned or (res if wrong_now else as_planned())
            by_radius[f"{r:g}"] = bool(planned.outcome.success)
    return {"max_contact_cm": round(100 * far, 2) if far != float("inf") else None, "success_by_radius": by_radius}


def radius_table(summary: dict, radii: list[float]) -> str:
    """Executed success (%) per baseline and wrong-plan radius, as markdown."""
    lines = ["baseline | " + " | ".join(f"{r:g} cm" for r in radii), "--- |" + " --- |" * len(radii)]
    for name, s in summary.items():
        lines.append(f"{name} | " + " | ".join(f"{100 * s['success_by_radius'][f'{r:g}']:.0f} %" for r in radii))
    return "\n".join(lines)


def plot_radius(summary: dict, radii: list[float], path: str) -> None:
    """Executed success against the wrong-plan radius, one line per baseline."""
    from vpc.evaluation.figures import pyplot, save_png

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(4.5, 3.0))
    for name, s in summary.items():
        ax.plot(radii, [100 * s["success_by_radius"][f"{r:g}"] for r in radii], marker="o", label=name)
    ax.set_xlabel("wrong-plan radius (cm)")
    ax.set_ylabel("executed success (%)")
    ax.set_ylim(-5, 105)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_png(fig, path)


def _cells(path: str, episodes: list[int]) -> dict:
    """The start cells of ``episodes`` (the scenes to simulate), read once."""
    import h5py

    with h5py.File(path, "r") as f:
        return {i: f["episodes"][str(i)].attrs["cells"][()] for i in episodes}


if __name__ == "__main__":
    sys.exit(main())
