"""Why the attention window does (not) follow the hand: what the ventral glimpse buys the loss.

The paper's model "self-organized smooth pursuit-like movements that tracked the end effector".
The window's place gets a gradient only through what the ventral (central) stream contributes
to the predicted frame: its image ``cv`` written into the window where the gate ``g_w`` is open
(eq. 13, ``w = (1 - f_w(g_w)) up(pv) + f_w(g_w) f_w(cv)``). If that contribution does not
lower the vision loss, nothing pulls the window to the hand. Per run, on K episodes of a split,
from the encoder's (or the prior's) intention, teacher-forced as in training:

- ``attention_px`` / ``centre_px``: the window centre's and the fixed image centre's mean
  distance to the projected TCP of the demonstrated joints (:func:`executor.execution.reading.attention_vs_tcp`);
  ``ratio`` = attention / centre (the issue's gate: <= 0.6);
- ``half_px``: the window's mean half-width in image pixels (a window covering the whole image
  sees no more than the periphery);
- ``gate_in_window``: the mean write gate inside the window (how much of the window the
  ventral image replaces);
- ``ventral_share``: the frame's error without the ventral write (``w = up(pv)``) minus the
  error with it, over the error with it: what the central glimpse removes from the frame term;
  ``ventral_share_of_lv``: the same over the whole vision loss (whose second term, the
  periphery's own error, the glimpse cannot lower);
  ``ventral_share_blocks``: the same on the block pixels (the colour-weighted part);
  ``ventral_share_moving``: the same on the pixels that differ from the episode's first frame
  (the arm and the carried cube: what neither the periphery's blur nor a memory of the first
  frame holds, and where a glimpse that follows the hand would pay);
- ``central_vs_periphery``: inside the window, at the view's resolution, the error of the
  central image ``cv`` against the recorded frame's glimpse over the error of the periphery's
  glimpse ``STN_read(up(pv))``: above 1, the central stream predicts its own window worse
  than the blurred periphery does (the write gate aside);
- ``window_step_px`` / ``tcp_step_px``: the mean distance the window centre and the projected
  TCP move from one step to the next; ``pursuit``: the correlation of the two motions (the
  per-step displacement vectors, u and v pooled; 1 for a window that moves with the hand, 0 for
  one that moves on its own or not at all);
- ``tcp_inside`` / ``tcp_inside_centred``: the share of steps whose projected TCP lies inside
  the window, and inside a window of the same size fixed at the image centre;
- ``moving_centroid_px`` / ``moving_centroid_centre_px``: the window centre's and the image
  centre's mean distance to the centroid of the moving pixels (those that differ from the
  episode's first frame, as ``ventral_share_moving``; frames with > 20 of them): whether the
  window follows what moves in the image, whichever part of the arm that is;
- ``peripheral_detail``: the vision loss of the frame upsampled from the periphery's own
  resolution (the image downsampled to the view size and back) over the loss of a constant grey
  frame: how much a periphery at the view resolution already explains, i.e. how little detail
  is left for a glimpse to add;
- ``residual_centroid_px`` / ``residual_window_px``: where the rest of the model leaves the
  error a glimpse could remove: the frame's error without the ventral write (as
  ``ventral_share``), its error-weighted centroid per step, and the centre of the window of the
  run's mean size that covers the most of it, each as its mean distance to the projected TCP
  (against ``centre_px``): whether the hand is where the periphery and the memory err most
  (``--residual-halves 5 9``: the same for windows of those half-widths, ``residual_window_px_h5``...);
- ``centred_frame_rise`` / ``centred_motor_rise``: the same roll-out with every window forced
  to the image centre at its own size (an intervention the network never trained under), the
  frame term of L_v and the motor loss over their values with the model's own windows, minus 1:
  what the network loses when its glimpse is not where it put it, as an input and a write;
- ``place_v`` / ``place_at_border``: the window's vertical place p(a_v) = t_v / (1 - s) before
  the size's scale (-1: the top border, 0: centred), and the share of steps at which either place
  is beyond 0.99 in size, where a tanh place's gradient has vanished (a linear place beyond 1 has
  left the image).

    MUJOCO_GL=egl python bench/attention.py runs/shipped [RUN ...] --data data/val.h5 --episodes 20 \
        [--figure docs/attention_window.png]

``--detail`` measures the recorded frames alone, no model: for each periphery resolution (the
view's size over ``periphery_factor``) the error of the frames downsampled to it and upsampled
back, over the frames' energy against grey, on all pixels, on the block pixels and on the
pixels that differ from the episode's first frame (the arm and the carried cube): what a glimpse
at the view's resolution could add where, before a run is trained with that factor.

    python bench/attention.py --detail --data data/val.h5 --episodes 20
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def diagnose(run: str, ds, episodes: list[int], halves: tuple[int, ...] = ()) -> dict:
    """The measures of the module docstring for one run, means over ``episodes``."""
    import torch

    import vpc
    from executor.execution.reading import attention_vs_tcp, tcp_pixels
    from executor.perception.localise import colour_masks
    from vpc.model.layout import role_order_index
    from vpc.model.resample import downsample, upsample
    from vpc.model.stn import stn_read_many, window_pixels

    model = vpc.load(run, data=ds).model.eval()
    cfg = model.config
    Tg = cfg.prefix_len
    images, joints = ds.images[episodes], ds.joints[episodes]
    with torch.no_grad():
        frames = vpc.frames_to_tensor(images)
        motor = model.encode_joints(torch.as_tensor(joints, dtype=torch.float32))
        q = model.intention_start(frames[:, :Tg], motor[:, :Tg], frames[:, -1])
        if cfg.role_inference:  # its places go to the roles by the episode's goal order, as in training
            q = model.in_role_order(q, frames[:, Tg - 1], frames[:, -1], motor[:, :Tg],
                                    torch.tensor([role_order_index(ds.goals[i]) for i in episodes]))
        s0 = q.mu
        ro = model.training_rollout(s0, frames, motor)
        # the frame without the ventral write: w = up(pv) where the write gate was
        if ro.read_memory is not None:
            fg = ro.foreground
            v_plain = ro.read_memory + fg * ro.peripheral
        else:
            v_plain = ro.peripheral
        k = model.loss_start  # the steps the training loss reads
        target, v, v_plain = frames[:, k:], ro.frame[:, k:], v_plain[:, k:]
        blocks = torch.as_tensor(np.stack([[colour_masks(f).any(0) for f in ep[k:]] for ep in images]))
        blocks = blocks[:, :, None].float()  # (K, T-k, 1, H, W)
        err = ((v - target) ** 2).sum(2, keepdim=True)
        err_plain = ((v_plain - target) ** 2).sum(2, keepdim=True)
        # L_v = |v - target|^2 + |up(pv) - target|^2: the periphery is trained to explain the
        # whole frame on its own as well; the glimpse can only lower the first term
        err_periphery = ((ro.peripheral[:, k:] - target) ** 2).sum()
        share = float((err_plain.sum() - err.sum()) / err.sum())
        share_lv = float((err_plain.sum() - err.sum()) / (err.sum() + err_periphery))
        share_blocks = float(((err_plain - err) * blocks).sum() / (err * blocks).sum().clamp_min(1e-9))
        moving = ((target - frames[:, :1]).abs().sum(2, keepdim=True) > 0.3).float()  # as --detail's
        share_moving = float(((err_plain - err) * moving).sum() / (err * moving).sum().clamp_min(1e-9))
        K, T = frames.shape[:2]
        glimpses = stn_read_many([target.flatten(0, 1), ro.peripheral[:, k:].flatten(0, 1)],
                                 ro.attention[:, k:].flatten(0, 1), cfg.view_size)
        central = ro.central[:, k:].flatten(0, 1)
        central_vs_periphery = float(((central - glimpses[0]) ** 2).sum() / ((glimpses[1] - glimpses[0]) ** 2).sum())
        f = cfg.image_size // cfg.view_size * cfg.periphery_factor
        low = upsample(downsample(frames.flatten(0, 1), f), cfg.image_size)
        detail = float(((low - frames.flatten(0, 1)) ** 2).sum() / (frames ** 2).sum())
        px = window_pixels(ro.attention.flatten(0, 1).float(), cfg.image_size).reshape(K, T, 3).numpy()
        mask = ro.write_mask  # (K, T, 1, H, W): f_w(g_w), zero outside the window
        inside = _window_masks(px, cfg.image_size)
        gate = float((mask[:, :, 0].numpy() * inside).sum() / max(inside.sum(), 1))
        place = places(ro.attention[:, k:].numpy())
        forced = centred_rise(model, s0, frames, motor, ro)
    att = [attention_vs_tcp(px[k, :, :2] + 0.5, joints[k]) for k in range(K)]
    a, c = float(np.mean([x["mean_px"] for x in att])), float(np.mean([x["centre_baseline_mean_px"] for x in att]))
    tcp = np.stack([tcp_pixels(j) for j in joints])[:, k:]
    window, half = px[:, k:, :2] + 0.5, px[:, k:, 2:]
    window_step, tcp_step, pursuit = pursuit_of(window, tcp)
    inside = float((np.abs(tcp - window) <= half).all(-1).mean())
    inside_centred = float((np.abs(tcp - cfg.image_size / 2) <= half).all(-1).mean())
    residual = residual_places(err_plain[:, :, 0], tcp, float(px[..., 2].mean()), halves)
    centroid, seen = moving_centroids(moving[:, :, 0].numpy())
    to_centroid = float(np.linalg.norm(window - centroid, axis=-1)[seen].mean())
    centre_to_centroid = float(np.linalg.norm(cfg.image_size / 2 - centroid, axis=-1)[seen].mean())
    return {"run": run, "episodes": len(episodes), "attention_px": a, "centre_px": c, "ratio": a / c,
            "half_px": float(px[..., 2].mean()), "gate_in_window": gate, "ventral_share": share, "ventral_share_of_lv": share_lv,
            "ventral_share_blocks": share_blocks, "ventral_share_moving": share_moving,
            "central_vs_periphery": central_vs_periphery,
            "window_step_px": window_step, "tcp_step_px": tcp_step, "pursuit": pursuit,
            "tcp_inside": inside, "tcp_inside_centred": inside_centred, "moving_centroid_px": to_centroid,
            "moving_centroid_centre_px": centre_to_centroid, "peripheral_detail": detail,
            **residual, **forced, "place_v": float(place[..., 1].mean()), "place_at_border": float((np.abs(place) > 0.99).any(-1).mean()),
            "_windows": px, "_tcp": tcp}


def centred_rise(model, s0, frames, motor, ro) -> dict:
    """``centred_frame_rise`` and ``centred_motor_rise`` (module docstring): ``ro`` is the
    teacher-forced roll-out of ``s0`` with the model's own windows; the second one has the
    attention head's places set to 0 (the centre), its scale kept."""
    import torch

    head, own = model.attention_head, model.attention_head.forward

    def centred(x):
        a = own(x)
        return torch.cat([a[:, :1], torch.zeros_like(a[:, 1:])], -1)

    head.forward = centred
    try:
        forced = model.training_rollout(s0, frames, motor)
    finally:
        del head.forward  # the class's forward again
    k = model.loss_start
    frame = [((r.frame - frames)[:, k:] ** 2).sum() for r in (ro, forced)]
    mot = [model.motor_kl(r, motor)[:, k:].sum() for r in (ro, forced)]
    return {"centred_frame_rise": float(frame[1] / frame[0] - 1), "centred_motor_rise": float(mot[1] / mot[0] - 1)}


def residual_places(err, tcp: np.ndarray, half: float, halves: tuple[int, ...] = ()) -> dict:
    """``err``: (K, T, H, W) the frame's squared error without the ventral write (a tensor);
    ``tcp``: (K, T, 2) projected TCP px. Per step, the error-weighted centroid and the centre of
    the window of half-width ``half`` px that covers the most error, each as its mean distance to
    the TCP (``residual_centroid_px``, ``residual_window_px``), and the latter for each of
    ``halves`` (``residual_window_px_h{h}``: where windows of other sizes would go)."""
    import torch

    K, T, H, W = err.shape
    e = err.float().reshape(K * T, 1, H, W)
    centroid, _ = moving_centroids(err.float().numpy())

    def best_window(h: float) -> float:
        k = 2 * max(int(round(h)), 1) + 1
        box = torch.nn.functional.avg_pool2d(e, k, stride=1, padding=k // 2, count_include_pad=True)[:, 0]
        best = box.flatten(1).argmax(1)
        window = torch.stack([best % box.shape[-1], best // box.shape[-1]], -1).float() + 0.5
        return float(np.linalg.norm(window.reshape(K, T, 2).numpy() - tcp, axis=-1).mean())

    return {"residual_centroid_px": float(np.linalg.norm(centroid - tcp, axis=-1).mean()),
            "residual_window_px": best_window(half), **{f"residual_window_px_h{h}": best_window(h) for h in halves}}


def places(alpha: np.ndarray) -> np.ndarray:
    """The window's place p(a) = t / (1 - s) before the size's scale, ``(..., 2)`` (horizontal,
    vertical), from alpha = (s, t_x, t_y) ``(..., 3)``: at |p| = 1 the window touches the border,
    where a tanh place's gradient has vanished; a linear place beyond 1 has left the image."""
    return alpha[..., 1:] / np.clip(1 - alpha[..., :1], 1e-6, None)


def moving_centroids(moving: np.ndarray, least: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """``moving``: (K, T, H, W) booleans (or non-negative weights) -> each frame's (weighted)
    centroid (u, v) in image pixels ``(K, T, 2)`` and whether it has at least ``least`` moving
    pixels (total weight) ``(K, T)``."""
    r = np.arange(moving.shape[-1]) + 0.5
    n = np.maximum(moving.sum((2, 3)), 1e-12)
    u = (moving * r[None, None, None, :]).sum((2, 3)) / n
    v = (moving * r[None, None, :, None]).sum((2, 3)) / n
    return np.stack([u, v], -1), moving.sum((2, 3)) >= least


def figure(row: dict, ds, episodes: list[int], path: str, columns: int = 10) -> None:
    """The recorded frames of ``episodes`` (rows) at ``columns`` steps, with the run's window
    (yellow square, its centre a dot) and the projected TCP (magenta ring)."""
    from matplotlib.patches import Circle, Rectangle

    from vpc.evaluation.figures import pyplot, save_png, shown_steps

    plt = pyplot()
    px, tcp = row["_windows"], row["_tcp"]
    k = ds.images.shape[1] - tcp.shape[1]  # the steps before the loss's first one
    steps = [t for t in shown_steps(ds.images.shape[1], columns) if t >= k]
    fig, axes = plt.subplots(len(episodes), len(steps), figsize=(1.2 * len(steps), 1.3 * len(episodes)),
                             squeeze=False)
    for r, i in enumerate(episodes):
        for c, t in enumerate(steps):
            ax = axes[r, c]
            ax.imshow(ds.images[i, t], extent=(0, ds.images.shape[3], ds.images.shape[2], 0))
            u, v, h = px[r, t] + (0.5, 0.5, 0)
            ax.add_patch(Rectangle((u - h, v - h), 2 * h, 2 * h, fill=False, ec="yellow", lw=0.8))
            ax.add_patch(Circle((u, v), 0.8, color="yellow"))
            ax.add_patch(Circle(tuple(tcp[r, t - k]), 1.6, fill=False, ec="magenta", lw=0.8))
            ax.set_xticks([]), ax.set_yticks([])
            if r == 0:
                ax.set_title(f"t={t}", fontsize=7)
            if c == 0:
                ax.set_ylabel(f"ep {i} {ds.goals[i]}", fontsize=7)
    fig.suptitle(f"{row['run']}: attention window (yellow) and TCP (magenta)", fontsize=8)
    fig.tight_layout(pad=0.2)
    save_png(fig, path)


def pursuit_of(window: np.ndarray, tcp: np.ndarray) -> tuple[float, float, float]:
    """Mean step length of the window centres and of the TCP, ``(K, T, 2)`` px each, and the
    correlation of their per-step displacements (u and v pooled over episodes and steps; nan
    when either does not move)."""
    dw, dt = np.diff(window, axis=1).reshape(-1, 2), np.diff(tcp, axis=1).reshape(-1, 2)
    steps = float(np.linalg.norm(dw, axis=1).mean()), float(np.linalg.norm(dt, axis=1).mean())
    a, b = dw.ravel() - dw.ravel().mean(), dt.ravel() - dt.ravel().mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return steps[0], steps[1], float((a * b).sum() / den) if den > 0 else float("nan")


def detail(ds, episodes: list[int], view: int, factors: tuple[int, ...] = (1, 2, 4), prefix: int = 5) -> list[dict]:
    """The ``--detail`` rows: per periphery factor f, the residual of the frames (after the
    prefix) at ``view / f`` px, over the energy against grey, on all / block / moving pixels."""
    import torch

    import vpc
    from executor.perception.localise import colour_masks
    from vpc.model.layout import role_order_index
    from vpc.model.resample import downsample, upsample

    images = ds.images[episodes, prefix:]
    x = vpc.frames_to_tensor(images).flatten(0, 1)
    size = x.shape[-1]
    blocks = torch.as_tensor(np.stack([colour_masks(f).any(0) for ep in images for f in ep]))[:, None].float()
    first = vpc.frames_to_tensor(ds.images[episodes, 0]).repeat_interleave(images.shape[1], 0)
    moving = ((x - first).abs().sum(1, keepdim=True) > 0.3).float()  # 0.15 of the [-1, 1] range per channel
    energy = (x**2).sum(1, keepdim=True)
    rows = []
    for f in factors:
        err = ((upsample(downsample(x, size * f // view), size) - x) ** 2).sum(1, keepdim=True)
        rows.append({"periphery_factor": f, "periphery_px": view // f,
                     "residual_all": float(err.sum() / energy.sum()),
                     "residual_blocks": float((err * blocks).sum() / (energy * blocks).sum()),
                     "residual_moving": float((err * moving).sum() / (energy * moving).sum()),
                     "moving_share_of_residual": float((err * moving).sum() / err.sum()),
                     "moving_pixels": float(moving.mean()), "block_pixels": float(blocks.mean())})
    return rows


def _window_masks(px: np.ndarray, size: int) -> np.ndarray:
    """(K, T, size, size) booleans: the pixels inside each window (centre u, v and half-width)."""
    r = np.arange(size) + 0.5
    u, v, h = px[..., 0, None, None], px[..., 1, None, None], px[..., 2, None, None]
    return (np.abs(r[None, None, None, :] - u) <= h) & (np.abs(r[None, None, :, None] - v) <= h)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="*")
    ap.add_argument("--data", required=True)
    ap.add_argument("--detail", action="store_true", help="the frames' detail per periphery factor (no model)")
    ap.add_argument("--view", type=int, default=32, help="with --detail: the view's size (px)")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--residual-halves", type=int, nargs="*", default=[], metavar="PX",
                    help="also place windows of these half-widths on the residual error (residual_window_px_hPX)")
    ap.add_argument("--json", default=None)
    ap.add_argument("--figure", default=None,
                    help="draw the first run's window and TCP on its first two episodes here (.png)")
    a = ap.parse_args(argv)
    import torch

    import vpc
    from vpc.evaluation.evaluate import select_episodes

    torch.set_num_threads(a.threads)
    ds = vpc.read_dataset(a.data)
    episodes = select_episodes(ds.goals, min(a.episodes, len(ds)))
    if not a.runs and not a.detail:
        ap.error("give one or more runs, or --detail")
    rows = detail(ds, episodes, a.view) if a.detail else [diagnose(run, ds, episodes, tuple(a.residual_halves)) for run in a.runs]
    if a.figure and a.runs:
        figure(rows[0], ds, episodes[:2], a.figure)
    rows = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    keys = [k for k in rows[0] if k not in ("run", "episodes")]
    named = "run" in rows[0]  # the --detail rows are the frames', not a run's
    print(("run | " if named else "") + " | ".join(keys))
    print(("--- | " if named else "") + " | ".join("---" for _ in keys))
    for r in rows:
        print((f"{r['run']} | " if named else "") + " | ".join(f"{r[k]:.3g}" for k in keys))
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"data": a.data, "episodes": episodes, "rows": rows}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
