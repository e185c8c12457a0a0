"""Issue 12 lever check: eager vs torch.compile(step, predict) vs channels-last weights, the paper
protocol's samples (6 x 16; cpu preset, untrained), same seed: wall time per epoch and the loss
history. One mode per process (compilation caches and memory formats must not leak):

    THREADS=2 python bench/compile_levers.py eager 2
    THREADS=2 python bench/compile_levers.py compile 2
    THREADS=2 python bench/compile_levers.py channels_last 2

Measured 2026-12-17 (idle, 2 threads; docs/planning_quality.md): eager 5.25 s/epoch, compile
5.52 s after 385 s of compilation (recompiled per batch size / grad mode / stride, then the
recompilation limit), channels-last 6.51 s; the same loss history in all three.
"""
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import argparse  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

import vpc  # noqa: E402
from vpc.synthetic import make_episode  # noqa: E402

torch.set_num_threads(int(os.environ.get("THREADS", "2")))
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("mode", choices=("eager", "compile", "channels_last"))
ap.add_argument("epochs", type=int, nargs="?", default=3)
args = ap.parse_args()
mode, epochs = args.mode, args.epochs
rng = np.random.default_rng(0)
ep = [make_episode(rng, 50, 64, "RGB") for _ in range(2)]
joints = np.stack([e["joints"] for e in ep])
torch.manual_seed(0)
model = vpc.VPCNetwork.for_data(vpc.VPCConfig.from_preset("cpu"), joints).eval()
if mode == "channels_last":
    model = model.to(memory_format=torch.channels_last)
if mode == "compile":
    model.step = torch.compile(model.step, dynamic=False)
    model.predict = torch.compile(model.predict, dynamic=False)
frames, goal = ep[0]["images"], ep[0]["images"][-1]
kw = dict(samples=16, restarts=6, seed=0)
t0 = time.perf_counter()
vpc.plan(model, frames, joints[0], goal, epochs=1, **kw)  # warm-up (compiles both batch sizes)
warm = time.perf_counter() - t0
t0 = time.perf_counter()
p = vpc.plan(model, frames, joints[0], goal, epochs=epochs, **kw)
wall = time.perf_counter() - t0
print(mode, f"warm-up {warm:.1f} s, {wall / epochs:.3f} s/epoch ({epochs} epochs incl. the start evaluation)",
      "loss", [f"{x:.6g}" for x in p.loss_history])
