"""Shapes of the MegaEvent network (``docs/model.md``). Plain dataclasses: no torch needed to read them."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Dict, Tuple, Union

#: ImageNet statistics, the normalisation a checkpoint gets when it carries none.
IMAGENET_MEAN: Tuple[float, float, float] = (0.485, 0.456, 0.406)
IMAGENET_STD: Tuple[float, float, float] = (0.229, 0.224, 0.225)
#: Statistics of GEPT's event frames (its NIMA_MEAN / NIMA_STD); offered, never applied unasked.
GEPT_EVENT_MEAN: Tuple[float, float, float] = (0.9673029496145361, 0.929740832760733, 0.9624378831461544)
GEPT_EVENT_STD: Tuple[float, float, float] = (0.12036860792540319, 0.1674319634709885, 0.12649585555644863)


@dataclass(frozen=True)
class ViTConfig:
    """A DINOv2-layout ViT: pre-norm blocks with LayerScale, patch embedding by convolution.

    ``pos_grid`` is the grid the position embedding was learnt on (518 px / 14 = 37). The
    interpolation settings are DINOv2's own: ``DinoVisionTransformer``'s defaults (offset 0.1,
    no antialias) are what GEPT, MegaLoc and MegaEvent use; the hub's register models use
    offset 0 with antialias.
    """

    embed_dim: int = 384
    depth: int = 12
    num_heads: int = 6
    num_register_tokens: int = 0
    patch_size: int = 14
    pos_grid: int = 37
    mlp_ratio: float = 4.0
    init_values: float = 1e-5
    interpolate_offset: float = 0.1
    interpolate_antialias: bool = False

    def __post_init__(self) -> None:
        for name in ("embed_dim", "depth", "num_heads", "patch_size", "pos_grid"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"ViTConfig.{name} must be at least 1, got {getattr(self, name)}")
        if self.num_register_tokens < 0:
            raise ValueError(f"ViTConfig.num_register_tokens must be >= 0, got {self.num_register_tokens}")
        if self.embed_dim % self.num_heads:
            raise ValueError(f"embed_dim {self.embed_dim} is not divisible by num_heads {self.num_heads}")


@dataclass(frozen=True)
class SaladConfig:
    """SALAD as MegaLoc configures it: 64 x 256 clusters + a 256-d scene token = 16,640."""

    num_clusters: int = 64
    cluster_dim: int = 256
    token_dim: int = 256
    hidden_dim: int = 512
    dropout: float = 0.3
    sinkhorn_iters: int = 3
    dustbin_init: float = 1.0

    def __post_init__(self) -> None:
        for name in ("num_clusters", "cluster_dim", "token_dim", "hidden_dim", "sinkhorn_iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SaladConfig.{name} must be at least 1, got {getattr(self, name)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"SaladConfig.dropout must be in [0, 1), got {self.dropout}")

    @property
    def out_dim(self) -> int:
        return self.num_clusters * self.cluster_dim + self.token_dim


#: The two released backbones: GEPT ViT/S (no registers) and ViT/B (4 registers).
BACKBONES: Dict[str, ViTConfig] = {
    "vits14": ViTConfig(embed_dim=384, depth=12, num_heads=6, num_register_tokens=0),
    "vitb14": ViTConfig(embed_dim=768, depth=12, num_heads=12, num_register_tokens=4),
}
DESCRIPTOR_DIM = 8448
INFERENCE_SIZE = 322
TRAINING_SIZE = 224


def resolve_backbone(backbone: Union[str, ViTConfig]) -> ViTConfig:
    if isinstance(backbone, ViTConfig):
        return backbone
    if isinstance(backbone, str) and backbone in BACKBONES:
        return BACKBONES[backbone]
    raise ValueError(f"unknown backbone {backbone!r}; choose one of {sorted(BACKBONES)} or pass a ViTConfig")


def backbone_name(cfg: ViTConfig) -> Union[str, None]:
    """The preset name a config equals (interpolation settings aside), else None."""
    for name, preset in BACKBONES.items():
        if replace(cfg, interpolate_offset=preset.interpolate_offset,
                   interpolate_antialias=preset.interpolate_antialias, init_values=preset.init_values) == preset:
            return name
    return None
