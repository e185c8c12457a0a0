"""The Python API in a few lines: plan a stack with VPC, make it feasible, execute, verify.

    python examples/plan_then_execute.py [--run RUN_DIR] [--goal BGR] [--seed 3] [--fast] [--no-ground]

Grounding is on by default: the plan's grasps and releases get contact poses from the blocks
seen in the camera image, and the motion is corrected in closed loop; --no-ground executes the
raw plan (made feasible), which measures the plan itself. Either way the robot knows only its
camera images and joint readings: grounding and the kinematics work in the scene perceived in
the first frame; the sampled scene sets up the simulation and verifies the outcome.
"""

import argparse

import vpc
from executor import ExecuteOptions, Scene, plan_then_execute, save_replay, save_result_figures

ap = argparse.ArgumentParser()
ap.add_argument("--run", default=None, help="trained run (default: the shipped checkpoint)")
ap.add_argument("--goal", default="BGR")
ap.add_argument("--seed", type=int, default=3)
ap.add_argument("--fast", action="store_true", help="a 2x2x1 planning protocol (smoke test)")
ap.add_argument("--out", default="out/example")
ap.add_argument("--no-ground", action="store_true", help="execute the raw plan (no grounding)")
args = ap.parse_args()

scene = Scene.sample(split="test", seed=args.seed)  # blocks on the 8x8 test grid (the truth)
options = ExecuteOptions(ground=not args.no_ground, execute_infeasible=args.fast)
result = plan_then_execute(scene, goal=args.goal, model=args.run, options=options,
                           protocol=vpc.Protocol(epochs=2, samples=2, restarts=1) if args.fast else None)
print("success:", result.outcome.success, "-", result.outcome.reason)
print(result.report.summary(max_items=1))          # the kinematics verdict
print("plan picks", result.goal_identification)     # which blocks the plan grasps / places on
print("perceived blocks", result.localised_blocks.round(3).tolist())  # what the robot knew
if result.grounding is not None:
    print(result.grounding.summary())               # contact poses, or: a wrong plan, left alone
save_result_figures(result, f"{args.out}/figures")  # mental simulation strip, attention, motor
save_replay(result, f"{args.out}/replay.html")      # meshcat replay (robot + plan ghost)
