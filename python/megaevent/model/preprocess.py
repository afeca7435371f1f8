"""uint8 event frames -> the normalised float batch the network takes.

The MegaEvent inference transform: scale to [0, 1], normalise per channel, then a square
bicubic resize (aspect not kept) with antialias, as torchvision's tensor ``Resize`` does.
Normalising before resizing is the released order; both orders agree up to float rounding
because bicubic weights sum to one.
"""

from __future__ import annotations

from typing import Sequence, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from .config import IMAGENET_MEAN, IMAGENET_STD, INFERENCE_SIZE

FramesLike = Union[np.ndarray, Tensor, Sequence[Union[np.ndarray, Tensor]]]


def _frames(frames: FramesLike) -> list:
    if isinstance(frames, (np.ndarray, Tensor)):
        if frames.ndim == 3:
            return [frames]
        if frames.ndim != 4:
            raise ValueError(f"frames must be H x W x 3 or B x H x W x 3, got shape {tuple(frames.shape)}")
        if len(frames) == 0:
            raise ValueError(f"no frames given (a batch of shape {tuple(frames.shape)})")
        return list(frames)
    out = list(frames)
    if not out:
        raise ValueError("no frames given")
    return out


def _check(i: int, frame: Union[np.ndarray, Tensor]) -> Tensor:
    t = torch.as_tensor(frame)
    if t.dtype != torch.uint8:
        raise ValueError(f"frame {i}: expected uint8 (an accumulate frame), got {t.dtype}")
    if t.ndim != 3 or t.shape[-1] != 3:
        raise ValueError(f"frame {i}: expected H x W x 3, got shape {tuple(t.shape)}")
    if t.shape[0] < 1 or t.shape[1] < 1:
        raise ValueError(f"frame {i}: empty frame of shape {tuple(t.shape)}")
    return t


def preprocess(
    frames: FramesLike,
    image_size: int = INFERENCE_SIZE,
    mean: Sequence[float] = IMAGENET_MEAN,
    std: Sequence[float] = IMAGENET_STD,
) -> Tensor:
    """Frames (one ``H x W x 3`` uint8 array, a ``B x H x W x 3`` array or a list) -> ``(B, 3, S, S)``.

    No frames (an empty list, or a ``0 x H x W x 3`` array) is a ``ValueError`` ("no frames given"),
    never an empty batch.
    """
    if int(image_size) < 1:
        raise ValueError(f"image_size must be positive, got {image_size}")
    if len(mean) != 3 or len(std) != 3 or min(std) <= 0:
        raise ValueError(f"mean and std need 3 values with std > 0, got {tuple(mean)} / {tuple(std)}")
    size = (int(image_size), int(image_size))
    m = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
    out = []
    for i, frame in enumerate(_frames(frames)):
        x = _check(i, frame).permute(2, 0, 1).unsqueeze(0).float().div_(255.0)
        x = (x - m) / s
        if tuple(x.shape[-2:]) != size:
            x = F.interpolate(x, size=size, mode="bicubic", align_corners=False, antialias=True)
        out.append(x)
    return torch.cat(out, dim=0)
