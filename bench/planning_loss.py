"""What the planning loss sees: does L_p rank plans by correctness? (issue 24, step 1)

For K validation episodes, many intentions s0 are rolled out after the episode's observed prefix
and scored twice: by every term of the planning loss (:func:`vpc.planning.problem.loss_terms`:
prefix vision and its block part, prefix motor, goal vision and its block part, the KL) plus
candidate terms that are not in L_p today, and by the plan's task error
(:func:`executor.evaluation.probe.plan_metrics`: the grasp and release xy error to the blocks in cm, the
pick-and-place order). The intentions of one episode:

- ``encoder``: the amortised encoder's mean (for a free model, the prior's mean); with
  ``--start role-orders`` the search's own start instead, the best under the default protocol's
  L_p of that mean and its 5 role orders (:func:`vpc.planning.search.best_role_order`: what a
  ``role_inference`` model's error regression starts from), and every intention below is drawn
  around it;
- ``near``: samples mu + eps sigma of the encoder's own sigma;
- ``wide``: samples mu + eps d, d a quarter of the encoder means' spread over the episodes;
- ``path``: the points of an error regression from the encoder's mean (Adam on s0, the paper's
  unweighted L_p, no sampling, the protocol's lr);
- ``other``: the encoder's means of other episodes (other layouts, other goals).

Candidate terms beside L_p's: ``goal_vacated`` (the goal error on the pixels where a block
stood in the first observed frame), ``kl_to_start`` (the squared distance to the encoder's mean
in its own sigmas, the KL to the encoder's posterior up to a constant), ``motor_entropy`` (of
the plan's motor distributions after the prefix), ``vacated_late`` / ``vacated_all`` (the error
against the goal image on the places a moved block left, in the last 10 predicted frames / all
frames after the prefix), ``closed_prefix_vision`` / ``closed_prefix_motor`` (the prefix
predicted in closed loop from s0 and the first observed frame only, against the observed
prefix: then the prefix constrains s0) and ``goal_pool4`` / ``goal_pool8`` (the goal term on
4x4 / 8x8 average-pooled images: a displaced block costs in proportion to its displacement
instead of saturating once it no longer overlaps). All are the network's own predictions against
the observed and goal images; nothing reads the simulator.

Two *oracle* terms, which no planner can have, bound what any vision loss could do:
``oracle_frames`` / ``oracle_frames_blocks`` (the imagined frames after the prefix against the
demonstration's own recorded frames, all pixels / the block pixels of the recorded frames) and
``oracle_motor`` (the mean squared joint distance of the plan to the demonstration's). If even
``oracle_frames`` does not rank the grasp near the encoder, the mental simulation does not show
the grasp finely enough for a vision loss to steer it, whatever the goal term.

The rank correlation of each term, and of each candidate loss (a weighted sum of terms), with
the plan error is Spearman's rho *pooled within episodes*: each episode's values are ranked
among that episode's intentions, and the ranks of all episodes are pooled (Pearson of the
pooled ranks). It is given over all intentions and over the ``local`` ones (encoder, near,
wide, path: what a search from the encoder sees). ``argmin`` says what minimising the loss over
the local intentions gives: the mean grasp error and order of each episode's lowest-loss
intention, against the encoder's.

``--fit N`` adds an oracle of another kind, *representability*: ``fit`` intentions, the points
of N Adam steps on s0 from the encoder's mean that fit the rollout's motor prediction after the
prefix to the demonstration's recorded joints (the motor loss of training, KL(m~ || m)). No
planner has those joints. The fit asks whether the model can plan the demonstration at all from
some s0 after this prefix (for a rule-free model: the orders its encoder gets wrong, the unseen
ones), and whether the planning loss prefers that s0 to the encoder's. If it does, a search that
reaches it would plan the order right: the lever is the search's reach. If it does not, the
imagination does not render the tower the motion builds, and the lever is the model. The fit
rows stay out of the rank table (its numbers reproduce without them) and get a table of their
own, split into the seen and the unseen goal orders (``representability`` in the JSON).

``--perm`` adds the ``perm`` intentions: the encoder's mean with the places of its layout
read-out (:class:`vpc.model.layout.LayoutHead`, y = W mu + b: base, middle, top) given to the
roles in each of the 5 other orders, by the least change of mu that moves the read-out there,
mu' = mu + W^+ (y_perm - y). They ask whether the goal image can pick the roles that the
encoder assigned wrongly (a rule-free encoder on the unseen orders) among the places it read
right. They stay out of the rank table too; ``representability`` gives what each candidate
loss's argmin over the encoder and its permutations plans, by seen and unseen goal order.

``coupling`` asks whether the mental simulation follows the motion: the tower the plan's motion
builds (from its grasps and releases) against the tower its last imagined frame shows (the
colours ordered by image row; measured with the project's colour masks, which the planner never
sees). A vision loss can steer the motion only where the two agree.

    MUJOCO_GL=egl python bench/planning_loss.py runs/shipped --data data/val.h5 --episodes 20 \\
        [--threads 2] [--json runs/planning_loss.json]
"""

from __future__ import annotations

import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
os.environ.setdefault("MUJOCO_GL", "egl")

import _episodes  # noqa: E402  (bench/_episodes.py, beside this script)

#: Candidate planning losses: weights of the recorded terms (``beta`` multiplies ``kl``).
#: ``today`` is L_p as the paper (and this project until now) defines it.
CANDIDATES: dict[str, dict[str, float]] = {
    "today (paper L_p)": {"prefix_vision": 1, "prefix_motor": 1, "goal_vision": 1, "kl": 1e-5},
    "colour 5": {"prefix_vision": 1, "prefix_colour": 5, "prefix_motor": 1, "goal_vision": 1, "goal_colour": 5,
                 "kl": 1e-5},
    "colour 20": {"prefix_vision": 1, "prefix_colour": 20, "prefix_motor": 1, "goal_vision": 1,
                  "goal_colour": 20, "kl": 1e-5},
    "colour 100": {"prefix_vision": 1, "prefix_colour": 100, "prefix_motor": 1, "goal_vision": 1,
                   "goal_colour": 100, "kl": 1e-5},
    "goal only": {"goal_vision": 1},
    "goal colour 20 only": {"goal_vision": 1, "goal_colour": 20},
    "closed prefix": {"closed_prefix_vision": 1, "closed_prefix_motor": 1, "goal_vision": 1, "kl": 1e-5},
    "closed prefix + colour 20": {"closed_prefix_vision": 1, "closed_prefix_motor": 1, "goal_vision": 1,
                                  "goal_colour": 20, "kl": 1e-5},
    "goal pooled 4": {"prefix_vision": 1, "prefix_motor": 1, "goal_pool4": 1, "kl": 1e-5},
    "goal pooled 8": {"prefix_vision": 1, "prefix_motor": 1, "goal_pool8": 1, "kl": 1e-5},
    "colour 20 + vacated 20": {"prefix_vision": 1, "prefix_colour": 20, "prefix_motor": 1, "goal_vision": 1,
                               "goal_colour": 20, "goal_vacated": 20, "kl": 1e-5},
    "today, beta 1e-2": {"prefix_vision": 1, "prefix_motor": 1, "goal_vision": 1, "kl": 1e-2},
    "today, beta 1": {"prefix_vision": 1, "prefix_motor": 1, "goal_vision": 1, "kl": 1.0},
    "colour 20, beta 1": {"prefix_vision": 1, "prefix_colour": 20, "prefix_motor": 1, "goal_vision": 1,
                          "goal_colour": 20, "kl": 1.0},
    # the encoder's posterior as the prior of the search (a MAP estimate around the amortised guess)
    "colour 20 + encoder prior 10": {"prefix_vision": 1, "prefix_colour": 20, "prefix_motor": 1, "goal_vision": 1,
                                     "goal_colour": 20, "kl": 1e-5, "kl_to_start": 10},
    "colour 20 + encoder prior 100": {"prefix_vision": 1, "prefix_colour": 20, "prefix_motor": 1, "goal_vision": 1,
                                      "goal_colour": 20, "kl": 1e-5, "kl_to_start": 100},
    # oracles, not planning losses: the demonstration's own frames and joints after the prefix,
    # which no planner has; their argmin tests what error regression on a window that slides
    # with the execution (the frames it observes, here all of them) could select
    "oracle: recorded frames": {"oracle_frames": 1},
    "oracle: recorded frames, block pixels": {"oracle_frames_blocks": 1},
    "oracle: recorded joints": {"oracle_motor": 1},
}

ERRORS = ("grasp_xy_cm", "release_xy_cm", "order_wrong")
KINDS = ("encoder", "near", "wide", "path", "other")
#: Intentions outside the rank table (the module docstring): the oracle fit and the permutations.
EXTRA_KINDS = ("fit", "perm")


def main() -> int:
    ap = _episodes.parser(__doc__, episodes=20)
    ap.add_argument("--near", type=int, default=8)
    ap.add_argument("--wide", type=int, default=8)
    ap.add_argument("--path", type=int, default=10, help="error-regression steps recorded")
    ap.add_argument("--other", type=int, default=8)
    ap.add_argument("--fit", type=int, default=0, metavar="N",
                    help="add the representability oracle: N Adam steps on s0 fitting the recorded joints")
    ap.add_argument("--fit-lr", type=float, default=0.02, help="the fit's Adam learning rate")
    ap.add_argument("--fit-record", type=int, nargs="+", default=None, metavar="STEP",
                    help="the fit's steps kept as intentions (default: N/4, N/2 and N)")
    ap.add_argument("--perm", action="store_true",
                    help="add the encoder's mean with its layout read-out's places permuted among the roles")
    ap.add_argument("--start", choices=("encoder", "role-orders"), default="encoder",
                    help="centre of the intentions: the encoder's mean, or the best of its role orders "
                         "under the default L_p (the search's start for a role_inference model)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows-from", default=None, metavar="JSON",
                    help="rank the candidates on the rows an earlier run wrote (no rollouts; RUN is then "
                         "only the label written to --json, and the earlier file's run and data are kept)")
    a = ap.parse_args()

    import json

    import numpy as np

    if a.rows_from:
        with open(a.rows_from) as f:
            earlier = json.load(f)
        rows, index, wall = earlier["rows"], earlier["episodes"], earlier["wall_s"]
        a.data = earlier.get("data", a.data)
    else:
        model, ps = _episodes.model_and_episodes(a)
        for q in model.parameters():
            q.requires_grad_(False)
        t0 = time.perf_counter()
        rows = measure(model, ps, a)
        index, wall = ps.index, time.perf_counter() - t0
    ranked = [r for r in rows if r["kind"] not in EXTRA_KINDS]
    table = rank_table(ranked, np.asarray([r["episode"] for r in ranked]))
    out = {"run": a.run, "data": a.data, "episodes": index, "intentions_per_episode": len(ranked) // len(index),
           "wall_s": wall, "candidates": CANDIDATES, "table": table, "rows": rows}
    print_table(table, len(index), len(ranked) // len(index), wall)
    if len(ranked) < len(rows):
        out["representability"] = representability(rows)
        print_representability(out["representability"])
    if a.json:
        from vpc.files import atomic_write_json

        atomic_write_json(a.json, out)
    return 0


def measure(model, ps, a) -> list[dict]:
    """One row per (episode, intention): its kind, every loss term and its plan errors."""
    import numpy as np
    import torch
    from tqdm.auto import tqdm

    import vpc
    from executor.evaluation.probe import plan_metrics
    from vpc.model.intention import Gaussian
    from vpc.model.layout import BLOCK_ORDER
    from vpc.planning.problem import generate, loss_terms, prepare, total

    cfg = model.config
    Tg = cfg.prefix_len
    K = len(ps.index)
    proto = vpc.Protocol(epochs=1, colour_weight=0.0)  # the path descends the paper's L_p
    pb, p = prepare(model, list(ps.images[:, :Tg]), list(ps.joints[:, :Tg]), list(ps.images[:, -1]), proto)
    gen = torch.Generator().manual_seed(a.seed)
    with torch.no_grad():
        q0 = model.intention_start(pb.obs_frames, pb.obs_motor, pb.goal)
        mu = q0.mu.expand(K, -1).clone()
        sigma = q0.sigma.expand(K, -1).clone()
        mu = search_start(model, pb, mu, sigma, a.start)
    spread = mu.std(0) if K > 1 else torch.ones_like(mu[0])
    path = error_regression_path(model, pb, mu, sigma, p.beta, p.lr, a.path)  # (steps, K, D)
    keep = a.fit_record or sorted({max(1, a.fit // 4), max(1, a.fit // 2), a.fit})
    fit = oracle_fit_path(model, pb, mu, ps.joints, a.fit_lr, a.fit, keep) if a.fit else mu[None][:0]
    rows: list[dict] = []
    for n in tqdm(range(K), desc="episodes", unit="ep"):
        cands = [("encoder", mu[n])]
        cands += [("near", mu[n] + torch.randn(mu.shape[1], generator=gen) * sigma[n]) for _ in range(a.near)]
        cands += [("wide", mu[n] + torch.randn(mu.shape[1], generator=gen) * spread / 4) for _ in range(a.wide)]
        cands += [("path", path[e, n]) for e in range(path.shape[0])]
        others = [j for j in range(K) if j != n]
        pick = np.random.default_rng(a.seed + n).choice(others, size=min(a.other, len(others)), replace=False)
        cands += [("other", mu[j]) for j in pick]
        cands += [("fit", fit[e, n]) for e in range(fit.shape[0])]
        cands += [("perm", q) for q in (permuted_places(model, pb, Gaussian(mu, sigma), n) if a.perm else [])]
        s0 = torch.stack([c for _, c in cands])
        B = s0.shape[0]
        ep = torch.full((B,), n, dtype=torch.long)
        with torch.no_grad():
            ro = generate(model, s0, pb, ep, record=("frame", "peripheral", "motor_logp"))
            terms = loss_terms(ro, pb, ep)
            terms["kl"] = model.intention.kl(Gaussian(s0, sigma[n].expand_as(s0)))
            terms["lp_today"] = total(terms, terms["kl"], p.beta)
            goal = pb.goal[ep]
            for f in (4, 8):
                pool = lambda x: torch.nn.functional.avg_pool2d(x, f)  # noqa: E731
                terms[f"goal_pool{f}"] = (((pool(ro.frame[:, -1]) - pool(goal)) ** 2).sum((1, 2, 3))
                                          + ((pool(ro.peripheral[:, -1]) - pool(goal)) ** 2).sum((1, 2, 3))) * f * f
            terms.update(closed_prefix_terms(model, s0, pb, ep))
            terms.update(oracle_terms(ro, ps.images[n], ps.joints[n], model, Tg))
            # the goal error on the pixels where a block stood in the first observed frame (a
            # moved block must have left them), and two terms of the intention alone
            err = (ro.frame[:, -1] - goal) ** 2 + (ro.peripheral[:, -1] - goal) ** 2
            terms["goal_vacated"] = (pb.obs_ramp[ep, 0] * err).sum((1, 2, 3))
            terms["kl_to_start"] = (((s0 - mu[n]) / sigma[n]) ** 2).sum(1) / 2
            logp = ro.motor_logp[:, Tg:]
            terms["motor_entropy"] = -(logp.exp() * logp).sum((1, 2, 3))
            # the places a moved block left (a block at t = 0, none in the goal), over the last
            # 10 predicted steps and over all steps after the prefix
            left = (pb.obs_ramp[ep, 0] * (1 - pb.goal_ramp[ep]))[:, None]
            err_t = (ro.frame - goal[:, None]) ** 2 + (ro.peripheral - goal[:, None]) ** 2
            terms["vacated_late"] = (left * err_t[:, -10:]).sum((1, 2, 3, 4))
            terms["vacated_all"] = (left * err_t[:, Tg:]).sum((1, 2, 3, 4))
            last = vpc.tensor_to_frames(ro.frame[:, -1])
            joints = model.decode_motor(ro.motor_logp.exp()).numpy().astype(np.float64)
        joints[:, :Tg] = ps.joints[n, :Tg]
        for b, (kind, _) in enumerate(cands):
            m = plan_metrics(joints[b], ps.blocks0[n], ps.goals[n])
            g = np.abs(np.asarray(m["grasp_xy_cm"], float))
            r = np.abs(np.asarray(m["release_xy_cm"], float))
            rows.append({
                "episode": int(ps.index[n]), "goal": ps.goals[n], "kind": kind,
                **{k: float(v[b]) for k, v in terms.items()},
                # a missing grasp (or release) is as wrong as a plan can be: 30 cm, beyond any grasp
                "grasp_xy_cm": float(np.nanmean(np.where(np.isfinite(g), g, 30.0))),
                "release_xy_cm": float(np.nanmean(np.where(np.isfinite(r), r, 30.0))),
                "order_wrong": float(not m["order"]),
                "motor_tower": motor_tower(m), "imagined_tower": imagined_tower(last[b]),
                "start_roles": BLOCK_ORDER if cfg.role_inference else ps.goals[n],
            })
    return rows


def search_start(model, pb, mu, sigma, start: str):
    """The intentions' centre ``(K, D)``: the encoder's means ``mu``, or for ``start='role-orders'``
    each episode's best of ``mu`` and its 5 role orders under the default protocol's L_p (its
    colour weight; ``pb`` may carry another), the start of that protocol's search."""
    if start == "encoder":
        return mu
    if getattr(model, "layout", None) is None:
        raise SystemExit("--start role-orders needs a model with the layout read-out (trained with "
                         "layout_weight > 0); use --start encoder for this one")
    from dataclasses import replace

    import vpc
    from vpc.model.intention import Gaussian
    from vpc.planning.search import best_role_order

    w = vpc.Protocol().resolved(model).colour_weight
    return best_role_order(model, replace(pb, colour_weight=w), Gaussian(mu, sigma))[0].mu.clone()


def oracle_terms(ro, images, joints, model, Tg: int) -> dict:
    """The imagined frames and the plan's joints after the prefix against the demonstration's
    recorded ones (module docstring: oracles, not planning terms)."""
    import torch

    import vpc
    from vpc.model.pixel_weight import colour_weights
    from vpc.planning.problem import prediction_steps

    rec = vpc.frames_to_tensor(images)[None, Tg:]  # (1, T - Tg, 3, H, W)
    n = min(rec.shape[1], ro.frame.shape[1] - Tg)
    rec, sub = rec[:, :n], prediction_steps(ro, Tg, Tg + n)
    err = vpc.VPCNetwork.pixel_errors(sub, rec)
    ramp = colour_weights(rec, 1.0) - 1
    plan = model.decode_motor(sub.motor_logp.exp())
    dq = plan - torch.as_tensor(joints[Tg:Tg + n], dtype=plan.dtype)[None]
    return {"oracle_frames": err.sum((1, 2, 3, 4)), "oracle_frames_blocks": (ramp * err).sum((1, 2, 3, 4)),
            "oracle_motor": (dq ** 2).mean((1, 2))}


def motor_tower(m: dict) -> str | None:
    """The tower the plan's motion builds, base first (None unless it stacks two blocks)."""
    picks, places = m["picks"] or [], m["places"] or []
    if len(picks) == 2 and len(places) == 2 and places[1] == picks[0]:
        return places[0] + picks[0] + picks[1]
    return None


def imagined_tower(frame) -> str | None:
    """The tower the mental simulation's last frame shows, base first: the colours ordered by
    their pixels' mean image row, the lowest in the image first (measurement only: the
    project's colour masks, which the planner never sees). None unless all three are seen."""
    import numpy as np

    from executor.perception.localise import colour_masks
    from robots.scene import BLOCK_NAMES

    rows = []
    for name, mask in zip(BLOCK_NAMES, colour_masks(frame)):
        if mask.sum() < 3:
            return None
        rows.append((-np.nonzero(mask)[0].mean(), name))
    return "".join(name for _, name in sorted(rows))


def error_regression_path(model, pb, mu, sigma, beta: float, lr: float, steps: int):
    """The points of ``steps`` Adam steps on s0 (= mu, no sampling) under today's L_p, from the
    encoder's means ``mu`` (K, D): ``(steps, K, D)`` (each point after its step)."""
    import torch

    from vpc.model.intention import Gaussian
    from vpc.planning.problem import restart_losses

    s = mu.clone().requires_grad_(True)
    opt = torch.optim.Adam([s], lr=lr)
    out = []
    for _ in range(steps):
        kl = model.intention.kl(Gaussian(s, sigma))
        loss = restart_losses(model, pb, s[:, None], kl[:, None])
        opt.zero_grad()
        loss.sum().backward()
        opt.step()
        out.append(s.detach().clone())
    return torch.stack(out)


def oracle_fit_path(model, pb, mu, joints, lr: float, steps: int, keep: list[int]):
    """The points after steps ``keep`` (1-based) of ``steps`` Adam steps on s0 from the encoder's
    means ``mu`` (K, D), minimising the motor loss of training after the prefix against the
    recorded joints ``joints`` (K, T, J), sum_t KL(m~_t || m_t): ``(len(keep), K, D)``. An oracle
    (the module docstring): it asks whether some s0 plans the demonstration after this prefix."""
    import torch
    from tqdm.auto import tqdm

    from vpc.model.network import VPCNetwork
    from vpc.planning.problem import generate

    if not keep or min(keep) < 1 or max(keep) > steps:
        raise ValueError(f"--fit-record steps must lie in 1..{steps}; got {keep}")
    Tg, K = pb.prefix_len, mu.shape[0]
    target = model.encode_joints(torch.as_tensor(joints[:, Tg:pb.steps], dtype=mu.dtype))
    ep = torch.arange(K)
    s = mu.clone().requires_grad_(True)
    opt = torch.optim.Adam([s], lr=lr)
    out = []
    for step in tqdm(range(1, steps + 1), desc="oracle fit", unit="step"):
        ro = generate(model, s, pb, ep, record=("motor_logp",))
        sub = ro.motor_logp[:, Tg:Tg + target.shape[1]]
        loss = VPCNetwork.motor_kl(_motor_only(sub), target).sum()
        if step in (1, steps):
            tqdm.write(f"oracle fit step {step}: motor loss {loss.item() / K:.2f} per episode")
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step in keep:
            out.append(s.detach().clone())
    return torch.stack(out)


def permuted_places(model, pb, q, n):
    """The 5 intentions of the non-identity role orders of episode ``n``'s start ``q`` (K, S)
    (:meth:`vpc.model.network.VPCNetwork.role_orders`). Needs a model with the layout read-out."""
    import torch

    from vpc.model.intention import Gaussian

    if model.layout is None:
        raise SystemExit("--perm needs a model with the layout read-out (layout_weight > 0)")
    e = slice(n, n + 1)
    q = Gaussian(q.mu[e], q.sigma[e])
    with torch.no_grad():
        return list(model.role_orders(q, pb.obs_frames[e, -1], pb.goal[e], pb.obs_motor[e])[0, 1:])


def _motor_only(motor_logp):
    """A stand-in rollout holding only ``motor_logp`` (what :meth:`VPCNetwork.motor_kl` reads)."""
    from types import SimpleNamespace

    return SimpleNamespace(motor_logp=motor_logp)


def closed_prefix_terms(model, s0, pb, ep) -> dict:
    """The prefix predicted in closed loop: s0's rollout fed only the first observed step (its
    input at t = 0; the background memory starts from it as in planning), then its own
    predictions, scored against the observed steps k..Tg-1 (vision and motor)."""
    from vpc.model.network import VPCNetwork
    from vpc.planning.problem import prediction_steps

    k, Tg = pb.loss_start, pb.prefix_len
    first = max(k, 1)
    ro = model.rollout(s0, Tg, pb.obs_frames[ep, :first], pb.obs_motor[ep, :first],
                       record=("frame", "peripheral", "motor_logp"))
    v, m = VPCNetwork.step_losses(prediction_steps(ro, k, Tg), pb.obs_frames[ep, k:Tg], pb.obs_motor[ep, k:Tg])
    return {"closed_prefix_vision": v.sum(1), "closed_prefix_motor": m.sum(1)}


# ----------------------------------------------------------------------------- statistics
def pooled_spearman(x, y, episode) -> float:
    """Spearman's rho pooled within episodes: ranks within each episode, Pearson of the pooled
    ranks (centred per episode, so between-episode offsets do not count)."""
    import numpy as np
    from scipy.stats import rankdata

    rx, ry = [], []
    for e in np.unique(episode):
        sel = episode == e
        if sel.sum() < 3:
            continue
        a, b = rankdata(x[sel]), rankdata(y[sel])
        rx.append(a - a.mean())
        ry.append(b - b.mean())
    if not rx:  # no episode with three values to rank
        return float("nan")
    rx, ry = np.concatenate(rx), np.concatenate(ry)
    d = np.sqrt((rx ** 2).sum() * (ry ** 2).sum())
    return float((rx * ry).sum() / d) if d > 0 else float("nan")


def candidate_values(rows: list[dict], weights: dict[str, float]):
    import numpy as np

    return np.asarray([sum(w * r[k] for k, w in weights.items()) for r in rows])


def rank_table(rows: list[dict], episode) -> dict:
    """rho of every term and candidate with every error, over all and local intentions, and
    what the argmin over the local intentions gives."""
    import numpy as np

    local = np.asarray([r["kind"] != "other" for r in rows])
    err = {e: np.asarray([r[e] for r in rows]) for e in ERRORS}
    term_names = [k for k in rows[0] if k not in ("episode", "goal", "kind", "motor_tower", "imagined_tower",
                                                  "start_roles", *ERRORS)]
    out: dict = {"terms": {}, "candidates": {}, "by_kind": {}}

    def rhos(v):
        return {f"{e} {subset}": pooled_spearman(v[sel], err[e][sel], episode[sel])
                for e in ERRORS for subset, sel in (("all", np.ones_like(local)), ("local", local))}

    for t in term_names:
        out["terms"][t] = rhos(np.asarray([r[t] for r in rows]))
    enc = np.asarray([r["kind"] == "encoder" for r in rows])
    for name, w in CANDIDATES.items():
        v = candidate_values(rows, w)
        res = rhos(v)
        picks = []
        for e in np.unique(episode):
            sel = np.flatnonzero((episode == e) & local)
            picks.append(sel[np.argmin(v[sel])])
        res["argmin_grasp_xy_cm"] = float(err["grasp_xy_cm"][picks].mean())
        res["argmin_order_right"] = float(1 - err["order_wrong"][picks].mean())
        res["argmin_is_encoder"] = float(enc[picks].mean())
        out["candidates"][name] = res
    out["encoder_grasp_xy_cm"] = float(err["grasp_xy_cm"][enc].mean())
    out["encoder_order_right"] = float(1 - err["order_wrong"][enc].mean())
    best_local = [np.flatnonzero((episode == e) & local) for e in np.unique(episode)]
    out["oracle_local_grasp_xy_cm"] = float(np.mean([err["grasp_xy_cm"][s].min() for s in best_local]))
    motor_right = np.asarray([r["motor_tower"] == r["goal"] for r in rows])
    imagined_right = np.asarray([r["imagined_tower"] == r["goal"] for r in rows])
    out["coupling"] = {
        "motor_right": float(motor_right.mean()), "imagined_right": float(imagined_right.mean()),
        "imagined_tower_seen": float(np.mean([r["imagined_tower"] is not None for r in rows])),
        "imagined_right_if_motor_right": float(imagined_right[motor_right].mean()) if motor_right.any() else None,
        "imagined_right_if_motor_wrong": float(imagined_right[~motor_right].mean()) if (~motor_right).any() else None,
        "imagined_equals_motor": float(np.mean([r["imagined_tower"] is not None and r["imagined_tower"] == r["motor_tower"]
                                                for r in rows])),
    }
    for kind in KINDS:
        sel = np.asarray([r["kind"] == kind for r in rows])
        if sel.any():
            out["by_kind"][kind] = {"n": int(sel.sum()), "grasp_xy_cm": float(err["grasp_xy_cm"][sel].mean()),
                                    "order_right": float(1 - err["order_wrong"][sel].mean()),
                                    "lp_today": float(np.mean([r["lp_today"] for r, s in zip(rows, sel) if s]))}
    return out


def representability(rows: list[dict]) -> dict:
    """Per goal group (seen / unseen orders), what the extra intentions say (module docstring).

    ``fit`` (the best fitted plan: lowest ``oracle_motor`` among the fit rows): how often it is
    in the goal order, and for each candidate loss in how many episodes the loss scores it below
    the encoder's (``prefers_fit``; ``prefers_fit_where_it_matters``: among the episodes where
    the fit's order is right and the encoder's wrong). ``perm``: how often the encoder or one of
    its permutations plans the goal order (``perm_any_right``), and for each candidate loss the
    order and grasp of its argmin over the encoder and its permutations. For every candidate,
    ``argmin_order_right``: the order of its argmin over every intention, the extras included."""
    import numpy as np

    from vpc.evaluation.evaluate import UNSEEN_COMBOS
    from vpc.model.layout import ROLE_ORDERS

    out: dict = {}
    by_ep: dict[int, list[dict]] = {}
    for r in rows:
        by_ep.setdefault(r["episode"], []).append(r)
    right = lambda r: not r["order_wrong"]  # noqa: E731
    for group, want in (("seen", False), ("unseen", True)):
        eps = [rs for rs in by_ep.values() if (rs[0]["goal"] in UNSEEN_COMBOS) == want]
        if not eps:
            continue
        enc = [next(r for r in rs if r["kind"] == "encoder") for rs in eps]
        g: dict = {"episodes": len(eps), "encoder_order_right": float(np.mean([right(e) for e in enc])),
                   "encoder_grasp_xy_cm": float(np.mean([e["grasp_xy_cm"] for e in enc])), "candidates": {}}
        fit = [min((r for r in rs if r["kind"] == "fit"), key=lambda r: r["oracle_motor"], default=None) for rs in eps]
        has_fit = all(f is not None for f in fit)
        perms = [[e] + [r for r in rs if r["kind"] == "perm"] for e, rs in zip(enc, eps)]
        has_perm = all(len(p) > 1 for p in perms)
        if has_fit:
            matters = [right(f) and not right(e) for e, f in zip(enc, fit)]
            g.update({"fit_order_right": float(np.mean([right(f) for f in fit])),
                      "fit_grasp_xy_cm": float(np.mean([f["grasp_xy_cm"] for f in fit])),
                      "fit_imagined_right": float(np.mean([f["imagined_tower"] == f["goal"] for f in fit])),
                      "episodes_where_it_matters": int(sum(matters))})
        if has_perm:
            g["perm_any_right"] = float(np.mean([any(right(r) for r in p) for p in perms]))
            # order pi's tower: the start's roles (the goal's; a role-inference model's start holds
            # the block order) given out by pi
            g["perm_follows"] = float(np.mean([r["motor_tower"] == "".join(r.get("start_roles", r["goal"])[i]
                                                                          for i in pi)
                                               for p in perms for pi, r in zip(ROLE_ORDERS, p)]))
            # the coupling by role: the last imagined frame shows the tower the motion builds
            g["perm_imagined_equals_motor"] = float(np.mean([r["imagined_tower"] is not None
                                                             and r["imagined_tower"] == r["motor_tower"]
                                                             for p in perms for r in p]))
            # per episode, the index of the order that plans the goal (None if none or several)
            hits = [[i for i, r in enumerate(p) if right(r)] for p in perms]
            truth = [h[0] if len(h) == 1 else None for h in hits]
        for name, w in CANDIDATES.items():
            picks = [rs[int(np.argmin(candidate_values(rs, w)))] for rs in eps]
            c = {"argmin_order_right": float(np.mean([right(r) for r in picks]))}
            if has_fit:
                pref = [candidate_values([f], w)[0] < candidate_values([e], w)[0] for e, f in zip(enc, fit)]
                c["prefers_fit"] = float(np.mean(pref))
                c["prefers_fit_where_it_matters"] = (float(np.mean([p for p, m in zip(pref, matters) if m]))
                                                     if any(matters) else None)
            if has_perm:
                pp = [p[int(np.argmin(candidate_values(p, w)))] for p in perms]
                c["perm_argmin_order_right"] = float(np.mean([right(r) for r in pp]))
                c["perm_argmin_grasp_xy_cm"] = float(np.mean([r["grasp_xy_cm"] for r in pp]))
                # where one order plans the goal: does the loss prefer it to its middle/top swap
                # (the colours decide) and to every order with another base (the places decide)?
                swap, other = [], []
                for p, t in zip(perms, truth):
                    if t is None:
                        continue
                    x, pi = candidate_values(p, w), ROLE_ORDERS[t]
                    swap.append(x[t] < x[ROLE_ORDERS.index((pi[0], pi[2], pi[1]))])
                    other.append(x[t] < min(x[i] for i, q in enumerate(ROLE_ORDERS) if q[0] != pi[0]))
                c["beats_swap"] = float(np.mean(swap)) if swap else None
                c["beats_other_bases"] = float(np.mean(other)) if other else None
            g["candidates"][name] = c
        out[group] = g
    return out


def print_representability(t: dict) -> None:
    print("-- the extra intentions (oracle fit to the recorded joints; the encoder's places permuted)")
    for group, g in t.items():
        line = (f"{group}: {g['episodes']} episodes; encoder: order {100 * g['encoder_order_right']:.0f} %, "
                f"grasp {g['encoder_grasp_xy_cm']:.2f} cm")
        if "fit_order_right" in g:
            line += (f"; fit: order {100 * g['fit_order_right']:.0f} %, grasp {g['fit_grasp_xy_cm']:.2f} cm, its last "
                     f"imagined frame shows the goal tower {100 * g['fit_imagined_right']:.0f} %, right where the "
                     f"encoder is wrong in {g['episodes_where_it_matters']}")
        if "perm_any_right" in g:
            line += (f"; some permutation in the goal order: {100 * g['perm_any_right']:.0f} %, the permuted "
                     f"intentions build the permuted tower: {100 * g['perm_follows']:.0f} %, their last imagined "
                     f"frame shows that tower: {100 * g['perm_imagined_equals_motor']:.0f} %")
        print(line)
        for name, c in g["candidates"].items():
            line = f"   {name:38s} argmin over all: order {100 * c['argmin_order_right']:3.0f} %"
            if "prefers_fit" in c:
                m = c["prefers_fit_where_it_matters"]
                line += (f"; prefers the fit {100 * c['prefers_fit']:3.0f} % (where it matters "
                         f"{'n/a' if m is None else f'{100 * m:.0f} %'})")
            if "perm_argmin_order_right" in c:
                line += (f"; argmin over the permutations: order {100 * c['perm_argmin_order_right']:3.0f} %, "
                         f"grasp {c['perm_argmin_grasp_xy_cm']:.2f} cm; the right order below its swap "
                         f"{_pct(c['beats_swap'])}, below the other bases {_pct(c['beats_other_bases'])}")
            print(line)


def print_table(t: dict, K: int, per: int, wall: float) -> None:
    print(f"{K} episodes x {per} intentions, {wall:.0f} s. Spearman rho pooled within episodes "
          "(positive: a lower value goes with a smaller error)")
    print(f"{'':34s} {'grasp all':>9s} {'grasp loc':>9s} {'rel all':>8s} {'order all':>9s}")
    for section in ("terms", "candidates"):
        print(f"-- {section}")
        for name, r in t[section].items():
            line = (f"{name:34s} {r['grasp_xy_cm all']:9.2f} {r['grasp_xy_cm local']:9.2f} "
                    f"{r['release_xy_cm all']:8.2f} {r['order_wrong all']:9.2f}")
            if "argmin_grasp_xy_cm" in r:
                line += (f"   argmin(local): grasp {r['argmin_grasp_xy_cm']:.2f} cm, order "
                         f"{100 * r['argmin_order_right']:.0f} %, = encoder {100 * r['argmin_is_encoder']:.0f} %")
            print(line)
    print(f"encoder: grasp {t['encoder_grasp_xy_cm']:.2f} cm, order {100 * t['encoder_order_right']:.0f} %; "
          f"best local intention (oracle): grasp {t['oracle_local_grasp_xy_cm']:.2f} cm")
    c = t["coupling"]
    print(f"imagination vs motion: motion builds the goal tower {100 * c['motor_right']:.0f} %, the last imagined "
          f"frame shows it {100 * c['imagined_right']:.0f} % (a tower seen {100 * c['imagined_tower_seen']:.0f} %); "
          f"imagined right when the motion is right {_pct(c['imagined_right_if_motor_right'])}, when it is wrong "
          f"{_pct(c['imagined_right_if_motor_wrong'])}; the same tower {100 * c['imagined_equals_motor']:.0f} %")
    for kind, r in t["by_kind"].items():
        print(f"  {kind:8s} n={r['n']:4d} grasp {r['grasp_xy_cm']:.2f} cm order {100 * r['order_right']:.0f} % "
              f"L_p {r['lp_today']:.1f}")


def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.0f} %"


if __name__ == "__main__":
    sys.exit(main())
