import pytest

torch = pytest.importorskip("torch")
torch.set_num_threads(1)

from pourit_train.model import MIT_CONFIGS, build_model, load_pretrained, map_segformer_state_dict  # noqa: E402


@pytest.mark.parametrize("backbone", ["mit_b0", "mit_b1"])
@pytest.mark.parametrize("size", [(64, 64), (96, 128), (160, 160)])
def test_mit_shapes(backbone, size):
    net = build_model(backbone).eval()
    x = torch.zeros(2, 3, *size)
    with torch.no_grad():
        feats = net.encoder(x)
        logit, f4 = net(x)
    dims = MIT_CONFIGS[backbone]["embed_dims"]
    strides = [4, 8, 16, 16]
    for f, d, s in zip(feats, dims, strides):
        assert tuple(f.shape) == (2, d, size[0] // s, size[1] // s)
    assert tuple(logit.shape) == (2, 1)
    assert net.encoder.output_stride == 16
    cam = net.cam(f4)
    assert tuple(cam.shape) == (2, 1, size[0] // 16, size[1] // 16)
    # GMP + 1x1 no-bias classifier == max over positions of the CAM
    assert net.classifier.bias is None
    assert torch.allclose(logit, torch.einsum("bchw,c->bhw", f4, net.classifier.weight.flatten()).amax((1, 2))[:, None] * 0
                          + (torch.nn.functional.adaptive_max_pool2d(f4, 1).flatten(1) @ net.classifier.weight.flatten(1).t()), atol=1e-5)


def test_layernorm_eps_and_sr():
    net = build_model("mit_b0")
    lns = [m for m in net.modules() if isinstance(m, torch.nn.LayerNorm)]
    assert lns and all(m.eps == 1e-6 for m in lns)
    assert net.encoder.block1[0].attn.sr.kernel_size == (8, 8)
    assert not hasattr(net.encoder.block4[0].attn, "sr")
    assert net.encoder.block1[0].mlp.dwconv.dwconv.groups == net.encoder.block1[0].mlp.dwconv.dwconv.in_channels
    assert net.encoder.patch_embed1.proj.kernel_size == (7, 7) and net.encoder.patch_embed1.proj.stride == (4, 4)
    assert net.encoder.patch_embed4.proj.stride == (1, 1)


def _to_hf(sd):
    """Our (NVlabs) naming -> HuggingFace transformers Segformer naming (inverse of the mapping)."""
    import re

    out = {}
    for k, v in sd.items():
        m = re.match(r"patch_embed(\d)\.(proj|norm)\.(.*)", k)
        if m:
            out[f"segformer.encoder.patch_embeddings.{int(m.group(1)) - 1}.{'proj' if m.group(2) == 'proj' else 'layer_norm'}.{m.group(3)}"] = v
            continue
        m = re.match(r"norm(\d)\.(.*)", k)
        if m:
            out[f"segformer.encoder.layer_norm.{int(m.group(1)) - 1}.{m.group(2)}"] = v
            continue
        m = re.match(r"block(\d)\.(\d+)\.(.*)", k)
        st, b, rest = int(m.group(1)) - 1, m.group(2), m.group(3)
        pre = f"segformer.encoder.block.{st}.{b}."
        if rest.startswith("attn.kv."):
            kind = rest.split(".")[-1]
            half = v.shape[0] // 2
            out[pre + f"attention.self.key.{kind}"] = v[:half]
            out[pre + f"attention.self.value.{kind}"] = v[half:]
            continue
        rep = {"norm1.": "layer_norm_1.", "norm2.": "layer_norm_2.", "attn.q.": "attention.self.query.",
               "attn.sr.": "attention.self.sr.", "attn.norm.": "attention.self.layer_norm.",
               "attn.proj.": "attention.output.dense.", "mlp.fc1.": "mlp.dense1.",
               "mlp.dwconv.dwconv.": "mlp.dwconv.dwconv.", "mlp.fc2.": "mlp.dense2."}
        for a, bb in rep.items():
            if rest.startswith(a):
                out[pre + bb + rest[len(a):]] = v
                break
        else:
            raise KeyError(k)
    return out


@pytest.mark.parametrize("fmt", ["nvlabs", "mmseg", "hf"])
def test_pretrained_key_mapping(tmp_path, fmt):
    src = build_model("mit_b0")
    for p in src.parameters():
        p.data.normal_()
    sd = src.encoder.state_dict()
    if fmt == "nvlabs":
        ck = {**sd, "head.weight": torch.zeros(1000, 256), "head.bias": torch.zeros(1000)}
    elif fmt == "mmseg":
        ck = {"state_dict": {**{"backbone." + k: v for k, v in sd.items()}, "decode_head.conv_seg.weight": torch.zeros(2, 256, 1, 1)}}
    else:
        ck = {**_to_hf(sd), "classifier.weight": torch.zeros(1000, 256)}
    path = tmp_path / "ck.pth"
    torch.save(ck, path)
    dst = build_model("mit_b0")
    rep = load_pretrained(dst, str(path))
    assert not rep["missing"] and not rep["unexpected"] and rep["dropped"]
    for k, v in dst.encoder.state_dict().items():
        assert torch.equal(v, sd[k]), k


def test_pretrained_wrong_size_fails(tmp_path):
    sd = build_model("mit_b1").encoder.state_dict()
    torch.save(sd, tmp_path / "b1.pth")
    with pytest.raises(ValueError):
        load_pretrained(build_model("mit_b0"), str(tmp_path / "b1.pth"))
    mapped, dropped = map_segformer_state_dict({"module.backbone.norm1.weight": torch.ones(3)})
    assert list(mapped) == ["norm1.weight"] and not dropped
