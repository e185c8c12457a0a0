"""The training levers of issue 10: each is a config field whose paper setting stays available."""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch

import vpc
from vpc.config import PAPER_RECIPE, VPCConfig
from vpc.errors import ConfigError
from vpc.model.layout import role_targets
from vpc.synthetic import write_synthetic_dataset
from vpc.training.loop import (
    config_for_data,
    layout_targets,
    make_optimizer,
    set_learning_rate,
    train,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    path = write_synthetic_dataset(tmp_path_factory.mktemp("levers") / "train.h5", n_episodes=4, T=8, seed=1)
    return vpc.read_dataset(path)


def _model(data, **kw):
    torch.manual_seed(0)
    return vpc.VPCNetwork(config_for_data(VPCConfig.from_preset("tiny", **kw), data))


def _batch(model, data, n=2):
    frames = vpc.frames_to_tensor(data.images[:n])
    motor = model.encode_joints(torch.from_numpy(data.joints[:n]))
    return frames, motor, torch.arange(n)


def test_bad_lever_values_are_one_clear_error():
    with pytest.raises(ConfigError, match="optimizer"):
        VPCConfig.from_preset("tiny", optimizer="sgd")
    with pytest.raises(ConfigError, match="motor_weight"):
        VPCConfig.from_preset("tiny", motor_weight=0)


def test_motor_weight_scales_only_the_motor_term(data):
    m1 = _model(data, stochastic=False, motor_weight=1.0, layout_weight=0.0)
    m2 = _model(data, stochastic=False, motor_weight=7.0, layout_weight=0.0)
    m2.load_state_dict(m1.state_dict())
    f, m, i = _batch(m1, data)
    a, b = m1(f, m, i), m2(f, m, i)
    assert torch.allclose(a.motor, b.motor) and torch.allclose(a.vision, b.vision)
    assert torch.allclose(b.loss, b.vision + 7.0 * b.motor + m2.config.beta * b.kl, rtol=1e-5)


def test_layout_readout_loss_and_role_order(data):
    xy = role_targets(data.blocks0, data.goals)
    for i, g in enumerate(data.goals):  # role r of goal g is the block named g[r]
        for r, c in enumerate(g):
            np.testing.assert_allclose(xy[i, r], data.blocks0[i, "RGB".index(c), :2])
    with pytest.raises(ValueError, match="order of R, G, B"):
        role_targets(data.blocks0[:1], ["RRB"])
    model = _model(data, layout_weight=2.0, intention="free", motor_weight=1.0)
    assert model.layout is not None and _model(data, layout_weight=0.0).layout is None
    f, m, i = _batch(model, data)
    with pytest.raises(ValueError, match="layout_xy"):
        model(f, m, i)
    lxy = layout_targets(model, data)[:2]
    out = model(f, m, i, layout_xy=lxy)
    expect = out.vision + out.motor + model.config.beta * out.kl + 2.0 * out.layout
    assert torch.allclose(out.loss, expect, rtol=1e-5)
    out.loss.backward()
    assert model.intention.posterior_mu.grad[:2].abs().sum() > 0  # it shapes the intention


def test_detached_feedback_keeps_the_forward_and_cuts_the_gradient(data):
    model = _model(data, stochastic=False, layout_weight=0.0)
    f, m, _ = _batch(model, data)
    s0 = torch.zeros(2, model.config.s0_dim, requires_grad=True)
    grads, frames = [], []
    for detach in (False, True):
        ro = model.rollout(s0, f.shape[1], f[:, :2], m[:, :2], teacher_frames=f, teacher_motor=m,
                           detach_feedback=detach)
        loss = ro.frame[:, -1].square().sum()
        grads.append(torch.autograd.grad(loss, s0)[0])
        frames.append(ro.frame.detach())
    torch.testing.assert_close(frames[0], frames[1])
    assert not torch.allclose(grads[0], grads[1])


def test_teacher_schedule_warmup_and_optimizer(data):
    cfg = VPCConfig.from_preset("tiny", teacher_weight_start=0.5, teacher_anneal_epochs=4)
    assert [round(cfg.teacher_weight_at(e), 3) for e in (0, 2, 4, 9)] == [0.5, 0.3, 0.1, 0.1]
    model = _model(data, optimizer="adamw", warmup_updates=4, lr=1e-3)
    opt = make_optimizer(model, model.config)
    assert isinstance(opt, torch.optim.AdamW)
    paper = _model(data, **PAPER_RECIPE)
    assert type(make_optimizer(paper, paper.config)) is torch.optim.Adam
    lrs = []
    for u in range(6):
        set_learning_rate(opt, model.config, u)
        lrs.append(opt.param_groups[0]["lr"])
    np.testing.assert_allclose(lrs, [2.5e-4, 5e-4, 7.5e-4, 1e-3, 1e-3, 1e-3])


@pytest.mark.filterwarnings("ignore:autocast_bf16 on a CPU without")  # the speed warning: not this test
def test_bf16_autocast_trains_finite(data, tmp_path):
    cfg = VPCConfig.from_preset("tiny", autocast_bf16=True, motor_weight=10.0, layout_weight=1.0)
    r = train(data, tmp_path / "run", cfg, 1, progress=False)
    row = r.metrics[-1]
    assert all(np.isfinite(row[k]) for k in ("loss", "vision", "motor", "layout"))


def test_the_central_term_is_logged_only_where_it_is_on(data, tmp_path):
    on = train(data, tmp_path / "on", VPCConfig.from_preset("tiny", central_weight=1.0), 1, progress=False)
    off = train(data, tmp_path / "off", VPCConfig.from_preset("tiny"), 1, progress=False)
    assert on.metrics[-1]["central"] > 0 and np.isfinite(on.metrics[-1]["loss"])
    assert "central" not in off.metrics[-1]


def test_bf16_without_native_support_warns(data, tmp_path, monkeypatch):
    import vpc.training.loop as loop

    flags = tmp_path / "cpuinfo"
    flags.write_text("processor\t: 0\nflags\t\t: fpu sse2 avx2 fma\n")
    assert loop.cpu_has_native_bf16(flags) is False
    flags.write_text("flags\t\t: fpu avx2 avx512f avx512_bf16 amx_tile\n")
    assert loop.cpu_has_native_bf16(flags) is True
    assert loop.cpu_has_native_bf16(tmp_path / "absent") is None
    monkeypatch.setattr(loop, "cpu_has_native_bf16", lambda: False)
    cfg = VPCConfig.from_preset("tiny", autocast_bf16=True)
    with pytest.warns(RuntimeWarning, match="autocast_bf16=false"):
        train(data, tmp_path / "run", cfg, 1, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # float32 does not warn
        train(data, tmp_path / "run32", VPCConfig.from_preset("tiny"), 1, progress=False)


def test_probe_rows_are_written_and_resumed(data, tmp_path):
    calls = []

    def probe(model, epoch):
        calls.append(epoch)
        assert not model.training
        return {"score": float(epoch)}

    cfg = VPCConfig.from_preset("tiny")
    train(data, tmp_path / "run", cfg, 2, progress=False, probe=probe, probe_every=2)
    train(data, tmp_path / "run", cfg, 3, progress=False, probe=probe, probe_every=2, resume=True)
    rows = [json.loads(x) for x in (tmp_path / "run" / "probe.jsonl").read_text().splitlines()]
    assert calls == [2, 3] and [r["epoch"] for r in rows] == [2, 3]
    assert all(r["probe_seconds"] >= 0 and r["train_seconds"] > 0 for r in rows)


def test_keypoint_encoder_finds_a_bright_spot_wherever_it_is(data):
    from vpc.model.intention import KeypointEncoder

    cfg = VPCConfig.from_preset("tiny", encoder="keypoints", encoder_channels=(4, 4))
    enc = KeypointEncoder(cfg)
    with torch.no_grad():  # a detector of bright pixels: every map is the image's brightness
        enc.conv[0].weight.zero_()
        enc.conv[0].bias.zero_()
        enc.conv[0].weight[:, :, 2, 2] = 1.0
        enc.conv[2].weight.zero_()
        enc.conv[2].weight[:, :, 1, 1] = 50.0
    for r, c in ((10, 40), (50, 12)):
        img = -torch.ones(1, 3, 64, 64)
        img[:, :, r - 2 : r + 2, c - 2 : c + 2] = 1.0
        kp = enc.keypoints(img)[0].detach().view(2, -1)  # x row, y row
        np.testing.assert_allclose(kp[0].numpy(), (c - 0.5) / 31.5 - 1.0, atol=0.05)
        np.testing.assert_allclose(kp[1].numpy(), (r - 0.5) / 31.5 - 1.0, atol=0.05)
    model = _model(data, encoder="keypoints", lr_encoder=3e-3, layout_weight=1.0)
    assert isinstance(model.intention.encoder, KeypointEncoder)
    groups = {g["name"]: g for g in make_optimizer(model, model.config).param_groups}
    assert groups["encoder"]["lr"] == 3e-3
    n_enc = sum(p.numel() for p in model.intention.encoder.parameters()) + sum(
        p.numel() for p in model.layout.parameters())
    assert sum(p.numel() for p in groups["encoder"]["params"]) == n_enc


def test_role_encoder_treats_every_feature_channel_alike(data):
    """The role attention names no channel: a blue detector is scored like a red one, which is
    what lets the roles of the unseen colour orders (blue as the base) be read."""
    from vpc.model.role_encoder import RoleEncoder

    cfg = config_for_data(VPCConfig.from_preset("tiny", encoder="roles", encoder_channels=(4, 5)), data)
    torch.manual_seed(0)
    enc = RoleEncoder(cfg)
    for p in enc.mlp[-1].parameters():  # the zero-initialised output layer, made non-trivial
        torch.nn.init.normal_(p)
    frames = vpc.frames_to_tensor(data.images[:3])
    prefix, goal = frames[:, cfg.prefix_len - 1], frames[:, -1]
    motor = vpc.VPCNetwork(cfg).encode_joints(torch.from_numpy(data.joints[:3, : cfg.prefix_len]))
    with torch.no_grad():
        mu, raw = enc(prefix, goal, motor)
        perm = torch.tensor([3, 0, 4, 1, 2])
        enc.conv[-1].weight.copy_(enc.conv[-1].weight[perm])
        enc.conv[-1].bias.copy_(enc.conv[-1].bias[perm])
        mu_p, raw_p = enc(prefix, goal, motor)
    torch.testing.assert_close(mu_p, mu, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(raw_p, raw, rtol=1e-5, atol=1e-5)
    places, a = enc.roles(prefix, goal)
    assert places.shape == (3, 3, 2) and a.shape == (3, 3, 5)
    torch.testing.assert_close(a.sum(-1), torch.ones(3, 3))
    with torch.no_grad():  # a red detector finds the red spot, wherever it is
        enc.conv[0].weight.zero_()
        enc.conv[0].bias.zero_()
        enc.conv[0].weight[:, 0] = 1.0
        enc.conv[2].weight.zero_()
        enc.conv[2].bias.zero_()
        enc.conv[2].weight[:, :, 0, 0] = 20.0
    for r, c in ((10, 40), (50, 12)):
        img = torch.zeros(1, 3, cfg.image_size, cfg.image_size)
        img[:, 0, r - 2 : r + 2, c - 2 : c + 2] = 1.0
        m, s = (t.detach() for t in enc.points(img))
        n = cfg.image_size
        np.testing.assert_allclose(m[0, :, 0].numpy(), (c - 0.5) / ((n - 1) / 2) - 1.0, atol=0.02)
        np.testing.assert_allclose(m[0, :, 1].numpy(), (r - 0.5) / ((n - 1) / 2) - 1.0, atol=0.02)
        assert (s < 0.1).all()
    model = _model(data, encoder="roles", encoder_channels=(4, 4))
    assert isinstance(model.intention.encoder, RoleEncoder)
    with pytest.raises(ConfigError, match="roles"):
        VPCConfig.from_preset("tiny", encoder="slots")


def _colour_frame(n: int, spots: dict[int, tuple[int, int]]) -> torch.Tensor:
    """(1, 3, n, n): a 4 x 4 px square of pure colour c at (row, col) for each c in ``spots``."""
    img = torch.zeros(1, 3, n, n)
    for c, (r, col) in spots.items():
        img[:, c, r - 2 : r + 2, col - 2 : col + 2] = 1.0
    return img


def _colour_detectors(enc) -> None:
    """Channel c of the role encoder detects pure colour c (c = 0, 1, 2)."""
    with torch.no_grad():
        for layer in (enc.conv[0], enc.conv[2]):
            layer.weight.zero_()
            layer.bias.zero_()
        for c in range(3):
            enc.conv[0].weight[c, c] = 1.0
            enc.conv[2].weight[c, c] = 20.0


def test_the_role_encoder_reads_the_roles_from_the_goal_and_the_places_from_the_scene(data):
    """The role encoder: the base is the lowest cube of the goal's tower, whatever the prefix
    frame shows, and each role's place is where that cube stands in the prefix frame. So a goal
    image taken over another layout (the probe's prefix swap) still gives this scene's places."""
    from vpc.model.role_encoder import RoleEncoder

    cfg = config_for_data(VPCConfig.from_preset("tiny", encoder="roles", encoder_channels=(3, 3)), data)
    torch.manual_seed(0)
    enc = RoleEncoder(cfg)
    _colour_detectors(enc)
    n = cfg.image_size
    goal = _colour_frame(n, {1: (40, 30), 0: (35, 30), 2: (30, 30)})  # tower: G base, R middle, B top
    scenes = [{0: (20, 10), 1: (50, 50), 2: (12, 44)}, {0: (44, 20), 1: (14, 16), 2: (52, 40)}]
    grid = lambda rc: np.array([rc[1], rc[0]], float) / ((n - 1) / 2) - 1.0 - 0.5 / ((n - 1) / 2)  # noqa: E731
    attention = []
    for spots in scenes:
        with torch.no_grad():
            places, a = enc.roles(_colour_frame(n, spots), goal)
        assert int(a[0, 0].argmax()) == 1 and float(a[0, 0, 1]) > 0.99  # base: green, the lowest
        np.testing.assert_allclose(places[0, 0].numpy(), grid(spots[1]), atol=0.03)  # where green stands
        attention.append(a)
    torch.testing.assert_close(attention[0], attention[1], atol=2e-3, rtol=0)  # roles: the goal's alone (the
    # prefix enters only through its spots' spreads)


def test_goal_cues_warm_up_on_the_still_base_then_use_the_lowest(data, monkeypatch):
    """The role encoder's warm start spends its first half on "the base stays" (which
    teaches the colour detectors on consistent frames) and its second on the goal-frame cue, which
    the encoder keeps afterwards."""
    from vpc.model.role_encoder import RoleEncoder
    from vpc.training.loop import pretrain_layout

    model = _model(data, encoder="roles", encoder_channels=(4, 4), layout_weight=1.0)
    enc = model.intention.encoder
    lay = layout_targets(model, data)
    model.layout.fit(lay)
    seen = []
    roles = RoleEncoder.roles
    monkeypatch.setattr(RoleEncoder, "roles", lambda self, *a: seen.append(self.base_cue) or roles(self, *a))
    pretrain_layout(model, data, lay, steps=6, lr=1e-3, seed=0, progress=False)
    assert seen == ["still"] * 3 + ["low"] * 3 and enc.base_cue == "low"


def test_layout_warm_start_lowers_the_readout_loss_before_training(data, tmp_path):
    from vpc.training.loop import pretrain_layout

    model = _model(data, encoder="keypoints", encoder_channels=(4, 4))
    lay = layout_targets(model, data)
    model.layout.fit(lay)
    with torch.no_grad():
        f, m, _ = _batch(model, data, 4)
        before = model.layout.loss(model.posterior(f, m).mu, lay).mean().item()
    pretrain_layout(model, data, lay, steps=200, lr=1e-2, seed=0, progress=False)
    with torch.no_grad():
        after = model.layout.loss(model.posterior(f, m).mu, lay).mean().item()
    assert after < 0.5 * before
    with pytest.raises(ConfigError, match="amortised"):
        pretrain_layout(_model(data, intention="free"), data, lay, 1, 1e-3, 0, False)
    r = train(data, tmp_path / "run", VPCConfig.from_preset("tiny", layout_pretrain_steps=5), 1, progress=False)
    assert np.isfinite(r.metrics[-1]["layout"])


def test_the_default_config_is_its_preset():
    """VPCConfig() is VPCConfig.from_preset(DEFAULT_PRESET), every field (the encoder recipe
    included), and every preset sets the encoder recipe, so no preset inherits another's."""
    from vpc.config import CONV_ENCODER, DEFAULT_PRESET, ENCODER_FIELDS, PRESETS, SHIPPED_ENCODER

    assert VPCConfig() == VPCConfig.from_preset(DEFAULT_PRESET) and VPCConfig().preset == DEFAULT_PRESET
    assert VPCConfig().encoder == "roles" and VPCConfig().to_dict() == VPCConfig.from_preset("cpu").to_dict()
    for name, row in PRESETS.items():
        cfg = VPCConfig.from_preset(name)
        assert {k: getattr(cfg, k) for k in ENCODER_FIELDS} == {k: row[k] for k in ENCODER_FIELDS}, name
    assert VPCConfig.from_preset("tiny").encoder == VPCConfig.from_preset("paper").encoder == CONV_ENCODER["encoder"]
    assert VPCConfig.from_preset("shipped").encoder == SHIPPED_ENCODER["encoder"]


def test_the_config_has_three_parts_and_reads_flat():
    """Architecture, recipe and data partition the fields; each reads as a config attribute,
    to_dict is flat (the stored format) and round-trips, and a change lands in its part."""
    import pickle

    from vpc.config import FIELD_NAMES, FIELDS, PARTS, Architecture, DataFields, Recipe

    names = [f.name for part in PARTS.values() for f in dataclasses.fields(part)]
    assert len(names) == len(set(names)) and set(FIELD_NAMES) == {"preset", *names}
    assert {f.name for f in dataclasses.fields(DataFields)} == set(vpc.config.DATA_FIELDS)
    cfg = VPCConfig.from_preset("tiny").with_data(3, 10, [[0.0, 1.0]] * 8, [0.1] * 8)
    assert isinstance(cfg.architecture, Architecture) and isinstance(cfg.recipe, Recipe)
    assert cfg.lr == cfg.recipe.lr and cfg.visual_channels == cfg.architecture.visual_channels == (4, 4, 8)
    assert cfg.n_sequences == cfg.data.n_sequences == 3
    assert list(cfg.to_dict()) == list(FIELD_NAMES) and VPCConfig.from_dict(cfg.to_dict()) == cfg
    faster = cfg.replace(lr=1e-3)
    assert faster.recipe.lr == 1e-3 and faster.architecture == cfg.architecture and faster.data == cfg.data
    assert pickle.loads(pickle.dumps(cfg)) == cfg
    with pytest.raises(AttributeError, match="no field 'lrr'"):
        cfg.lrr
    with pytest.raises(ConfigError, match="recipe must be a Recipe"):
        VPCConfig(recipe=cfg.architecture)
    assert len(FIELDS) == len(names)


def test_a_coarse_periphery_changes_only_the_prediction_not_the_parameters(data):
    """periphery_factor is a lever of the forward pass: the same parameters (so a run can be
    branched to it), another peripheral image; a periphery that does not divide the view is
    refused by name."""
    full, coarse = _model(data, layout_weight=0.0), _model(data, layout_weight=0.0, periphery_factor=4)
    assert full.state_dict().keys() == coarse.state_dict().keys()
    coarse.load_state_dict(full.state_dict())
    f, m, i = _batch(full, data)
    torch.manual_seed(1)
    a = full(f, m, i)
    torch.manual_seed(1)
    b = coarse(f, m, i)
    assert torch.isfinite(b.loss) and not torch.allclose(a.vision, b.vision)
    with pytest.raises(ConfigError, match="periphery_factor must divide view_size"):
        VPCConfig.from_preset("tiny", periphery_factor=3)


@pytest.mark.parametrize("ablation", [{"background_memory": False}, {"stochastic": False}])
def test_the_shipped_recipe_trains_as_each_paper_ablation(data, ablation):
    """The paper's two ablations on the shipped recipe (role encoder, colour-weighted vision
    loss, layout read-out): no background memory removes the memory and its read-memory input;
    the deterministic intention keeps only the mean; both give a finite loss with gradients."""
    torch.manual_seed(0)
    model = vpc.VPCNetwork(config_for_data(VPCConfig.from_preset("shipped", **ablation), data))
    f, m, i = _batch(model, data)
    lxy = layout_targets(model, data)[:2]
    out = model(f, m, i, layout_xy=lxy)
    out.loss.backward()
    assert torch.isfinite(out.loss) and model.config.vision_colour_weight == 20
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
    ro = model.generate(model.intention_start(f[:, :5], m[:, :5], f[:, -1]).mu.detach(), 8, f[:, :5], m[:, :5])
    if ablation.get("background_memory") is False:
        assert model.prediction.memory is None and ro.background is None and ro.read_memory is None
    else:
        q = model.intention_start(f[:, :5], m[:, :5], f[:, -1])
        assert not model.intention.stochastic and torch.equal(model.intention.sample(q), q.mu)


def test_permute_colours_reorders_each_sequences_channels():
    """out[b, c] = frames[b, perm[b, c]]: the identity keeps a frame, a permutation maps a red
    block to the channel it names, and a wrong shape is one error naming both shapes."""
    from vpc.training.augment import PERMUTATIONS, permute_colours, random_permutations

    assert PERMUTATIONS.shape == (6, 3) and len({tuple(p.tolist()) for p in PERMUTATIONS}) == 6
    frames = torch.zeros(2, 3, 4, 4)
    frames[:, 0, 1, 1] = 1.0  # a red pixel
    out = permute_colours(frames, torch.tensor([[0, 1, 2], [2, 0, 1]]))
    assert torch.equal(out[0], frames[0])
    assert out[1, 1, 1, 1] == 1.0 and out[1].sum() == 1.0  # red went to green: out[1, 1] = frames[1, 0]
    draws = random_permutations(600, torch.Generator().manual_seed(0))
    counts = torch.stack([(draws == p).all(1).sum() for p in PERMUTATIONS])
    assert counts.sum() == 600 and counts.min() > 60  # every order, about 1/6 each
    with pytest.raises(ValueError, match=r"\(B, 3, H, W\).*\(B, 3\)"):
        permute_colours(frames, torch.tensor([0, 1, 2]))


@pytest.mark.parametrize("permute", [False, True])
def test_the_warm_start_permutes_both_frames_of_a_sequence_alike(data, monkeypatch, permute):
    """With layout_pretrain_permute the encoder reads each sequence's last observed frame and
    goal frame under one colour order (the role targets, places in the goal's tower, are those of
    the frames as recorded), different orders across the steps; without it, the frames as
    recorded."""
    from vpc.model.role_encoder import RoleEncoder
    from vpc.training.augment import PERMUTATIONS
    from vpc.training.loop import pretrain_layout

    model = _model(data, encoder="roles", encoder_channels=(4, 4), layout_weight=1.0,
                   layout_pretrain_permute=permute)
    lay = layout_targets(model, data)
    model.layout.fit(lay)
    Tg = model.config.prefix_len
    last, goal = vpc.frames_to_tensor(data.images[:, Tg - 1]), vpc.frames_to_tensor(data.images[:, -1])
    seen = []
    forward = RoleEncoder.forward
    monkeypatch.setattr(RoleEncoder, "forward", lambda self, lf, gf, m: seen.append((lf, gf)) or forward(self, lf, gf, m))
    pretrain_layout(model, data, lay, steps=12, lr=1e-3, seed=0, progress=False)
    orders = set()
    for lf, gf in seen:
        for lb, gb in zip(lf, gf):
            # the recorded sequence and the colour order that maps it to what the encoder read
            match = [(i, tuple(p.tolist())) for i in range(len(data)) for p in PERMUTATIONS
                     if torch.equal(last[i][p], lb) and torch.equal(goal[i][p], gb)]
            assert match, "a frame pair that is no colour permutation of one recorded sequence"
            orders |= {p for _, p in match}
    assert (orders == {(0, 1, 2)}) if not permute else len(orders) >= 4


def test_every_trainable_parameter_of_the_role_encoder_model_gets_a_gradient(data):
    """Data-parallel training (DDP) refuses a parameter that requires a gradient and gets none.
    The role encoder's "still" scale is used only in the first half of the warm start, so it
    requires a gradient exactly then; in the joint training every trainable parameter of the
    cpu preset's model gets one."""
    model = _model(data, encoder="roles", encoder_channels=(4, 4), layout_weight=1.0)
    enc = model.intention.encoder
    assert not enc.log_still.requires_grad and enc.base_cue == "low"
    f, m, i = _batch(model, data)
    lay = layout_targets(model, data)
    model.layout.fit(lay)
    model(f, m, i, lay[:2]).loss.backward()
    missing = [n for n, p in model.named_parameters() if p.requires_grad and p.grad is None]
    assert missing == []
    enc.warm_start_stage(0.0)
    assert enc.log_still.requires_grad and enc.base_cue == "still"
    model.zero_grad()
    mu, _ = enc(f[:, model.config.prefix_len - 1], f[:, -1], m[:, : model.config.prefix_len])
    model.layout.loss(mu, lay[:2]).mean().backward()
    assert enc.log_still.grad is not None
    enc.warm_start_stage(1.0)
    assert not enc.log_still.requires_grad


def test_hue_jitter_rotates_the_colours_about_the_grey_axis_and_stops_short_of_permuting_them():
    """jitter_hue: 0 degrees keeps a frame, greys stay grey at any angle, each sequence turns by
    its own angle; 120 degrees would map red onto green exactly (a cyclic channel permutation,
    hence the config's bound of 119), and a wrong shape is one error."""
    from vpc.training.augment import jitter_hue

    frames = -torch.ones(2, 2, 3, 4, 4)  # (B, T, 3, H, W) in [-1, 1]: black
    frames[:, :, 0, 1, 1] = 1.0  # a red pixel
    frames[:, :, :, 2, 2] = 0.2  # a grey pixel
    same = jitter_hue(frames, torch.zeros(2))
    torch.testing.assert_close(same, frames, atol=1e-6, rtol=0)
    turned = jitter_hue(frames, torch.tensor([120.0, 45.0]))
    torch.testing.assert_close(turned[0, :, :, 1, 1], torch.tensor([[-1.0, 1.0, -1.0]] * 2), atol=1e-5, rtol=0)
    torch.testing.assert_close(turned[:, :, :, 2, 2], frames[:, :, :, 2, 2], atol=1e-5, rtol=0)
    red45 = turned[1, 0, :, 1, 1]
    assert red45[0] > red45[1] > red45[2]  # 45 degrees: orange, between red and yellow
    assert torch.equal(turned[1, 0], turned[1, 1])  # one angle for every frame of a sequence
    with pytest.raises(ValueError, match="one angle per sequence"):
        jitter_hue(frames, torch.zeros(3))
    with pytest.raises(ConfigError, match="hue_jitter_deg"):
        VPCConfig.from_preset("tiny", hue_jitter_deg=120.0)


def test_with_hue_jitter_the_network_sees_turned_frames_and_the_encoder_the_recorded_ones(data, tmp_path,
                                                                                           monkeypatch):
    """Training with hue_jitter_deg: the vision stream's targets are the jittered frames (not the
    recorded ones), the intention's encoder reads the recorded frames, and a second run with the
    same seed draws the same angles (the loss history repeats)."""
    from vpc.model.network import VPCNetwork

    seen = []
    forward = VPCNetwork.forward
    monkeypatch.setattr(VPCNetwork, "forward", lambda self, f, m, i, lay, t, c, enc=None, roles=None:
                        seen.append((f.detach().clone(), None if enc is None else enc.clone()))
                        or forward(self, f, m, i, lay, t, c, enc, roles))
    cfg = VPCConfig.from_preset("tiny", hue_jitter_deg=90.0, batch_size=4)
    first = train(data, tmp_path / "a", cfg, epochs=1, progress=False)
    frames, recorded = seen[0]
    truth = vpc.frames_to_tensor(data.images)
    assert recorded is not None and any(torch.equal(recorded[0], t) for t in truth)
    assert not any(torch.allclose(frames[0], t, atol=1e-3) for t in truth)
    second = train(data, tmp_path / "b", cfg, epochs=1, progress=False)
    assert first.metrics[0]["loss"] == pytest.approx(second.metrics[0]["loss"], rel=1e-6)


def test_role_inference_reads_places_without_the_goal_and_gives_them_the_demonstrations_roles(data, tmp_path):
    """role_inference: the keypoint encoder ignores the goal frame; the layout read-out learns
    block-ordered places; training hands the places to the roles by each sequence's goal order
    (so the motion is trained on role-ordered places); every plan chooses its role order
    (Protocol.role_orders is on), and a config that cannot infer its roles is one error."""
    from vpc.model.layout import ROLE_ORDERS, role_order_index
    from vpc.training.loop import role_order_targets

    assert ROLE_ORDERS[role_order_index("GBR")] == (1, 2, 0) and role_order_index("RGB") == 0
    cfg = VPCConfig.from_preset("tiny", encoder="keypoints", layout_weight=1.0, role_inference=True,
                                layout_pretrain_steps=5, batch_size=4)
    model = _model(data, **{k: getattr(cfg, k) for k in ("encoder", "layout_weight", "role_inference")})
    frames, motor, idx = _batch(model, data)
    Tg = model.config.prefix_len
    with torch.no_grad():
        a = model.intention_start(frames[:, :Tg], motor[:, :Tg], frames[:, -1]).mu
        b = model.intention_start(frames[:, :Tg], motor[:, :Tg], torch.zeros_like(frames[:, -1])).mu
    torch.testing.assert_close(a, b)  # the goal frame is not read
    lay = layout_targets(model, data)
    np.testing.assert_allclose(lay.numpy(), data.blocks0[:, :, :2], atol=1e-6)  # block order, R G B
    roles = role_order_targets(model, data)
    assert [ROLE_ORDERS[int(r)] for r in roles] == [tuple("RGB".index(c) for c in g) for g in data.goals]
    with pytest.raises(vpc.errors.ModelInputError, match="role_order"):
        model(frames, motor, idx, lay[:2])
    losses = model(frames, motor, idx, lay[:2], role_order=roles[:2])
    assert torch.isfinite(losses.loss)
    run = train(data, tmp_path / "r", cfg, epochs=1, progress=False)
    plans = vpc.plan_batch(run.model.eval(), data.images[:2], data.joints[:2], data.images[:2, -1], epochs=0)
    assert all("role_order" in p.protocol for p in plans)
    with pytest.raises(ConfigError, match="role_inference needs"):
        VPCConfig.from_preset("tiny", encoder="conv", role_inference=True)


def test_the_role_orders_pass_their_gradient_to_the_intention_only(data):
    """LayoutHead.role_orders is differentiable in mu and leaves the read-out's weights to L_b."""
    model = _model(data, layout_weight=1.0)
    mu = torch.randn(2, model.config.s0_dim, requires_grad=True)
    model.layout.role_orders(mu)[:, 3].sum().backward()
    assert mu.grad is not None and mu.grad.abs().sum() > 0
    assert model.layout.linear.weight.grad is None and model.layout.linear.bias.grad is None


def test_an_encoder_of_places_gives_the_roles_exactly_the_permuted_places(data, tmp_path):
    """encoder='places': the intention is a function of the block-ordered places P alone (and
    the prefix joints), so a role order re-encodes the permuted places: order pi of a scene is
    the identity of a scene whose blocks stand at P[pi]. Training passes through it, L_b reads P
    as well as s0 (the warm start included), planning picks among the six re-encodings, and the
    encoder needs role_inference."""
    from vpc.model.layout import ROLE_ORDERS
    from vpc.model.place_encoder import PlaceEncoder
    from vpc.training.loop import role_order_targets

    cfg = VPCConfig.from_preset("tiny", encoder="places", layout_weight=1.0, role_inference=True,
                                layout_pretrain_steps=5, batch_size=4)
    model = _model(data, **{k: getattr(cfg, k) for k in ("encoder", "layout_weight", "role_inference")})
    enc = model.intention.encoder
    assert isinstance(enc, PlaceEncoder)
    torch.nn.init.normal_(enc.mlp[-1].weight, std=0.1)  # a trained-like map, not the zero start
    frames, motor, idx = _batch(model, data)
    Tg = model.config.prefix_len
    last, goal = frames[:, Tg - 1], frames[:, -1]
    with torch.no_grad():
        q = model.intention_start(frames[:, :Tg], motor[:, :Tg], goal)
        all6 = model.role_orders(q, last, goal, motor[:, :Tg])  # (2, 6, S)
        torch.testing.assert_close(all6[:, 0], q.mu)  # the identity first: the encoder's own intention
        o = ROLE_ORDERS.index((2, 0, 1))
        P = enc.places(last)[:, list(ROLE_ORDERS[o])]  # the blocks' places given out by that order
        h = enc.mlp(torch.cat([P.flatten(1), motor[:, :Tg].flatten(1)], -1))
        torch.testing.assert_close(all6[:, o], h.chunk(2, -1)[0])
        assert not torch.allclose(all6[:, o], all6[:, 0])
    lay = layout_targets(model, data)
    roles = role_order_targets(model, data)
    lb_s0 = model.layout.loss(q.mu, lay[:2])
    with torch.no_grad():
        lb = model.layout_loss(q.mu, last, lay[:2])
    assert torch.all(lb > lb_s0)  # P's error is added to the read-out's
    losses = model(frames, motor, idx, lay[:2], role_order=roles[:2])
    losses.loss.backward()
    assert enc.read.weight.grad is not None and enc.read.weight.grad.abs().sum() > 0
    run = train(data, tmp_path / "p", cfg, epochs=1, progress=False)
    plans = vpc.plan_batch(run.model.eval(), data.images[:2], data.joints[:2], data.images[:2, -1], epochs=0)
    assert all(p.protocol["role_order"] in [list(r) for r in ROLE_ORDERS] for p in plans)
    with pytest.raises(ConfigError, match="needs role_inference"):
        VPCConfig.from_preset("tiny", encoder="places")
