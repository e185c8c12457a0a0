"""The planning-quality probe: is a (training) model's intention a plan that picks and places right?

A run is judged by what its intentions decode to in closed loop, not by its loss (a run whose
loss falls can still plan at chance). One probe row holds:

- **motor references** (training data, no network): the per-sequence motor loss
  ``sum_{t >= t0} KL(m~_t || m_t)`` of a constant mean code, of copying the previous step's code
  and of the time-indexed mean code (knows t, not the episode), beside the model's own
  closed-loop motor loss on the probed training episodes (own intention, no teacher blend);
- ``own`` (K training episodes): the sequence's own intention (free posterior mean, or the
  amortised encoder's output) rolled out in closed loop after its observed prefix;
- ``swap`` (the same K): episode i's own intention after the prefix of episode j (same goal where
  possible): ``swap_follows`` is the share whose first grasp lands nearer to j's block than to
  where i's block stood, i.e. the plan follows the layout it sees, not the one s0 remembers;
  for an amortised model also ``swap_encoder_follows``: the encoder's intention for j's observed
  prefix with i's goal image (the intention is read from the scene, so this is the swap that
  matters for it);
- ``val_start`` (K validation episodes): where planning starts (the encoder's output for an
  amortised model, the prior mean for free posteriors), rolled out;
- ``own_colour_kept`` / ``val_start_colour_kept``: does the mental simulation keep the three
  block colours where the blocks are? :func:`colour_kept` (within 2 px of the true colour) of
  the closed-loop frames against the episode's frames;
- ``own_attention_px`` / ``val_start_attention_px`` (and ``*_centre_px``, the fixed image
  centre): the attention window's mean distance to the projected TCP in the same rollouts,
  the paper's smooth pursuit of the hand measured across training;
- ``*_layout_cm`` (models with the layout read-out, :mod:`vpc.model.layout`): the RMS distance
  between the block places read off the intention and the true ones (on validation also
  ``_seen`` and ``_unseen``: the goal orders the training episodes have, and the others);
- ``val_er``: a cheap error-regression protocol (``vpc.plan_batch``, default 1 restart x 8
  samples x 10 epochs) from the 5 observed frames and the goal image.

Per method: ``order`` (pick and place in the goal order,
:func:`executor.execution.reading.goal_identification`),
``grasp_xy_cm`` / ``grasp_z_cm`` (TCP at each of the two grasp keyframes against the block the
goal picks there, at the expert's grasp height), ``release_xy_cm`` / ``release_z_cm`` (TCP at the
release against where the expert releases on the goal's support), ``two_grasps`` (share of plans
with at least two grasps; errors average over the grasps that exist) and ``dtw`` (joints against
the demonstration, :func:`vpc.evaluation.metrics.joint_dtw`).

    vpc-stack probe --run RUN --train data/train.h5 --val data/val.h5 [--episodes K]
    vpc-stack train ... --probe-every N --probe-data data/val.h5      (rows in RUN/probe.jsonl)
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from scipy.ndimage import binary_dilation

import vpc
from executor.execution.reading import attention_vs_tcp, goal_identification
from executor.perception.localise import colour_masks
from executor.sim.expert import GRASP_BELOW_CENTRE, RELEASE_GAP, stored_ticks
from kinematics import JointTrajectory
from robots.panda import tcp_positions
from robots.scene import BLOCK_NAMES, BLOCK_SIZE, CONTROL_DT
from vpc.data import EpisodeSet
from vpc.errors import DatasetError
from vpc.model.stn import window_pixels
from vpc.evaluation.evaluate import select_episodes
from vpc.evaluation.metrics import joint_dtw
from vpc.model.layout import role_order_index, role_targets
from vpc.planning.plan import Plan
from vpc.planning.protocol import Protocol

#: The cheap error-regression protocol of the probe.
PROBE_PROTOCOL = Protocol(epochs=10, samples=8, restarts=1)


# ----------------------------------------------------------------------------- one plan
def plan_metrics(joints: np.ndarray, blocks0: np.ndarray, goal: str) -> dict[str, Any]:
    """Task metrics of one 50-step joint plan ``(T, 8)`` against the initial blocks ``(3, 3)``.

    Targets follow the expert: a grasp at the picked cube's centre less ``GRASP_BELOW_CENTRE``;
    a release with the carried cube ``RELEASE_GAP`` above its support's top. Missing keyframes
    give NaN errors.
    """
    joints = np.asarray(joints, float)
    traj = JointTrajectory(stored_ticks(len(joints)) * CONTROL_DT, joints)
    gi = goal_identification(traj, blocks0, goal)
    tcp = tcp_positions(joints)
    kfs = traj.keyframes()
    grasps = [k.index for k in kfs if k.kind == "grasp"][:2]
    releases = [k.index for k in kfs if k.kind == "release"]
    pos = np.asarray(blocks0, float)[:, :3].copy()
    gxy, gz, rxy, rz = [np.nan] * 2, [np.nan] * 2, [np.nan] * 2, [np.nan] * 2
    for k in range(2):
        picked, support = BLOCK_NAMES.index(goal[k + 1]), BLOCK_NAMES.index(goal[k])
        if k < len(grasps):
            target = pos[picked] - [0.0, 0.0, GRASP_BELOW_CENTRE]
            gxy[k] = 100 * float(np.linalg.norm(tcp[grasps[k], :2] - target[:2]))
            gz[k] = 100 * float(tcp[grasps[k], 2] - target[2])
            rel = [r for r in releases if r > grasps[k]]
            if rel:
                at = tcp[max(rel[0] - 1, 0)]  # the last closed waypoint: where the cube is let go
                target = pos[support] + [0.0, 0.0, BLOCK_SIZE + RELEASE_GAP - GRASP_BELOW_CENTRE]
                rxy[k] = 100 * float(np.linalg.norm(at[:2] - target[:2]))
                rz[k] = 100 * float(at[2] - target[2])
        pos[picked] = pos[support] + [0.0, 0.0, BLOCK_SIZE]  # the goal's stack, whatever the plan did
    first_grasp_xy = tcp[grasps[0], :2] if grasps else None
    return {"order": bool(gi["order_right"]), "grasp_xy_cm": gxy, "grasp_z_cm": gz, "release_xy_cm": rxy,
            "release_z_cm": rz, "two_grasps": len(grasps) >= 2, "first_grasp_xy": first_grasp_xy,
            "picks": gi["picks"], "places": gi["places"]}


def task_metrics(ds: EpisodeSet) -> Callable[[int, Plan], dict[str, Any]] | None:
    """The task scores of ``vpc-stack eval`` (:data:`vpc.evaluation.evaluate.TASK_METRICS`) for
    the plans of dataset ``ds``: per plan, the order right and the mean |grasp| / |release| xy
    error in cm (None where the plan has no such keyframe) of :func:`plan_metrics`, against the
    blocks' recorded poses at t = 0 (verification only: the planner never sees them). ``None``
    for a dataset that stores no block poses."""
    if len(ds.blocks0) != len(ds):
        return None

    def score(episode: int, plan: Plan) -> dict[str, Any]:
        m = plan_metrics(plan.joints, ds.blocks0[episode], ds.goals[episode])
        err = {k: np.abs(np.asarray(m[k], float)) for k in ("grasp_xy_cm", "release_xy_cm")}
        return {"order": bool(m["order"]),
                **{k: float(np.nanmean(v)) if np.isfinite(v).any() else None for k, v in err.items()},
                "picks": m["picks"], "places": m["places"]}

    return score


def summarise(
    rows: list[dict[str, Any]], dtws: list[float] | None = None, seen: list[bool] | None = None
) -> dict[str, float]:
    """Means over plans: order (share), two_grasps (share), |errors| (cm, NaN-skipping), DTW;
    with ``seen`` (per plan: is its goal combo one of the training combos) also ``order_seen``
    and ``order_unseen``."""
    out: dict[str, float] = {"n": len(rows)}
    if not rows:
        return out
    if seen is not None:
        for name, want in (("seen", True), ("unseen", False)):
            sel = [r["order"] for r, s in zip(rows, seen) if s == want]
            out[f"order_{name}"] = float(np.mean(sel)) if sel else None
            out[f"n_{name}"] = len(sel)
    out["order"] = float(np.mean([r["order"] for r in rows]))
    out["two_grasps"] = float(np.mean([r["two_grasps"] for r in rows]))
    for key in ("grasp_xy_cm", "grasp_z_cm", "release_xy_cm", "release_z_cm"):
        v = np.abs(np.asarray([r[key] for r in rows], float))
        out[key] = float(np.nanmean(v)) if np.isfinite(v).any() else None  # None: no such keyframe
    if dtws is not None:
        out["dtw"] = float(np.mean(dtws))
    return out


# ----------------------------------------------------------------------------- references
def motor_references(model, joints: np.ndarray) -> dict[str, float]:
    """Per-sequence motor loss of three predictors that need no network, on ``joints`` (N, T, 8):
    the constant mean code, copy-the-previous-step, and the time-indexed mean code."""

    with torch.no_grad():
        m = model.encode_joints(torch.as_tensor(np.asarray(joints, np.float32))).double()  # (N, T, J, K)
    t0 = model.loss_start

    def kl(target, pred):
        pred = pred.clamp_min(1e-12)
        return (torch.special.xlogy(target, target) - target * pred.log()).sum((-1, -2))  # (N, T')

    mean = m.mean((0, 1), keepdim=True).expand_as(m)
    time_mean = m.mean(0, keepdim=True).expand_as(m)
    prev = torch.cat([m[:, :1], m[:, :-1]], 1)
    return {
        "ref_constant": float(kl(m, mean)[:, t0:].sum(1).mean()),
        "ref_copy_previous": float(kl(m[:, 1:], prev[:, 1:])[:, max(t0 - 1, 0):].sum(1).mean()),
        "ref_time_mean": float(kl(m, time_mean)[:, t0:].sum(1).mean()),
    }


# ----------------------------------------------------------------------------- the probe
@dataclass
class ProbeSet:
    """The probed episodes of one split: frames, joints, goals and initial blocks."""

    images: np.ndarray
    joints: np.ndarray
    goals: list[str]
    blocks0: np.ndarray
    index: list[int] = field(default_factory=list)

    @classmethod
    def from_dataset(cls, ds, k: int) -> ProbeSet:
        if len(ds.blocks0) != len(ds):
            raise DatasetError(f"dataset {ds.path} stores no block poses; the probe needs them (re-collect it)")
        idx = select_episodes(ds.goals, min(k, len(ds)))
        return cls(ds.images[idx], ds.joints[idx], [ds.goals[i] for i in idx], ds.blocks0[idx], list(idx))


def colour_kept(pred: np.ndarray, true: np.ndarray, near: int = 2) -> float:
    r"""How much of each block's colour a predicted video keeps *in place*: the mean over frames
    t and the colours c in {R, G, B} visible in the true frame of
    :math:`\min(1, n(\hat M_{c,t} \wedge D(M_{c,t})) / n(M_{c,t}))`, with :math:`M_{c,t}` the
    pixel mask of :func:`executor.perception.localise.colour_masks` (saturated red / green / blue) and
    :math:`D` its dilation by ``near`` pixels (Chebyshev). 1: every block keeps its coloured
    area where the block is; 0: no block colour there (grey or dark blobs, or the colour left
    behind where a moved block stood: a memory image that never lets go of the first frame
    keeps the area but not the place). ``pred``, ``true``: uint8 (..., H, W, 3)."""
    pred, true = np.asarray(pred), np.asarray(true)
    if pred.shape != true.shape:
        raise ValueError(f"predicted frames {pred.shape} and true frames {true.shape} differ in shape")
    pred, true = pred.reshape(-1, *pred.shape[-3:]), true.reshape(-1, *true.shape[-3:])
    ratios = []
    for p, t in zip(pred, true):
        m_p, m_t = colour_masks(p), colour_masks(t)
        n_t = m_t.sum((1, 2))
        near_t = binary_dilation(m_t, np.ones((1, 2 * near + 1, 2 * near + 1), bool)) if near > 0 else m_t
        n_p = (m_p & near_t).sum((1, 2))
        ratios += [min(1.0, a / b) for a, b in zip(n_p, n_t) if b > 0]
    return float(np.mean(ratios)) if ratios else float("nan")


def _rollout_joints(model, s0, images: np.ndarray, joints: np.ndarray, colours: bool = False):
    """Closed-loop rollouts of intentions ``s0`` (K, S) after each episode's observed prefix:
    decoded joints (K, T, 8) with the observed prefix as the first Tg waypoints, and the
    per-sequence closed-loop motor loss (K,); with ``colours`` also :func:`colour_kept` of the
    closed-loop frames (t >= Tg) against the episodes' own, and the attention window's and the
    image centre's mean distance (px) to the projected TCP of the decoded joints (the paper's
    smooth pursuit: a window that tracks the hand is nearer to it than the fixed centre is)."""

    cfg = model.config
    Tg, T = cfg.prefix_len, images.shape[1]
    with torch.no_grad():
        frames = vpc.frames_to_tensor(images[:, :Tg])
        motor_all = model.encode_joints(torch.as_tensor(joints))
        ro = model.generate(torch.as_tensor(s0, dtype=torch.float32), T, frames, motor_all[:, :Tg])
        probs = ro.motor_probs
        q = model.decode_motor(probs).numpy().astype(np.float64)
        kl = (torch.special.xlogy(motor_all, motor_all) - motor_all * ro.motor_logp).sum((2, 3))
        motor_loss = kl[:, model.loss_start:].sum(1).numpy()
        pred = vpc.tensor_to_frames(ro.frame[:, Tg:]) if colours else None
    q[:, :Tg] = joints[:, :Tg]
    if colours:
        # window centres count from the top-left pixel's centre, the camera from its corner
        px = window_pixels(ro.attention.float(), cfg.image_size)[..., :2].numpy() + 0.5
        att = [attention_vs_tcp(px[k], q[k]) for k in range(len(q))]
        distances = (float(np.mean([a["mean_px"] for a in att])),
                     float(np.mean([a["centre_baseline_mean_px"] for a in att])))
        return q, motor_loss, colour_kept(pred, images[:, Tg:]), distances
    return q, motor_loss


def _own_intentions(model, ps: ProbeSet, train_index: list[int] | None) -> np.ndarray:
    """Free posterior means (training episodes by index) or the encoder's output, (K, S). A model
    that infers its roles (``role_inference``) gives its block-ordered places to the roles by the
    episode's goal order on training episodes, as training did, and by planning's choice (the
    best role order under L_p, no search) elsewhere."""

    if not model.intention.amortised:
        if train_index is None:
            return np.repeat(model.intention.prior().mu.detach().numpy(), len(ps.goals), 0)
        return model.intention.posterior_mu.detach()[train_index].numpy()
    Tg = model.config.prefix_len
    if model.config.role_inference and train_index is None:
        plans = vpc.plan_batch(model, list(ps.images[:, :Tg]), list(ps.joints[:, :Tg]), list(ps.images[:, -1]),
                               Protocol(epochs=0))
        return np.stack([p.mu for p in plans])
    with torch.no_grad():
        frames, goal = vpc.frames_to_tensor(ps.images[:, :Tg]), vpc.frames_to_tensor(ps.images[:, -1])
        motor = model.encode_joints(torch.as_tensor(ps.joints[:, :Tg]))
        q = model.intention_start(frames, motor, goal)
        if model.config.role_inference:
            q = model.in_role_order(q, frames[:, -1], goal, motor,
                                    torch.tensor([role_order_index(g) for g in ps.goals]))
    return q.mu.numpy()


def _score(q: np.ndarray, ps: ProbeSet) -> tuple[list[dict[str, Any]], list[float]]:
    """Per-plan task metrics and DTW against the episodes' demonstrations."""

    rows = [plan_metrics(q[i], ps.blocks0[i], ps.goals[i]) for i in range(len(q))]
    return rows, [joint_dtw(q[i], ps.joints[i]) for i in range(len(q))]


def _swap_partner(goals: list[str]) -> list[int]:
    """For each i, the next episode j != i with the same goal (else the next one)."""
    n = len(goals)
    out = []
    for i in range(n):
        same = [j for j in list(range(i + 1, n)) + list(range(i)) if goals[j] == goals[i]]
        out.append(same[0] if same else (i + 1) % n)
    return out


def _layout_cm(model, mu: np.ndarray, ps: ProbeSet, sel: list[bool] | None = None) -> float | None:
    """RMS error (cm) of the layout read-out of intentions ``mu`` against the episodes' blocks
    (only the episodes where ``sel`` is true, if given)."""

    with torch.no_grad():
        y = model.layout.to_metres(model.layout(torch.as_tensor(mu, dtype=torch.float32))).numpy()
    err = np.sum((y - role_targets(ps.blocks0, ps.goals)) ** 2, -1)  # (K, 3)
    if sel is not None:
        err = err[np.asarray(sel, bool)]
    return float(100 * np.sqrt(np.mean(err))) if len(err) else None


def _follows(q: np.ndarray, ps: ProbeSet, partner: list[int]) -> float:
    """Share of plans q[i] (run in episode partner[i]'s scene) whose first grasp is nearer to the
    partner's block that i's goal picks first than to where that block stood in episode i."""
    follows = []
    for i, j in enumerate(partner):
        g = plan_metrics(q[i], ps.blocks0[j], ps.goals[i])["first_grasp_xy"]
        b = "RGB".index(ps.goals[i][1])
        follows.append(g is not None and bool(
            np.linalg.norm(g - ps.blocks0[j, b, :2]) < np.linalg.norm(g - ps.blocks0[i, b, :2])))
    return float(np.mean(follows))


def probe(
    model,
    train: ProbeSet,
    val: ProbeSet | None = None,
    *,
    references: dict[str, float] | None = None,
    train_combos: tuple[str, ...] | None = None,
    protocol: Protocol | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """One probe row (see the module docstring); flat keys ``<method>_<metric>``."""

    t0 = time.perf_counter()
    row: dict[str, Any] = dict(references or {})
    own = _own_intentions(model, train, train.index)
    q, motor, row["own_colour_kept"], (row["own_attention_px"], row["own_centre_px"]) = _rollout_joints(
        model, own, train.images, train.joints, colours=True)
    rows, dtws = _score(q, train)
    row["motor_own_closed_loop"] = float(motor.mean())
    row.update({f"own_{k}": v for k, v in summarise(rows, dtws).items()})
    # prefix swap: i's intention after j's prefix
    partner = _swap_partner(train.goals)  # (an amortised s0 was read from i's frames: it holds i's layout)
    qs, _ = _rollout_joints(model, own, train.images[partner], train.joints[partner])
    row["swap_follows"] = _follows(qs, train, partner)
    if model.intention.amortised:
        # the encoder's intention for j's scene with i's goal image: read from what it sees?
        mixed = ProbeSet(train.images[partner].copy(), train.joints[partner], train.goals, train.blocks0[partner])
        mixed.images[:, -1] = train.images[:, -1]
        s_mix = _own_intentions(model, mixed, None)
        qm, _ = _rollout_joints(model, s_mix, mixed.images, mixed.joints)
        row["swap_encoder_follows"] = _follows(qm, train, partner)
    if model.layout is not None:
        row["own_layout_cm"] = _layout_cm(model, own, train)
    if val is not None:
        start = _own_intentions(model, val, None)
        combos = set(train_combos or train.goals)
        seen = [g in combos for g in val.goals]
        if model.layout is not None:
            row["val_start_layout_cm"] = _layout_cm(model, start, val)
            row["val_start_layout_cm_seen"] = _layout_cm(model, start, val, seen)
            row["val_start_layout_cm_unseen"] = _layout_cm(model, start, val, [not s for s in seen])
        qv, _, row["val_start_colour_kept"], (row["val_start_attention_px"], row["val_start_centre_px"]) = (
            _rollout_joints(model, start, val.images, val.joints, colours=True))
        rows, dtws = _score(qv, val)
        row.update({f"val_start_{k}": v for k, v in summarise(rows, dtws, seen).items()})
        p = (PROBE_PROTOCOL if protocol is None else protocol).resolved(model)
        if p.epochs > 0:
            Tg = model.config.prefix_len
            plans = vpc.plan_batch(model, list(val.images[:, :Tg]), list(val.joints[:, :Tg]), list(val.images[:, -1]),
                                   p, seed=vpc.episode_seeds(seed, val.index) if val.index else seed)
            qe = np.stack([pl.joints for pl in plans]).astype(np.float64)
            rows, dtws = _score(qe, val)
            row.update({f"val_er_{k}": v for k, v in summarise(rows, dtws, seen).items()})
            row["val_er_protocol"] = p.to_dict()
    row["probe_wall_s"] = time.perf_counter() - t0
    return row


def make_probe(
    train_ds, val_ds=None, *, episodes: int = 20, protocol: Protocol | None = None, seed: int = 0
) -> Callable[[Any, int], dict[str, Any]]:
    """A ``probe(model, epoch) -> row`` callback for :func:`vpc.train` (``probe=...``)."""

    train_ds = vpc.read_dataset(train_ds) if not hasattr(train_ds, "joints") else train_ds
    val_ds = vpc.read_dataset(val_ds) if val_ds is not None and not hasattr(val_ds, "joints") else val_ds
    tr = ProbeSet.from_dataset(train_ds, episodes)
    va = ProbeSet.from_dataset(val_ds, episodes) if val_ds is not None else None
    cache: dict[str, Any] = {}

    def run(model, epoch: int) -> dict[str, Any]:
        if "refs" not in cache:
            cache["refs"] = motor_references(model, train_ds.joints)
        return probe(model, tr, va, references=cache["refs"], protocol=protocol, seed=seed,
                     train_combos=tuple(sorted(set(train_ds.goals))))

    return run
