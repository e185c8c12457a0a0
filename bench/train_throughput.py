"""Training throughput of the VPC presets: sequence-steps/s (forward + backward + Adam step).

For each preset it times full training steps (the same code as ``vpc.train``: rollout with the
observed prefix and the 0.9/0.1 blend, loss, backward, gradient clipping, Adam) on random
batches of the preset's batch size and T = 50 steps, and projects the time of 100 epochs on the
300-episode train split (300 x 50 sequence-steps per epoch).

    .venv/bin/python bench/train_throughput.py                 # tiny, cpu, paper on 2 threads
    .venv/bin/python bench/train_throughput.py --device cuda   # on a GPU
    .venv/bin/python bench/train_throughput.py --presets cpu --threads 1 2
    .venv/bin/python bench/train_throughput.py --presets cpu --ddp 0 --bf16   # fp32 vs bf16 autocast

The machine's cores may be shared: the load average is printed with the numbers.

Measured 2026-12-17 (this 2-core AMD EPYC Zen 3, AVX2 only: no AMX, no AVX512-BF16; idle, load
0.36; ``--presets cpu --ddp 0 --bf16``): float32 4.36 s per batch (229 seq-steps/s, 109 min per
100 epochs of 300 episodes), bfloat16 autocast 18.81 s (53 seq-steps/s): **4.3x slower**. The
profiler shows why: under bf16 the convolutions fall to ``aten::_slow_conv2d_forward/backward``
and the matrix products run ~10x slower (emulated). bf16 is a lever on AMX CPUs and GPUs only.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import torch

from vpc.config import VPCConfig
from vpc.model.network import VPCNetwork
from vpc.training.loop import make_optimizer

EPISODES, STEPS, EPOCHS = 300, 50, 100


def measure(
    preset: str, threads: int, device: str, T: int, iters: int, batch: int | None = None, world: int = 1,
    bf16: bool = False,
) -> dict:
    """Time ``iters`` training steps; with ``world`` > 1 this is one DDP rank of ``batch / world``."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = VPCConfig.from_preset(preset, autocast_bf16=bf16, **({} if batch is None else {"batch_size": batch}))
    joints = np.random.default_rng(0).normal(size=(EPISODES, T, cfg.n_joints)).astype(np.float32)
    model = VPCNetwork.for_data(cfg, joints).to(device)
    opt = make_optimizer(model, model.config)
    net = model if world == 1 else torch.nn.parallel.DistributedDataParallel(model)
    global_batch = cfg.batch_size
    B = global_batch // world
    frames = (torch.rand(B, T, 3, cfg.image_size, cfg.image_size) * 2 - 1).to(device)
    motor = model.encode_joints(torch.from_numpy(joints[:B]).to(device))
    idx = torch.arange(B, device=device)
    layout = None if model.layout is None else torch.zeros(B, 3, 2, device=device)  # the read-out's targets

    def step(f, m):
        with torch.autocast(device, dtype=torch.bfloat16, enabled=bf16):
            loss = net(f, m, idx, layout).loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        if device == "cuda":
            torch.cuda.synchronize()

    step(frames[:, : cfg.prefix_len + 2], motor[:, : cfg.prefix_len + 2])  # warm-up (short)
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        step(frames, motor)
        times.append(time.perf_counter() - t0)
    rate = global_batch * T / min(times)
    return {
        "preset": preset,
        "parameters": model.num_parameters(),
        "batch": global_batch,
        "T": T,
        "threads": threads,
        "processes": world,
        "device": device,
        "bf16": bf16,
        "seconds_per_batch": min(times),
        "seq_steps_per_s": rate,
        "projected_minutes_100_epochs": EPOCHS * EPISODES * STEPS / rate / 60,
    }


def _ddp_worker(rank: int, world: int, port: int, preset: str, T: int, iters: int, queue) -> None:
    import torch.distributed as dist

    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    dist.init_process_group("gloo", rank=rank, world_size=world)
    try:
        r = measure(preset, 1, "cpu", T, iters, world=world)
        times = torch.tensor([r["seconds_per_batch"]])
        dist.all_reduce(times, op=dist.ReduceOp.MAX)  # a step ends when the slowest rank ends
        if rank == 0:
            r["seconds_per_batch"] = times.item()
            r["seq_steps_per_s"] = r["batch"] * T / times.item()
            r["projected_minutes_100_epochs"] = EPOCHS * EPISODES * STEPS / r["seq_steps_per_s"] / 60
            queue.put(r)
    finally:
        dist.destroy_process_group()


def measure_ddp(preset: str, world: int, T: int, iters: int) -> dict:
    """``world`` gloo processes x 1 thread, data-parallel as under ``torchrun`` (real all-reduce)."""
    import socket

    import torch.multiprocessing as mp

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ctx = mp.get_context("spawn")
    queue = ctx.SimpleQueue()
    mp.start_processes(_ddp_worker, args=(world, port, preset, T, iters, queue), nprocs=world, start_method="spawn")
    return queue.get()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--presets", nargs="+", default=["tiny", "cpu", "paper"])
    ap.add_argument("--threads", nargs="+", type=int, default=[2])
    ap.add_argument("--ddp", type=int, default=2, metavar="N",
                    help="also time N gloo processes x 1 thread (DDP, as torchrun) for the cpu preset; 0: skip")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--steps", type=int, default=STEPS, help="sequence length T of the timed batches")
    ap.add_argument("--iters", type=int, default=3, help="timed batches per preset (best is reported)")
    ap.add_argument("--paper-iters", type=int, default=1, help="timed batches for the paper preset on CPU")
    ap.add_argument("--bf16", action="store_true",
                    help="also time each preset under bfloat16 autocast (autocast_bf16), in the same run")
    ap.add_argument("--json", help="also write the rows to this file")
    args = ap.parse_args()

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    dev = torch.cuda.get_device_name() if args.device == "cuda" else f"{os.cpu_count()} CPU cores"
    print(f"# train throughput on {dev}, torch {torch.__version__}, load average {load:.2f} at start")
    print(f"# projection: {EPOCHS} epochs x {EPISODES} episodes x {STEPS} steps = {EPOCHS * EPISODES * STEPS:,} sequence-steps")
    print(f"{'preset':<6} {'params':>11} {'batch':>5} {'T':>3} {'layout':>10} {'s/batch':>8} {'seq-steps/s':>12} {'100 epochs':>11}")
    rows = []

    def show(r: dict) -> None:
        rows.append(r)
        m = r["projected_minutes_100_epochs"]
        span = f"{m:.0f} min" if m < 120 else f"{m / 60:.1f} h"
        layout = f"{r['processes']}p x {r['threads']}t" + (" bf16" if r.get("bf16") else "")
        print(f"{r['preset']:<6} {r['parameters']:>11,} {r['batch']:>5} {r['T']:>3} {layout:>10} "
              f"{r['seconds_per_batch']:>8.2f} {r['seq_steps_per_s']:>12.0f} {span:>11}", flush=True)

    for preset in args.presets:
        for threads in args.threads:
            iters = args.paper_iters if (preset == "paper" and args.device == "cpu") else args.iters
            show(measure(preset, threads, args.device, args.steps, iters))
            if args.bf16:
                show(measure(preset, threads, args.device, args.steps, iters, bf16=True))
        if preset == "cpu" and args.device == "cpu" and args.ddp > 1:
            show(measure_ddp(preset, args.ddp, args.steps, args.iters))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"load_average": load, "device": dev, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
