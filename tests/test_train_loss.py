"""The per-stream loss equals pytorch-metric-learning's and a plain-torch multi-similarity loss; the
parameter groups, freezing and schedule follow the released recipe (``docs/train.md``)."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")
pml = pytest.importorskip("pytorch_metric_learning")

import torch.nn.functional as F  # noqa: E402
from pytorch_metric_learning import losses, miners  # noqa: E402

from megaevent.model import MegaEvent, SaladConfig, ViTConfig  # noqa: E402
from megaevent.train import (  # noqa: E402
    MultiSimilarity,
    build_optimizer,
    build_scheduler,
    lr_factor,
    param_groups,
    preset,
    set_trainable,
)

torch.set_num_threads(2)


def plain_multi_similarity(x: torch.Tensor, labels: torch.Tensor, alpha: float = 1.0, beta: float = 50.0,
                           base: float = 0.0, epsilon: float = 0.1) -> torch.Tensor:
    """Wang et al. 2019, written out: mine (hard positives below the hardest negative + eps, hard
    negatives above the easiest positive - eps), then the soft-weighted pair terms, mean over anchors."""
    x = F.normalize(x, dim=1)
    s = x @ x.T
    same = labels[:, None] == labels[None, :]
    eye = torch.eye(len(x), dtype=torch.bool)
    pos, neg = same & ~eye, ~same
    max_neg = torch.where(neg, s, torch.full_like(s, -math.inf)).amax(1, keepdim=True)
    min_pos = torch.where(pos, s, torch.full_like(s, math.inf)).amin(1, keepdim=True)
    hard_pos = pos & (s - epsilon < max_neg)
    hard_neg = neg & (s + epsilon > min_pos)
    zero = torch.zeros_like(s)
    pos_term = torch.log1p(torch.where(hard_pos, torch.exp(-alpha * (s - base)), zero).sum(1)) / alpha
    neg_term = torch.log1p(torch.where(hard_neg, torch.exp(beta * (s - base)), zero).sum(1)) / beta
    return (pos_term + neg_term).mean()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_loss_equals_pml_and_plain_torch(seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    labels = torch.arange(16).repeat_interleave(4) + 3 * 100_000_000
    centres = torch.randn(16, 32, generator=g)
    x = F.normalize(centres.repeat_interleave(4, 0) + 0.9 * torch.randn(64, 32, generator=g), dim=1).requires_grad_()
    ours, pairs = MultiSimilarity(preset("tiny").loss)(x, labels)
    ref = losses.MultiSimilarityLoss(alpha=1, beta=50, base=0)(x, labels, miners.MultiSimilarityMiner(epsilon=0.1)(x, labels))
    plain = plain_multi_similarity(x, labels)
    assert pairs > 0 and 0 < float(ours.detach()) < 10
    assert torch.allclose(ours, ref, rtol=1e-6, atol=1e-7)
    assert torch.allclose(ours, plain, rtol=1e-5, atol=1e-6)
    g1, = torch.autograd.grad(ours, x)
    g2, = torch.autograd.grad(plain, x)
    assert torch.allclose(g1, g2, rtol=1e-4, atol=1e-6)


def test_loss_is_float32_under_half_inputs() -> None:
    labels = torch.arange(4).repeat_interleave(2)
    x = F.normalize(torch.randn(8, 16), dim=1)
    half, _ = MultiSimilarity(preset("tiny").loss)(x.half(), labels)
    assert half.dtype == torch.float32
    assert torch.allclose(half, plain_multi_similarity(x.half().float(), labels), atol=1e-5)


def _net() -> MegaEvent:
    # the released ViT/S layout (12 blocks, no registers), narrow so it builds in milliseconds
    return MegaEvent(ViTConfig(embed_dim=64, depth=12, num_heads=1), salad=SaladConfig(num_clusters=4, cluster_dim=8,
                     token_dim=8, hidden_dim=16), descriptor_dim=32, image_size=56)


def test_vits14_trains_last_four_blocks_norms_and_patch_embed() -> None:
    cfg = preset("vits14")
    net = _net()
    set_trainable(net, cfg.trainable)
    trains = {n for n, p in net.named_parameters() if p.requires_grad}
    assert "backbone.blocks.8.attn.qkv.weight" in trains and "backbone.blocks.11.mlp.fc2.bias" in trains
    assert "backbone.blocks.7.attn.qkv.weight" not in trains and "backbone.blocks.0.mlp.fc1.weight" not in trains
    assert "backbone.blocks.0.norm1.weight" in trains and "backbone.norm.weight" in trains
    assert "backbone.patch_embed.proj.weight" in trains
    assert not {"backbone.cls_token", "backbone.pos_embed"} & trains
    assert all(n in trains for n, _ in net.named_parameters() if n.startswith(("aggregator.", "proj.")))
    groups = {g["name"]: g for g in param_groups(net, cfg.optim)}
    assert groups["encoder"]["lr"] == pytest.approx(5e-6) and groups["encoder"]["weight_decay"] == 0.0
    assert groups["head"]["lr"] == 5e-5 and groups["head"]["weight_decay"] == 1e-3
    assert groups["head_no_decay"]["weight_decay"] == 0.0
    assert all(p.ndim >= 2 for p in groups["head"]["params"]) and all(p.ndim < 2 for p in groups["head_no_decay"]["params"])
    names = {id(p): n for n, p in net.named_parameters()}
    assert {names[id(p)] for p in groups["head"]["params"]} >= {"proj.weight", "aggregator.score.0.weight"}
    assert "aggregator.dust_bin" in {names[id(p)] for p in groups["head_no_decay"]["params"]}
    assert sum(len(g["params"]) for g in groups.values()) == len(trains)
    vitb = preset("vitb14")
    set_trainable(net, vitb.trainable)
    assert net.backbone.blocks[0].attn.qkv.weight.requires_grad and not net.backbone.cls_token.requires_grad


def test_warmup_then_cosine_to_zero() -> None:
    f = lr_factor(500, 2000)
    assert f(0) == pytest.approx(1 / 500) and f(249) == pytest.approx(0.5) and f(499) == pytest.approx(1.0)
    assert f(500) == pytest.approx(1.0) and f(1250) == pytest.approx(0.5) and f(2000) == pytest.approx(0.0)
    assert all(f(s) >= f(s + 1) for s in range(500, 2000))
    cfg = preset("vits14").optim
    net = _net()
    set_trainable(net, preset("vits14").trainable)
    opt = build_optimizer(net, cfg)
    sched = build_scheduler(opt, cfg)
    seen = []
    for step in range(3):
        seen.append([g["lr"] for g in opt.param_groups])
        opt.step()
        sched.step()
    assert seen[0] == pytest.approx([5e-6 / 500, 5e-5 / 500, 5e-5 / 500])
    assert seen[2] == pytest.approx([5e-6 * 3 / 500, 5e-5 * 3 / 500, 5e-5 * 3 / 500])
