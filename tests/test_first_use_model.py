"""Issue 23, items 7 and 12: a loaded checkpoint is ready for inference, the authors' exports
without a projection load, and a bare DINOv2 backbone with registers is interpolated as the code
that trained it (or, where the file cannot tell, as the user says, with a warning)."""

from __future__ import annotations

import warnings

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("timm")
from megaevent.model import MegaEvent, SaladConfig, ViTConfig  # noqa: E402
from tests.test_model_checkpoints import (  # noqa: E402
    CLUSTER_DIM, CLUSTERS, DEPTH, DIM, HEADS, HIDDEN, SMALL_HEAD, TOKEN_DIM, close, dinov2_state, ref_dinov2, ref_salad,
    release_checkpoint, tokens,
)

torch.set_num_threads(2)


@pytest.fixture
def x():
    torch.manual_seed(0)
    return torch.randn(2, 3, 224, 252)


# --- 7 ----------------------------------------------------------------------------------------

def test_from_checkpoint_returns_the_model_in_eval_mode(tmp_path, x):
    torch.manual_seed(0)
    vit = ViTConfig(embed_dim=DIM, depth=DEPTH, num_heads=HEADS, init_values=0.5)
    salad = SaladConfig(num_clusters=CLUSTERS, cluster_dim=CLUSTER_DIM, token_dim=TOKEN_DIM, hidden_dim=HIDDEN, dropout=0.3)
    net = MegaEvent(vit, salad=salad, descriptor_dim=32, image_size=224)
    net.save(tmp_path / "m")
    loaded = MegaEvent.from_checkpoint(tmp_path / "m")
    assert not loaded.training and not any(m.training for m in loaded.modules())
    with torch.no_grad():
        torch.testing.assert_close(loaded(x), net.eval()(x), rtol=0, atol=0)  # SALAD's dropout is off
    assert "eval mode" in MegaEvent.from_checkpoint.__doc__


# --- 12: the authors' salad_proj: false -------------------------------------------------------

def salad_only_release(**config):
    ckpt, (bb, sal, _) = release_checkpoint(**config)
    ckpt["model"] = {k: v for k, v in ckpt["model"].items() if not k.startswith("proj.")}
    return ckpt, bb, sal


@pytest.mark.parametrize("config", [{"salad_proj": False}, {}], ids=["salad_proj-false", "no-config-key"])
def test_release_without_projection_loads_with_salads_descriptor(tmp_path, x, config):
    ckpt, bb, sal = salad_only_release(**config)
    if not config:
        del ckpt["config"]["salad_proj"]
    torch.save(ckpt, tmp_path / "salad_only.pt")
    model = MegaEvent.from_checkpoint(tmp_path / "salad_only.pt")
    assert not model.projected and model.descriptor_dim == CLUSTERS * CLUSTER_DIM + TOKEN_DIM  # 64 x 128 + 256 = 8448 at full size
    assert model.load_report.missing == [] and model.load_report.unexpected == []
    cls, patches = ref_dinov2(bb, x)
    with torch.no_grad():
        close(model(x), ref_salad(sal, patches, cls))
    model.save(tmp_path / "saved")  # and it reloads as it is
    again = MegaEvent.from_checkpoint(tmp_path / "saved")
    assert not again.projected and again.config()["descriptor_dim"] is None
    with torch.no_grad():
        close(again(x), model(x))


def test_release_that_says_it_has_a_projection_still_needs_it(tmp_path):
    ckpt, _, _ = salad_only_release(salad_proj=True)
    torch.save(ckpt, tmp_path / "cut.pt")
    with pytest.raises(ValueError, match=r"missing \(2\): proj\.bias, proj\.weight"):
        MegaEvent.from_checkpoint(tmp_path / "cut.pt")


# --- 12: a bare DINOv2 backbone with registers -------------------------------------------------

def test_bare_backbone_with_registers_warns_and_loads_as_the_user_says(tmp_path, x):
    sd = dinov2_state(registers=4, seed=9)
    torch.save(sd, tmp_path / "encoder.pth")
    with pytest.warns(UserWarning, match=r"encoder\.pth: a DINOv2 backbone with registers.*Pass layout='dinov2' if it is a GEPT"):
        hub = MegaEvent.from_checkpoint(tmp_path / "encoder.pth", num_heads=HEADS, **SMALL_HEAD)
    assert hub.load_report.layout == "dinov2-hub" and (hub.vit.interpolate_offset, hub.vit.interpolate_antialias) == (0.0, True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ours = MegaEvent.from_checkpoint(tmp_path / "encoder.pth", layout="dinov2", num_heads=HEADS, **SMALL_HEAD)
    assert (ours.vit.interpolate_offset, ours.vit.interpolate_antialias) == (0.1, False)
    for got, want in zip(tokens(ours, x), ref_dinov2(sd, x)):  # DinoVisionTransformer's defaults: the training code's
        close(got, want)
    assert (tokens(ours, x)[1] - tokens(hub, x)[1]).abs().max() > 1e-3  # the two readings differ


def test_bare_backbone_is_told_apart_by_the_hubs_file_name_or_a_grid_the_hub_never_used(tmp_path):
    sd = dinov2_state(registers=4, seed=10)
    torch.save(sd, tmp_path / "dinov2_vitb14_reg4_pretrain.pth")
    sd16 = dict(sd, pos_embed=torch.randn(1, 1 + 16 * 16, DIM) * 0.2)  # trained at 224 px: not a hub model
    torch.save(sd16, tmp_path / "gept_vitb_224.pth")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        hub = MegaEvent.from_checkpoint(tmp_path / "dinov2_vitb14_reg4_pretrain.pth", num_heads=HEADS, **SMALL_HEAD)
        other = MegaEvent.from_checkpoint(tmp_path / "gept_vitb_224.pth", num_heads=HEADS, **SMALL_HEAD)
    assert hub.load_report.layout == "dinov2-hub" and (hub.vit.interpolate_offset, hub.vit.interpolate_antialias) == (0.0, True)
    assert other.load_report.layout == "dinov2" and other.vit.pos_grid == 16
    assert (other.vit.interpolate_offset, other.vit.interpolate_antialias) == (0.1, False)
