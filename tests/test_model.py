"""The MegaEvent network: shapes, norms, Sinkhorn, parameter totals, preprocessing, bad input."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("timm")

from megaevent.model import (  # noqa: E402
    IMAGENET_MEAN,
    IMAGENET_STD,
    SALAD,
    MegaEvent,
    SaladConfig,
    ViTConfig,
    log_sinkhorn,
    preprocess,
)

torch.set_num_threads(2)
# LayerScale at 0.5, not 1e-5, so the blocks visibly shape the output
TINY_VIT = ViTConfig(embed_dim=32, depth=2, num_heads=2, init_values=0.5)
TINY_SALAD = SaladConfig(num_clusters=8, cluster_dim=16, token_dim=16, hidden_dim=32)


def tiny(**kw) -> MegaEvent:
    torch.manual_seed(0)
    kw.setdefault("salad", TINY_SALAD)
    kw.setdefault("descriptor_dim", 64)
    return MegaEvent(kw.pop("backbone", TINY_VIT), **kw).eval()


def n_params(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


@pytest.fixture(scope="module")
def vits14() -> MegaEvent:
    torch.manual_seed(0)
    return MegaEvent("vits14").eval()


# --------------------------------------------------------------------------- shapes and norms


@pytest.mark.parametrize("batch, size", [(2, (224, 224)), (1, (322, 322)), (1, (182, 322))],
                         ids=["224", "322", "182x322"])
def test_vits14_gives_unit_8448_d_descriptors_at_training_inference_and_non_square_sizes(vits14, batch, size):
    x = torch.randn(batch, 3, *size)
    with torch.inference_mode():
        d = vits14(x)
    assert d.shape == (batch, 8448)
    torch.testing.assert_close(d.norm(dim=-1), torch.ones(batch), rtol=0, atol=1e-5)
    assert torch.isfinite(d).all() and not torch.allclose(d[0], d[-1].roll(1))


def test_pos_embed_is_resized_from_the_37x37_grid_to_the_input_grid(vits14):
    vit = vits14.backbone
    assert vit.pos_embed.shape == (1, 1 + 37 * 37, 384)
    for h, w in [(16, 16), (23, 23), (13, 23)]:
        assert vit.interpolate_pos_embed(h, w).shape == (1, 1 + h * w, 384)
    assert vit.interpolate_pos_embed(37, 37) is vit.pos_embed  # 518 px: DINOv2 uses it as is
    cls, patches = vit.forward_tokens(torch.zeros(1, 3, 224, 322))
    assert cls.shape == (1, 384) and patches.shape == (1, 384, 16, 23)


def test_vitb14_has_four_registers_twelve_heads_and_gives_unit_descriptors():
    torch.manual_seed(0)
    model = MegaEvent("vitb14").eval()
    assert model.backbone.register_tokens.shape == (1, 4, 768)
    assert model.backbone.blocks[0].attn.num_heads == 12
    assert n_params(model) == 228_642_625
    with torch.inference_mode():
        d = model(torch.randn(1, 3, 224, 224))
    assert d.shape == (1, 8448)
    assert abs(d.norm().item() - 1) < 1e-5


def test_registers_follow_the_class_token_and_carry_no_position_embedding():
    vit = tiny(backbone=ViTConfig(embed_dim=32, depth=2, num_heads=2, num_register_tokens=4)).backbone
    grid = torch.randn(2, 3, 5, 32)  # patch embedding output, NHWC
    with torch.no_grad():
        seq, pos = vit._pos_embed(grid), vit.interpolate_pos_embed(3, 5)
    assert seq.shape == (2, 1 + 4 + 15, 32) and pos.shape == (1, 1 + 15, 32)
    torch.testing.assert_close(seq[:, 0], (vit.cls_token + pos[:, :1]).expand(2, 1, 32)[:, 0])
    assert torch.equal(seq[:, 1:5], vit.register_tokens.expand(2, 4, 32))
    torch.testing.assert_close(seq[:, 5:], grid.reshape(2, 15, 32) + pos[:, 1:])


def test_descriptor_is_unit_norm_projection_of_a_salad_vector_of_unit_token_and_unit_clusters():
    model = tiny()
    x = torch.randn(3, 3, 112, 154)
    with torch.no_grad():
        cls, patches = model.backbone.forward_tokens(x)
        s = model.aggregator(patches, cls)
        d = model(x)
    m, dim, t = TINY_SALAD.num_clusters, TINY_SALAD.cluster_dim, TINY_SALAD.token_dim
    assert s.shape == (3, t + m * dim)
    # token and every cluster were unit vectors before the final L2 over 1 + m of them
    expected = torch.full((3,), 1 / math.sqrt(m + 1))
    torch.testing.assert_close(s[:, :t].norm(dim=-1), expected)
    local = s[:, t:].reshape(3, dim, m)  # published order: feature d of cluster k at d * m + k
    torch.testing.assert_close(local.norm(dim=1), expected[:, None].expand(3, m))
    torch.testing.assert_close(d, torch.nn.functional.normalize(model.proj(s), dim=-1))


def test_dropout_acts_only_in_training_mode():
    model = tiny()
    x = torch.randn(1, 3, 112, 112)
    with torch.no_grad():
        a, b = model(x), model(x)
        model.train()
        c = model(x)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.allclose(a, c)


def test_every_parameter_gets_a_gradient_so_the_whole_network_trains():
    model = tiny(backbone=ViTConfig(embed_dim=32, depth=2, num_heads=2, num_register_tokens=4, init_values=0.5)).train()
    model(torch.randn(2, 3, 112, 126)).sum().backward()
    assert [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0] == []


def test_bfloat16_autocast_gives_descriptors_close_to_float32():
    model = tiny()
    x = torch.randn(2, 3, 112, 112)
    with torch.no_grad():
        ref = model(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model(x)
    assert low.shape == ref.shape
    assert torch.nn.functional.cosine_similarity(low.float(), ref).min() > 0.98


# --------------------------------------------------------------------------- SALAD and Sinkhorn


def plain_sinkhorn(scores, dustbin, iters):
    """The dustbin formulation in the probability domain: P = diag(r) K diag(c) scaled by m + n."""
    b, m, n = scores.shape
    k = torch.cat([scores, torch.full((b, 1, n), float(dustbin), dtype=scores.dtype)], 1).exp()
    a = torch.full((m + 1,), 1.0 / (m + n), dtype=scores.dtype)
    a[-1] = (n - m) / (m + n)
    c = torch.ones(b, n, dtype=scores.dtype)
    for _ in range(iters):
        r = a / (k * c[:, None, :]).sum(2)
        c = (1.0 / (m + n)) / (k * r[:, :, None]).sum(1)
    return r[:, :, None] * k * c[:, None, :] * (m + n)


def test_log_sinkhorn_equals_the_probability_domain_dustbin_formulation():
    torch.manual_seed(0)
    scores = torch.randn(2, 8, 30, dtype=torch.float64)
    for iters in (1, 3, 10):
        got = log_sinkhorn(scores, torch.tensor(1.0, dtype=torch.float64), iters).exp()
        torch.testing.assert_close(got, plain_sinkhorn(scores, 1.0, iters), rtol=1e-10, atol=1e-12)


def test_sinkhorn_columns_sum_to_one_and_rows_converge_to_cluster_and_dustbin_marginals():
    torch.manual_seed(1)
    m, n = 16, 100
    scores = torch.randn(3, m, n, dtype=torch.float64) * 2
    p3 = log_sinkhorn(scores, torch.tensor(1.0, dtype=torch.float64), 3).exp()
    torch.testing.assert_close(p3.sum(1), torch.ones(3, n, dtype=torch.float64))  # column update comes last
    p = log_sinkhorn(scores, torch.tensor(1.0, dtype=torch.float64), 500).exp()
    rows = p.sum(2)
    torch.testing.assert_close(rows[:, :m], torch.ones(3, m, dtype=torch.float64), rtol=0, atol=1e-8)
    torch.testing.assert_close(rows[:, m], torch.full((3,), float(n - m), dtype=torch.float64), rtol=0, atol=1e-6)
    # after 3 steps the cluster rows are still approximate
    assert not torch.allclose(p3.sum(2)[:, :m], torch.ones(3, m, dtype=torch.float64), atol=1e-3)


def test_dustbin_takes_more_mass_when_its_score_rises():
    scores = torch.randn(1, 8, 40)
    low = log_sinkhorn(scores, torch.tensor(-2.0), 3).exp()[:, :-1].sum()
    high = log_sinkhorn(scores, torch.tensor(4.0), 3).exp()[:, :-1].sum()
    assert high < low


def test_salad_aggregation_equals_the_published_broadcast_sum():
    torch.manual_seed(0)
    salad = SALAD(24, TINY_SALAD).eval()
    x, t = torch.randn(2, 24, 5, 7), torch.randn(2, 24)
    with torch.no_grad():
        got = salad(x, t)
        f = salad.cluster_features(x).flatten(2)
        p = log_sinkhorn(salad.score(x).flatten(2), salad.dust_bin, 3).exp()[:, :-1]
        m, dim = TINY_SALAD.num_clusters, TINY_SALAD.cluster_dim
        summed = (f.unsqueeze(2).repeat(1, 1, m, 1) * p.unsqueeze(1).repeat(1, dim, 1, 1)).sum(-1)
        ref = torch.cat([torch.nn.functional.normalize(salad.token_features(t), dim=-1),
                         torch.nn.functional.normalize(summed, dim=1).flatten(1)], -1)
    torch.testing.assert_close(got, torch.nn.functional.normalize(ref, dim=-1))


def test_salad_and_sinkhorn_refuse_no_more_patches_than_clusters():
    salad = SALAD(24, TINY_SALAD)
    with pytest.raises(ValueError, match="more patches than clusters: a 2 x 4 patch grid has 8 patches for 8"):
        salad(torch.randn(1, 24, 2, 4), torch.randn(1, 24))
    with pytest.raises(ValueError, match="more patches than clusters"):
        log_sinkhorn(torch.randn(1, 8, 8), torch.tensor(1.0), 3)


def test_salad_defaults_are_megalocs_and_the_dustbin_starts_at_one():
    salad = SALAD(384)
    cfg = salad.cfg
    assert (cfg.num_clusters, cfg.cluster_dim, cfg.token_dim, cfg.hidden_dim) == (64, 256, 256, 512)
    assert (cfg.dropout, cfg.sinkhorn_iters, salad.out_dim) == (0.3, 3, 16640)
    assert salad.dust_bin.item() == 1.0 and salad.dust_bin.requires_grad


# --------------------------------------------------------------------------- parameter totals


def test_parameter_totals_reproduce_the_papers_163_5_m_and_228_6_m(vits14):
    with torch.device("meta"):  # the real constructor, without allocating 1 GB
        s, b = MegaEvent("vits14"), MegaEvent("vitb14")
    totals = {name: n_params(m) for name, m in (("vits14", s), ("vitb14", b))}
    assert totals == {"vits14": 163_526_209, "vitb14": 228_642_625}
    assert (round(totals["vits14"] / 1e6, 1), round(totals["vitb14"] / 1e6, 1)) == (163.5, 228.6)
    assert n_params(s.proj) == n_params(b.proj) == 16640 * 8448 + 8448  # 140.6 M
    assert n_params(s.backbone) == 22_056_192 and n_params(b.backbone) == 86_582_784
    assert n_params(vits14) == totals["vits14"]  # meta count == allocated count


# --------------------------------------------------------------------------- preprocessing


def test_preprocess_turns_uint8_frames_into_a_normalised_square_batch():
    white = np.full((260, 346, 3), 255, np.uint8)
    batch = preprocess([white, np.zeros((480, 640, 3), np.uint8)])
    assert batch.shape == (2, 3, 322, 322) and batch.dtype == torch.float32
    mean, std = torch.tensor(IMAGENET_MEAN).view(3, 1, 1), torch.tensor(IMAGENET_STD).view(3, 1, 1)
    torch.testing.assert_close(batch[0], ((1 - mean) / std).expand(3, 322, 322))  # constants survive the resize
    torch.testing.assert_close(batch[1], (-mean / std).expand(3, 322, 322))


def test_preprocess_keeps_an_image_already_at_size_and_uses_the_given_stats():
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, 224, 224, 3), dtype=np.uint8)
    out = preprocess(frames, 224, mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25))
    ref = (torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255 - 0.5) / 0.25
    torch.testing.assert_close(out, ref)


def test_model_preprocess_uses_the_stats_and_size_that_travel_with_the_model():
    model = tiny(mean=(0.9, 0.8, 0.9), std=(0.2, 0.3, 0.2), image_size=140)
    x = model.preprocess(np.full((100, 120, 3), 255, np.uint8))
    assert x.shape == (1, 3, 140, 140)
    torch.testing.assert_close(x[0, :, 0, 0], torch.tensor([0.5, 0.2 / 0.3, 0.5]))
    assert model(x).shape == (1, 64)


@pytest.mark.parametrize(
    "frames, match",
    [
        (np.zeros((32, 32, 3), np.float32), "expected uint8"),
        (np.zeros((32, 32, 4), np.uint8), r"expected H x W x 3, got shape \(32, 32, 4\)"),
        (np.zeros((32, 32), np.uint8), "H x W x 3 or B x H x W x 3"),
        ([], "no frames"),
        (np.zeros((0, 10, 10, 3), np.uint8), r"no frames given \(a batch of shape \(0, 10, 10, 3\)\)"),
        (torch.zeros(0, 10, 10, 3, dtype=torch.uint8), "no frames given"),
    ],
)
def test_preprocess_rejects_bad_frames(frames, match):
    with pytest.raises(ValueError, match=match):
        preprocess(frames)
    with pytest.raises(ValueError, match=match):
        tiny().preprocess(frames)


def test_model_preprocess_passes_an_explicit_size_on_and_refuses_zero():
    model, frame = tiny(image_size=56), np.zeros((20, 30, 3), np.uint8)
    assert model.preprocess(frame).shape == (1, 3, 56, 56)
    assert model.preprocess(frame, image_size=28).shape == (1, 3, 28, 28)
    for bad in (0, -14):
        with pytest.raises(ValueError, match=f"image_size must be positive, got {bad}"):
            model.preprocess(frame, image_size=bad)


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "x, error, match",
    [
        (torch.zeros(1, 1, 112, 112), ValueError, "expected 3 channels, got 1"),
        (torch.zeros(1, 3, 112, 112, dtype=torch.uint8), ValueError, "expected a float batch"),
        (torch.zeros(3, 112, 112), ValueError, r"expected a \(B, 3, H, W\) batch"),
        (torch.zeros(1, 3, 112, 120), ValueError, "not a multiple of the patch size 14"),
        (torch.zeros(1, 3, 28, 56), ValueError, "gives 8 patches, SALAD needs more than its 8 clusters"),
        (np.zeros((1, 3, 112, 112), np.float32), TypeError, "expected a torch.Tensor"),
    ],
)
def test_forward_rejects_bad_batches_with_a_clear_error(x, error, match):
    with pytest.raises(error, match=match):
        tiny()(x)


def test_an_empty_batch_is_refused_like_an_empty_frame_list():
    model = tiny()
    with pytest.raises(ValueError, match=r"empty batch of shape \(0, 3, 56, 56\): no frames given"):
        model(torch.zeros(0, 3, 56, 56))
    with pytest.raises(ValueError, match="no frames given"):
        model.backbone.forward_tokens(torch.zeros(0, 3, 56, 56))


def test_full_model_needs_more_than_64_patches(vits14):
    with pytest.raises(ValueError, match="112 x 112 gives 64 patches, SALAD needs more than its 64 clusters"):
        vits14(torch.zeros(1, 3, 112, 112))


def test_unknown_backbone_and_bad_configs_are_refused():
    with pytest.raises(ValueError, match=r"unknown backbone 'vitl14'; choose one of \['vitb14', 'vits14'\]"):
        MegaEvent("vitl14")
    with pytest.raises(ValueError, match="not divisible by num_heads"):
        ViTConfig(embed_dim=30, num_heads=4)
    with pytest.raises(ValueError, match="image_size 300 is not a multiple of the patch size 14"):
        tiny(image_size=300)
    with pytest.raises(ValueError, match="mean and std need 3 values"):
        tiny(std=(1.0, 0.0, 1.0))


def test_importing_megaevent_does_not_import_torch():
    code = "import sys, megaevent, megaevent.frames; assert 'torch' not in sys.modules, 'torch was imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
