"""PourIt! losses (torch): classification, feature-contrast L_pos / L_neg, and the LR schedule."""

from __future__ import annotations

import torch
import torch.nn.functional as F

CLAMP = (0.0005, 0.9995)


def cls_loss(logit: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Multilabel soft margin for one class == BCE with logits (mean over the batch)."""
    return F.binary_cross_entropy_with_logits(logit.reshape(-1), label.reshape(-1).float())


def normalized_cam(cam_raw: torch.Tensor) -> torch.Tensor:
    """ReLU + per-image min-max (subtract min, divide by max + 1e-5), shape kept (B,1,h,w)."""
    c = F.relu(cam_raw)
    B = c.shape[0]
    flat = c.reshape(B, -1)
    mn = flat.min(1, keepdim=True)[0]
    flat = flat - mn
    mx = flat.max(1, keepdim=True)[0]
    return (flat / (mx + 1e-5)).reshape_as(c)


def contrast_losses(f4: torch.Tensor, cam_norm: torch.Tensor, label: torch.Tensor, eps: float = 0.7,
                    clamp=CLAMP):
    """Feature contrast of the paper (docs/method.md section 1).

    f4 (B,C,h,w); cam_norm (B,1,h',w') in [0,1] (no gradient is taken through it; it is resized to
    F4's size bilinearly when needed); label (B,) 0/1.
    Foreground = F4 positions of positive images with cam >= eps; background = positions of
    positive images with cam < eps and every position of negative images.
    sim = cosine similarity clamped to [0.0005, 0.9995];
    L_pos = mean over fg x fg pairs of -log(sim); L_neg = mean over fg x bg pairs of -log(1 - sim).
    Both are zero (with a graph) when there is no foreground (e.g. no positive image); L_neg is
    zero when there is no background.
    Returns (L_pos, L_neg, n_fg, n_bg)."""
    B, C, h, w = f4.shape
    cam = cam_norm.detach()
    if cam.shape[-2:] != (h, w):
        cam = F.interpolate(cam, size=(h, w), mode="bilinear", align_corners=False)
    cam = cam.reshape(B, h * w)
    pos = label.reshape(B).bool()
    feats = F.normalize(f4.reshape(B, C, h * w).permute(0, 2, 1), dim=-1)  # (B, N, C)
    fg_mask = (cam >= eps) & pos[:, None]
    bg_mask = ~fg_mask
    fg = feats[fg_mask]
    bg = feats[bg_mask]
    zero = f4.sum() * 0.0
    if fg.shape[0] == 0:
        return zero, zero, 0, int(bg.shape[0])
    sim_ff = (fg @ fg.t()).clamp(*clamp)
    l_pos = -torch.log(sim_ff).mean()
    if bg.shape[0] == 0:
        l_neg = zero
    else:
        sim_fb = (fg @ bg.t()).clamp(*clamp)
        l_neg = -torch.log(1 - sim_fb).mean()
    return l_pos, l_neg, int(fg.shape[0]), int(bg.shape[0])


def poly_lr(it: int, base_lr: float, max_iters: int, warmup_iters: int = 0, warmup_ratio: float = 1e-6,
            power: float = 1.0, min_lr: float = 0.0) -> float:
    """mmcv-style poly schedule with linear warm-up:
    regular = (base - min_lr) * (1 - it / max_iters) ** power + min_lr;
    during warm-up (it < warmup_iters): regular * (1 - (1 - it / warmup_iters) * (1 - warmup_ratio))."""
    it = min(it, max_iters)
    regular = (base_lr - min_lr) * (1 - it / max_iters) ** power + min_lr
    if warmup_iters > 0 and it < warmup_iters:
        k = (1 - it / warmup_iters) * (1 - warmup_ratio)
        return regular * (1 - k)
    return regular


def pixel_losses(cam_raw: torch.Tensor, mask: torch.Tensor, label: torch.Tensor, dice_eps: float = 1.0):
    """Optional pixel-level auxiliary loss on synthetic frames that come with exact masks (the
    package trains without it from image-level labels alone, which is what real data has).

    It acts on the CAM exactly as the runtime reads it: the raw CAM is upsampled bilinearly to
    the input size (align_corners=False), ReLU'd and min-max normalised per image (with gradient
    through the normalisation); on positive images that map is pulled towards the mask with a
    soft Dice loss (1 - 2|A.M| / (|A| + |M|), robust to the stream's small area) plus a binary
    cross-entropy. Negative images are left to the classifier (their CAM is zeroed by the class
    gate). cam_raw (B,1,h,w), mask (B,S,S) 0/1, label (B,). Returns (dice, bce); zero without a
    positive image."""
    B = cam_raw.shape[0]
    pos = label.reshape(B) > 0.5
    if not bool(pos.any()):
        z = cam_raw.sum() * 0.0
        return z, z
    S = mask.shape[-2:]
    up = F.interpolate(cam_raw[pos].float(), size=S, mode="bilinear", align_corners=False)
    c = normalized_cam(up).reshape(int(pos.sum()), -1)
    m = mask[pos].reshape(int(pos.sum()), -1).float()
    inter = (c * m).sum(1)
    dice = 1 - (2 * inter + dice_eps) / (c.sum(1) + m.sum(1) + dice_eps)
    bce = F.binary_cross_entropy(c.clamp(1e-4, 1 - 1e-4), m)
    return dice.mean(), bce
