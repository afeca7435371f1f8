"""Training: the multi-stream MegaLoc regime on synthetic events (``docs/train.md``; ``megaevent train``).

    >>> from megaevent.train import load_config, preset, train
    >>> ckpt = train("tiny", "runs/tiny", streams=["places/"], steps=300, seed=0)
    >>> from megaevent.train import export
    >>> export(ckpt, "runs/tiny-model")          # MegaEvent.from_checkpoint("runs/tiny-model")

Pieces, each usable alone: :mod:`.config` (typed, validated YAML), :mod:`.presets` (``vits14``,
``vitb14``, ``tiny``), :mod:`.streams` and :mod:`.datasets` (places of images; RGB through the
Rust I2E on the fly), :mod:`.sampler` (P x K from one seed), :mod:`.augment` (the authors'
augmentation, seeded per sample; dataset statistics), :mod:`.batches` (DataLoader items),
:mod:`.loss` (multi-similarity + miner), :mod:`.optim` (what trains, AdamW groups, warm-up +
cosine), :mod:`.checkpoint` (atomic checkpoints, export) and :mod:`.loop` (the run).
Needs the ``train`` extra (torch, timm, pytorch-metric-learning, pyyaml).
"""

try:
    import pytorch_metric_learning  # noqa: F401
    import torch  # noqa: F401
    import yaml  # noqa: F401
except ImportError as exc:  # pragma: no cover - depends on the install
    raise ImportError(f"megaevent.train needs the train extra ({exc.name} is missing): pip install 'megaevent[train]'") from exc

from .augment import Augment, crop_box, dataset_stats
from .batches import Batch, StepBatches, load_draw
from .checkpoint import CheckpointError, export, model_from
from .config import (
    ConfigError,
    PairConfig,
    StreamConfig,
    TrainConfig,
    apply_overrides,
    load_config,
)
from .loop import TrainError, TrainInterrupted, Trainer, build_model, resolve, train
from .loss import MultiSimilarity
from .optim import build_optimizer, build_scheduler, lr_factor, param_groups, set_trainable
from .presets import PRESETS, preset
from .sampler import PKSampler, derive, sample_index
from .streams import LoadError, Stream, StreamError, open_stream

__all__ = [
    "PRESETS", "Augment", "Batch", "CheckpointError", "ConfigError", "LoadError", "MultiSimilarity", "PKSampler",
    "PairConfig", "StepBatches", "Stream", "StreamConfig", "StreamError", "TrainConfig", "TrainError",
    "TrainInterrupted", "Trainer", "apply_overrides", "build_model", "build_optimizer", "build_scheduler", "crop_box",
    "dataset_stats", "derive", "export", "load_config", "load_draw", "lr_factor", "model_from", "open_stream",
    "param_groups", "preset", "resolve", "sample_index", "set_trainable", "train",
]
