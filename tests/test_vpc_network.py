"""The network: the paper's layer sizes, ablation flags, batched intentions, the observed prefix."""

import math

import numpy as np
import pytest
import torch

import vpc
from vpc.config import PAPER_RECIPE, VPCConfig
from vpc.model.network import VPCNetwork
from vpc.synthetic import write_synthetic_dataset


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def build(preset="tiny", n=3, T=8, **kw):
    torch.manual_seed(0)
    cfg = VPCConfig.from_preset(preset, **{**PAPER_RECIPE, "intention": "free", **kw})  # the paper's intention
    return VPCNetwork.for_data(cfg, np.random.default_rng(0).normal(size=(n, T, 8)).astype(np.float32))


def data(model, B=2, T=8, seed=1):
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(B, T, 3, 64, 64, generator=g) * 2 - 1
    motor = model.encode_joints(torch.randn(B, T, 8, generator=g))
    return frames, motor


def shape(m):
    return tuple(m.weight.shape)


def test_paper_preset_has_the_paper_layer_sizes_and_runs():
    model = build("paper")
    cfg = model.config
    assert cfg.visual_channels == (16, 32, 64) and cfg.motor_units == (512, 256, 128)
    assert cfg.integration_units == 512 and cfg.head_hidden == 256
    for stream in (model.dorsal, model.ventral):
        v, m = stream.visual, stream.motor
        assert stream.sizes == [16, 8, 4]
        # bottom-up conv 5x5 stride 2 pad 2 into 4 gates x C maps; input: image + read memory (6)
        assert [shape(c.bottom_up) for c in v] == [(64, 6, 5, 5), (128, 16, 5, 5), (256, 32, 5, 5)]
        assert all(c.bottom_up.stride == (2, 2) and c.bottom_up.padding == (2, 2) for c in v)
        # top-down deconv 6x6 stride 2 pad 2 from the layer above; none on the top layer
        assert [shape(c.top_down) for c in v[:2]] == [(32, 64, 6, 6), (64, 128, 6, 6)] and v[2].top_down is None
        assert all(c.top_down.stride == (2, 2) and c.top_down.padding == (2, 2) for c in v[:2])
        # lateral motor -> full feature map (kernel = map size); top layer also gets a_{t-1} (512)
        assert [shape(c.dense) for c in v] == [(4 * 16 * 16 * 16, 512), (4 * 32 * 8 * 8, 256), (4 * 64 * 4 * 4, 128 + 512)]
        # motor LSTMs 512/256/128: bottom-up + lateral (flattened map) + top-down
        assert [tuple(c.weight_hh.shape) for c in m] == [(2048, 512), (1024, 256), (512, 128)]
        assert [tuple(c.weight_ih.shape) for c in m] == [
            (2048, 80 + 16 * 16 * 16 + 256), (1024, 512 + 32 * 8 * 8 + 128), (512, 256 + 64 * 4 * 4 + 512)]
    assert shape(model.dorsal.image_head) == (16, 5, 6, 6)  # pv (3) + g_f + g_b
    assert shape(model.ventral.image_head) == (16, 4, 6, 6)  # cv (3) + g_w
    assert tuple(model.integration.cell.weight_hh.shape) == (2048, 512)
    assert tuple(model.integration.cell.weight_ih.shape) == (2048, 2 * (64 * 4 * 4 + 128))
    for head, out in ((model.attention_head, 3), (model.motor_head, 80)):
        lin1, norm, _, lin2 = head.net
        assert shape(lin1) == (256, 1024) and tuple(norm.normalized_shape) == (256,) and shape(lin2) == (out, 256)
    frames, motor = data(model, B=1, T=3)
    with torch.no_grad():
        ro = model.rollout(torch.zeros(1, cfg.s0_dim), 3, frames[:, :1], motor[:, :1])
    assert ro.frame.shape == (1, 3, 3, 64, 64) and ro.central.shape == (1, 3, 3, 32, 32)
    assert ro.background.shape == (1, 3, 3, 64, 64) and ro.attention.shape == (1, 3, 3)
    assert ro.motor_probs.shape == (1, 3, 8, 10) and torch.allclose(ro.motor_probs.sum(-1), torch.ones(1, 3, 8))
    assert 60e6 < model.num_parameters() < 70e6


def test_attention_stays_inside_the_image():
    model = build()
    with torch.no_grad():
        for p in model.attention_head.parameters():
            p.normal_(0, 3)
        ro = model.rollout(torch.randn(16, model.config.s0_dim), 4)
    s, tx, ty = ro.attention.unbind(-1)
    assert (s >= model.config.min_zoom - 1e-6).all() and (s <= 1).all()
    assert (tx.abs() <= 1 - s + 1e-6).all() and (ty.abs() <= 1 - s + 1e-6).all()


def test_no_background_memory_has_no_memory_path():
    model = build(background_memory=False)
    assert model.prediction.memory is None
    assert shape(model.dorsal.image_head) == (4, 3, 6, 6)  # pv only: no g_f, no g_b
    for stream in (model.dorsal, model.ventral):
        assert stream.visual[0].bottom_up.in_channels == 3  # no read-memory input
    frames, motor = data(model)
    ro = model.training_rollout(torch.zeros(2, model.config.s0_dim), frames, motor)
    assert ro.background is None and ro.read_memory is None and ro.foreground is None
    full = build()
    assert full.prediction.memory is not None and full.dorsal.visual[0].bottom_up.in_channels == 6
    assert full.num_parameters() > model.num_parameters()


def test_observed_memory_init_reads_the_first_observed_frame():
    """memory_init="observed": bg_0 is the first observed frame, so the first read memory is
    (1 - g_f) * frame_0 and a closed foreground gate shows the scene's own colours; without a
    prefix, and with the paper's "grey", bg_0 stays 0."""
    assert VPCConfig().memory_init == "observed" and PAPER_RECIPE["memory_init"] == "grey"
    model = build(memory_init="observed")
    frames, motor = data(model, B=1)
    s0 = torch.randn(3, model.config.s0_dim)
    with torch.no_grad():
        ro = model.rollout(s0, 4, frames[:, :2], motor[:, :2])
        bg0 = frames[:, 0].expand(3, -1, -1, -1)
        assert torch.allclose(ro.read_memory[:, 0], (1 - ro.foreground[:, 0]) * bg0, atol=1e-6)
        free = model.rollout(s0, 4)  # no prefix: grey
        assert free.read_memory[:, 0].abs().max() == 0
        grey = build()  # the paper's recipe
        assert grey.config.memory_init == "grey"
        g = grey.rollout(s0, 4, frames[:, :2], motor[:, :2])
        assert g.read_memory[:, 0].abs().max() == 0
    with pytest.raises(Exception, match="memory_init must be 'grey' or 'observed'"):
        build(memory_init="first")


def _weighted_against_plain(plain, weighted, frames, motor, w):
    """Both networks' losses on the same draw, after checking that the reported L_v is the same,
    and the excess that per-pixel weights ``w`` should add to the plain objective."""
    torch.manual_seed(3)
    a = plain(frames, motor, torch.tensor([0, 1]))
    torch.manual_seed(3)
    b = weighted(frames, motor, torch.tensor([0, 1]))
    assert torch.allclose(a.vision, b.vision)
    with torch.no_grad():
        torch.manual_seed(3)
        s0 = plain.intention.sample(plain.posterior(frames, motor, torch.tensor([0, 1])))
        ro = plain.training_rollout(s0, frames, motor)
        err = (ro.frame - frames) ** 2 + (ro.peripheral - frames) ** 2
        expect = ((w - 1) * err)[:, plain.loss_start:].sum((1, 2, 3, 4)).mean()
    return a, b, expect


def test_the_colour_weight_counts_the_block_pixels_more_and_reports_the_plain_vision_loss():
    """vision_colour_weight: saturated target pixels (the blocks) weigh 1 + lambda_c, grey and
    beige ones 1; the objective grows by exactly the weighted excess on those pixels, while the
    reported L_v (and everything else) is the unweighted one, as with lambda_c = 0 (the paper)."""
    from vpc.model.pixel_weight import colour_weights

    px = torch.tensor([[1.0, -1.0, -1.0], [0.0, 0.0, 0.0], [0.7, 0.5, 0.2], [0.45, -0.3, -0.3]])  # red, grey, beige, half-way
    w = colour_weights(px.T.reshape(3, 1, 4), 20.0).flatten()
    assert w.tolist() == pytest.approx([21.0, 1.0, 1.0, 11.0])
    assert PAPER_RECIPE["vision_colour_weight"] == 0 and VPCConfig().vision_colour_weight == 0
    plain, weighted = build(), build(vision_colour_weight=20.0)
    frames, motor = data(plain)
    frames[:, :, :, :8, :8] = torch.tensor([1.0, -1.0, -1.0]).view(3, 1, 1)  # a red block in the target
    a, b, expect = _weighted_against_plain(plain, weighted, frames, motor, colour_weights(frames, 20.0))
    assert torch.allclose(a.motor, b.motor)
    assert (b.loss - a.loss).item() == pytest.approx(expect.item(), rel=1e-4) and expect > 0
    with pytest.raises(Exception, match="vision_colour_weight >= 0"):
        build(vision_colour_weight=-1.0)
    # the weight passed in (training's schedule) overrides the config's: 0 is the plain loss
    torch.manual_seed(3)
    c = weighted(frames, motor, torch.tensor([0, 1]), colour_weight=0.0)
    assert torch.allclose(c.loss, a.loss)


def test_the_change_weight_counts_the_block_pixels_that_moved_since_the_last_step():
    """vision_change_weight: a red pixel that was beige a step before weighs 1 + lambda_d, a red
    pixel that stayed, a grey pixel that changed and every pixel of the first frame weigh 1; the
    objective grows by exactly that excess on the changed block pixels, L_v reported unweighted."""
    from vpc.model.pixel_weight import change_weights

    red, beige, grey = torch.tensor([1.0, -1.0, -1.0]), torch.tensor([0.7, 0.5, 0.2]), torch.tensor([0.0, 0.0, 0.0])
    seq = torch.stack([torch.stack([beige, red, beige]), torch.stack([red, red, grey])])  # (T=2, 3 px, C)
    w = change_weights(seq.permute(0, 2, 1).reshape(1, 2, 3, 1, 3), 10.0).reshape(2, 3)
    assert w.flatten().tolist() == pytest.approx([1, 1, 1, 11, 1, 1])
    with pytest.raises(ValueError, match="change weight must be >= 0"):
        change_weights(seq.permute(0, 2, 1).reshape(1, 2, 3, 1, 3), -1.0)
    plain, weighted = build(), build(vision_change_weight=10.0)
    frames, motor = data(plain)
    frames[:, 2:, :, :8, :8] = red.view(3, 1, 1)  # a red block appears at step 2: it moved there
    a, b, expect = _weighted_against_plain(plain, weighted, frames, motor, change_weights(frames, 10.0))
    assert (b.loss - a.loss).item() == pytest.approx(expect.item(), rel=1e-4) and expect > 0


def test_the_colour_weight_starts_after_its_epochs(tmp_path):
    """vision_colour_after_epochs: epochs 0..N-1 train on the unweighted vision loss, the weight
    applies from epoch N (the metrics say which weight each epoch used)."""
    cfg = vpc.VPCConfig.from_preset("tiny", vision_colour_weight=20.0, vision_colour_after_epochs=2)
    assert [cfg.colour_weight_at(e) for e in (0, 1, 2, 9)] == [0.0, 0.0, 20.0, 20.0]
    assert vpc.VPCConfig.from_preset("tiny", vision_colour_weight=5.0).colour_weight_at(0) == 5.0
    assert vpc.VPCConfig.from_preset("shipped").colour_weight_at(129) == 0.0
    data = write_synthetic_dataset(tmp_path / "d.h5", n_episodes=2, T=8, image_size=32, seed=0)
    r = vpc.train(data, tmp_path / "run", cfg.replace(image_size=32, view_size=16, batch_size=2), 3,
                  progress=False)
    assert [row["colour_weight"] for row in r.metrics] == [0.0, 0.0, 20.0]
    with pytest.raises(Exception, match="vision_colour_after_epochs >= 0"):
        build(vision_colour_after_epochs=-1)


def test_a_batch_of_intentions_equals_one_rollout_per_intention():
    model = build()
    frames, motor = data(model, B=1)
    s0 = torch.randn(5, model.config.s0_dim)
    Tg = model.config.prefix_len
    with torch.no_grad():
        batched = model.rollout(s0, 8, frames[:, :Tg], motor[:, :Tg])  # prefix of batch 1, broadcast
        for i in range(5):
            one = model.rollout(s0[i : i + 1], 8, frames[:, :Tg], motor[:, :Tg])
            assert torch.allclose(batched.frame[i : i + 1], one.frame, atol=1e-5)
            assert torch.allclose(batched.motor_logp[i : i + 1], one.motor_logp, atol=1e-5)
    best = batched[2]
    assert best.frame.shape == (8, 3, 64, 64)
    vision, motor_kl = model.step_losses(batched, frames, motor)
    assert vision.shape == (5, 8) and motor_kl.shape == (5, 8)


def test_observed_prefix_is_the_input_and_changes_the_prediction():
    model = build(observe_prefix=True)
    Tg = model.config.prefix_len
    frames, motor = data(model, B=1)
    s0 = torch.randn(1, model.config.s0_dim)
    other = frames.clone()
    other[:, :Tg, :, 20:40, 20:40] = 1.0  # a white square in the observed frames
    with torch.no_grad():
        a = model.generate(s0, 8, frames[:, :Tg], motor[:, :Tg])
        b = model.generate(s0, 8, other[:, :Tg], motor[:, :Tg])
        teach = model.training_rollout(s0, frames, motor)
    assert torch.equal(a.inputs[:, :Tg], frames[:, :Tg]) and torch.equal(teach.inputs[:, :Tg], frames[:, :Tg])
    assert torch.equal(a.input_motor[:, :Tg], motor[:, :Tg])
    # after the prefix: closed loop on the model's own prediction ...
    assert torch.equal(a.inputs[:, Tg:], a.frame[:, Tg:-1])
    # ... which depends on what was observed
    assert (a.frame[:, Tg:] - b.frame[:, Tg:]).abs().max() > 1e-3
    assert (a.motor_logp[:, Tg:] - b.motor_logp[:, Tg:]).abs().max() > 1e-6
    assert model.loss_start == 1


def test_without_observe_prefix_the_target_reaches_the_input_only_through_the_blend():
    model = build(observe_prefix=False)
    Tg = model.config.prefix_len
    frames, motor = data(model, B=1)
    s0 = torch.randn(1, model.config.s0_dim)
    with torch.no_grad():
        ro = model.training_rollout(s0, frames, motor)
        blend = 0.9 * ro.frame[:, :-1] + 0.1 * frames[:, :-1]
        assert torch.allclose(ro.inputs, blend, atol=1e-6)  # every step, t < Tg included
        assert torch.allclose(ro.input_motor, 0.9 * ro.motor_probs[:, :-1] + 0.1 * motor[:, :-1], atol=1e-6)
        # the first step's prediction comes from s0 alone, so a changed first frame moves the
        # input by exactly 0.1 of the change
        other = frames.clone()
        other[:, 0] = -frames[:, 0]
        ro2 = model.training_rollout(s0, other, motor)
        assert torch.allclose(ro2.inputs[:, 0] - ro.inputs[:, 0], 0.1 * (other[:, 0] - frames[:, 0]), atol=1e-6)
        # planning-style generation ignores the observed frames altogether (paper-exact)
        g1 = model.generate(s0, 8, frames[:, :Tg], motor[:, :Tg])
        g2 = model.generate(s0, 8, other[:, :Tg], motor[:, :Tg])
        assert torch.equal(g1.frame, g2.frame)
    assert model.loss_start == 0


def test_training_loss_is_the_sum_of_its_terms_and_backpropagates():
    model = build(beta=0.5)
    frames, motor = data(model)
    losses = model(frames, motor, torch.tensor([0, 2]))
    assert torch.allclose(losses.loss, losses.vision + losses.motor + 0.5 * losses.kl)
    losses.loss.backward()
    no_grad = [n for n, p in model.named_parameters() if p.grad is None]
    assert no_grad == [], no_grad
    post = model.intention.posterior_mu.grad
    assert post[1].abs().sum() == 0 and post[0].abs().sum() > 0  # only the batch's posteriors


def test_step_losses_by_hand():
    model = build()
    frames, motor = data(model, B=1)
    with torch.no_grad():
        ro = model.training_rollout(torch.zeros(1, model.config.s0_dim), frames, motor)
        vision, motor_kl = model.step_losses(ro, frames, motor)
    t = 3
    lv = ((ro.frame[0, t] - frames[0, t]) ** 2).sum() + ((ro.peripheral[0, t] - frames[0, t]) ** 2).sum()
    p, logq = motor[0, t], ro.motor_logp[0, t]
    lm = (p * (p.log() - logq)).sum()
    assert torch.allclose(vision[0, t], lv, rtol=1e-5) and torch.allclose(motor_kl[0, t], lm, rtol=1e-4)


def test_keep_steps_keeps_exactly_those_steps_of_the_full_rollout():
    model = build()
    frames, motor = data(model, B=3)
    s0 = torch.randn(3, model.config.s0_dim)
    with torch.no_grad():
        full = model.rollout(s0, 8, frames[:, :3], motor[:, :3])
        kept = model.rollout(s0, 8, frames[:, :3], motor[:, :3], record=("frame", "motor_logp"), keep_steps=[7, 1, 2])
    assert kept.frame.shape[1] == 3 and kept.peripheral is None
    torch.testing.assert_close(kept.frame, full.frame[:, [1, 2, 7]])
    torch.testing.assert_close(kept.motor_logp, full.motor_logp[:, [1, 2, 7]])
    with pytest.raises(ValueError, match="keep_steps"):
        model.rollout(s0, 8, keep_steps=[8], record=("frame",))
    with pytest.raises(ValueError, match="inputs"):
        model.rollout(s0, 8, keep_steps=[1])  # record=None would include the inputs


def test_max_zoom_bounds_the_window_and_a_config_with_it_below_min_zoom_is_refused():
    """The head maps its raw scale into [min_zoom, max_zoom] (saturated raw outputs reach the
    bounds, not beyond); it starts centred at min(0.5, the middle of the range)."""
    from vpc.errors import ConfigError
    from vpc.model.heads import AttentionHead

    head = AttentionHead(4, 8, min_zoom=0.2, max_zoom=0.3)
    a = torch.tensor([[-50.0, 50.0, -50.0], [50.0, 0.0, 0.0]])
    s, tx, ty = head.constrain(a).unbind(-1)
    assert s.tolist() == pytest.approx([0.2, 0.3]) and tx[0] == pytest.approx(0.8) and ty[0] == pytest.approx(-0.8)
    with torch.no_grad():  # the output bias: the window before any input moves it
        start = head.constrain(head.net[-1].bias[None])[0]
        default = AttentionHead(4, 8, min_zoom=0.25)  # max_zoom 1: as every run before the field
        start_default = default.constrain(default.net[-1].bias[None])[0]
    assert start.tolist() == pytest.approx([0.25, 0.0, 0.0], abs=1e-6)
    assert start_default.tolist() == pytest.approx([0.5, 0.0, 0.0], abs=1e-6)
    with pytest.raises(ConfigError, match="need min_zoom <= max_zoom"):
        VPCConfig.from_preset("tiny", min_zoom=0.4, max_zoom=0.3)


def test_a_linear_place_passes_the_raw_output_where_tanh_saturates():
    """At a raw place of 3 the tanh window sits at the border with ~1 % of the gradient; the
    linear one moves past it with the full (1 - s) gradient."""
    from vpc.errors import ConfigError
    from vpc.model.heads import AttentionHead

    for place, border, grad in (("tanh", 0.5 * math.tanh(3.0), 0.5 * (1 - math.tanh(3.0) ** 2)), ("linear", 1.5, 0.5)):
        head = AttentionHead(4, 8, min_zoom=0.5, max_zoom=0.5, place=place)
        a = torch.tensor([[0.0, 3.0, 0.0]], requires_grad=True)
        alpha = head.constrain(a)
        alpha[0, 1].backward()
        assert alpha[0, 1].item() == pytest.approx(border, rel=1e-5) and a.grad[0, 1].item() == pytest.approx(grad, rel=1e-4)
    with pytest.raises(ConfigError, match="attention_place must be 'tanh' or 'linear'"):
        VPCConfig.from_preset("tiny", attention_place="sigmoid")


def test_the_central_term_is_the_central_images_error_in_its_window_and_adds_to_the_loss():
    """L_g is zero for a central image equal to the target's glimpse and the summed squared
    difference otherwise; with central_weight > 0 the objective is the paper's plus w L_g (the
    same draw), the reported terms unchanged, and the term trains the ventral stream."""
    from vpc.model.stn import stn_read

    frames = torch.rand(2, 3, 3, 16, 16, generator=torch.Generator().manual_seed(0)) * 2 - 1
    alpha = torch.tensor([0.5, 0.2, -0.3]).expand(2, 3, 3)
    glimpse = stn_read(frames.flatten(0, 1), alpha.flatten(0, 1), 8).reshape(2, 3, 3, 8, 8)
    assert VPCNetwork.central_errors(glimpse, alpha, frames).abs().max() < 1e-9
    off = VPCNetwork.central_errors(glimpse + 0.5, alpha, frames)
    assert off.shape == (2, 3) and torch.allclose(off, torch.full((2, 3), 0.25 * 3 * 64))

    paper, central = build(), build(central_weight=2.0)
    central.load_state_dict(paper.state_dict())
    x, m = data(paper)
    idx = torch.tensor([0, 1])
    torch.manual_seed(5)
    a = paper(x, m, idx)
    torch.manual_seed(5)
    b = central(x, m, idx)
    assert a.central is None and b.central is not None and b.central > 0
    assert torch.allclose(b.loss, a.loss + 2.0 * b.central) and torch.equal(a.vision, b.vision)
    b.central.backward()
    grads = [p.grad for p in central.ventral.parameters() if p.grad is not None]
    assert grads and any(g.abs().sum() > 0 for g in grads)


def test_the_central_term_moves_the_window_only_when_asked():
    """central_moves_window False (the default): L_g's target glimpse is read at a detached place,
    so the term sends no gradient to alpha; True: it does (runs of format <= 9)."""
    frames = torch.rand(1, 2, 3, 16, 16, generator=torch.Generator().manual_seed(1)) * 2 - 1
    central = torch.zeros(1, 2, 3, 8, 8, requires_grad=True)
    grads = []
    for moves in (False, True):
        alpha = torch.tensor([0.5, 0.2, -0.3]).repeat(1, 2, 1).requires_grad_(True)
        VPCNetwork.central_errors(central, alpha, frames, moves_window=moves).sum().backward()
        grads.append(alpha.grad)
    assert grads[0] is None or grads[0].abs().max() == 0
    assert grads[1] is not None and grads[1].abs().max() > 0
    assert VPCConfig.from_preset("tiny").central_moves_window is False
