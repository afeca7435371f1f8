"""What trains, the AdamW parameter groups and the learning-rate schedule (``docs/train.md``).

* Trainable: the last ``trainable.blocks`` backbone blocks (-1: all) with the final norm, the
  patch embedding (``trainable.patch_embed``), every backbone LayerNorm (``trainable.norms``),
  the cls / pos / register tokens only with ``trainable.tokens``; SALAD and the projection always.
* Groups: the encoder at ``lr * encoder_lr_scale`` without weight decay; the head's weights
  (2-D and up: linear and 1 x 1 convolution kernels) at ``lr`` with ``weight_decay``; the head's
  biases and dustbin score at ``lr`` without.
* Schedule: ``lr * (step + 1) / warmup`` for the first ``warmup`` steps, then a cosine from
  ``lr`` to 0 over the remaining ``steps - warmup``; the same factor for every group.
"""

from __future__ import annotations

import math
import re
from typing import Callable, Dict, List

import torch
from torch import nn

from .config import OptimConfig, TrainableConfig

_BLOCK = re.compile(r"^blocks\.(\d+)\.")
_TOKENS = ("cls_token", "pos_embed", "register_tokens")


def _backbone_trains(name: str, depth: int, cfg: TrainableConfig) -> bool:
    first = 0 if cfg.blocks < 0 else depth - cfg.blocks
    if name.split(".")[0] in _TOKENS:
        return cfg.tokens
    if name.startswith("patch_embed."):
        return cfg.patch_embed
    m = _BLOCK.match(name)
    if m:
        return int(m.group(1)) >= first or (cfg.norms and ".norm" in name)
    if name.startswith("norm."):
        return cfg.norms or first < depth
    return first == 0  # anything else of the backbone (none in the DINOv2 layout) trains with all blocks


def set_trainable(model: nn.Module, cfg: TrainableConfig) -> Dict[str, int]:
    """Sets ``requires_grad`` on a MegaEvent; returns the trainable and frozen parameter counts."""
    depth = len(model.backbone.blocks)
    counts = {"trainable": 0, "frozen": 0}
    for name, p in model.named_parameters():
        trains = _backbone_trains(name[len("backbone."):], depth, cfg) if name.startswith("backbone.") else True
        p.requires_grad_(trains)
        counts["trainable" if trains else "frozen"] += p.numel()
    return counts


def param_groups(model: nn.Module, cfg: OptimConfig) -> List[dict]:
    """The three AdamW groups (encoder, head weights, head biases) of the trainable parameters."""
    encoder, decay, no_decay = [], [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        if name.startswith("backbone."):
            encoder.append(p)
        elif p.ndim >= 2:
            decay.append(p)
        else:
            no_decay.append(p)
    groups = [
        {"name": "encoder", "params": encoder, "lr": cfg.lr * cfg.encoder_lr_scale, "weight_decay": 0.0},
        {"name": "head", "params": decay, "lr": cfg.lr, "weight_decay": cfg.weight_decay},
        {"name": "head_no_decay", "params": no_decay, "lr": cfg.lr, "weight_decay": 0.0},
    ]
    return [g for g in groups if g["params"]]


def build_optimizer(model: nn.Module, cfg: OptimConfig) -> torch.optim.AdamW:
    """AdamW over :func:`param_groups`."""
    return torch.optim.AdamW(param_groups(model, cfg), lr=cfg.lr, betas=cfg.betas, eps=cfg.eps)


def lr_factor(warmup: int, steps: int) -> Callable[[int], float]:
    """The schedule's factor at step ``s`` (0-based): linear warm-up, then cosine to 0."""

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        span = max(steps - warmup, 1)
        return 0.5 * (1.0 + math.cos(math.pi * min(step - warmup, span) / span))

    return factor


def build_scheduler(optimizer: torch.optim.Optimizer, cfg: OptimConfig) -> torch.optim.lr_scheduler.LambdaLR:
    """Warm-up then cosine (:func:`lr_factor`), stepped once per optimiser step."""
    return torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor(cfg.warmup, cfg.steps))


__all__ = ["build_optimizer", "build_scheduler", "lr_factor", "param_groups", "set_trainable"]
