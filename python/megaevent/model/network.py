"""The MegaEvent retrieval network: DINOv2 ViT -> SALAD -> Linear -> L2 (``docs/model.md``)."""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, fields, replace
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .checkpoints import (
    Checkpoint,
    LoadReport,
    PathLike,
    check_and_load,
    infer_geometry,
    map_checkpoint,
    read_checkpoint,
)
from .config import (
    DESCRIPTOR_DIM,
    IMAGENET_MEAN,
    IMAGENET_STD,
    INFERENCE_SIZE,
    SaladConfig,
    ViTConfig,
    backbone_name,
    resolve_backbone,
)
from .preprocess import FramesLike, preprocess
from .salad import SALAD
from .vit import DinoViT

CONFIG_FORMAT = "megaevent"
CONFIG_VERSION = 1
_VIT_FIELDS = {f.name for f in fields(ViTConfig)}
_SALAD_FIELDS = {f.name for f in fields(SaladConfig)}
_MODEL_ARGS = {"descriptor_dim", "image_size", "mean", "std", "representation"}


class MegaEvent(nn.Module):
    """``(B, 3, H, W)`` float batch -> ``(B, descriptor_dim)`` L2-normalised place descriptors.

    ``backbone`` is ``"vits14"`` (384 wide, 6 heads, no registers), ``"vitb14"`` (768 wide, 12
    heads, 4 registers) or a :class:`ViTConfig`. ``descriptor_dim=None`` leaves out the
    projection: the descriptor is SALAD's own (``salad.out_dim``; the authors' ``salad_proj:
    false``). ``image_size``, ``mean``, ``std`` and ``representation`` describe the input the
    weights expect; they travel with the checkpoint and drive :meth:`preprocess`. H and W must be
    multiples of the patch size (14) and give more patches than SALAD has clusters (64 clusters: at
    least 126 x 126). An empty batch (B = 0) is a ``ValueError`` ("no frames given"), as an empty
    frame list is for :meth:`preprocess`.
    """

    def __init__(
        self,
        backbone: Union[str, ViTConfig] = "vits14",
        *,
        salad: Optional[SaladConfig] = None,
        descriptor_dim: Optional[int] = DESCRIPTOR_DIM,
        image_size: int = INFERENCE_SIZE,
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
        representation: str = "accumulate",
    ) -> None:
        super().__init__()
        vit, salad = resolve_backbone(backbone), salad or SaladConfig()
        if descriptor_dim is not None and int(descriptor_dim) < 1:
            raise ValueError(f"descriptor_dim must be positive, got {descriptor_dim}")
        if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
            raise ValueError(f"mean and std need 3 values with std > 0, got {tuple(mean)} / {tuple(std)}")
        if int(image_size) % vit.patch_size:
            raise ValueError(f"image_size {image_size} is not a multiple of the patch size {vit.patch_size}")
        if not representation:
            raise ValueError("representation must be named (e.g. 'accumulate')")
        self.vit, self.salad = vit, salad
        self.image_size, self.representation = int(image_size), str(representation)
        self.mean, self.std = tuple(float(v) for v in mean), tuple(float(v) for v in std)
        self.backbone = DinoViT(vit)
        self.aggregator = SALAD(vit.embed_dim, salad)
        self.proj = nn.Identity() if descriptor_dim is None else nn.Linear(salad.out_dim, int(descriptor_dim))
        self.load_report: Optional[LoadReport] = None

    @property
    def projected(self) -> bool:
        return isinstance(self.proj, nn.Linear)

    @property
    def descriptor_dim(self) -> int:
        return self.proj.out_features if self.projected else self.salad.out_dim

    def extra_repr(self) -> str:
        v, s = self.vit, self.salad
        return (f"{backbone_name(v) or 'custom ViT'}: {v.embed_dim} wide, {v.depth} blocks, {v.num_heads} heads, "
                f"{v.num_register_tokens} registers; SALAD {s.num_clusters}x{s.cluster_dim}+{s.token_dim}; "
                + (f"{s.out_dim} -> {self.descriptor_dim}" if self.projected else f"{s.out_dim}, no projection"))

    def describe(self) -> str:
        return f"MegaEvent({self.extra_repr()})"

    # ------------------------------------------------------------------ forward

    def check_input(self, x: Tensor) -> None:
        if not isinstance(x, Tensor):
            raise TypeError(f"expected a torch.Tensor batch (B, 3, H, W), got {type(x).__name__}")
        if x.ndim != 4:
            raise ValueError(f"expected a (B, 3, H, W) batch, got shape {tuple(x.shape)}")
        if x.shape[0] == 0:
            raise ValueError(f"empty batch of shape {tuple(x.shape)}: no frames given")
        if x.shape[1] != 3:
            raise ValueError(f"expected 3 channels, got {x.shape[1]} (shape {tuple(x.shape)})")
        if not x.is_floating_point():
            raise ValueError(f"expected a float batch, got {x.dtype}; MegaEvent.preprocess turns uint8 frames into one")
        p, (h, w) = self.vit.patch_size, x.shape[-2:]
        if h % p or w % p:
            raise ValueError(f"input {h} x {w} is not a multiple of the patch size {p}; resize (see preprocess)")
        if (h // p) * (w // p) <= self.salad.num_clusters:
            raise ValueError(
                f"input {h} x {w} gives {(h // p) * (w // p)} patches, SALAD needs more than its "
                f"{self.salad.num_clusters} clusters; use a larger image (e.g. {self.image_size} x {self.image_size})"
            )

    def forward(self, x: Tensor) -> Tensor:
        self.check_input(x)
        cls, patches = self.backbone.forward_tokens(x)
        return F.normalize(self.proj(self.aggregator(patches, cls)), dim=-1)

    def preprocess(self, frames: FramesLike, image_size: Optional[int] = None) -> Tensor:
        """uint8 ``H x W x 3`` frames -> the normalised batch this model expects (square resize).

        ``image_size=None`` uses the model's own ``image_size``; any other value (0 included) is
        passed on, so a non-positive size is refused as by :func:`preprocess`. No frames (an empty
        list or a ``0 x H x W x 3`` array) is a ``ValueError`` ("no frames given").
        """
        return preprocess(frames, self.image_size if image_size is None else image_size, self.mean, self.std)

    # ------------------------------------------------------------------ config and saving

    def config(self) -> Dict[str, Any]:
        return {
            "format": CONFIG_FORMAT,
            "version": CONFIG_VERSION,
            "backbone": backbone_name(self.vit),
            "vit": asdict(self.vit),
            "salad": asdict(self.salad),
            "descriptor_dim": self.descriptor_dim if self.projected else None,
            "image_size": self.image_size,
            "mean": list(self.mean),
            "std": list(self.std),
            "representation": self.representation,
        }

    @staticmethod
    def _parse_config(config: Dict[str, Any]) -> Tuple[Dict[str, Any], Dict[str, Any], Dict[str, Any]]:
        if config.get("format") != CONFIG_FORMAT or int(config.get("version", 0)) > CONFIG_VERSION:
            raise ValueError(
                f"not a MegaEvent config (format {config.get('format')!r}, version {config.get('version')!r})"
            )
        vit, salad = asdict(ViTConfig(**config["vit"])), asdict(SaladConfig(**config["salad"]))
        return vit, salad, {k: config[k] for k in _MODEL_ARGS if k in config}

    @classmethod
    def from_config(cls, config: Dict[str, Any]) -> "MegaEvent":
        vit, salad, model_args = cls._parse_config(config)
        return cls(ViTConfig(**vit), salad=SaladConfig(**salad), **model_args)

    def save(self, directory: PathLike) -> Path:
        """Write ``model.safetensors`` (config in its metadata too) and ``config.json``; returns the directory."""
        from safetensors.torch import save_file

        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        config = self.config()
        tensors = {k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}
        metadata = {"format": CONFIG_FORMAT, "config": json.dumps(config)}
        target = directory / "model.safetensors"
        try:
            save_file(tensors, str(target), metadata=metadata)
        except Exception as exc:  # safetensors' SafetensorError words a failed write as "... (os error N) ..."
            failed = re.search(r"os error (\d+)", str(exc))
            if failed is None:
                raise
            raise OSError(int(failed.group(1)), os.strerror(int(failed.group(1))), str(target)) from None
        (directory / "config.json").write_text(json.dumps(config, indent=2) + "\n")
        return directory

    # ------------------------------------------------------------------ loading

    def load_checkpoint(self, path: PathLike, *, layout: Optional[str] = None, strict: bool = True) -> LoadReport:
        """Load weights of any known layout into this model; mismatches raise ``CheckpointMismatchError``."""
        mapped = map_checkpoint(read_checkpoint(path), layout)
        self.load_report = check_and_load(self, mapped, path, strict, self.describe())
        return self.load_report

    @classmethod
    def from_checkpoint(cls, path: PathLike, *, layout: Optional[str] = None, strict: bool = True,
                        **overrides: Any) -> "MegaEvent":
        """Build the model a checkpoint describes and load it, in eval mode (a loaded checkpoint is
        for inference: call ``.train()`` to fine-tune it); the layout is detected unless given.

        Geometry comes from the tensors' shapes (and the config the file carries). ``overrides``
        replace any ``ViTConfig`` field (``num_heads``: shapes cannot tell it; DINOv2's 64-wide
        heads are assumed), any ``SaladConfig`` field, or ``descriptor_dim``, ``image_size``,
        ``mean``, ``std``, ``representation``. Backbone-only layouts (DINOv2, GEPT) leave the
        SALAD head and projection freshly initialised.
        """
        ckpt = read_checkpoint(path)
        mapped = map_checkpoint(ckpt, layout)
        model = cls._build(ckpt, mapped, overrides)
        model.load_report = check_and_load(model, mapped, path, strict, model.describe())
        return model.eval()

    @classmethod
    def _build(cls, ckpt: Checkpoint, mapped: Any, overrides: Dict[str, Any]) -> "MegaEvent":
        unknown = set(overrides) - _VIT_FIELDS - _SALAD_FIELDS - _MODEL_ARGS
        if unknown:
            raise TypeError(f"unknown override(s) {sorted(unknown)}")
        if mapped.layout == "megaevent" and ckpt.config is not None:
            vit, salad, model_args = cls._parse_config(ckpt.config)
        else:
            geo = infer_geometry(mapped)
            vit = asdict(replace(resolve_backbone("vits14"), **geo["vit"]))
            salad = asdict(replace(SaladConfig(), **geo["salad"]))
            model_args = geo["model"]
        vit.update({k: v for k, v in overrides.items() if k in _VIT_FIELDS})
        salad.update({k: v for k, v in overrides.items() if k in _SALAD_FIELDS})
        model_args.update({k: v for k, v in overrides.items() if k in _MODEL_ARGS})
        with torch.no_grad():
            return cls(ViTConfig(**vit), salad=SaladConfig(**salad), **model_args)
