"""Loading weights of every layout, checked against hand-written reference networks.

Each layout's state dict is built here with that layout's real key names and shapes (tiny
widths; the 37 x 37 position grid kept), saved the way its owners save it, and loaded with
``MegaEvent.from_checkpoint``. The reference forward below reads the *original* dict and
restates DINOv2 (facebookresearch/dinov2 ``DinoVisionTransformer``), SALAD (serizba/salad's
broadcast sum) and MegaLoc's head, so it also checks the timm-based backbone against a
hand-written ViT.
"""

from __future__ import annotations

import argparse
import json
import math
import re

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("timm")
from megaevent.model import CheckpointMismatchError, MegaEvent, SaladConfig, ViTConfig  # noqa: E402
from safetensors.torch import save_file  # noqa: E402
from torch.nn import functional as F  # noqa: E402

torch.set_num_threads(2)
DIM, HEADS, DEPTH, GRID = 32, 2, 2, 37
CLUSTERS, CLUSTER_DIM, TOKEN_DIM, HIDDEN, OUT = 8, 16, 16, 32, 64
# Backbone-only layouts get a fresh head; a small one keeps those tests quick.
SMALL_HEAD = dict(num_clusters=CLUSTERS, cluster_dim=CLUSTER_DIM, token_dim=TOKEN_DIM, hidden_dim=HIDDEN,
                  descriptor_dim=OUT)


# --------------------------------------------------------------------------- state dicts


def _rand(g, *shape, scale=0.2):
    return torch.randn(*shape, generator=g) * scale


def dinov2_state(registers=0, chunks=0, seed=0):
    """A ``DinoVisionTransformer`` state dict (``block_chunks=chunks``), random but well scaled."""
    g = torch.Generator().manual_seed(seed)
    sd = {
        "cls_token": _rand(g, 1, 1, DIM),
        "pos_embed": _rand(g, 1, 1 + GRID * GRID, DIM),
        "mask_token": torch.zeros(1, DIM),
        "patch_embed.proj.weight": _rand(g, DIM, 3, 14, 14, scale=0.05),
        "patch_embed.proj.bias": _rand(g, DIM),
    }
    if registers:
        sd["register_tokens"] = _rand(g, 1, registers, DIM)
    per_chunk = DEPTH // chunks if chunks else None
    for i in range(DEPTH):
        b = f"blocks.{i // per_chunk}.{i}." if chunks else f"blocks.{i}."
        for norm in ("norm1", "norm2"):
            sd[b + norm + ".weight"], sd[b + norm + ".bias"] = 1 + _rand(g, DIM), _rand(g, DIM)
        sd[b + "attn.qkv.weight"], sd[b + "attn.qkv.bias"] = _rand(g, 3 * DIM, DIM), _rand(g, 3 * DIM)
        sd[b + "attn.proj.weight"], sd[b + "attn.proj.bias"] = _rand(g, DIM, DIM), _rand(g, DIM)
        sd[b + "mlp.fc1.weight"], sd[b + "mlp.fc1.bias"] = _rand(g, 4 * DIM, DIM), _rand(g, 4 * DIM)
        sd[b + "mlp.fc2.weight"], sd[b + "mlp.fc2.bias"] = _rand(g, DIM, 4 * DIM), _rand(g, DIM)
        sd[b + "ls1.gamma"], sd[b + "ls2.gamma"] = 0.5 + _rand(g, DIM), 0.5 + _rand(g, DIM)
    sd["norm.weight"], sd["norm.bias"] = 1 + _rand(g, DIM), _rand(g, DIM)
    return sd


def salad_state(seed=1):
    """SALAD's ``token_features`` / ``cluster_features`` / ``score`` / ``dust_bin``."""
    g = torch.Generator().manual_seed(seed)
    return {
        "token_features.0.weight": _rand(g, HIDDEN, DIM), "token_features.0.bias": _rand(g, HIDDEN),
        "token_features.2.weight": _rand(g, TOKEN_DIM, HIDDEN), "token_features.2.bias": _rand(g, TOKEN_DIM),
        "cluster_features.0.weight": _rand(g, HIDDEN, DIM, 1, 1), "cluster_features.0.bias": _rand(g, HIDDEN),
        "cluster_features.3.weight": _rand(g, CLUSTER_DIM, HIDDEN, 1, 1),
        "cluster_features.3.bias": _rand(g, CLUSTER_DIM),
        "score.0.weight": _rand(g, HIDDEN, DIM, 1, 1), "score.0.bias": _rand(g, HIDDEN),
        "score.3.weight": _rand(g, CLUSTERS, HIDDEN, 1, 1, scale=1.0), "score.3.bias": _rand(g, CLUSTERS),
        "dust_bin": torch.tensor(0.7),
    }


def proj_state(seed=2):
    g = torch.Generator().manual_seed(seed)
    return {"weight": _rand(g, OUT, CLUSTERS * CLUSTER_DIM + TOKEN_DIM), "bias": _rand(g, OUT)}


def prefixed(prefix, sd):
    return {prefix + k: v for k, v in sd.items()}


# --------------------------------------------------------------------------- reference networks


def ref_dinov2(sd, x, offset=0.1, antialias=False):
    """DINOv2's forward_features on a raw DINOv2 dict -> (class token, patch tokens (B, N, D))."""
    b, _, h, w = x.shape
    h0, w0 = h // 14, w // 14
    t = F.conv2d(x, sd["patch_embed.proj.weight"], sd["patch_embed.proj.bias"], stride=14).flatten(2).transpose(1, 2)
    t = torch.cat([sd["cls_token"].expand(b, -1, -1), t], 1)
    pos = sd["pos_embed"]
    if (h0, w0) != (GRID, GRID):
        grid = pos[:, 1:].reshape(1, GRID, GRID, DIM).permute(0, 3, 1, 2)
        kw = dict(scale_factor=((h0 + offset) / GRID, (w0 + offset) / GRID)) if offset else dict(size=(h0, w0))
        grid = F.interpolate(grid, mode="bicubic", antialias=antialias, **kw)
        pos = torch.cat([pos[:, :1], grid.permute(0, 2, 3, 1).reshape(1, -1, DIM)], 1)
    t = t + pos
    regs = sd.get("register_tokens")
    if regs is not None:
        t = torch.cat([t[:, :1], regs.expand(b, -1, -1), t[:, 1:]], 1)
    # "blocks.N." or the chunked "blocks.C.N."
    blocks = sorted({re.match(r"(blocks(?:\.\d+)+)\.", k).group(1) for k in sd if k.startswith("blocks.")},
                    key=lambda name: int(name.rsplit(".", 1)[1]))
    for blk in blocks:
        p = {k[len(blk) + 1:]: v for k, v in sd.items() if k.startswith(blk + ".")}
        y = F.layer_norm(t, (DIM,), p["norm1.weight"], p["norm1.bias"], eps=1e-6)
        qkv = F.linear(y, p["attn.qkv.weight"], p["attn.qkv.bias"]).reshape(b, -1, 3, HEADS, DIM // HEADS)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)
        attn = ((q * (DIM // HEADS) ** -0.5) @ k.transpose(-2, -1)).softmax(-1)
        y = F.linear((attn @ v).transpose(1, 2).reshape(b, -1, DIM), p["attn.proj.weight"], p["attn.proj.bias"])
        t = t + p["ls1.gamma"] * y
        y = F.layer_norm(t, (DIM,), p["norm2.weight"], p["norm2.bias"], eps=1e-6)
        y = F.gelu(F.linear(y, p["mlp.fc1.weight"], p["mlp.fc1.bias"]))
        y = F.linear(y, p["mlp.fc2.weight"], p["mlp.fc2.bias"])
        t = t + p["ls2.gamma"] * y
    t = F.layer_norm(t, (DIM,), sd["norm.weight"], sd["norm.bias"], eps=1e-6)
    return t[:, 0], t[:, 1 + (0 if regs is None else regs.shape[1]):]


def ref_sinkhorn(scores, dustbin, iters=3):
    """SuperGlue / SALAD log-domain optimal transport with a dustbin row."""
    b, m, n = scores.shape
    couplings = torch.cat([scores, dustbin.expand(b, 1, n)], 1)
    norm = -math.log(m + n)
    log_mu = torch.tensor([norm] * m + [math.log(n - m) + norm]).expand(b, -1)
    log_nu = torch.full((b, n), norm)
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(couplings + v.unsqueeze(1), 2)
        v = log_nu - torch.logsumexp(couplings + u.unsqueeze(2), 1)
    return couplings + u.unsqueeze(2) + v.unsqueeze(1) - norm


def ref_salad(sd, patches, cls):
    """SALAD as published: repeat-and-sum aggregation, (cluster_dim, clusters) flattened."""
    b, n, _ = patches.shape
    x = patches.transpose(1, 2).unsqueeze(-1)  # (B, D, n, 1): the order of a row-major patch grid

    def conv(h, i):
        return F.conv2d(h, sd[f"{i}.weight"], sd[f"{i}.bias"])

    f = conv(F.relu(conv(x, "cluster_features.0")), "cluster_features.3").flatten(2)
    p = conv(F.relu(conv(x, "score.0")), "score.3").flatten(2)
    t = F.linear(F.relu(F.linear(cls, sd["token_features.0.weight"], sd["token_features.0.bias"])),
                 sd["token_features.2.weight"], sd["token_features.2.bias"])
    p = ref_sinkhorn(p, sd["dust_bin"]).exp()[:, :-1]
    summed = (f.unsqueeze(2).repeat(1, 1, CLUSTERS, 1) * p.unsqueeze(1).repeat(1, CLUSTER_DIM, 1, 1)).sum(-1)
    out = torch.cat([F.normalize(t, dim=-1), F.normalize(summed, dim=1).flatten(1)], -1)
    return F.normalize(out, dim=-1)


def ref_megaloc(backbone_sd, salad_sd, proj_sd, x):
    cls, patches = ref_dinov2(backbone_sd, x)
    return F.normalize(F.linear(ref_salad(salad_sd, patches, cls), proj_sd["weight"], proj_sd["bias"]), dim=-1)


def tokens(model, x):
    with torch.no_grad():
        cls, patches = model.backbone.forward_tokens(x)
    return cls, patches.flatten(2).transpose(1, 2)


def close(a, b):
    torch.testing.assert_close(a, b, rtol=1e-4, atol=2e-5)


@pytest.fixture
def x():
    torch.manual_seed(0)
    return torch.randn(2, 3, 224, 280)  # 16 x 20 patches: non-square on purpose


# --------------------------------------------------------------------------- timm path vs hand-written DINOv2


@pytest.mark.parametrize("size", [(224, 224), (322, 322), (182, 322), (518, 518)])
def test_timm_backbone_matches_handwritten_dinov2_at_every_input_size(tmp_path, size):
    sd = dinov2_state()
    torch.save(sd, tmp_path / "dinov2_vits14_pretrain.pth")
    model = MegaEvent.from_checkpoint(tmp_path / "dinov2_vits14_pretrain.pth", num_heads=HEADS, **SMALL_HEAD).eval()
    x = torch.randn(1, 3, *size)
    for got, want in zip(tokens(model, x), ref_dinov2(sd, x)):
        close(got, want)


def test_dinov2_without_registers_loads_the_backbone_and_drops_mask_token(tmp_path, x):
    sd = dinov2_state()
    torch.save(sd, tmp_path / "dinov2.pth")
    model = MegaEvent.from_checkpoint(tmp_path / "dinov2.pth", num_heads=HEADS).eval()
    r = model.load_report
    assert (r.layout, r.parts, r.dropped, r.missing, r.unexpected) == ("dinov2", ("backbone",), ["mask_token"], [], [])
    assert r.loaded == len(sd) - 1
    assert model.vit.num_register_tokens == 0 and model.vit.interpolate_offset == 0.1
    for got, want in zip(tokens(model, x), ref_dinov2(sd, x)):
        close(got, want)
    assert model(x).shape == (2, 8448)  # the head stays MegaLoc-shaped and freshly initialised


def test_dinov2_with_registers_and_chunked_blocks_uses_the_hub_interpolation(tmp_path, x):
    sd = dinov2_state(registers=4, chunks=2)
    assert "blocks.1.1.attn.qkv.weight" in sd  # FSDP chunk layout
    torch.save(sd, tmp_path / "dinov2_vitb14_reg4_pretrain.pth")
    path = tmp_path / "dinov2_vitb14_reg4_pretrain.pth"
    model = MegaEvent.from_checkpoint(path, num_heads=HEADS, **SMALL_HEAD).eval()
    assert model.vit.num_register_tokens == 4
    assert (model.vit.interpolate_offset, model.vit.interpolate_antialias) == (0.0, True)
    for got, want in zip(tokens(model, x), ref_dinov2(sd, x, offset=0.0, antialias=True)):
        close(got, want)


def test_gept_event_encoder_is_read_from_its_wrapper(tmp_path, x):
    sd = dinov2_state(registers=4, seed=3)
    torch.save({"event_encoder": sd, "image_encoder": dinov2_state(seed=4), "epoch": 7}, tmp_path / "base.pt")
    model = MegaEvent.from_checkpoint(tmp_path / "base.pt", num_heads=HEADS, **SMALL_HEAD).eval()
    r = model.load_report
    assert (r.layout, r.parts, r.ignored) == ("gept", ("backbone",), ["image_encoder", "epoch"])
    assert (model.vit.interpolate_offset, model.vit.interpolate_antialias) == (0.1, False)  # GEPT's vit_base
    for got, want in zip(tokens(model, x), ref_dinov2(sd, x)):
        close(got, want)


# --------------------------------------------------------------------------- full-network layouts


def test_megaloc_safetensors_loads_backbone_salad_and_projection(tmp_path, x):
    bb, sal, pj = dinov2_state(), salad_state(), proj_state()
    bb.pop("mask_token")  # MegaLoc's own DINOv2 port has none
    sd = {**prefixed("backbone.", bb), **prefixed("aggregator.agg.", sal), **prefixed("aggregator.linear.", pj)}
    save_file(sd, str(tmp_path / "model.safetensors"))
    model = MegaEvent.from_checkpoint(tmp_path / "model.safetensors", num_heads=HEADS).eval()
    assert model.load_report.layout == "megaloc" and model.load_report.loaded == len(sd)
    assert (model.salad.num_clusters, model.salad.cluster_dim, model.descriptor_dim) == (CLUSTERS, CLUSTER_DIM, OUT)
    with torch.no_grad():
        close(model(x), ref_megaloc(bb, sal, pj, x))


def test_megaloc_torch_hub_weights_nest_the_backbone_under_model(tmp_path, x):
    bb, sal, pj = dinov2_state(seed=5), salad_state(), proj_state()
    sd = {**prefixed("backbone.model.", bb), **prefixed("aggregator.agg.", sal), **prefixed("aggregator.linear.", pj)}
    torch.save(sd, tmp_path / "megaloc.torch")
    model = MegaEvent.from_checkpoint(tmp_path / "megaloc.torch", num_heads=HEADS).eval()
    assert model.load_report.dropped == ["backbone.model.mask_token"]
    with torch.no_grad():
        close(model(x), ref_megaloc(bb, sal, pj, x))


def release_checkpoint(**config_over):
    bb, sal, pj = dinov2_state(registers=4, seed=6), salad_state(seed=7), proj_state(seed=8)
    config = {
        "vit": "base", "n_embed": DIM, "n_head": HEADS, "num_register_tokens": 4, "n_layer": DEPTH, "P": 14,
        "backbone_img_size": 518, "H": 224, "W": 224, "eval_img_size": 322,
        "tencode_mean": np.array([0.9673, 0.9297, 0.9624]), "tencode_std": [0.1204, 0.1674, 0.1265],
        "aggregator": "salad", "desc_dim": OUT, "representation": "accumulate",
        "salad_clusters": CLUSTERS, "salad_cluster_dim": CLUSTER_DIM, "salad_token_dim": TOKEN_DIM,
        "salad_mlp_dim": HIDDEN, "salad_dropout": 0.3, "salad_proj": True, "salad_proj_dim": OUT,
    }
    config.update(config_over)
    model = {**prefixed("encoder.", bb), **prefixed("aggregator.", sal), **prefixed("proj.", pj)}
    return {"format_version": 1, "model": model, "config": config, "meta": {"step": 3500}}, (bb, sal, pj)


def test_released_megaevent_checkpoint_rebuilds_from_its_own_config(tmp_path, x):
    ckpt, (bb, sal, pj) = release_checkpoint()
    torch.save(ckpt, tmp_path / "megaevent_vitb14.pt")
    model = MegaEvent.from_checkpoint(tmp_path / "megaevent_vitb14.pt").eval()  # heads come from n_head
    r = model.load_report
    assert (r.layout, r.dropped) == ("megaevent-release", ["encoder.mask_token"])
    assert r.ignored == ["format_version", "config", "meta"]
    assert (model.vit.num_heads, model.vit.num_register_tokens, model.image_size) == (HEADS, 4, 322)
    assert model.mean == (0.9673, 0.9297, 0.9624) and model.std == (0.1204, 0.1674, 0.1265)
    assert model.representation == "accumulate"
    with torch.no_grad():
        close(model(x), ref_megaloc(bb, sal, pj, x))


def test_release_with_another_aggregator_is_refused_with_the_reason(tmp_path):
    ckpt, _ = release_checkpoint(aggregator="gem")
    torch.save(ckpt, tmp_path / "gem.pt")
    with pytest.raises(ValueError, match="aggregator='gem'; this network's aggregator is SALAD"):
        MegaEvent.from_checkpoint(tmp_path / "gem.pt")


def test_save_writes_safetensors_and_config_that_reload_unaided(tmp_path, x):
    torch.manual_seed(0)
    cfg = ViTConfig(embed_dim=DIM, depth=DEPTH, num_heads=HEADS, num_register_tokens=4, init_values=0.5)
    salad = SaladConfig(num_clusters=CLUSTERS, cluster_dim=CLUSTER_DIM, token_dim=TOKEN_DIM, hidden_dim=HIDDEN)
    model = MegaEvent(cfg, salad=salad, descriptor_dim=OUT, image_size=224, mean=(0.9, 0.8, 0.9),
                      std=(0.2, 0.3, 0.2), representation="countmask").eval()
    out = model.save(tmp_path / "run")
    assert sorted(p.name for p in out.iterdir()) == ["config.json", "model.safetensors"]
    config = json.loads((out / "config.json").read_text())
    assert config["vit"]["num_heads"] == HEADS and config["mean"] == [0.9, 0.8, 0.9]
    assert (config["image_size"], config["representation"], config["backbone"]) == (224, "countmask", None)
    again = MegaEvent.from_checkpoint(out).eval()
    (out / "config.json").unlink()  # the safetensors metadata alone is enough
    alone = MegaEvent.from_checkpoint(out / "model.safetensors").eval()
    with torch.no_grad():
        want = model(x)
        for other in (again, alone):
            assert other.config() == model.config() and other.load_report.layout == "megaevent"
            torch.testing.assert_close(other(x), want, rtol=0, atol=0)


def test_saved_model_loads_into_an_existing_model_of_the_same_shape(tmp_path, x):
    torch.manual_seed(0)
    kw = dict(salad=SaladConfig(num_clusters=CLUSTERS, cluster_dim=CLUSTER_DIM, token_dim=TOKEN_DIM, hidden_dim=HIDDEN),
              descriptor_dim=OUT)
    a = MegaEvent(ViTConfig(embed_dim=DIM, depth=DEPTH, num_heads=HEADS), **kw).eval()
    a.save(tmp_path / "a")
    b = MegaEvent(ViTConfig(embed_dim=DIM, depth=DEPTH, num_heads=HEADS), **kw).eval()
    report = b.load_checkpoint(tmp_path / "a")
    assert report.loaded == len(a.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(b(x), a(x), rtol=0, atol=0)


# --------------------------------------------------------------------------- corrupted dicts


def _corrupt(sd, drop, add, reshape):
    sd = dict(sd)
    del sd[drop]
    sd[add] = torch.zeros(3)
    sd[reshape] = sd[reshape].t().contiguous()
    return sd


def _write(tmp_path, layout, sd):
    if layout == "megaloc":
        save_file(sd, str(tmp_path / "model.safetensors"))
        return tmp_path / "model.safetensors"
    path = tmp_path / f"{layout}.pt"
    torch.save({"event_encoder": sd} if layout == "gept" else sd, path)
    return path


CORRUPTIONS = {
    "dinov2": (lambda: dinov2_state(), "blocks.1.attn.qkv.bias", "blocks.0.attn.extra", "blocks.1.mlp.fc2.weight",
               "backbone.blocks.1.attn.qkv.bias"),
    "gept": (lambda: dinov2_state(registers=4), "norm.bias", "head.weight", "blocks.1.mlp.fc1.weight",
             "backbone.norm.bias"),
    "megaloc": (lambda: {**prefixed("backbone.", dinov2_state()), **prefixed("aggregator.agg.", salad_state()),
                         **prefixed("aggregator.linear.", proj_state())},
                "aggregator.agg.score.0.bias", "aggregator.agg.extra", "backbone.blocks.0.mlp.fc2.weight",
                "aggregator.score.0.bias"),
}


@pytest.mark.parametrize("layout", sorted(CORRUPTIONS))
def test_corrupted_dict_names_missing_unexpected_and_misshaped_keys_and_the_layout(tmp_path, layout):
    make, drop, add, reshape, missing_as = CORRUPTIONS[layout]
    path = _write(tmp_path, layout, _corrupt(make(), drop, add, reshape))
    with pytest.raises(CheckpointMismatchError) as info:
        MegaEvent.from_checkpoint(path, num_heads=HEADS, **({} if layout == "megaloc" else SMALL_HEAD))
    msg, err = str(info.value), info.value
    assert f"layout assumed: '{layout}'" in msg and str(path) in msg
    assert f"missing (1): {missing_as}" in msg
    assert f"unexpected (1): {add}" in msg
    assert f"mis-shaped (1): {reshape} (checkpoint" in msg
    assert (err.missing, len(err.unexpected), len(err.misshaped)) == ([missing_as], 1, 1)


def test_corrupted_release_checkpoint_fails_and_non_strict_tolerates_only_missing_and_unexpected(tmp_path):
    ckpt, _ = release_checkpoint()
    m = ckpt["model"]
    del m["proj.bias"]
    m["encoder.blocks.0.extra"] = torch.zeros(1)
    torch.save(ckpt, tmp_path / "broken.pt")
    expected = r"(?s)'megaevent-release'.*missing \(1\): proj\.bias.*unexpected \(1\): encoder\.blocks\.0\.extra"
    with pytest.raises(CheckpointMismatchError, match=expected):
        MegaEvent.from_checkpoint(tmp_path / "broken.pt")
    model = MegaEvent.from_checkpoint(tmp_path / "broken.pt", strict=False)
    assert model.load_report.missing == ["proj.bias"] and model.load_report.unexpected == ["encoder.blocks.0.extra"]
    m["proj.weight"] = m["proj.weight"][:, :-1]
    torch.save(ckpt, tmp_path / "broken.pt")
    with pytest.raises(CheckpointMismatchError, match="mis-shaped"):
        MegaEvent.from_checkpoint(tmp_path / "broken.pt", strict=False)


def test_megaloc_weights_do_not_fit_a_model_with_registers(tmp_path):
    sd = {**prefixed("backbone.", dinov2_state()), **prefixed("aggregator.agg.", salad_state()),
          **prefixed("aggregator.linear.", proj_state())}
    save_file(sd, str(tmp_path / "model.safetensors"))
    model = MegaEvent(ViTConfig(embed_dim=DIM, depth=DEPTH, num_heads=HEADS, num_register_tokens=4),
                      salad=SaladConfig(num_clusters=CLUSTERS, cluster_dim=CLUSTER_DIM, token_dim=TOKEN_DIM,
                                        hidden_dim=HIDDEN), descriptor_dim=OUT)
    expected = r"(?s)layout assumed: 'megaloc'.*missing \(1\): backbone\.register_tokens"
    with pytest.raises(CheckpointMismatchError, match=expected):
        model.load_checkpoint(tmp_path / "model.safetensors")


def test_forcing_the_wrong_layout_fails_with_the_layout_named(tmp_path):
    torch.save(dinov2_state(), tmp_path / "dinov2.pth")
    with pytest.raises(CheckpointMismatchError, match="layout 'gept' needs a state dict under 'event_encoder'"):
        MegaEvent.from_checkpoint(tmp_path / "dinov2.pth", layout="gept")


# --------------------------------------------------------------------------- unreadable files


def test_missing_file_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="checkpoint not found: .*nowhere.pt"):
        MegaEvent.from_checkpoint(tmp_path / "nowhere.pt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty has no model.safetensors"):
        MegaEvent.from_checkpoint(tmp_path / "empty")


def test_pickled_objects_are_refused_not_executed(tmp_path):
    torch.save({"model": dinov2_state(), "args": argparse.Namespace(lr=1.0)}, tmp_path / "trainer.pt")
    with pytest.raises(ValueError, match="cannot be read safely"):
        MegaEvent.from_checkpoint(tmp_path / "trainer.pt")


def test_unknown_layout_lists_the_keys_and_the_known_layouts(tmp_path):
    torch.save({"conv1.weight": torch.zeros(2, 3, 3, 3)}, tmp_path / "resnet.pt")
    expected = r"cannot tell the checkpoint layout from its keys \(conv1\.weight\); known layouts: megaevent"
    with pytest.raises(ValueError, match=expected):
        MegaEvent.from_checkpoint(tmp_path / "resnet.pt")
    torch.save(dinov2_state(), tmp_path / "dinov2.pth")
    with pytest.raises(TypeError, match=r"unknown override\(s\) \['heads'\]"):
        MegaEvent.from_checkpoint(tmp_path / "dinov2.pth", heads=2)


def _saved_tiny(tmp_path):
    torch.manual_seed(0)
    model = MegaEvent(ViTConfig(embed_dim=DIM, depth=DEPTH, num_heads=HEADS), descriptor_dim=OUT,
                      salad=SaladConfig(num_clusters=CLUSTERS, cluster_dim=CLUSTER_DIM, token_dim=TOKEN_DIM,
                                        hidden_dim=HIDDEN)).eval()
    return model, model.save(tmp_path / "run")


@pytest.mark.parametrize("keep", ["half", "header"])
def test_truncated_safetensors_is_a_value_error_naming_the_file(tmp_path, keep):
    _, out = _saved_tiny(tmp_path)
    data = (out / "model.safetensors").read_bytes()
    cut = tmp_path / "cut.safetensors"
    cut.write_bytes(data[: len(data) // 2] if keep == "half" else data[:40])
    with pytest.raises(ValueError, match=r"cut\.safetensors: cannot be read as a safetensors file \(.+\); "
                                         r"it may be truncated or corrupt") as info:
        MegaEvent.from_checkpoint(cut)
    assert not isinstance(info.value, CheckpointMismatchError)
    with pytest.raises(ValueError, match=r"cut\.safetensors: cannot be read as a safetensors file"):
        _saved_tiny(tmp_path / "other")[0].load_checkpoint(cut)


@pytest.mark.parametrize("text", ["{not json", b"\xff\xfe{"], ids=["bad-json", "not-utf8"])
def test_unreadable_config_json_is_ignored_with_a_warning_and_the_metadata_config_used(tmp_path, x, text):
    model, out = _saved_tiny(tmp_path)
    sidecar = out / "config.json"
    sidecar.write_bytes(text if isinstance(text, bytes) else text.encode())
    with pytest.warns(UserWarning, match=r"config\.json: ignoring an unreadable config\.json"):
        again = MegaEvent.from_checkpoint(out).eval()
    assert again.config() == model.config() and again.load_report.layout == "megaevent"
    with torch.no_grad():
        torch.testing.assert_close(again(x), model(x), rtol=0, atol=0)
