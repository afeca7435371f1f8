"""Named starting configs: the authors' released recipes (``docs/train.md``) and ``tiny``.

``vits14`` / ``vitb14`` are ``configs/train/{vits,vitb}_salad.yaml`` of the authors' code: six
streams of P = 64 places x K = 4 images (1,536 images a step), AdamW at 5e-5 with the encoder
at 0.1x, weight decay on the head's weights only, 2,000 steps with a 500-step warm-up then
cosine, clip 1.0, AMP and gradient checkpointing on CUDA, validation every 250 steps. ViT/S
trains its last 4 blocks and starts SALAD at random; ViT/B trains all 12 and starts SALAD and
the projection from MegaLoc (``init.head``: a local ``model.safetensors``). The stream paths and
the init files are the user's to set (``--set data.streams.0.path=...`` or a YAML file).

``tiny`` is a 1 M-parameter network (128 wide, 3 blocks, 16 SALAD clusters, 256-d descriptors,
112 px) trained from random init, everything trainable, at lr 3e-3, with the paper's noise but no
crop or swap (see below), for tests and the demo: a few hundred steps take one to three minutes
on two CPU cores.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Callable, Dict

from ..model.config import BACKBONES, SaladConfig, ViTConfig
from .config import (
    AugmentConfig,
    ConfigError,
    DataConfig,
    ModelConfig,
    OptimConfig,
    RunConfig,
    StreamConfig,
    TrainableConfig,
    TrainConfig,
    ValidateConfig,
    check,
)

#: The six streams of the released recipe, in the order that gives their place-id offsets
#: (GSV 0, SF-XL frontal 1e8, SF-XL lateral 2e8, MSLS 3e8, MegaScenes 4e8, ScanNet 5e8).
RELEASED_STREAMS = (
    StreamConfig(kind="gsv_cities"),
    StreamConfig(kind="sfxl_frontal"),
    StreamConfig(kind="sfxl_lateral"),
    StreamConfig(kind="msls", max_images=64),
    StreamConfig(kind="megascenes", max_images=64),
    StreamConfig(kind="scannet"),
)


def _released(backbone: str, blocks: int) -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(vit=BACKBONES[backbone]),
        trainable=TrainableConfig(blocks=blocks, patch_embed=True, norms=True, tokens=False),
        data=DataConfig(streams=[replace(s) for s in RELEASED_STREAMS], places_per_batch=64, images_per_place=4),
        augment=AugmentConfig(noise="v8"),
        optim=OptimConfig(lr=5e-5, encoder_lr_scale=0.1, weight_decay=1e-3, steps=2000, warmup=500, clip=1.0),
        run=RunConfig(amp=True, grad_checkpointing=True, save_every=500, save_minutes=30.0),
        validate=ValidateConfig(every=250, at_start=True),
    )


def vits14() -> TrainConfig:
    return _released("vits14", blocks=4)


def vitb14() -> TrainConfig:
    return _released("vitb14", blocks=-1)


def tiny() -> TrainConfig:
    return TrainConfig(
        model=ModelConfig(
            vit=ViTConfig(embed_dim=128, depth=3, num_heads=2),
            salad=SaladConfig(num_clusters=16, cluster_dim=32, token_dim=32, hidden_dim=128, dropout=0.0),
            descriptor_dim=256,
            image_size=112,
        ),
        trainable=TrainableConfig(blocks=-1, patch_embed=True, norms=True, tokens=True),
        data=DataConfig(places_per_batch=16, images_per_place=4, image_size=112, workers=1, stats_images=500),
        # Measured on the generated places (200 x 4 views, 100 held out, 100 steps): with the paper's
        # noise alone held-out R@1 rises 0.18 -> 0.46; a RandomResizedCrop of scale (0.7, 1) keeps it
        # at 0.18 (a from-scratch network cannot learn that invariance in minutes), so tiny resizes
        # the whole frame and keeps the polarity.
        augment=AugmentConfig(noise="paper", swap_p=0.0, crop_scale=(1.0, 1.0), crop_ratio=(1.0, 1.0)),
        optim=OptimConfig(lr=3e-3, encoder_lr_scale=1.0, weight_decay=1e-3, steps=300, warmup=30, clip=1.0),
        run=RunConfig(amp=False, grad_checkpointing=False, save_every=100, save_minutes=10.0),
        validate=ValidateConfig(every=100, at_start=True, batch_size=64),
    )


PRESETS: Dict[str, Callable[[], TrainConfig]] = {"vits14": vits14, "vitb14": vitb14, "tiny": tiny}


def preset(name: str) -> TrainConfig:
    """A fresh copy of preset ``name`` (``vits14``, ``vitb14``, ``tiny``)."""
    if name not in PRESETS:
        raise ConfigError(f"preset: unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    cfg = PRESETS[name]()
    cfg.preset = name
    return check(cfg)


__all__ = ["PRESETS", "RELEASED_STREAMS", "preset"]
