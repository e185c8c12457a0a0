"""Visual prediction module and background memory (paper eqs. 13-16) with hand-set masks."""

import pytest
import torch

from vpc.model.memory import BackgroundMemory, VisualPredictionModule
from vpc.model.stn import window_mask


pytestmark = pytest.mark.usefixtures("one_torch_thread")


B, V, H = 2, 32, 64
ALPHA = torch.tensor([[0.5, 0.0, 0.0]] * B)  # central window = the middle 32 x 32 pixels
NO_WRITE = torch.zeros(B, 1, V, V)


def block(r0, r1, c0, c1, size=V):
    """1 inside rows r0:r1, cols c0:c1 of a (B, 1, size, size) mask."""
    m = torch.zeros(B, 1, size, size)
    m[..., r0:r1, c0:c1] = 1
    return m


def const(value):
    return torch.full((B, 3, V, V), float(value))


@pytest.fixture
def vpm():
    return VisualPredictionModule(H, background_memory=True)


def test_foreground_gate_zero_shows_the_memory(vpm):
    bg = torch.rand(B, 3, H, H) * 2 - 1
    out = vpm(const(0.7), const(-0.2), NO_WRITE, ALPHA, g_f=torch.zeros(B, 1, V, V), g_b=torch.rand(B, 1, V, V), bg=bg)
    assert torch.allclose(out.frame, bg)
    assert torch.allclose(out.read, bg)


def test_foreground_gate_one_shows_the_write_image(vpm):
    bg = torch.rand(B, 3, H, H)
    out = vpm(const(0.7), const(-0.2), NO_WRITE, ALPHA, g_f=torch.ones(B, 1, V, V), g_b=torch.zeros(B, 1, V, V), bg=bg)
    assert torch.allclose(out.frame, torch.full_like(bg, 0.7))
    assert out.read.abs().max() == 0


def test_memory_gate_zero_keeps_the_memory(vpm):
    bg = torch.rand(B, 3, H, H)
    out = vpm(torch.rand(B, 3, V, V), torch.rand(B, 3, V, V), torch.rand(B, 1, V, V), ALPHA,
              g_f=torch.rand(B, 1, V, V), g_b=torch.zeros(B, 1, V, V), bg=bg)
    assert torch.equal(out.background, bg)


def test_central_write_goes_into_the_attention_window(vpm):
    out = vpm(const(-0.5), const(0.9), torch.ones(B, 1, V, V), ALPHA,
              g_f=torch.ones(B, 1, V, V), g_b=torch.zeros(B, 1, V, V), bg=torch.zeros(B, 3, H, H))
    inside = window_mask(ALPHA, H).bool().expand(-1, 3, -1, -1)
    assert torch.allclose(out.write[inside], torch.tensor(0.9))
    assert torch.allclose(out.write[~inside], torch.tensor(-0.5))


def test_occluded_memory_comes_back_when_the_occluder_leaves(vpm):
    region = block(8, 16, 8, 16)  # in view pixels; rows/cols 16:32 of the image
    interior = block(18, 30, 18, 30, H).bool().expand(-1, 3, -1, -1)  # away from bilinear edges
    bg = torch.zeros(B, 3, H, H)
    # t1: the block (colour 0.8) is seen and written to memory
    s1 = vpm(const(0.8), const(0), NO_WRITE, ALPHA, g_f=region, g_b=region, bg=bg)
    assert torch.allclose(s1.frame[interior], torch.tensor(0.8))
    # t2: the arm (colour -0.6) covers it; the memory gate stays shut
    s2 = vpm(const(-0.6), const(0), NO_WRITE, ALPHA, g_f=region, g_b=torch.zeros(B, 1, V, V), bg=s1.background)
    assert torch.allclose(s2.frame[interior], torch.tensor(-0.6))
    # t3: the arm has left (no foreground): the block is back, from memory
    s3 = vpm(const(-0.6), const(0), NO_WRITE, ALPHA, g_f=torch.zeros(B, 1, V, V), g_b=torch.zeros(B, 1, V, V),
             bg=s2.background)
    assert torch.allclose(s3.frame[interior], torch.tensor(0.8))
    # without the memory the block would be lost: the same three steps without bg
    no_mem = VisualPredictionModule(H, background_memory=False)
    assert torch.allclose(no_mem(const(-0.6), const(0), NO_WRITE, ALPHA).frame[interior], torch.tensor(-0.6))


def test_memory_equations():
    bg, w, g = torch.rand(2, 3, 4, 4), torch.rand(2, 3, 4, 4), torch.rand(2, 1, 4, 4)
    assert torch.allclose(BackgroundMemory.read(bg, g), (1 - g) * bg)
    assert torch.allclose(BackgroundMemory.update(bg, g, w), (1 - g) * bg + g * w)


def test_without_memory_the_prediction_is_the_write_image():
    vpm = VisualPredictionModule(H, background_memory=False)
    assert vpm.memory is None
    g_w = torch.rand(B, 1, V, V)
    out = vpm(torch.rand(B, 3, V, V), torch.rand(B, 3, V, V), g_w, ALPHA)
    assert out.background is None and out.read is None and out.foreground is None
    assert torch.equal(out.frame, out.write)


@pytest.mark.parametrize("memory", [True, False])
def test_a_coarse_periphery_passes_no_detail_finer_than_its_resolution(memory):
    """With periphery_factor 2, a pattern that averages to zero over 2x2 view pixels does not
    reach the prediction (it does with the full-resolution periphery), while the central image
    written into the window is kept at full detail."""
    gates = dict(g_f=torch.rand(B, 1, V, V), g_b=torch.rand(B, 1, V, V), bg=torch.rand(B, 3, H, H)) if memory else {}
    pv, cv, g_w = torch.rand(B, 3, V, V), torch.rand(B, 3, V, V), torch.rand(B, 1, V, V)
    checker = 0.3 * (torch.arange(V)[:, None] + torch.arange(V)[None, :]).remainder(2).mul(2).sub(1).float()
    coarse = VisualPredictionModule(H, background_memory=memory, periphery_factor=2)
    fine = VisualPredictionModule(H, background_memory=memory)
    a, b = coarse(pv, cv, g_w, ALPHA, **gates), coarse(pv + checker, cv, g_w, ALPHA, **gates)
    assert torch.allclose(a.frame, b.frame, atol=1e-6) and torch.allclose(a.peripheral, b.peripheral, atol=1e-6)
    assert not torch.allclose(fine(pv, cv, g_w, ALPHA, **gates).frame, fine(pv + checker, cv, g_w, ALPHA, **gates).frame)
    c = coarse(pv, cv + checker, g_w, ALPHA, **gates)  # the glimpse's detail still shows
    assert not torch.allclose(a.frame, c.frame)
