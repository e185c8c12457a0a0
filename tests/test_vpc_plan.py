"""Planning by error regression (vpc.plan), the plan/eval command lines and the figures.

A tiny model (32x32 frames, observed prefix as input, free posteriors) is trained in the
module fixtures on 4 synthetic episodes: briefly for the plan's fields, figures and command
lines; for 150 updates for the (slow) test that planning recovers a training episode's
intention better than a random one.
"""

import argparse
import contextlib
import json

import numpy as np
import pytest
import torch

import vpc
import vpc.hardware
from vpc.cli import add_eval_parser, add_plan_parser
from vpc.errors import CheckpointError, VPCError
from vpc.evaluation.evaluate import select_episodes
from vpc.evaluation.metrics import joint_dtw
from vpc.planning import PlanningError, Protocol
from vpc.model.stn import window_pixels
from vpc.synthetic import write_synthetic_dataset

SIZE, T = 32, 10
SIX = ("RGB", "RBG", "GRB", "GBR", "BRG", "BGR")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(**kw):
    base = dict(batch_size=4, image_size=SIZE, view_size=SIZE // 2, intention="free")
    return vpc.VPCConfig.from_preset("tiny", **{**base, **kw})


def _trained(tmp_path_factory, epochs: int) -> dict:
    """A tiny model trained for ``epochs`` updates (all 4 episodes per batch), lr 3e-3, posteriors 0.03."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("plan")
    data = write_synthetic_dataset(root / "train.h5", n_episodes=4, T=T, image_size=SIZE, seed=0)
    result = vpc.train(data, root / "run", tiny(lr=3e-3, lr_posterior=0.03), epochs=epochs, progress=False)
    return {"root": root, "data": data, "run": root / "run", "model": result.model.eval(),
            "ds": vpc.read_dataset(data)}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Trained for 10 updates: a run with a checkpoint, for the plan's fields, figures and CLI."""
    return _trained(tmp_path_factory, 10)


@pytest.fixture(scope="module")
def well_trained(tmp_path_factory):
    """Trained for 150 updates (~40 s on one thread): enough to recover its episodes' intentions."""
    return _trained(tmp_path_factory, 150)


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    """An untrained tiny model on 32x32 synthetic data (for the protocol mechanics)."""
    torch.manual_seed(0)
    path = write_synthetic_dataset(tmp_path_factory.mktemp("d") / "d.h5", n_episodes=2, T=8, image_size=SIZE, seed=1)
    ds = vpc.read_dataset(path)
    return vpc.VPCNetwork.for_data(tiny(), ds.joints).eval(), ds


# --------------------------------------------------------------------------- recovery
@pytest.mark.slow  # ~65 s: 150 training updates, then 4 plans of 20 epochs
def test_planning_recovers_a_training_episodes_intention(well_trained):
    """On every training episode: the planned joints are closer (DTW) to the episode than those
    of random prior samples rolled out after the same prefix, and the loss falls."""
    model, ds = well_trained["model"], well_trained["ds"]
    prior = model.intention.prior()
    g = torch.Generator().manual_seed(5)
    for i in range(len(ds)):
        p = vpc.plan(model, ds.images[i], ds.joints[i], ds.images[i, -1], epochs=20, samples=8, restarts=2, seed=1)
        d_plan = joint_dtw(p.joints, ds.joints[i])
        d_random = []
        for _ in range(8):
            s0 = (prior.mu + prior.sigma * torch.randn(prior.mu.shape, generator=g))[0].detach().numpy()
            sim = vpc.simulate(model, s0, ds.images[i], ds.joints[i], ds.images[i, -1])
            d_random.append(joint_dtw(sim.joints, ds.joints[i]))
        assert d_plan < np.mean(d_random), (i, d_plan, d_random)
        h = p.loss_history
        assert h.shape == (20,) and p.restart_loss_history.shape == (20, 2)
        assert h[-5:].min() < 0.9 * h[0], h
        assert p.loss == pytest.approx(min(h.min(), p.start_loss), rel=1e-4)
        assert p.loss <= p.start_loss


def test_plan_fields_and_npz_roundtrip(trained, tmp_path):
    model, ds = trained["model"], trained["ds"]
    seen = []
    p = vpc.plan(model, ds.images[0], ds.joints[0], ds.images[0, -1], epochs=3, samples=4, restarts=2,
                 callback=lambda e, best: seen.append((e, best)))
    assert [e for e, _ in seen] == [1, 2, 3]
    assert all(b1 >= b2 for (_, b1), (_, b2) in zip(seen, seen[1:]))  # the best so far never rises
    assert p.frames.shape == (T, SIZE, SIZE, 3) and p.frames.dtype == np.uint8
    assert p.peripheral.shape == (T, SIZE, SIZE, 3) and p.central.shape == (T, SIZE // 2, SIZE // 2, 3)
    assert p.background.shape == (T, SIZE, SIZE, 3) and p.background.dtype == np.uint8
    assert p.attention.shape == (T, 3) and p.attention_px.shape == (T, 2)
    np.testing.assert_allclose(p.attention_px, window_pixels(torch.from_numpy(p.attention), SIZE)[:, :2].numpy())
    assert p.motor_probs.shape == (T, 8, 10)
    np.testing.assert_allclose(p.motor_probs.sum(-1), 1.0, atol=1e-5)
    assert p.joints.shape == (T, 8)
    mu, sigma = p.intention
    assert mu.shape == sigma.shape == p.s0.shape == (model.config.s0_dim,) and (sigma > 0).all()
    assert set(p.loss_terms) == {"prefix_vision", "prefix_colour", "prefix_motor", "goal_vision", "goal_colour", "kl"}
    # the plan's own loss is the loss of its s0, recomputed from scratch
    again = vpc.simulate(model, p.s0, ds.images[0], ds.joints[0], ds.images[0, -1], mu=mu, sigma=sigma)
    assert again.loss == pytest.approx(p.loss, rel=1e-4)
    np.testing.assert_array_equal(again.frames, p.frames)
    path = p.save(tmp_path / "p.npz")
    with np.load(path) as z:
        assert {"frames", "joints", "attention", "background", "loss_history"} <= set(z.files)
    q = vpc.Plan.load(path)
    np.testing.assert_array_equal(q.joints, p.joints)
    assert q.loss == p.loss and q.protocol == p.protocol and q.protocol["epochs"] == 3


def test_figures_are_written(trained, tmp_path):
    from vpc.evaluation.figures import save_plan_figures

    model, ds = trained["model"], trained["ds"]
    p = vpc.plan(model, ds.images[1], ds.joints[1], ds.images[1, -1], epochs=1, samples=2, restarts=1)
    paths = save_plan_figures(p, tmp_path / "fig", ds.images[1], ds.joints[1], model.motor_encoding.refs.numpy())
    assert [x.name for x in paths] == ["simulation.png", "attention.png", "motor.png", "loss.png"]
    for x in paths:
        assert x.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and x.stat().st_size > 2000
    # the pipeline passes only the goal image
    assert len(save_plan_figures(p, tmp_path / "fig2", goal_image=ds.images[1, -1])) == 4


# --------------------------------------------------------------------------- protocol mechanics
def test_the_winners_pass_gives_the_gradient_through_all_samples(untrained):
    """Back-propagating through the R winners only (after a selection without a graph) gives the
    gradient of back-propagating through all R x S rollouts masked to the winners."""
    from vpc.model.intention import Gaussian
    from vpc.planning import problem, search

    model, ds = untrained
    args = (model, ds.images[0], ds.joints[0], ds.images[0, -1])
    pb, _ = problem.prepare(model, [args[1]], [args[2]], [args[3]], Protocol().with_fields(epochs=1))
    gen = torch.Generator().manual_seed(4)
    D = model.config.s0_dim
    mu = torch.randn((1, 2, D), generator=gen).requires_grad_(True)
    raw = torch.full((1, 2, D), -1.0).requires_grad_(True)
    eps = torch.randn((1, 2, 3, D), generator=gen)
    grads = []
    for through_all in (False, True):
        q = Gaussian(mu, model.intention.sigma(raw, mu))
        kl = model.intention.kl(Gaussian(q.mu.reshape(2, D), q.sigma.reshape(2, D))).reshape(1, 2)
        if through_all:
            losses = problem.sample_losses(model, pb, q.mu[:, :, None] + eps * q.sigma[:, :, None], kl)
            loss = torch.gather(losses, 2, losses.detach().argmin(-1)[..., None])[..., 0]
        else:
            loss = search._winners_pass(model, pb, q, eps, kl).loss
        grads.append(torch.autograd.grad(loss.sum(), [mu, raw]))
    for a, b in zip(*grads):
        assert a.abs().sum() > 0
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6)
    kw = dict(epochs=3, samples=3, restarts=2, seed=4)
    vpc.plan(*args, **kw)
    assert all(p.requires_grad for p in model.parameters())  # unfrozen again
    before = {k: v.clone() for k, v in model.state_dict().items()}
    vpc.plan(*args, epochs=2, samples=2, restarts=1, lr=0.5)
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())  # weights untouched


def test_plan_batch_plans_episodes_independently(untrained):
    model, ds = untrained
    plans = vpc.plan_batch(model, ds.images[:2], ds.joints[:2], ds.images[:2, -1], epochs=2, samples=2, restarts=2)
    assert len(plans) == 2 and plans[0].protocol["episodes_in_batch"] == 2
    assert not np.array_equal(plans[0].frames, plans[1].frames)


def test_a_plan_does_not_depend_on_its_batch(untrained):
    """Episode n of a batch seeded with s draws the noise of that episode planned alone with
    seed s + n (and a sequence of seeds seeds each episode), so a batched evaluation and one
    that plans episode by episode plan alike; the plan records its seed."""
    model, ds = untrained
    kw = dict(epochs=3, samples=3, restarts=2)
    batch = vpc.plan_batch(model, ds.images[:2], ds.joints[:2], ds.images[:2, -1], seed=7, **kw)
    for n in range(2):
        alone = vpc.plan(model, ds.images[n], ds.joints[n], ds.images[n, -1], seed=7 + n, **kw)
        np.testing.assert_allclose(batch[n].s0, alone.s0, rtol=1e-4, atol=1e-5)
        assert batch[n].loss == pytest.approx(alone.loss, rel=1e-4)
        assert batch[n].protocol["seed"] == alone.protocol["seed"] == 7 + n
    swapped = vpc.plan_batch(model, ds.images[1::-1], ds.joints[1::-1], ds.images[1::-1, -1],
                             seed=vpc.episode_seeds(7, [1, 0]), **kw)
    np.testing.assert_allclose(swapped[0].s0, batch[1].s0, rtol=1e-4, atol=1e-5)
    other = vpc.plan(model, ds.images[1], ds.joints[1], ds.images[1, -1], seed=7, **kw)
    assert not np.allclose(other.s0, batch[1].s0)  # the seed matters, so the check above can fail
    with pytest.raises(vpc.PlanningError, match="one seed per episode"):
        vpc.plan_batch(model, ds.images[:2], ds.joints[:2], ds.images[:2, -1], seed=[1], **kw)


def test_error_regression_returns_its_start_when_no_evaluated_sample_beats_it(untrained, monkeypatch):
    """The start's mean is the search's first candidate: the plan is the best of the start and
    every sample. With every sample made worse than the start (the selection's losses raised by
    a constant), the plan is the start's mean itself with its own loss (best_epoch -1); without
    that, on several seeds and a large step, L_p(plan) <= L_p(start) and start_loss is L_p of
    the start's mean as simulate() computes it."""
    import vpc.planning.search as search

    model, ds = untrained
    args = (model, ds.images[:2], ds.joints[:2], ds.images[:2, -1])
    prior = model.intention.prior()
    mu0 = prior.mu[0].detach().numpy()
    start = vpc.simulate(model, mu0, ds.images[0], ds.joints[0], ds.images[0, -1], mu=mu0,
                         sigma=prior.sigma[0].detach().numpy())
    free = vpc.plan_batch(*args, epochs=4, samples=3, restarts=2, seed=0, lr=0.5)
    assert free[0].start_loss == pytest.approx(start.loss, rel=1e-4)
    real = search.sample_losses
    monkeypatch.setattr(search, "sample_losses", lambda *a, **k: real(*a, **k) + 1e6)
    worse = vpc.plan_batch(*args, epochs=4, samples=3, restarts=2, seed=0, lr=0.5)
    for p in worse:
        assert p.best_epoch == -1 and p.loss == pytest.approx(p.start_loss, rel=1e-5)
        np.testing.assert_allclose(p.s0, mu0, atol=1e-6)
        assert p.loss_history.min() > p.start_loss  # every sample was worse, and none was returned
    np.testing.assert_allclose(worse[0].joints, start.joints, atol=1e-5)
    monkeypatch.setattr(search, "sample_losses", real)
    improved = 0
    for seed in range(4):
        for p in vpc.plan_batch(*args, epochs=4, samples=3, restarts=2, seed=seed, lr=0.5):
            assert p.loss <= p.start_loss
            improved += p.best_epoch >= 0
    assert improved > 0  # the samples can win too: the start is a candidate, not the answer


def test_the_planning_loss_weighs_the_block_pixels_as_training_did(untrained):
    """L_p's vision terms weigh the target's block pixels by 1 + colour_weight: the loss of one
    intention is the plain loss plus colour_weight times the recorded block parts; by default
    the weight is the model's training vision_colour_weight, the paper's protocol keeps 0."""
    model, ds = untrained
    args = (model, ds.images[0], ds.joints[0], ds.images[0, -1])
    plain = vpc.plan(*args, epochs=0, colour_weight=0.0)
    weighted = vpc.plan(*args, epochs=0, colour_weight=20.0)
    t = plain.loss_terms
    assert {"prefix_colour", "goal_colour"} <= set(t) and t["goal_colour"] > 0 and t["prefix_colour"] > 0
    assert t["goal_colour"] < t["goal_vision"]  # the block part of the goal error, a share of it
    assert weighted.loss == pytest.approx(plain.loss + 20 * (t["prefix_colour"] + t["goal_colour"]), rel=1e-4)
    np.testing.assert_array_equal(weighted.joints, plain.joints)  # the same intention, scored otherwise
    again = vpc.simulate(model, plain.s0, *args[1:], mu=plain.mu, sigma=plain.sigma, colour_weight=20.0)
    assert again.loss == pytest.approx(weighted.loss, rel=1e-4)
    assert Protocol().resolved(model).colour_weight == model.config.vision_colour_weight == 0.0
    trained_weighted = vpc.VPCNetwork.for_data(tiny(vision_colour_weight=5.0), ds.joints)
    assert Protocol().resolved(trained_weighted).colour_weight == 5.0
    assert vpc.paper_protocol(trained_weighted).resolved(trained_weighted).colour_weight == 0.0
    with pytest.raises(PlanningError, match="colour_weight must be >= 0"):
        vpc.plan(*args, epochs=0, colour_weight=-1.0)


def test_early_stopping_ends_the_search_when_no_episode_improves(untrained):
    """patience=E: the search stops once every episode's best loss has not fallen by
    min_improvement for E epochs; the plan keeps the best found and says how many epochs ran.
    With lr 1e-9 nothing moves, so the search must stop right after the patience window; with a
    huge min_improvement it stops as early, and with patience 0 it runs every epoch."""
    model, ds = untrained
    args = (model, ds.images[0], ds.joints[0], ds.images[0, -1])
    kw = dict(epochs=12, samples=2, restarts=2, seed=1)
    full = vpc.plan(*args, **kw)
    assert full.protocol["epochs_run"] == 12 and len(full.loss_history) == 12
    stuck = vpc.plan(*args, lr=1e-9, patience=3, min_improvement=0.5, **kw)
    assert stuck.protocol["epochs_run"] == 4 and stuck.restart_loss_history.shape == (4, 2)
    assert stuck.loss == pytest.approx(min(stuck.loss_history.min(), stuck.start_loss))
    with pytest.raises(PlanningError, match="patience must be >= 0"):
        vpc.plan(*args, patience=-1, **kw)


def test_early_stopping_drops_each_stalled_restart_and_leaves_the_others_unchanged(untrained):
    """Early stopping is per restart: a restart whose own best has stalled is no longer rolled
    out (in a batch of episodes too), and every restart runs exactly the full search's epochs up
    to its stop (same draws), then keeps its value; the plan is the full search's best over what
    ran. Checked against the full search of the same seed, restart by restart."""
    from vpc.planning.search import stalled_restarts

    model, ds = untrained
    args = (model, ds.images[:2], ds.joints[:2], ds.images[:2, -1])
    kw = dict(epochs=10, samples=3, restarts=3, seed=5, lr=0.3)
    full = vpc.plan_batch(*args, **kw)
    P, mi = 2, 0.01
    stopped = vpc.plan_batch(*args, patience=P, min_improvement=mi, **kw)
    H = np.stack([p.restart_loss_history for p in full], 1)  # (E, N, R)
    stop = np.full(H.shape[1:], H.shape[0])  # the epochs each restart runs, from the full history
    for e in range(1, H.shape[0] + 1):
        stop = np.where((stop == H.shape[0]) & stalled_restarts(H[:e], P, mi), e, stop)
    assert stop.min() < stop.max(), stop  # restarts stop at different epochs: the test can fail
    for n, (a, b) in enumerate(zip(full, stopped)):
        assert b.protocol["restart_epochs_run"] == stop[n].tolist()
        assert b.protocol["epochs_run"] == stop.max() == len(b.loss_history)
        for r in range(3):
            k = stop[n, r]
            np.testing.assert_allclose(b.restart_loss_history[:k, r], a.restart_loss_history[:k, r], rtol=1e-4)
            assert np.all(b.restart_loss_history[k:, r] == b.restart_loss_history[k - 1, r])
        ran = np.concatenate([a.restart_loss_history[: stop[n, r], r] for r in range(3)])
        assert b.loss == pytest.approx(min(ran.min(), b.start_loss), rel=1e-4)


def test_bfloat16_planning_runs_the_same_search_in_bf16_and_keeps_float32_plans(trained):
    """precision="bfloat16": the rollouts run under bf16 autocast (so the numbers differ a little
    from float32, and do differ), the losses, the intention and the plan's arrays stay float32,
    and the plan is the float32 one up to bf16 rounding: same loss to a few per cent."""
    model, ds = trained["model"], trained["ds"]
    args = (model, ds.images[0], ds.joints[0], ds.images[0, -1])
    kw = dict(epochs=3, samples=3, restarts=2, seed=2)
    a = vpc.plan(*args, **kw)
    with pytest.warns(RuntimeWarning, match="emulated") if vpc.hardware.cpu_has_native_bf16() is False \
            else contextlib.nullcontext():
        b = vpc.plan(*args, precision="bfloat16", **kw)
    assert b.protocol["precision"] == "bfloat16" and a.protocol["precision"] == "float32"
    for x in (b.joints, b.s0, b.mu, b.loss_history):
        assert x.dtype in (np.float32, np.float64) and np.isfinite(x).all()
    assert b.frames.dtype == a.frames.dtype == np.uint8
    assert not np.array_equal(a.loss_history, b.loss_history)  # it did run in bf16
    np.testing.assert_allclose(b.loss_history, a.loss_history, rtol=0.05)
    np.testing.assert_allclose(b.joints, a.joints, atol=0.05)
    with pytest.raises(PlanningError, match="precision must be one of float32, bfloat16, not 'fp16'"):
        vpc.plan(*args, precision="fp16", **kw)


def test_protocol_defaults_are_the_papers():
    torch.manual_seed(0)
    joints = np.random.default_rng(0).normal(size=(2, 8, 8)).astype(np.float32)
    sto = vpc.VPCNetwork.for_data(tiny(), joints)
    det = vpc.VPCNetwork.for_data(tiny(stochastic=False), joints)
    p = Protocol().resolved(sto)
    assert (p.epochs, p.samples, p.restarts, p.beta, p.prefix_len, p.steps) == (50, 16, 6, 1e-5, 5, 8)
    assert p.patience == 0  # the paper's fixed epochs: no early stopping by default
    q = Protocol().resolved(det)
    assert (q.epochs, q.samples, q.restarts) == (500, 1, 6)
    amo = vpc.VPCNetwork.for_data(tiny(intention="amortised"), joints)
    assert Protocol().resolved(amo).epochs == 0  # the encoder's intention: measured better than ER
    assert Protocol(epochs=50).resolved(amo).epochs == 50


def test_deterministic_and_amortised_models_plan(untrained):
    _, ds = untrained
    torch.manual_seed(0)
    det = vpc.VPCNetwork.for_data(tiny(stochastic=False, background_memory=False), ds.joints).eval()
    p = vpc.plan(det, ds.images[0], ds.joints[0], ds.images[0, -1], epochs=3, restarts=3)
    assert p.protocol["samples"] == 1 and p.background is None and np.all(p.sigma == 1.0)
    np.testing.assert_allclose(p.s0, p.mu)
    assert p.restart_loss_history.shape == (3, 3)
    assert len(set(p.restart_loss_history[0].round(3))) == 3  # restarts start at different points
    amo = vpc.VPCNetwork.for_data(tiny(intention="amortised"), ds.joints).eval()
    with torch.no_grad():
        amo.intention.encoder.mlp[-1].bias.normal_()  # a non-trivial encoder output
    q = vpc.plan(amo, ds.images[0], ds.joints[0], ds.images[0, -1], epochs=1, samples=1, restarts=1, lr=1e-6)
    assert q.protocol["start"] == "encoder"
    with torch.no_grad():
        enc = amo.intention_start(vpc.frames_to_tensor(ds.images[:1, :5]),
                                  amo.encode_joints(torch.from_numpy(ds.joints[:1, :5])),
                                  vpc.frames_to_tensor(ds.images[:1, -1]))
    np.testing.assert_allclose(q.mu, enc.mu[0].numpy(), atol=1e-5)
    z = vpc.plan(amo, ds.images[0], ds.joints[0], ds.images[0, -1], epochs=0, restarts=2)  # no search
    np.testing.assert_allclose(z.s0, enc.mu[0].numpy(), atol=1e-6)  # the encoder's mean, no noise
    np.testing.assert_allclose(z.mu, z.s0)
    assert z.loss_history.shape == (1,) and np.isclose(z.loss, z.start_loss)
    rerun = vpc.plan(amo, ds.images[0], ds.joints[0], ds.images[0, -1], epochs=0, seed=5)
    np.testing.assert_allclose(rerun.joints, z.joints, atol=1e-6)
    with pytest.raises(PlanningError, match="amortised"):
        vpc.plan(amo, ds.images[0], ds.joints[0], ds.images[0, -1], prefix_len=3, epochs=1)


# --------------------------------------------------------------------------- bad input
def test_bad_input_gives_one_clear_error_each(untrained):
    model, ds = untrained
    fr, jo, goal = ds.images[0], ds.joints[0], ds.images[0, -1]
    cases = [
        (dict(goal_image=np.zeros((64, 64, 3), np.uint8)), r"goal_image must have shape \(32, 32, 3\)"),
        (dict(goal_image=goal.astype(np.float32)), "goal_image must be uint8"),
        (dict(goal_image=goal[..., 0]), "goal_image must have shape"),
        (dict(frames=fr.astype(np.float64)), "frames must be uint8"),
        (dict(frames=fr[:, :16]), "frames must have shape"),
        (dict(frames=fr[:3]), "only 3 frames were given"),
        (dict(joints=jo[:2]), "only 2 joint readings"),
        (dict(joints=jo[:, :7]), r"joints must have shape \(T, 8\)"),
        (dict(joints=np.where(np.arange(8) == 2, np.nan, jo)), "non-finite"),
        (dict(prefix_len=9), "Tg = 9 .*not shorter than the planned sequence"),
        (dict(prefix_len=6, steps=6), "not shorter than the planned sequence"),
        (dict(prefix_len=0), "Tg must be >= 1"),
        (dict(epochs=-1), "epochs must be >= 0"),
        (dict(samples=0), "samples must be >= 1"),
        (dict(restarts=0), "restarts must be >= 1"),
        (dict(lr=0.0), "lr must be > 0"),
    ]
    for change, msg in cases:
        kw = dict(frames=fr, joints=jo, goal_image=goal, epochs=1, samples=1, restarts=1)
        kw.update(change)
        with pytest.raises(PlanningError, match=msg):
            vpc.plan(model, **kw)
    with pytest.raises(PlanningError, match="VPCNetwork"):
        vpc.plan(object(), fr, jo, goal)
    assert issubclass(PlanningError, VPCError)


# --------------------------------------------------------------------------- command lines
def parser():
    p = argparse.ArgumentParser(prog="vpc-stack")
    sub = p.add_subparsers(dest="command", required=True)
    add_plan_parser(sub)
    add_eval_parser(sub)
    return p


def cli(*argv):
    args = parser().parse_args([*map(str, argv), "--no-progress", "--threads", "1"])
    return args.func(args)


@pytest.mark.parametrize("flag, value, says", [
    ("--colour-weight", "-3", "must be >= 0 (0: the paper's unweighted vision loss), not -3"),
    ("--samples", "0", "must be >= 1, not 0"),
    ("--restarts", "-1", "must be >= 1, not -1"),
    ("--plan-epochs", "-5", "must be >= 0 (0: the intention's start), not -5"),
    ("--patience", "x", "expected an integer, not 'x'"),
])
def test_a_search_flag_out_of_range_is_one_line_naming_the_flag(flag, value, says, capsys):
    """Refused while the command line is read (before any model loads), naming the flag."""
    with pytest.raises(SystemExit) as e:
        parser().parse_args(["plan", "--run", "r", "--data", "d.h5", "--episode", "0", "--out", "p.npz",
                             flag, value])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and err[-1] == f"vpc-stack plan: error: argument {flag}: {says}"


def test_plan_cli_writes_the_plan_and_figures(trained, tmp_path, capsys):
    out = tmp_path / "plan.npz"
    assert cli("plan", "--run", trained["run"], "--data", trained["data"], "--episode", 2, "--out", out,
               "--figures", tmp_path / "fig", "--epochs", 2, "--samples", 2, "--restarts", 1) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["episode"] == 2 and summary["dtw"] > 0 and len(summary["figures"]) == 4
    with np.load(out) as z:
        assert z["frames"].shape == (T, SIZE, SIZE, 3) and z["loss_history"].shape == (2,)
    with pytest.raises(VPCError, match=r"--episode 4 is out of range: .* has episodes 0..3"):
        cli("plan", "--run", trained["run"], "--data", trained["data"], "--episode", 4, "--out", out)
    with pytest.raises(VPCError, match="--episode -1 is out of range"):
        cli("plan", "--run", trained["run"], "--data", trained["data"], "--episode", -1, "--out", out)
    with pytest.raises(VPCError, match=r"\.npz"):
        cli("plan", "--run", trained["run"], "--data", trained["data"], "--episode", 0, "--out", tmp_path / "p.txt")
    with pytest.raises(CheckpointError, match="no checkpoint"):
        cli("plan", "--run", tmp_path / "nothing", "--data", trained["data"], "--episode", 0, "--out", out)
    other = write_synthetic_dataset(tmp_path / "t12.h5", n_episodes=2, T=12, image_size=SIZE)
    with pytest.raises(CheckpointError, match="does not fit this dataset"):
        cli("plan", "--run", trained["run"], "--data", other, "--episode", 0, "--out", out)


def test_eval_cli_compares_two_runs(trained, tmp_path, capsys):
    # a second run: the deterministic ablation without background memory, briefly trained
    det = tmp_path / "det"
    vpc.train(trained["data"], det, tiny(stochastic=False, background_memory=False), epochs=2, progress=False)
    test = write_synthetic_dataset(tmp_path / "test.h5", n_episodes=8, T=T, image_size=SIZE, seed=3,
                                   split="test", combos=SIX)
    out = tmp_path / "eval.json"
    assert cli("eval", "--run", trained["run"], "--run", det, "--data", test, "--episodes", 6, "--json", out,
               "--epochs", 2, "--samples", 2, "--restarts", 2, "--batch-episodes", 4) == 0
    table = capsys.readouterr().out
    lines = [x for x in table.splitlines() if x.startswith("|")]
    assert "DTW seen" in lines[0] and "DTW unseen" in lines[0] and len(lines) == 4
    assert lines[2].startswith("| run ") and lines[3].startswith("| det ")
    res = json.loads(out.read_text())
    assert res["table"].strip() == table.strip()
    assert [r["name"] for r in res["runs"]] == ["run", "det"]
    for r in res["runs"]:
        rows = r["episodes"]
        assert sorted(x["goal"] for x in rows) == sorted(SIX)
        for x in rows:
            assert {"episode", "goal", "seen", "dtw", "rmse", "ssim", "psnr", "ssim_final", "psnr_final",
                    "seconds"} <= set(x)
            assert x["seen"] == (x["goal"] not in ("BRG", "BGR"))
        agg = r["aggregate"]
        assert (agg["all"]["n"], agg["seen"]["n"], agg["unseen"]["n"]) == (6, 4, 2)
        assert agg["all"]["dtw"]["mean"] == pytest.approx(np.mean([x["dtw"] for x in rows]))
        assert agg["unseen"]["rmse"]["mean"] == pytest.approx(
            np.mean([x["rmse"] for x in rows if not x["seen"]]))
    assert res["runs"][1]["protocol"]["samples"] == 1  # deterministic: no sampling
    with pytest.raises(VPCError, match="only 8 episodes"):
        cli("eval", "--run", trained["run"], "--data", test, "--episodes", 9, "--json", out)
    with pytest.raises(CheckpointError):
        cli("eval", "--run", trained["run"], "--run", tmp_path / "missing", "--data", test, "--json", out)


def test_eval_reports_the_task_metrics_a_caller_gives(trained, tmp_path):
    from vpc.evaluation import comparison_table, evaluate_run

    test = write_synthetic_dataset(tmp_path / "test.h5", n_episodes=6, T=T, image_size=SIZE, seed=3,
                                   split="test", combos=SIX)
    ds = vpc.read_dataset(test)
    seen_plans = {}

    def score(i, plan):
        seen_plans[i] = plan
        return {"order": i % 2 == 0, "grasp_xy_cm": float(i), "release_xy_cm": None}

    res = evaluate_run(trained["run"], ds, range(6), vpc.Protocol(epochs=0), task_metrics=score)
    assert sorted(seen_plans) == list(range(6))
    assert all(seen_plans[r["episode"]].joints.shape[-1] == 8 for r in res["episodes"])
    agg = res["aggregate"]
    assert agg["all"]["order"]["mean"] == pytest.approx(0.5)
    assert agg["all"]["grasp_xy_cm"]["mean"] == pytest.approx(2.5)
    assert np.isnan(agg["all"]["release_xy_cm"]["mean"])  # no plan had a release: no number
    unseen = [r["episode"] for r in res["episodes"] if not r["seen"]]
    assert agg["unseen"]["grasp_xy_cm"]["mean"] == pytest.approx(np.mean(unseen))
    header = comparison_table([res]).splitlines()[0]
    assert "order seen" in header and "grasp xy cm" in header
    plain = evaluate_run(trained["run"], ds, range(2), vpc.Protocol(epochs=0))
    assert "order" not in plain["aggregate"]["all"] and "order" not in comparison_table([plain])


def test_episode_selection_covers_every_combo():
    goals = ["RGB"] * 5 + ["BGR"] * 2 + ["GBR"]
    assert select_episodes(goals, 3) == [0, 5, 7]
    assert select_episodes(goals, None) == list(range(8))
    with pytest.raises(VPCError):
        select_episodes(goals, 0)


def test_vpc_stack_registers_plan_and_eval():
    from executor.app.cli import build_parser

    choices = build_parser()._subparsers._group_actions[0].choices
    assert choices["plan"].get_default("func").__module__ == "vpc.cli"
    # executor wraps vpc's eval handler to add --execute (the simulator lives there)
    assert choices["eval"].get_default("func").__module__ in ("vpc.cli", "executor.app.cli")
    assert "--execute" in choices["eval"].format_help()


def test_role_orders_read_out_the_places_in_every_order_and_the_search_starts_from_the_best(untrained):
    """LayoutHead.role_orders: order pi's intention reads out the places y[pi] (identity first).
    With role_orders the search evaluates the six under L_p and starts from the lowest: with
    epochs=0 the plan is that one, its loss the minimum of the six, start_loss the identity's,
    and the chosen order is recorded; a model without the read-out is one error naming the fix."""
    from vpc.model.layout import ROLE_ORDERS

    _, ds = untrained
    with_layout = vpc.VPCNetwork.for_data(tiny(intention="amortised", layout_weight=1.0), ds.joints).eval()
    cfg = with_layout.config
    with torch.no_grad():
        with_layout.layout.linear.weight.normal_()  # places that differ, so the orders differ
        mu = torch.randn(2, cfg.s0_dim)
        y = with_layout.layout(mu)
        orders = with_layout.layout.role_orders(mu)
        assert orders.shape == (2, 6, cfg.s0_dim) and torch.equal(orders[:, 0], mu)
        for i, pi in enumerate(ROLE_ORDERS):
            torch.testing.assert_close(with_layout.layout(orders[:, i]), y[:, list(pi)], atol=1e-4, rtol=1e-4)
    args = (with_layout, ds.images[:2], ds.joints[:2], ds.images[:2, -1])
    plans = vpc.plan_batch(*args, epochs=0, role_orders=True)
    starts = vpc.plan_batch(*args, epochs=0)  # the start's own mean, as the plan's mu
    for n, (p, s0) in enumerate(zip(plans, starts)):
        start = torch.as_tensor(s0.mu)
        sims = [vpc.simulate(with_layout, s.numpy(), ds.images[n], ds.joints[n], ds.images[n, -1], mu=s.numpy(),
                             sigma=p.sigma).loss for s in with_layout.layout.role_orders(start[None])[0].detach()]
        assert max(sims) > min(sims) * (1 + 1e-6)  # the orders plan differently
        assert p.loss == pytest.approx(min(sims), rel=1e-4)
        assert p.start_loss == pytest.approx(sims[0], rel=1e-4)
        assert tuple(p.protocol["role_order"]) == ROLE_ORDERS[int(np.argmin(sims))]
    searched = vpc.plan_batch(*args, epochs=2, samples=2, restarts=2, role_orders=True)
    assert all(p.loss <= min(p.start_loss, q.loss) + 1e-6 for p, q in zip(searched, plans))
    without = vpc.VPCNetwork.for_data(tiny(layout_weight=0.0), ds.joints).eval()
    with pytest.raises(PlanningError, match="layout read-out"):
        vpc.plan_batch(without, ds.images[:1], ds.joints[:1], ds.images[:1, -1], epochs=0, role_orders=True)


def test_role_orders_on_the_command_line_reach_the_protocol(trained, tmp_path):
    """--role-orders sets Protocol.role_orders, and `plan` plans with it (the model has the
    layout read-out; the refusal without one is tested on plan_batch above)."""
    from vpc.cli import protocol_from_args

    args = parser().parse_args(["plan", "--run", "r", "--data", "d.h5", "--episode", "0", "--out", "p.npz",
                                "--role-orders"])
    assert protocol_from_args(args).role_orders is True and protocol_from_args(
        parser().parse_args(["plan", "--run", "r", "--data", "d.h5", "--episode", "0", "--out", "p.npz"])
    ).role_orders is False
    assert trained["model"].layout is not None
    out = tmp_path / "p.npz"
    assert cli("plan", "--run", trained["run"], "--data", trained["data"], "--episode", 0, "--out", out,
               "--epochs", 0, "--role-orders") == 0
    assert out.exists()


def test_the_anchor_keeps_error_regression_near_its_start_and_the_search_sound(untrained):
    """Protocol.anchor adds lambda_a KL(q || q_start) to the search's objective: with the anchor
    the plans' intentions end nearer their start than without (same seed, same step), the
    objective of the plan is still <= its start's, and 0 leaves the search as it was. A
    negative anchor is refused with the fix."""
    from vpc.model.intention import kl_normal

    model, ds = untrained
    args = (model, ds.images[:2], ds.joints[:2], ds.images[:2, -1])
    prior = model.intention.prior()
    mu0, sigma0 = prior.mu[0].detach(), prior.sigma[0].detach()

    def moved(plans):
        return [float(kl_normal(torch.as_tensor(p.mu), torch.as_tensor(p.sigma), mu0, sigma0)) for p in plans]

    common = dict(epochs=6, samples=3, restarts=2, seed=1, lr=0.5)
    free, anchored = vpc.plan_batch(*args, **common), vpc.plan_batch(*args, anchor=1e6, **common)
    assert all(p.protocol["anchor"] == 1e6 for p in anchored) and free[0].protocol["anchor"] == 0
    assert max(moved(free)) > 0 and sum(moved(anchored)) < 0.5 * sum(moved(free))
    assert all(p.loss <= p.start_loss for p in anchored)
    same = vpc.plan_batch(*args, anchor=0.0, **common)
    for a, b in zip(same, free):
        np.testing.assert_array_equal(a.s0, b.s0)
    with pytest.raises(PlanningError, match="anchor must be >= 0"):
        vpc.plan_batch(*args, anchor=-1.0, **common)
