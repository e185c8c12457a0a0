"""Collect -> train -> evaluate, at a small scale (scale it up with the flags).

    python examples/train_and_evaluate.py --train 20 --test 6 --epochs 5 --preset tiny
"""

import argparse
from pathlib import Path

import vpc
from executor.sim.collect import collect
from executor.evaluation.evaluate import execute_episodes, executed_table

ap = argparse.ArgumentParser()
ap.add_argument("--train", type=int, default=20, help="training episodes")
ap.add_argument("--test", type=int, default=6, help="test episodes")
ap.add_argument("--epochs", type=int, default=5)
ap.add_argument("--preset", default="tiny", choices=sorted(vpc.PRESETS))
ap.add_argument("--plan-epochs", type=int, default=10)
ap.add_argument("--out", default="out/train_and_evaluate")
args = ap.parse_args()

out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
for split, n, seed in (("train", args.train, 0), ("test", args.test, 1)):
    if not (out / f"{split}.h5").exists():
        collect(split, n, seed, out / f"{split}.h5")

config = vpc.VPCConfig.from_preset(args.preset)
vpc.train(out / "train.h5", out / "run", config, epochs=args.epochs, resume=(out / "run").exists())

# the paper's metrics on the planned sequences (DTW, RMSE, SSIM, PSNR) ...
from vpc.evaluation import comparison_table, evaluate_run, select_episodes  # noqa: E402

test = vpc.read_dataset(out / "test.h5")
episodes = select_episodes(test.goals, None)
protocol = vpc.Protocol(epochs=args.plan_epochs, samples=4, restarts=2)
print(comparison_table([evaluate_run(out / "run", test, episodes, protocol)]))
# ... and executed in MuJoCo: stacking success and goal identification
# (each plan executed raw and with contact-pose grounding: the paired ablation)
print(executed_table(execute_episodes(out / "run", str(out / "test.h5"), episodes, protocol=protocol)))
