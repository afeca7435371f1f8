"""The per-stream loss: multi-similarity (Wang et al. 2019) on pairs mined by its miner.

pytorch-metric-learning's ``MultiSimilarityLoss(alpha, beta, base)`` with
``MultiSimilarityMiner(epsilon)`` on cosine similarity, as MegaLoc and the authors use them
(1, 50, 0; 0.1). Always computed in float32, outside autocast: under fp16 the exp(50 s) terms
overflow. Mining stays inside the batch given, i.e. inside one stream.
"""

from __future__ import annotations

from typing import Tuple

import torch
from pytorch_metric_learning import losses, miners
from torch import Tensor, nn

from .config import LossConfig


class MultiSimilarity(nn.Module):
    def __init__(self, cfg: LossConfig) -> None:
        super().__init__()
        self.miner = miners.MultiSimilarityMiner(epsilon=cfg.epsilon)
        self.loss = losses.MultiSimilarityLoss(alpha=cfg.alpha, beta=cfg.beta, base=cfg.base)

    def forward(self, descriptors: Tensor, labels: Tensor) -> Tuple[Tensor, int]:
        """The loss of ``(N, D)`` descriptors with place ``labels``, and the number of mined pairs."""
        with torch.autocast(descriptors.device.type, enabled=False):
            x = descriptors.float()
            pairs = self.miner(x, labels)
            return self.loss(x, labels, pairs), int(len(pairs[0]) + len(pairs[2]))


__all__ = ["MultiSimilarity"]
