"""The sub-pixel deconvolution computes the paper's transposed convolution exactly."""

import pytest
import torch
import torch.nn.functional as F

from vpc.model.deconv import Deconv


@pytest.mark.parametrize("c_in,c_out,size,bias", [(4, 5, 16, True), (8, 16, 8, False), (3, 1, 5, True)])
def test_subpixel_matches_transposed_convolution(c_in, c_out, size, bias):
    torch.manual_seed(0)
    layer = Deconv(c_in, c_out, 6, stride=2, padding=2, bias=bias)
    x = torch.randn(3, c_in, size, size, requires_grad=True)
    y = layer(x)
    ref = F.conv_transpose2d(x, layer.weight, layer.bias, stride=2, padding=2)
    assert y.shape == (3, c_out, 2 * size, 2 * size)
    torch.testing.assert_close(y, ref, atol=1e-5, rtol=1e-5)
    # gradients w.r.t. the input and the (ConvTranspose2d-shaped) weight agree too
    g = torch.randn_like(y)
    gx, gw = torch.autograd.grad(y, (x, layer.weight), g)
    rx, rw = torch.autograd.grad(ref, (x, layer.weight), g)
    torch.testing.assert_close(gx, rx, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(gw, rw, atol=1e-4, rtol=1e-4)


def test_other_geometries_fall_back():
    layer = Deconv(2, 3, 4, stride=2, padding=1)
    x = torch.randn(1, 2, 5, 5)
    torch.testing.assert_close(layer(x), F.conv_transpose2d(x, layer.weight, layer.bias, stride=2, padding=1))


def test_state_dict_is_conv_transpose_shaped():
    layer = Deconv(4, 5, 6, stride=2, padding=2)
    assert layer.state_dict()["weight"].shape == (4, 5, 6, 6)
    plain = torch.nn.ConvTranspose2d(4, 5, 6, stride=2, padding=2)
    layer.load_state_dict(plain.state_dict())
    x = torch.randn(2, 4, 7, 7)
    torch.testing.assert_close(layer(x), plain(x), atol=1e-5, rtol=1e-5)


def test_frozen_weights_are_rearranged_once_and_follow_every_change():
    """Planning freezes the weights: the sub-pixel weights are cached, yet an in-place change of
    the parameters (an optimiser step, load_state_dict) is seen at the next call."""
    torch.manual_seed(0)
    layer = Deconv(4, 5, 6, stride=2, padding=2)
    x = torch.randn(2, 4, 7, 7)
    ref = lambda: F.conv_transpose2d(x, layer.weight, layer.bias, stride=2, padding=2)  # noqa: E731
    with torch.no_grad():
        first = layer(x)
        cached = layer._phase_cache[1][0]
        layer(x)
        assert layer._phase_cache[1][0] is cached  # reused, not rebuilt
        torch.testing.assert_close(first, ref(), atol=1e-5, rtol=1e-5)
        layer.weight.mul_(-2.0)  # in place, as an optimiser step
        torch.testing.assert_close(layer(x), ref(), atol=1e-5, rtol=1e-5)
        layer.bias.add_(1.0)
        torch.testing.assert_close(layer(x), ref(), atol=1e-5, rtol=1e-5)
    layer.load_state_dict(torch.nn.ConvTranspose2d(4, 5, 6, stride=2, padding=2).state_dict())
    with torch.no_grad():
        torch.testing.assert_close(layer(x), ref(), atol=1e-5, rtol=1e-5)
    # frozen weights, input with a gradient (the planner's case): the input's gradient is exact
    layer.requires_grad_(False)
    xg = x.clone().requires_grad_(True)
    g = torch.randn(2, 5, 14, 14)
    (gx,) = torch.autograd.grad(layer(xg), xg, g)
    (rx,) = torch.autograd.grad(F.conv_transpose2d(xg, layer.weight, layer.bias, stride=2, padding=2), xg, g)
    torch.testing.assert_close(gx, rx, atol=1e-4, rtol=1e-4)
    # trainable weights: no cache, the weight's gradient flows through the re-arrangement
    layer.requires_grad_(True)
    (gw,) = torch.autograd.grad(layer(x), layer.weight, g)
    (rw,) = torch.autograd.grad(ref(), layer.weight, g)
    torch.testing.assert_close(gw, rw, atol=1e-4, rtol=1e-4)
