"""DINOv2-layout ViT built on timm's ``VisionTransformer``.

timm supplies the patch embedding, the LayerScale blocks and the final norm, whose parameter
names already equal DINOv2's (``patch_embed.proj``, ``blocks.N.{norm1,attn.qkv,attn.proj,ls1,
norm2,mlp.fc1,mlp.fc2,ls2}``, ``norm``). Two things are DINOv2's own and are done here:

* ``pos_embed`` covers the class token and the 37 x 37 pretraining grid; its patch part is
  resized bicubically with DINOv2's ``scale_factor = (grid + offset) / 37`` (timm resamples
  by output size with antialias, which gives different numbers);
* ``register_tokens`` go in after the class token *after* the position embedding, so they
  carry none (timm's ``reg_tokens`` would claim rows of ``pos_embed``).

The parameter set is therefore DINOv2's, minus ``mask_token`` (used only by iBOT masking
during pretraining; the checkpoint readers drop it).
"""

from __future__ import annotations

from typing import Tuple

import torch
import torch.nn.functional as F
from timm.models.vision_transformer import VisionTransformer
from torch import Tensor, nn

from .config import ViTConfig


class DinoViT(VisionTransformer):
    def __init__(self, cfg: ViTConfig) -> None:
        super().__init__(
            img_size=cfg.pos_grid * cfg.patch_size,
            patch_size=cfg.patch_size,
            embed_dim=cfg.embed_dim,
            depth=cfg.depth,
            num_heads=cfg.num_heads,
            mlp_ratio=cfg.mlp_ratio,
            qkv_bias=True,
            init_values=cfg.init_values,
            class_token=True,
            no_embed_class=False,
            reg_tokens=0,
            global_pool="token",
            num_classes=0,
            dynamic_img_size=True,  # patch grid follows the input; patch_embed returns NHWC
        )
        self.cfg = cfg
        self.register_tokens = (
            nn.Parameter(torch.empty(1, cfg.num_register_tokens, cfg.embed_dim).normal_(std=1e-6))
            if cfg.num_register_tokens
            else None
        )

    def interpolate_pos_embed(self, h: int, w: int) -> Tensor:
        """``pos_embed`` for an ``h x w`` patch grid, exactly as DINOv2 computes it."""
        pos, g, cfg = self.pos_embed, self.cfg.pos_grid, self.cfg
        if (h, w) == (g, g):
            return pos
        dim = pos.shape[-1]
        grid = pos[:, 1:].float().reshape(1, g, g, dim).permute(0, 3, 1, 2)
        if cfg.interpolate_offset:
            # DINOv2's "historical kludge": the scale, not the size, drives the sampling points.
            scale = ((h + cfg.interpolate_offset) / g, (w + cfg.interpolate_offset) / g)
            grid = F.interpolate(grid, scale_factor=scale, mode="bicubic", antialias=cfg.interpolate_antialias)
        else:
            grid = F.interpolate(grid, size=(h, w), mode="bicubic", antialias=cfg.interpolate_antialias)
        if grid.shape[-2:] != (h, w):  # a float scale can miss by one row; DINOv2 asserts the same
            raise RuntimeError(f"position-embedding interpolation gave {tuple(grid.shape[-2:])}, wanted {(h, w)}")
        grid = grid.permute(0, 2, 3, 1).reshape(1, h * w, dim).to(pos.dtype)
        return torch.cat([pos[:, :1], grid], dim=1)

    def _pos_embed(self, x: Tensor) -> Tensor:
        b, h, w, c = x.shape
        x = torch.cat([self.cls_token.expand(b, -1, -1), x.reshape(b, h * w, c)], dim=1)
        x = x + self.interpolate_pos_embed(h, w)
        if self.register_tokens is not None:
            x = torch.cat([x[:, :1], self.register_tokens.expand(b, -1, -1), x[:, 1:]], dim=1)
        return self.pos_drop(x)

    def forward_tokens(self, x: Tensor) -> Tuple[Tensor, Tensor]:
        """``(B, 3, H, W)`` -> class token ``(B, D)`` and patch map ``(B, D, H/14, W/14)``, both normed.

        An empty batch (B = 0) is a ``ValueError`` ("no frames given"), as in ``MegaEvent.forward``.
        """
        if x.ndim != 4:
            raise ValueError(f"expected a (B, 3, H, W) batch, got shape {tuple(x.shape)}")
        b, _, height, width = x.shape
        if b == 0:
            raise ValueError(f"empty batch of shape {tuple(x.shape)}: no frames given")
        p = self.cfg.patch_size
        tokens = self.forward_features(x)
        patches = tokens[:, 1 + self.cfg.num_register_tokens:]
        return tokens[:, 0], patches.transpose(1, 2).reshape(b, tokens.shape[-1], height // p, width // p)
