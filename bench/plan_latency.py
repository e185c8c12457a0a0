"""Wall time and peak memory of planning by error regression (vpc.plan) on this machine.

For each preset (``tiny``, ``cpu``; untrained weights: the cost does not depend on them) and
T = 50 steps of 64x64 frames, the paper's full protocol (6 restarts x 16 samples x 50 epochs):

- ``batched``: vpc.plan's search — per epoch one forward pass over all 96 samples without a
  graph, then forward + backward over the 6 winners.

Every measurement
runs in its own process, so that its peak resident memory (``ru_maxrss`` minus the process's
memory before planning) is its own.

    .venv/bin/python bench/plan_latency.py [--presets tiny cpu] [--threads 2]
        [--json runs/plan_latency.json]
    .venv/bin/python bench/plan_latency.py --presets cpu --profile    # where one epoch's time goes
    .venv/bin/python bench/plan_latency.py --presets cpu --modes batched --baseline HEAD~1   # old vs new

Every run also counts the protocol's matrix products and convolutions (torch's
``FlopCounterMode``) and times this machine's fp32 GEMM, and prints the fraction of that rate
the planner reaches. ``--baseline REV`` times the batched full protocol of git revision REV
(``git archive`` into a temporary folder) in the same run and compares the loss histories.

Measured (December 2026, this 2-core machine, idle, 2 threads): ``cpu`` batched 122 s for the
full protocol (2.44 s/epoch; peak +0.5 GB), full graph 233 s (+3.4 GB), sequential 1061 s
(8.7x the batched); ``tiny`` 112 / 196 / 902 s. The 30 s target is not met (docs/planning_quality.md, "Cost of the search").

Measured 2026-12-18 (idle, 2 threads, ``--presets cpu --modes batched --baseline d9ebd20``, one
run; this day the machine was 1.6x slower than the day before): 4.52 TFLOP of matrix products
and convolutions; fp32 GEMM 181 GFLOP/s; this tree 187.3 s = 24.1 GFLOP/s = 13 % of it;
``d9ebd20`` 197.3 s (1.05x: the sub-pixel weight cache), the same loss history (difference 0);
peak RSS +0.5 GB. At 100 % of the GEMM rate the protocol would take 25 s.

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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _problem(preset: str, threads: int, T: int):
    """The benchmark's planning problem: an untrained ``preset`` model (seed 0; the cost does not
    depend on the weights) and a synthetic T-step episode's frames, joints ``(2, T, 8)`` and goal."""
    import torch

    import vpc
    from vpc.synthetic import make_episode

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    ep = [make_episode(rng, T, 64, "RGB") for _ in range(2)]
    joints = np.stack([e["joints"] for e in ep])
    torch.manual_seed(0)
    model = vpc.VPCNetwork.for_data(vpc.VPCConfig.from_preset(preset), joints).eval()
    return model, ep[0]["images"], joints, ep[0]["images"][-1]


def measure(preset: str, mode: str, epochs: int, threads: int, T: int) -> dict:
    """One measurement, in this process."""
    import vpc

    model, frames, joints, goal = _problem(preset, threads, T)
    kw = dict(epochs=epochs, samples=16, restarts=6, seed=0)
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
        "loss_history": [float(x) for x in p.loss_history],
        "threads": threads,
    }


def profile_epoch(preset: str, threads: int, T: int, top: int = 15) -> list[dict]:
    """torch.profiler over one epoch of the full protocol (batched): the top operators by
    self CPU time, with their share of the epoch and their call counts."""
    from torch.profiler import ProfilerActivity, profile

    import vpc

    model, frames, joints, goal = _problem(preset, threads, T)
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


def count_flops(preset: str, threads: int, T: int) -> dict:
    """Floating-point operations of the full protocol, counted by torch's FlopCounterMode over the
    start's evaluation and one epoch (matrix products and convolutions, forward and backward; the
    elementwise work, resampling by grid_sample and copies are not counted): per epoch and for 50."""
    from torch.utils.flop_counter import FlopCounterMode

    import vpc

    model, frames, joints, goal = _problem(preset, threads, T)
    kw = dict(samples=16, restarts=6, seed=0)
    counts = []
    for epochs in (1, 2):  # the difference is one epoch; the rest is the start and the final rollout
        with FlopCounterMode(display=False) as fc:
            vpc.plan(model, frames, joints[0], goal, epochs=epochs, **kw)
        counts.append(fc.get_total_flops())
    per_epoch = counts[1] - counts[0]
    return {"flops_per_epoch": per_epoch, "flops_full_protocol": counts[0] + 49 * per_epoch}


def gemm_peak(threads: int, n: int = 2048, repeats: int = 10) -> float:
    """This machine's float32 matrix-product rate, GFLOP/s (an n x n GEMM, best of ``repeats``):
    the peak the planner's operators could reach at most."""
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best / 1e9


def run_child(preset: str, mode: str, epochs: int, threads: int, T: int, root: Path = ROOT) -> dict:
    """One measurement in its own process, importing ``vpc`` from ``root`` (this tree, or the
    baseline's copy for ``--baseline``)."""
    cmd = [sys.executable, __file__, "--child", preset, mode, str(epochs), str(threads), str(T), str(root)]
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=root, env=env)
    if out.returncode != 0:
        raise RuntimeError(f"{preset}/{mode} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


MODES = ("batched",)


def _export(rev: str) -> Path:
    """A copy of the tree at git revision ``rev`` (``git archive``) in a temporary folder."""
    import tempfile

    dest = Path(tempfile.mkdtemp(prefix="plan_latency_baseline_"))
    archive = subprocess.run(["git", "archive", rev], cwd=ROOT, capture_output=True)
    if archive.returncode != 0:
        raise SystemExit(f"--baseline {rev}: git archive failed ({archive.stderr.decode().strip()}); "
                         "give a revision of this repository, e.g. HEAD~1")
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive.stdout, check=True)
    return dest


def _print_row(r: dict, tree: str) -> None:
    print(f"{r['preset']:5s} {r['mode']:10s} {tree:>18s}: {r['per_epoch_s']:7.3f} s/epoch -> full protocol "
          f"{r['full_protocol_s']:7.1f} s{' (extrapolated from ' + str(r['epochs_timed']) + ' epochs)' if r['extrapolated'] else ''}; "
          f"peak RSS +{r['peak_rss_over_base_mib']:.0f} MiB", flush=True)


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        preset, mode, epochs, threads, T, root = sys.argv[2:8]
        sys.path.insert(0, root)
        if mode == "profile":
            print(json.dumps(profile_epoch(preset, int(threads), int(T))))
        elif mode == "flops":
            print(json.dumps({**count_flops(preset, int(threads), int(T)), "gemm_gflops": gemm_peak(int(threads))}))
        else:
            print(json.dumps(measure(preset, mode, int(epochs), int(threads), int(T))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["tiny", "cpu"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--full-epochs", type=int, default=50, help="epochs timed for the batched default")
    ap.add_argument("--T", type=int, default=50)
    ap.add_argument("--json", default=None)
    ap.add_argument("--profile", action="store_true",
                    help="only profile one epoch of the full protocol per preset (top operators by self time)")
    ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES,
                    help="what to time (the search)")
    ap.add_argument("--baseline", metavar="REV", default=None,
                    help="also time the batched full protocol of git revision REV (e.g. HEAD~1), in the same "
                         "run, alternating with this tree, and compare the loss histories")
    args = ap.parse_args()
    if args.profile:
        for preset in args.presets:
            cmd = [sys.executable, __file__, "--child", preset, "profile", "1", str(args.threads), str(args.T), str(ROOT)]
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
    baseline_root = _export(args.baseline) if args.baseline else None
    rows, summary = [], {}
    for preset in args.presets:
        flops = run_child(preset, "flops", 1, args.threads, args.T)
        for mode in args.modes:
            epochs = args.full_epochs
            if mode == "batched" and baseline_root is not None:
                old = run_child(preset, mode, epochs, args.threads, args.T, baseline_root)
                old["tree"] = args.baseline
                rows.append(old)
                _print_row(old, f"{args.baseline} (baseline)")
            r = run_child(preset, mode, epochs, args.threads, args.T)
            r["tree"] = "this tree"
            rows.append(r)
            _print_row(r, "this tree")
        by = {r["mode"]: r for r in rows if r["preset"] == preset and r["tree"] == "this tree"}
        s = summary[preset] = {"peak_rss_over_base_mib": {m: by[m]["peak_rss_over_base_mib"] for m in by}, **flops}
        if "batched" in by:
            b = by["batched"]
            s["full_protocol_batched_s"] = b["full_protocol_s"]
            s["under_30_s"] = b["full_protocol_s"] < 30.0
            s["achieved_gflops"] = flops["flops_full_protocol"] / b["full_protocol_s"] / 1e9
            s["fraction_of_gemm_peak"] = s["achieved_gflops"] / flops["gemm_gflops"]
            print(f"{preset}: full protocol (6x16x50) batched {b['full_protocol_s']:.1f} s "
                  f"({'under' if s['under_30_s'] else 'over'} the 30 s target); "
                  f"{flops['flops_full_protocol'] / 1e12:.2f} TFLOP of matrix products and convolutions = "
                  f"{s['achieved_gflops']:.1f} GFLOP/s, {100 * s['fraction_of_gemm_peak']:.0f} % of this machine's "
                  f"fp32 GEMM rate ({flops['gemm_gflops']:.0f} GFLOP/s, {args.threads} threads)")
            if baseline_root is not None:
                old = next(r for r in rows if r["preset"] == preset and r["tree"] == args.baseline)
                h_new, h_old = (np.array(x["loss_history"]) for x in (b, old))
                s["baseline_over_this"] = old["full_protocol_s"] / b["full_protocol_s"]
                s["loss_history_max_rel_diff"] = float(np.max(np.abs(h_new - h_old) / np.abs(h_old)))
                print(f"{preset}: {args.baseline} / this tree = {s['baseline_over_this']:.2f}x; loss histories "
                      f"differ by at most {s['loss_history_max_rel_diff']:.1e} (relative)")
    result = {"threads": args.threads, "T": args.T, "cpu_count": os.cpu_count(), "rows": rows, "summary": summary}
    if args.json:
        sys.path.insert(0, str(ROOT))
        from vpc.files import atomic_write_json

        atomic_write_json(args.json, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
