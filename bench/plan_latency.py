"""Wall time and peak memory of planning by error regression (vpc.plan) on this machine.

For each preset (``tiny``, ``cpu``; untrained weights: the cost does not depend on them) and
T = 50 steps of 64x64 frames, the paper's full protocol (6 restarts x 16 samples x 50 epochs):

- ``batched``: vpc.plan's default — per epoch one forward pass over all 96 samples without a
  graph, then forward + backward over the 6 winners;
- ``full_graph``: one forward pass over all 96 samples *with* the graph and the backward pass
  through it (masked to the winners) — the same gradient, for comparison;
- ``sequential``: a loop over restarts and samples, one rollout at a time (the baseline).

The full protocol is timed for ``batched``; ``full_graph`` and ``sequential`` are timed over
``--probe-epochs`` epochs and extrapolated to 50 (said so in the output). Every measurement
runs in its own process, so that its peak resident memory (``ru_maxrss`` minus the process's
memory before planning) is its own.

    .venv/bin/python bench/plan_latency.py [--presets tiny cpu] [--threads 2] [--probe-epochs 2]
        [--json runs/plan_latency.json]
    .venv/bin/python bench/plan_latency.py --presets cpu --profile    # where one epoch's time goes

Measured (December 2026, this 2-core machine, idle, 2 threads): ``cpu`` batched 122 s for the
full protocol (2.44 s/epoch; peak +0.5 GB), full graph 233 s (+3.4 GB), sequential 1061 s
(8.7x the batched); ``tiny`` 112 / 196 / 902 s. The 30 s target is not met (docs/planning_quality.md, "Cost of the search").

Profile (2026-12-17, idle, 2 threads, ``--presets cpu --profile``; the start's evaluation + one
epoch = 9,900 rollout-steps): wall 7.21 s under the profiler, of which operators' self time
4.82 s and outside operators (Python, dispatch, the profiler's own cost) 2.39 s = 242 us per
rollout-step; 0.74 MiB allocated per rollout-step. Top operators by self time:

    aten::mkldnn_convolution   0.981 s  20.4 %  2064 calls
    aten::bmm                  0.515 s  10.7 %   985   (mostly the separable resampling, A @ x @ A^T)
    aten::mm                   0.462 s   9.6 %  2626
    aten::grid_sampler_2d      0.266 s   5.5 %   444   (STN read / write)
    aten::tanh                 0.251 s   5.2 %  3282
    aten::convolution_backward 0.236 s   4.9 %   870   (the 6 winners' gradient pass)
    aten::addmm                0.221 s   4.6 %  2667
    aten::pixel_shuffle        0.219 s   4.5 %   888   (sub-pixel deconvolutions)
    aten::cat / copy_          0.281 s   5.8 %
    lerp, addcmul, mul, sigmoid, flip: 0.47 s, 9.8 %

Convolutions and matrix products are ~55 % of operator time; elementwise work and copies
~25 %, which a fusing compiler would take; a third of the wall is outside the operators.
This machine (AMD EPYC Zen 3, AVX2) has no AMX: bf16 is emulated and 4.3x *slower*
(bench/train_throughput.py), so the issue's bf16 lever does not exist here.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(preset: str, mode: str, epochs: int, threads: int, T: int) -> dict:
    """One measurement, in this process."""
    import numpy as np
    import torch

    import vpc
    from vpc.synthetic import make_episode

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    ep = [make_episode(rng, T, 64, "RGB") for _ in range(2)]
    joints = np.stack([e["joints"] for e in ep])
    torch.manual_seed(0)
    model = vpc.VPCNetwork.for_data(vpc.VPCConfig.from_preset(preset), joints).eval()
    frames, goal = ep[0]["images"], ep[0]["images"][-1]
    kw = dict(epochs=epochs, samples=16, restarts=6, seed=0)
    if mode == "sequential":
        kw["batched"] = False
    elif mode == "full_graph":
        kw["grad_pass"] = "full"
    vpc.plan(model, frames, joints[0], goal, epochs=1, samples=2, restarts=1)  # warm-up
    base = _rss_mib()
    t0 = time.perf_counter()
    p = vpc.plan(model, frames, joints[0], goal, **kw)
    wall = time.perf_counter() - t0
    return {
        "preset": preset,
        "mode": mode,
        "epochs_timed": epochs,
        "wall_s": wall,
        "per_epoch_s": wall / epochs,
        "full_protocol_s": wall / epochs * 50,
        "extrapolated": epochs != 50,
        "peak_rss_mib": _rss_mib(),
        "peak_rss_over_base_mib": _rss_mib() - base,
        "parameters": model.num_parameters(),
        "loss_first_last": [float(p.loss_history[0]), float(p.loss_history[-1])],
        "threads": threads,
    }


def profile_epoch(preset: str, threads: int, T: int, top: int = 15) -> list[dict]:
    """torch.profiler over one epoch of the full protocol (batched): the top operators by
    self CPU time, with their share of the epoch and their call counts."""
    import numpy as np
    import torch
    from torch.profiler import ProfilerActivity, profile

    import vpc
    from vpc.synthetic import make_episode

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    ep = [make_episode(rng, T, 64, "RGB") for _ in range(2)]
    joints = np.stack([e["joints"] for e in ep])
    torch.manual_seed(0)
    model = vpc.VPCNetwork.for_data(vpc.VPCConfig.from_preset(preset), joints).eval()
    frames, goal = ep[0]["images"], ep[0]["images"][-1]
    vpc.plan(model, frames, joints[0], goal, epochs=1, samples=2, restarts=1)  # warm-up
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        vpc.plan(model, frames, joints[0], goal, epochs=1, samples=16, restarts=6, seed=0)
    wall = time.perf_counter() - t0
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    allocated = sum(max(e.self_cpu_memory_usage, 0) for e in events)
    # one epoch = the start's evaluation of all 96 samples, then one epoch: 96 samples without a
    # graph + the 6 winners with it; each a T-step rollout
    steps = (96 + 96 + 6) * T
    rows = sorted(events, key=lambda e: e.self_cpu_time_total, reverse=True)[:top]
    return {"wall_s": wall, "operators_s": total / 1e6, "rollout_steps": steps,
            "allocated_bytes_per_step": allocated / steps,
            "ops": [{"op": e.key, "self_s": e.self_cpu_time_total / 1e6, "share": e.self_cpu_time_total / total,
                     "calls": e.count} for e in rows]}


def run_child(preset: str, mode: str, epochs: int, threads: int, T: int) -> dict:
    cmd = [sys.executable, __file__, "--child", preset, mode, str(epochs), str(threads), str(T)]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"{preset}/{mode} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        preset, mode, epochs, threads, T = sys.argv[2:7]
        sys.path.insert(0, str(ROOT))
        if mode == "profile":
            print(json.dumps(profile_epoch(preset, int(threads), int(T))))
        else:
            print(json.dumps(measure(preset, mode, int(epochs), int(threads), int(T))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "cpu"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--probe-epochs", type=int, default=2,
                    help="epochs timed for the full-graph and sequential variants (extrapolated to 50)")
    ap.add_argument("--full-epochs", type=int, default=50, help="epochs timed for the batched default")
    ap.add_argument("--T", type=int, default=50)
    ap.add_argument("--json", default=None)
    ap.add_argument("--profile", action="store_true",
                    help="only profile one epoch of the full protocol per preset (top operators by self time)")
    args = ap.parse_args()
    if args.profile:
        for preset in args.presets:
            cmd = [sys.executable, __file__, "--child", preset, "profile", "1", str(args.threads), str(args.T)]
            out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT,
                                 env={**os.environ, "OMP_NUM_THREADS": str(args.threads)})
            if out.returncode != 0:
                raise RuntimeError(f"{preset}/profile failed:\n{out.stderr[-3000:]}")
            prof = json.loads(out.stdout.strip().splitlines()[-1])
            wall, ops_s, steps = prof["wall_s"], prof["operators_s"], prof["rollout_steps"]
            print(f"{preset}: the start's evaluation + one epoch of the full protocol, {steps} rollout-steps: "
                  f"wall {wall:.2f} s under the profiler, operators' self time {ops_s:.2f} s, outside "
                  f"operators (Python, dispatch) {max(wall - ops_s, 0.0):.2f} s = "
                  f"{1e6 * max(wall - ops_s, 0.0) / steps:.0f} us per rollout-step; "
                  f"{prof['allocated_bytes_per_step'] / 2**20:.2f} MiB allocated per rollout-step")
            print(f"{'operator':40s} {'self s':>8s} {'share':>6s} {'calls':>7s}")
            for r in prof["ops"]:
                print(f"{r['op'][:40]:40s} {r['self_s']:8.3f} {100 * r['share']:5.1f}% {r['calls']:7d}")
        return 0
    rows = []
    for preset in args.presets:
        for mode, epochs in (("batched", args.full_epochs), ("full_graph", args.probe_epochs),
                             ("sequential", args.probe_epochs)):
            r = run_child(preset, mode, epochs, args.threads, args.T)
            rows.append(r)
            print(f"{preset:5s} {mode:10s} {r['per_epoch_s']:7.3f} s/epoch -> full protocol {r['full_protocol_s']:7.1f} s"
                  f"{' (extrapolated from ' + str(epochs) + ' epochs)' if r['extrapolated'] else ''}; "
                  f"peak RSS +{r['peak_rss_over_base_mib']:.0f} MiB", flush=True)
    summary = {}
    for preset in args.presets:
        by = {r["mode"]: r for r in rows if r["preset"] == preset}
        summary[preset] = {
            "full_protocol_batched_s": by["batched"]["full_protocol_s"],
            "sequential_over_batched": by["sequential"]["per_epoch_s"] / by["batched"]["per_epoch_s"],
            "full_graph_over_batched": by["full_graph"]["per_epoch_s"] / by["batched"]["per_epoch_s"],
            "peak_rss_over_base_mib": {m: by[m]["peak_rss_over_base_mib"] for m in by},
            "under_30_s": by["batched"]["full_protocol_s"] < 30.0,
        }
        s = summary[preset]
        print(f"{preset}: full protocol (6x16x50) batched {s['full_protocol_batched_s']:.1f} s "
              f"({'under' if s['under_30_s'] else 'over'} the 30 s target); sequential / batched = "
              f"{s['sequential_over_batched']:.1f}x; full-graph / batched = {s['full_graph_over_batched']:.2f}x")
    result = {"threads": args.threads, "T": args.T, "cpu_count": os.cpu_count(), "rows": rows, "summary": summary}
    if args.json:
        sys.path.insert(0, str(ROOT))
        from vpc.files import atomic_write_json

        atomic_write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
