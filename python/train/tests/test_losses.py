import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from pourit_train.losses import cls_loss, contrast_losses, normalized_cam, poly_lr  # noqa: E402


def _feats(vecs, h, w):
    """(B, C, h, w) from a list of per-image lists of C-vectors in row-major order."""
    return torch.tensor(np.array(vecs, dtype=np.float32).reshape(len(vecs), h, w, -1)).permute(0, 3, 1, 2).contiguous()


def test_contrast_hand_computed():
    # one positive image with 2x1 positions: position 0 fg (cam 1.0), position 1 bg (cam 0.2)
    a = [1.0, 0.0]
    b = [math.cos(1.0), math.sin(1.0)]  # cos sim with a = cos(1) = 0.5403
    f = _feats([[a, b]], 2, 1)
    cam = torch.tensor([[[[1.0], [0.2]]]])
    lp, ln, nfg, nbg = contrast_losses(f, cam, torch.tensor([1.0]))
    assert (nfg, nbg) == (1, 1)
    # fg x fg: sim(a,a) = 1 -> clamped to 0.9995
    assert float(lp) == pytest.approx(-math.log(0.9995), rel=1e-3)  # float32 log near 1
    assert float(ln) == pytest.approx(-math.log(1 - math.cos(1.0)), rel=1e-5)


def test_contrast_negative_image_all_background_and_clamp():
    a = [1.0, 0.0]
    f = _feats([[a, a], [[-1.0, 0.0], [1.0, 0.0]]], 2, 1)
    cam = torch.tensor([[[[0.9], [0.8]]], [[[1.0], [1.0]]]])
    lp, ln, nfg, nbg = contrast_losses(f, cam, torch.tensor([1.0, 0.0]))
    # image 1 is negative: its cam >= eps is ignored, all its positions are background
    assert (nfg, nbg) == (2, 2)
    # fg x bg sims: with (-1,0): -1 -> clamp 0.0005 -> -log(0.9995); with (1,0): 1 -> 0.9995 -> -log(0.0005)
    exp = (2 * -math.log(1 - 0.0005) + 2 * -math.log(1 - 0.9995)) / 4
    assert float(ln) == pytest.approx(exp, rel=1e-5)


def test_contrast_empty_and_eps():
    f = torch.randn(2, 4, 3, 3, requires_grad=True)
    cam = torch.rand(2, 1, 3, 3)
    lp, ln, nfg, _ = contrast_losses(f, cam, torch.tensor([0.0, 0.0]))
    assert nfg == 0 and float(lp) == 0 and float(ln) == 0
    (lp + ln).backward()  # still differentiable
    cam = torch.full((1, 1, 3, 3), 0.69)
    _, _, nfg, nbg = contrast_losses(torch.randn(1, 4, 3, 3), cam, torch.tensor([1.0]), eps=0.7)
    assert nfg == 0 and nbg == 9
    _, _, nfg, _ = contrast_losses(torch.randn(1, 4, 3, 3), cam, torch.tensor([1.0]), eps=0.69)
    assert nfg == 9


def test_cls_loss_and_normalized_cam():
    lg = torch.tensor([[0.0], [2.0]])
    y = torch.tensor([1.0, 0.0])
    exp = (math.log(2) + math.log(1 + math.exp(2))) / 2
    assert float(cls_loss(lg, y)) == pytest.approx(exp, rel=1e-6)
    c = normalized_cam(torch.tensor([[[[-1.0, 1.0], [3.0, 0.0]]]]))
    assert torch.allclose(c, torch.tensor([[[[0.0, 1 / (3 + 1e-5)], [3 / (3 + 1e-5), 0.0]]]]))


def test_poly_schedule():
    assert poly_lr(0, 1.0, 100, 0) == 1.0
    assert poly_lr(50, 1.0, 100, 0) == pytest.approx(0.5)
    assert poly_lr(100, 1.0, 100, 0) == 0.0
    # warm-up: linear from ratio to the poly value
    assert poly_lr(0, 1.0, 100, 10, 1e-6) == pytest.approx(1e-6)
    assert poly_lr(5, 1.0, 100, 10, 1e-6) == pytest.approx(0.95 * (1 - 0.5 * (1 - 1e-6)))
    assert poly_lr(10, 1.0, 100, 10) == pytest.approx(0.9)
    assert poly_lr(50, 2.0, 100, 0, power=2.0) == pytest.approx(0.5)


def test_pixel_losses_against_hand_computed_values():
    import torch

    from pourit_train.losses import pixel_losses

    S = 16
    mask = torch.zeros(2, S, S)
    mask[0, 4:12, 6:10] = 1  # 32 px
    # a raw CAM that is constant per 2x2 cell reproduces itself under bilinear x2 upsampling only
    # inside; use a 1x1-per-pixel CAM (no upsampling) for exact values
    cam = torch.full((2, 1, S, S), -3.0)
    cam[0, 0, 4:12, 6:10] = 5.0
    label = torch.tensor([1.0, 0.0])
    dice, bce = pixel_losses(cam, mask, label)
    # normalised CAM = mask exactly: Dice 1 - (2*32 + 1) / (32 + 32 + 1) = 0, BCE = -log(1 - 1e-4)
    assert abs(float(dice)) < 1e-5  # (max + 1e-5) in the normalisation
    assert abs(float(bce) - (-np.log(1 - 1e-4))) < 1e-5
    # a CAM that covers twice the stream (the blob): Dice = 1 - (64 + 1) / (64 + 32 + 1)
    cam2 = torch.full((2, 1, S, S), -3.0)
    cam2[0, 0, 4:12, 4:12] = 5.0
    d2, _ = pixel_losses(cam2, mask, label)
    assert abs(float(d2) - (1 - 65 / 97)) < 1e-5
    # no positive image: zero, with a graph
    cam3 = torch.randn(2, 1, S, S, requires_grad=True)
    d3, b3 = pixel_losses(cam3, mask, torch.zeros(2))
    assert float(d3) == 0 and float(b3) == 0
    (d3 + b3).backward()
