"""MiT (SegFormer's Mix Transformer) backbones B0/B1 and the PourIt! CAM classifier (torch).

Facts followed (docs/method.md section 1): overlapping patch embeddings (7x7 stride 4, then 3x3 stride
2, padding k//2) with the LAST stage's stride set to 1 (stage strides [4, 2, 2, 1], output stride
16), efficient self-attention with spatial reduction (sr_ratios [8, 4, 2, 1]), Mix-FFN with a 3x3
depthwise conv, LayerNorm eps 1e-6, mlp_ratio 4, qkv bias, stochastic depth. Classifier: global
max pooling of F4 then a 1x1 conv without bias to one channel; CAM = conv2d(F4, classifier.weight).

Parameter names follow the original NVlabs/SegFormer ``mix_transformer.py`` (also used by
mmseg 0.x ``MixVisionTransformer`` backbones and by the PourIt!/AFA code), so those checkpoints
load with an identity mapping (after stripping ``module.`` / ``backbone.`` / ``encoder.``
prefixes); HuggingFace ``transformers`` Segformer checkpoints are mapped by
:func:`map_segformer_state_dict` (see its docstring and README for the table).
"""

from __future__ import annotations

import math
import re

import torch
import torch.nn as nn
import torch.nn.functional as F

MIT_CONFIGS = {
    "mit_b0": dict(embed_dims=[32, 64, 160, 256], num_heads=[1, 2, 5, 8], depths=[2, 2, 2, 2], sr_ratios=[8, 4, 2, 1]),
    "mit_b1": dict(embed_dims=[64, 128, 320, 512], num_heads=[1, 2, 5, 8], depths=[2, 2, 2, 2], sr_ratios=[8, 4, 2, 1]),
}
LN_EPS = 1e-6


class DropPath(nn.Module):
    """Stochastic depth. ``shard = (rank, world)``: in a distributed run (train.py sets it) each
    process holds rows [rank B, (rank + 1) B) of the global batch; it draws the keep mask of the
    whole global batch (the same torch RNG draws as a single process) and uses its rows, so the
    masks are those of a single process training on the global batch."""

    def __init__(self, p: float = 0.0):
        super().__init__()
        self.p = p
        self.shard = (0, 1)

    def forward(self, x):
        if self.p == 0.0 or not self.training:
            return x
        keep = 1 - self.p
        rank, world = self.shard
        if world == 1:
            mask = x.new_empty((x.shape[0],) + (1,) * (x.ndim - 1)).bernoulli_(keep)
        else:
            B = x.shape[0]
            mask = x.new_empty((B * world,) + (1,) * (x.ndim - 1)).bernoulli_(keep)[rank * B:(rank + 1) * B]
        return x * mask / keep


class DWConv(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.dwconv = nn.Conv2d(dim, dim, 3, 1, 1, bias=True, groups=dim)

    def forward(self, x, H: int, W: int):
        B, N, C = x.shape
        x = x.transpose(1, 2).reshape(B, C, H, W)
        x = self.dwconv(x)
        return x.flatten(2).transpose(1, 2)


class Mlp(nn.Module):
    def __init__(self, dim, hidden):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.dwconv = DWConv(hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x, H: int, W: int):
        return self.fc2(self.act(self.dwconv(self.fc1(x), H, W)))


class Attention(nn.Module):
    def __init__(self, dim, num_heads, sr_ratio, qkv_bias=True):
        super().__init__()
        assert dim % num_heads == 0
        self.num_heads = num_heads
        self.scale = (dim // num_heads) ** -0.5
        self.q = nn.Linear(dim, dim, bias=qkv_bias)
        self.kv = nn.Linear(dim, dim * 2, bias=qkv_bias)
        self.proj = nn.Linear(dim, dim)
        self.sr_ratio = sr_ratio
        if sr_ratio > 1:
            self.sr = nn.Conv2d(dim, dim, kernel_size=sr_ratio, stride=sr_ratio)
            self.norm = nn.LayerNorm(dim, eps=LN_EPS)

    def forward(self, x, H: int, W: int):
        B, N, C = x.shape
        h = self.num_heads
        q = self.q(x).reshape(B, N, h, C // h).permute(0, 2, 1, 3)
        if self.sr_ratio > 1:
            x_ = x.permute(0, 2, 1).reshape(B, C, H, W)
            x_ = self.sr(x_).reshape(B, C, -1).permute(0, 2, 1)
            x_ = self.norm(x_)
        else:
            x_ = x
        kv = self.kv(x_).reshape(B, -1, 2, h, C // h).permute(2, 0, 3, 1, 4)
        k, v = kv[0], kv[1]
        attn = (q @ k.transpose(-2, -1)) * self.scale
        attn = attn.softmax(dim=-1)
        x = (attn @ v).transpose(1, 2).reshape(B, N, C)
        return self.proj(x)


class Block(nn.Module):
    def __init__(self, dim, num_heads, mlp_ratio, sr_ratio, drop_path):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=LN_EPS)
        self.attn = Attention(dim, num_heads, sr_ratio)
        self.drop_path = DropPath(drop_path)
        self.norm2 = nn.LayerNorm(dim, eps=LN_EPS)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))

    def forward(self, x, H: int, W: int):
        x = x + self.drop_path(self.attn(self.norm1(x), H, W))
        x = x + self.drop_path(self.mlp(self.norm2(x), H, W))
        return x


class OverlapPatchEmbed(nn.Module):
    def __init__(self, patch_size, stride, in_chans, embed_dim):
        super().__init__()
        self.proj = nn.Conv2d(in_chans, embed_dim, kernel_size=patch_size, stride=stride, padding=patch_size // 2)
        self.norm = nn.LayerNorm(embed_dim, eps=LN_EPS)

    def forward(self, x):
        x = self.proj(x)
        B, C, H, W = x.shape
        x = x.flatten(2).transpose(1, 2)
        return self.norm(x), H, W


class MixVisionTransformer(nn.Module):
    def __init__(self, embed_dims, num_heads, depths, sr_ratios, mlp_ratio=4.0, in_chans=3, drop_path_rate=0.1,
                 strides=(4, 2, 2, 1)):
        super().__init__()
        self.embed_dims = list(embed_dims)
        self.strides = list(strides)
        dpr = torch.linspace(0, drop_path_rate, sum(depths)).tolist()
        cur = 0
        chans = [in_chans] + list(embed_dims[:-1])
        for i in range(4):
            k = 7 if i == 0 else 3
            setattr(self, f"patch_embed{i + 1}", OverlapPatchEmbed(k, strides[i], chans[i], embed_dims[i]))
            setattr(self, f"block{i + 1}", nn.ModuleList(
                [Block(embed_dims[i], num_heads[i], mlp_ratio, sr_ratios[i], dpr[cur + j]) for j in range(depths[i])]))
            setattr(self, f"norm{i + 1}", nn.LayerNorm(embed_dims[i], eps=LN_EPS))
            cur += depths[i]
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(m):
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.LayerNorm):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)
        elif isinstance(m, nn.Conv2d):
            fan_out = m.kernel_size[0] * m.kernel_size[1] * m.out_channels // m.groups
            nn.init.normal_(m.weight, 0, math.sqrt(2.0 / fan_out))
            if m.bias is not None:
                nn.init.zeros_(m.bias)

    def forward(self, x):
        outs = []
        B = x.shape[0]
        for i in range(4):
            x, H, W = getattr(self, f"patch_embed{i + 1}")(x)
            for blk in getattr(self, f"block{i + 1}"):
                x = blk(x, H, W)
            x = getattr(self, f"norm{i + 1}")(x)
            x = x.reshape(B, H, W, -1).permute(0, 3, 1, 2).contiguous()
            outs.append(x)
        return outs

    @property
    def output_stride(self) -> int:
        s = 1
        for v in self.strides:
            s *= v
        return s


BACKBONES = ("mit_b0", "mit_b1", "efficientnet_lite0")


class PourItNet(nn.Module):
    """Backbone + GMP + 1x1 no-bias classifier. ``forward`` returns (logit (B,1), F) where F is the
    last feature map (MiT: F4; EfficientNet-Lite0: the 1280-channel head features)."""

    def __init__(self, backbone: str = "mit_b0", drop_path_rate: float = 0.1, output_stride: int = 16,
                 fuse_dim: int = 0):
        super().__init__()
        if backbone not in BACKBONES:
            raise ValueError(f"unknown backbone {backbone!r} (one of {BACKBONES})")
        self.backbone_name = backbone
        if backbone == "efficientnet_lite0":
            from .efficientnet import EfficientNetLite0
            from .preprocess import MEAN, STD

            self.encoder = EfficientNetLite0(output_stride=output_stride)
            self.encoder.set_input_normalisation(MEAN, STD)
            feat = self.encoder.out_channels
        else:
            if output_stride != 16:
                raise ValueError("MiT backbones have output stride 16")
            self.encoder = MixVisionTransformer(**MIT_CONFIGS[backbone], drop_path_rate=drop_path_rate)
            feat = self.encoder.embed_dims[-1]
        self.fuse_dim = int(fuse_dim)
        if self.fuse_dim:
            # stride-8 fusion: F = ReLU(up2(W_h H16) + W_l L8 + b), H16 the head features at output
            # stride 16, L8 the stage-3 features (stride 8); W_h is applied before the (linear)
            # bilinear upsampling, which is the same and 4x cheaper.
            from .efficientnet import LOW_CHANNELS

            if backbone != "efficientnet_lite0" or output_stride not in (16, 32):
                raise ValueError("stride-8 fusion needs efficientnet_lite0 at output stride 16 or 32")
            self.fuse_high = nn.Conv2d(feat, self.fuse_dim, 1, bias=False)
            self.fuse_low = nn.Conv2d(LOW_CHANNELS, self.fuse_dim, 1, bias=True)
            feat = self.fuse_dim
        self.output_stride = 8 if self.fuse_dim else output_stride
        self.classifier = nn.Conv2d(feat, 1, kernel_size=1, bias=False)

    def head_parameters(self):
        """Parameters trained at the classifier's learning rate (new layers)."""
        ps = list(self.classifier.parameters())
        if self.fuse_dim:
            ps += list(self.fuse_high.parameters()) + list(self.fuse_low.parameters())
        return ps

    def features(self, x):
        if self.fuse_dim:
            h, low = self.encoder.forward_with_low(x)
            hi = F.interpolate(self.fuse_high(h), size=low.shape[-2:], mode="bilinear", align_corners=False)
            return F.relu(hi + self.fuse_low(low))
        f = self.encoder(x)
        return f[-1] if isinstance(f, list) else f

    def forward(self, x):
        f4 = self.features(x)
        pooled = F.adaptive_max_pool2d(f4, 1)
        logit = self.classifier(pooled).flatten(1)
        return logit, f4

    def cam(self, f4):
        """Raw CAM (no ReLU): conv2d(F, classifier.weight), shape (B,1,h,w)."""
        return F.conv2d(f4, self.classifier.weight)


class ExportWrapper(nn.Module):
    """The exported graph: image (B,3,H,W) normalised -> (cam raw (B,1,H/os,W/os), logit (B,1))."""

    def __init__(self, net: PourItNet):
        super().__init__()
        self.net = net

    def forward(self, image):
        logit, f4 = self.net(image)
        return self.net.cam(f4), logit


def build_model(backbone: str = "mit_b0", drop_path_rate: float = 0.1, output_stride: int = 16,
                fuse_dim: int = 0) -> PourItNet:
    return PourItNet(backbone, drop_path_rate, output_stride, fuse_dim)


def build_from_args(a: dict, drop_path_rate: float | None = None) -> PourItNet:
    """The network a checkpoint's recorded arguments describe (older checkpoints: MiT, stride 16)."""
    return build_model(a["backbone"], a.get("drop_path", 0.1) if drop_path_rate is None else drop_path_rate,
                       int(a.get("output_stride", 16)), int(a.get("fuse_dim", 0)))


# ----------------------------------------------------------------------------------------------
# Checkpoint key mapping
_HF_MAP = [
    # (regex on the HF key, replacement in this module's naming); applied after prefix stripping
    (r"^patch_embeddings\.(\d)\.proj\.", lambda m: f"patch_embed{int(m.group(1)) + 1}.proj."),
    (r"^patch_embeddings\.(\d)\.layer_norm\.", lambda m: f"patch_embed{int(m.group(1)) + 1}.norm."),
    (r"^block\.(\d)\.(\d+)\.layer_norm_1\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.norm1."),
    (r"^block\.(\d)\.(\d+)\.layer_norm_2\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.norm2."),
    (r"^block\.(\d)\.(\d+)\.attention\.self\.query\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.attn.q."),
    (r"^block\.(\d)\.(\d+)\.attention\.self\.sr\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.attn.sr."),
    (r"^block\.(\d)\.(\d+)\.attention\.self\.layer_norm\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.attn.norm."),
    (r"^block\.(\d)\.(\d+)\.attention\.output\.dense\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.attn.proj."),
    (r"^block\.(\d)\.(\d+)\.mlp\.dense1\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.mlp.fc1."),
    (r"^block\.(\d)\.(\d+)\.mlp\.dwconv\.dwconv\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.mlp.dwconv.dwconv."),
    (r"^block\.(\d)\.(\d+)\.mlp\.dense2\.", lambda m: f"block{int(m.group(1)) + 1}.{m.group(2)}.mlp.fc2."),
    (r"^layer_norm\.(\d)\.", lambda m: f"norm{int(m.group(1)) + 1}."),
]
_STRIP_PREFIXES = ("module.", "backbone.", "encoder.", "segformer.encoder.", "segformer.")
_IGNORED = re.compile(r"^(head\.|classifier\.|decode_head\.|auxiliary_head\.|decoder\.)")


def map_segformer_state_dict(sd: dict) -> tuple[dict, list]:
    """Map a SegFormer/MiT checkpoint's state dict to :class:`MixVisionTransformer` names.

    Accepted formats:
    - NVlabs SegFormer / mmseg 0.x / PourIt!/AFA (``patch_embed1.proj.weight``,
      ``block1.0.attn.q.weight``, ``block1.0.attn.kv.weight``, ``block1.0.mlp.dwconv.dwconv.weight``,
      ``norm1.weight``...): identity after stripping one of the prefixes ``module.``,
      ``backbone.``, ``encoder.``;
    - HuggingFace ``transformers`` (``segformer.encoder.patch_embeddings.0.proj.weight``,
      ``block.0.1.attention.self.query.weight`` ...): stages are 0-based there, ``query`` -> ``q``,
      ``key`` and ``value`` are concatenated (key first) into ``kv``, ``sr`` -> ``sr``,
      ``attention.self.layer_norm`` -> ``attn.norm``, ``attention.output.dense`` -> ``attn.proj``,
      ``layer_norm_1/2`` -> ``norm1/2``, ``mlp.dense1/2`` -> ``mlp.fc1/2``,
      ``patch_embeddings.i.layer_norm`` -> ``patch_embed{i+1}.norm``, ``layer_norm.i`` -> ``norm{i+1}``.
    ImageNet / decode heads (``head.``, ``decode_head.``, ``classifier.``...) are dropped.
    Returns (mapped dict, list of dropped keys).
    """
    out, dropped = {}, []
    hf_kv = {}
    for k, v in sd.items():
        kk = k
        changed = True
        while changed:
            changed = False
            for p in _STRIP_PREFIXES:
                if kk.startswith(p):
                    kk = kk[len(p):]
                    changed = True
        if _IGNORED.match(kk):
            dropped.append(k)
            continue
        m = re.match(r"^block\.(\d)\.(\d+)\.attention\.self\.(key|value)\.(weight|bias)$", kk)
        if m:
            hf_kv.setdefault((int(m.group(1)), m.group(2), m.group(4)), {})[m.group(3)] = v
            continue
        for pat, rep in _HF_MAP:
            if re.match(pat, kk):
                kk = re.sub(pat, rep, kk)
                break
        out[kk] = v
    for (stage, blk, kind), d in hf_kv.items():
        if "key" not in d or "value" not in d:
            raise KeyError(f"incomplete key/value pair in block {stage}.{blk}")
        out[f"block{stage + 1}.{blk}.attn.kv.{kind}"] = torch.cat([d["key"], d["value"]], 0)
    return out, dropped


def load_pretrained(net: PourItNet, path: str, strict_backbone: bool = True) -> dict:
    """Load a local SegFormer/MiT ImageNet (or segmentation) checkpoint into the backbone.
    Never downloads anything. Returns a report dict (loaded / missing / unexpected / dropped)."""
    obj = torch.load(path, map_location="cpu", weights_only=False)
    if isinstance(obj, dict):
        for key in ("state_dict", "model", "model_state"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    mapped, dropped = map_segformer_state_dict(obj)
    own = net.encoder.state_dict()
    shape_bad = [k for k, v in mapped.items() if k in own and tuple(own[k].shape) != tuple(v.shape)]
    if shape_bad:
        raise ValueError(f"shape mismatch for {shape_bad[:5]} (wrong backbone size?)")
    missing, unexpected = net.encoder.load_state_dict(mapped, strict=False)
    if strict_backbone and (missing or unexpected):
        raise KeyError(f"checkpoint does not match the backbone: missing {list(missing)[:5]}, unexpected {list(unexpected)[:5]}")
    return {"loaded": len(mapped) - len(unexpected), "missing": list(missing), "unexpected": list(unexpected),
            "dropped": dropped}
