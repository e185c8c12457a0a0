"""Would a glimpse read from a finer image than the frame make the hand what it gains most on?

No model. The scripted expert replays K validation episodes twice, rendering the camera at the
frame's 64 px and at 128 px (the physics is deterministic: the joints of the two runs are
checked equal). For every step after the prefix, three windows of the learnt size (half-width
``--half`` px of the 64 px frame) are placed at the projected TCP, at the centroid of the moving
pixels (the arm and the carried cube), and at the image centre. In each window, per pixel:

- ``frame over periphery``: what the 64 px frame holds beyond the 32 px periphery upsampled,
  sum_c (x64 - up(down(x64, 2)))^2: what a glimpse of today's frame can add;
- ``128 over frame``: what a 128 px render holds beyond the 64 px frame upsampled,
  sum_c (x128 - up(x64))^2: what a glimpse read from a finer source would add on top;
- both again counted on the moving pixels only (the rest, static, the background memory can
  supply), still averaged over the whole window.

If the ratio TCP / moving centroid is higher for the second than for the first, a finer source
shifts the glimpse's gain toward the hand. That is the argument for the lever, not a result.

Second table: the distance to the TCP of the moving pixels' centroid (changed since the first
frame), of the centroid of the step change (pixels weighted by sum_c |x_t - x_{t-1}| where it
exceeds 0.3), and of the image centre: would a term weighted by the step change pull a window
nearer the hand than the moving pixels do?

    MUJOCO_GL=egl python experiments/glimpse_source.py --data data/val.h5 --episodes 10
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import h5py  # noqa: E402
import numpy as np  # noqa: E402


def window_mean(err: np.ndarray, centre: np.ndarray, half: float) -> float:
    """Mean of ``err`` (H, W) over the square window of ``half`` px around ``centre`` (u, v),
    clipped to the image."""
    size = err.shape[-1]
    r = np.arange(size) + 0.5
    inside = (np.abs(r[None, :] - centre[0]) <= half) & (np.abs(r[:, None] - centre[1]) <= half)
    return float(err[inside].mean()) if inside.any() else float("nan")


def best_window(weight: np.ndarray, half: float) -> np.ndarray:
    """The centre (u, v) of the square window of ``half`` px (rounded) that covers the most of
    ``weight`` (H, W), windows clipped to the image."""
    k = int(round(half))
    c = np.pad(np.cumsum(np.cumsum(weight, 0), 1), ((1, 0), (1, 0)))
    size = weight.shape[0]
    lo, hi = np.clip(np.arange(size) - k, 0, size), np.clip(np.arange(size) + k + 1, 0, size)
    box = c[hi][:, hi] - c[lo][:, hi] - c[hi][:, lo] + c[lo][:, lo]  # (v, u)
    v, u = np.unravel_index(np.argmax(box), box.shape)
    return np.array([u + 0.5, v + 0.5])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--half", type=float, default=10.6, help="window half-width in 64 px frame pixels")
    ap.add_argument("--prefix", type=int, default=5)
    a = ap.parse_args()
    import torch

    import vpc
    from executor.execution.reading import tcp_pixels
    from executor.perception.localise import colour_masks
    from executor.sim.env import Env
    from executor.sim.expert import Expert
    from robots.scene import Scene
    from vpc.model.resample import downsample, upsample

    torch.set_num_threads(1)
    with h5py.File(a.data, "r") as f:
        split = str(f.attrs["split"])
        meta = [(str(f["episodes"][str(i)].attrs["goal"]), f["episodes"][str(i)].attrs["cells"][()])
                for i in range(a.episodes)]
    lo_expert, hi_expert = Expert(Env(image_size=64)), Expert(Env(image_size=128))
    sums: dict[str, list[float]] = {}
    for goal, cells in meta:
        lo = lo_expert.run(Scene(cells=cells, split=split), goal).downsample()
        hi = hi_expert.run(Scene(cells=cells, split=split), goal).downsample()
        if not np.allclose(lo["joints"], hi["joints"]):
            raise SystemExit("the two replays differ; the physics is not deterministic here")
        x64 = vpc.frames_to_tensor(lo["images"])
        x128 = vpc.frames_to_tensor(hi["images"])
        periphery = ((x64 - upsample(downsample(x64, 2), 64)) ** 2).sum(1).numpy()
        finer = ((x128 - upsample(x64, 128)) ** 2).sum(1).numpy()
        moving = (x64 - x64[:1]).abs().sum(1).numpy() > 0.3
        change = np.concatenate([np.zeros((1, 64, 64)), (x64[1:] - x64[:-1]).abs().sum(1).numpy()])
        tcp = tcp_pixels(lo["joints"])
        grid = np.stack(np.meshgrid(np.arange(64) + 0.5, np.arange(64) + 0.5), -1)  # (v, u) -> (u, v)
        for t in range(a.prefix, len(x64)):
            if not moving[t].any():
                continue
            vv, uu = np.nonzero(moving[t])
            w = change[t] * (change[t] > 0.3)
            if w.sum() > 0:
                c_change = (grid * w[..., None]).sum((0, 1)) / w.sum()
                sums.setdefault("to tcp|moving centroid", []).append(
                    float(np.hypot(uu.mean() + 0.5 - tcp[t, 0], vv.mean() + 0.5 - tcp[t, 1])))
                sums.setdefault("to tcp|step-change centroid", []).append(float(np.linalg.norm(c_change - tcp[t])))
                sums.setdefault("to tcp|image centre", []).append(float(np.linalg.norm(32.0 - tcp[t])))
                blocks_moving = colour_masks(lo["images"][t]).any(0) & moving[t]
                if blocks_moving.any():  # a block carried or pushed: its pixels that moved
                    bv, bu = np.nonzero(blocks_moving)
                    sums.setdefault("to tcp|moved block pixels' centroid (steps that have them)", []).append(
                        float(np.hypot(bu.mean() + 0.5 - tcp[t, 0], bv.mean() + 0.5 - tcp[t, 1])))
                    sums.setdefault("to tcp|image centre (the same steps)", []).append(
                        float(np.linalg.norm(32.0 - tcp[t])))
                blocks_step = colour_masks(lo["images"][t]).any(0) & (change[t] > 0.3)
                if blocks_step.any():  # block pixels that changed in the last step: a carried cube
                    bv, bu = np.nonzero(blocks_step)
                    sums.setdefault("to tcp|block pixels changed in the step: centroid (steps that have them)", []).append(
                        float(np.hypot(bu.mean() + 0.5 - tcp[t, 0], bv.mean() + 0.5 - tcp[t, 1])))
                    sums.setdefault("to tcp|image centre (those steps)", []).append(float(np.linalg.norm(32.0 - tcp[t])))
                for name, m in (("window covering most moving pixels", moving[t].astype(float)),
                                ("window covering most step change", w)):
                    sums.setdefault("to tcp|" + name, []).append(float(np.linalg.norm(best_window(m, a.half) - tcp[t])))
            centres = {"tcp": tcp[t], "moving centroid": np.array([uu.mean() + 0.5, vv.mean() + 0.5]),
                       "image centre": np.array([32.0, 32.0])}
            moving_hi = np.repeat(np.repeat(moving[t], 2, 0), 2, 1)
            for name, c in centres.items():
                sums.setdefault(f"{name}|periphery", []).append(window_mean(periphery[t], c, a.half))
                sums.setdefault(f"{name}|finer", []).append(window_mean(finer[t], 2 * c, 2 * a.half))
                sums.setdefault(f"{name}|periphery moving", []).append(
                    window_mean(periphery[t] * moving[t], c, a.half))
                sums.setdefault(f"{name}|finer moving", []).append(
                    window_mean(finer[t] * moving_hi, 2 * c, 2 * a.half))
    mean = {k: float(np.nanmean(v)) for k, v in sums.items()}
    kinds = ("periphery", "finer", "periphery moving", "finer moving")
    print("window at | frame over periphery | 128 px over frame | the two, moving pixels only")
    print("--- | --- | --- | ---")
    for name in ("tcp", "moving centroid", "image centre"):
        print(f"{name} | " + " | ".join(f"{mean[name + '|' + k]:.4f}" for k in kinds))
    for kind in kinds:
        print(f"{kind}: TCP / moving centroid {mean['tcp|' + kind] / mean['moving centroid|' + kind]:.2f}, "
              f"TCP / image centre {mean['tcp|' + kind] / mean['image centre|' + kind]:.2f}")
    print("\ncentre | distance to the TCP (px)")
    print("--- | ---")
    for name in ("moving centroid", "step-change centroid", "window covering most moving pixels",
                 "window covering most step change", "image centre",
                 "moved block pixels' centroid (steps that have them)", "image centre (the same steps)",
                 "block pixels changed in the step: centroid (steps that have them)", "image centre (those steps)"):
        print(f"{name} | {mean['to tcp|' + name]:.1f}")
    print(f"({len(meta)} episodes, {len(sums['tcp|finer'])} steps; "
          f"{len(sums['to tcp|image centre'])} with a step change, "
          f"{len(sums['to tcp|image centre (the same steps)'])} with moved block pixels, "
          f"{len(sums['to tcp|image centre (those steps)'])} with block pixels changed in the step)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
