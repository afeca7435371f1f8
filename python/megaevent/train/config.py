"""The training configuration: nested dataclasses, read from YAML and validated on load.

Every key is typed; loading refuses unknown keys, wrong types, input sizes that are not a
multiple of the patch size and sizes that give SALAD too few patches, naming the key
(``data.image_size``, ``data.streams.2.kind``). ``--set a.b=value`` overrides are parsed by the
type of the key they set (``optim.lr=1e-4`` is a float, ``run.milestones=[500, 1000]`` a list,
``init.head=null`` clears a path), so nothing depends on YAML guessing types.

The model section reuses :class:`megaevent.model.ViTConfig` and :class:`SaladConfig` as they
are: the network's shapes are defined once, there.
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import yaml

from ..model.config import DESCRIPTOR_DIM, INFERENCE_SIZE, TRAINING_SIZE, SaladConfig, ViTConfig
from ..noise import PRESETS as NOISE_PRESETS
from .._checks import PERCENTILE

PathLike = Union[str, Path]


class ConfigError(ValueError):
    """A configuration that cannot be used; the message starts with the key at fault."""


#: Stream kinds (see :mod:`megaevent.train.streams`); place ids are offset by the stream's
#: position in ``data.streams`` times :data:`PLACE_OFFSET`.
STREAM_KINDS = ("generic", "gsv_cities", "sfxl_frontal", "sfxl_lateral", "msls", "megascenes", "scannet")
STREAM_INPUTS = ("auto", "frames", "rgb", "events")
GENERIC_LAYOUTS = ("auto", "folders", "csv", "utm")
I2E_VARIANTS = ("saccade", "published")
PLACE_OFFSET = 100_000_000


def _choice(*options: str) -> Dict[str, Any]:
    return {"choices": options}


@dataclass
class StreamConfig:
    """One stream of places: where it lives, how its images become event frames, how it groups."""

    kind: str = field(default="generic", metadata=_choice(*STREAM_KINDS))
    path: Optional[str] = None
    name: Optional[str] = None  # label in logs and metrics (default: the kind, or the folder name)
    input: str = field(default="auto", metadata=_choice(*STREAM_INPUTS))  # auto: manifest.jsonl, .npz, or pixel test
    variant: str = field(default="saccade", metadata=_choice(*I2E_VARIANTS))  # I2E of rgb input
    frame_size: int = 0  # rgb input is resized (bicubic) to frame_size^2 before I2E (0: data.image_size)
    percentile: float = PERCENTILE  # accumulate normalisation of rgb / events input
    layout: str = field(default="auto", metadata=_choice(*GENERIC_LAYOUTS))  # generic streams
    csv: Optional[str] = None  # generic: CSV of image,place (relative to path); gsv_cities: CSV folder
    cell_m: float = 20.0  # UTM cell of @utm@ names (generic utm layout; SF-XL's M; MSLS without clusters)
    min_images: int = 0  # a place needs this many images to be drawn (0: data.images_per_place)
    max_images: int = 0  # keep at most this many images a place (0: all; MSLS, MegaScenes: 64)
    places_per_batch: int = 0  # P of this stream (0: data.places_per_batch)
    # SF-XL (EigenPlaces): cells of cell_m = M metres in N x N groups, focal point distance, views a class.
    groups_n: int = 5
    focal_m: float = 10.0
    min_views: int = 4
    # MSLS: heading bins a place; test cities refused.
    heading_bins: int = 4
    # ScanNet: runs of frames, with gaps between runs.
    run_length: int = 32
    run_gap: int = 4


@dataclass
class DataConfig:
    streams: List[StreamConfig] = field(default_factory=list)
    places_per_batch: int = 64  # P
    images_per_place: int = 4  # K
    image_size: int = TRAINING_SIZE  # training input (RandomResizedCrop output), a multiple of 14
    workers: int = 2  # DataLoader worker processes (0: load in the main process)
    stats_images: int = 5000  # images for the dataset mean/std, spread evenly over the streams
    mean: Optional[Tuple[float, float, float]] = None  # set: skip computing the statistics
    std: Optional[Tuple[float, float, float]] = None
    max_tries: int = 4  # an unreadable image is replaced by another of its place, up to this many tries


@dataclass
class AugmentConfig:
    """The authors' order: noise (gain, dropout, spurious, clamp), red/blue swap, RandomResizedCrop, Normalize."""

    noise: Optional[str] = field(default="v8", metadata=_choice(*NOISE_PRESETS))  # null: no noise
    swap_p: float = 0.5
    crop_scale: Tuple[float, float] = (0.5, 1.0)
    crop_ratio: Tuple[float, float] = (3.0 / 4.0, 4.0 / 3.0)


@dataclass
class ModelConfig:
    vit: ViTConfig = field(default_factory=ViTConfig)
    salad: SaladConfig = field(default_factory=SaladConfig)
    descriptor_dim: int = DESCRIPTOR_DIM
    image_size: int = INFERENCE_SIZE  # inference size stored in the exported model
    representation: str = "accumulate"


@dataclass
class InitConfig:
    """Local weights to start from (nothing downloads). ``encoder``: a GEPT / DINOv2 / MegaEvent
    file for the backbone; ``head``: MegaLoc ``model.safetensors`` (or any full model) for SALAD
    and the projection; ``model``: a whole MegaEvent checkpoint."""

    encoder: Optional[str] = None
    head: Optional[str] = None
    model: Optional[str] = None


@dataclass
class TrainableConfig:
    """What trains. ``blocks``: the last N backbone blocks (-1: all); the rest stays frozen."""

    blocks: int = -1
    patch_embed: bool = True
    norms: bool = True  # every LayerNorm of the backbone, in frozen blocks too
    tokens: bool = False  # cls / pos / register tokens


@dataclass
class LossConfig:
    """pytorch-metric-learning's MultiSimilarityLoss(alpha, beta, base) + MultiSimilarityMiner(epsilon)."""

    alpha: float = 1.0
    beta: float = 50.0
    base: float = 0.0
    epsilon: float = 0.1


@dataclass
class OptimConfig:
    """AdamW; the encoder at ``lr * encoder_lr_scale``; weight decay on the head's weights only."""

    lr: float = 5e-5
    encoder_lr_scale: float = 0.1
    weight_decay: float = 1e-3
    betas: Tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    steps: int = 2000
    warmup: int = 500
    clip: float = 1.0  # max gradient norm (0: no clipping)


@dataclass
class RunConfig:
    seed: int = 0
    device: str = "auto"  # auto, cpu, cuda, cuda:N
    amp: bool = True  # CUDA only: fp16 autocast with a gradient scaler (bfloat16: amp_dtype)
    amp_dtype: str = field(default="float16", metadata=_choice("float16", "bfloat16"))
    grad_checkpointing: bool = True  # CUDA only
    save_every: int = 500  # steps between `latest` checkpoints
    save_minutes: float = 30.0  # and at most this long between them
    milestones: List[int] = field(default_factory=list)  # steps that keep a checkpoint of their own
    log_every: int = 1
    tensorboard: bool = True  # when tensorboard is installed


@dataclass
class PairConfig:
    """A validation pair, as ``megaevent eval --reference/--query`` takes them."""

    reference: str = ""
    query: str = ""
    name: Optional[str] = None
    i2e: bool = False
    variant: str = field(default="saccade", metadata=_choice(*I2E_VARIANTS))
    radius_m: float = 25.0


@dataclass
class ValidateConfig:
    """Validation at step 0, every ``every`` steps and at the end; ``best`` follows mean R@1."""

    pairs: List[PairConfig] = field(default_factory=list)
    every: int = 250
    at_start: bool = True
    batch_size: int = 32


@dataclass
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    init: InitConfig = field(default_factory=InitConfig)
    trainable: TrainableConfig = field(default_factory=TrainableConfig)
    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)
    validate: ValidateConfig = field(default_factory=ValidateConfig)
    preset: Optional[str] = None  # the preset this config started from (informative)

    def to_dict(self) -> Dict[str, Any]:
        return _plain(self)

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)

    def replace(self, **sections: Any) -> "TrainConfig":
        return dataclasses.replace(self, **sections)


#: The keys that define the network's shapes, and what trains (the optimiser's state follows
#: it): a resumed run must agree on all of them.
ARCHITECTURE_KEYS = ("model.vit", "model.salad", "model.descriptor_dim", "trainable")


# ---------------------------------------------------------------------------- dict <-> dataclass


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _type_name(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Union:
        return " or ".join("null" if a is type(None) else _type_name(a) for a in args)
    if origin in (list, List):
        return f"a list of {_type_name(args[0])}"
    if origin in (tuple, Tuple):
        return f"a list of {len(args)} numbers" if args and args[-1] is not Ellipsis else "a list"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _convert(value: Any, tp: Any, key: str) -> Any:
    """``value`` as type ``tp`` or a ConfigError naming ``key``; ints widen to floats, nothing else coerces."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Union:
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], key) if value is not None else _wrong(key, value, tp)
    if dataclasses.is_dataclass(tp):
        if dataclasses.is_dataclass(value) and isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            _wrong(key, value, tp)
        return from_dict(tp, value, key)
    if origin in (list, List):
        if not isinstance(value, (list, tuple)):
            _wrong(key, value, tp)
        return [_convert(v, args[0], f"{key}.{i}") for i, v in enumerate(value)]
    if origin in (tuple, Tuple):
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            _wrong(key, value, tp)
        return tuple(_convert(v, a, f"{key}.{i}") for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        if not isinstance(value, bool):
            _wrong(key, value, tp)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _wrong(key, value, tp)
        return int(value)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            _wrong(key, value, tp)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            _wrong(key, value, tp)
        return value
    raise TypeError(f"{key}: unsupported config type {tp!r}")  # pragma: no cover - a bug in this module


def _wrong(key: str, value: Any, tp: Any) -> Any:
    raise ConfigError(f"{key}: expected {_type_name(tp)}, got {value!r} ({type(value).__name__})")


def _hints(cls: type) -> Dict[str, Any]:
    return typing.get_type_hints(cls)


def from_dict(cls: type, data: Mapping[str, Any], prefix: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``, refusing unknown keys and wrong types (keys named)."""
    names = {f.name: f for f in dataclasses.fields(cls)}
    where = prefix or "config"
    unknown = sorted(str(k) for k in data if k not in names)
    if unknown:
        raise ConfigError(f"{_join(prefix, unknown[0])}: unknown key in {where} (known: {', '.join(sorted(names))})")
    hints, kwargs = _hints(cls), {}
    for name, value in data.items():
        key = _join(prefix, name)
        kwargs[name] = _convert(value, hints[name], key)
        choices = names[name].metadata.get("choices")
        if choices and kwargs[name] is not None and kwargs[name] not in choices:
            raise ConfigError(f"{key}: {kwargs[name]!r} is not one of {', '.join(choices)}")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:  # ViTConfig / SaladConfig checks
        raise ConfigError(f"{where}: {exc}") from None


def _join(prefix: str, name: str) -> str:
    return f"{prefix}.{name}" if prefix else name


# ---------------------------------------------------------------------------- checks across keys


def _positive(cfg: TrainConfig, *keys: str, allow_zero: bool = False) -> None:
    for key in keys:
        value = get_key(cfg, key)
        if value < 0 or (value == 0 and not allow_zero):
            raise ConfigError(f"{key}: must be {'>= 0' if allow_zero else 'positive'}, got {value}")


def check(cfg: TrainConfig) -> TrainConfig:
    """Checks that span keys; returns ``cfg``. Raises ConfigError naming the key."""
    patch, clusters = cfg.model.vit.patch_size, cfg.model.salad.num_clusters
    for key in ("data.image_size", "model.image_size"):
        size = get_key(cfg, key)
        if size < 1 or size % patch:
            raise ConfigError(f"{key}: {size} is not a positive multiple of the patch size {patch}")
        if (size // patch) ** 2 <= clusters:
            raise ConfigError(f"{key}: {size} px gives {(size // patch) ** 2} patches, SALAD needs more than its "
                              f"{clusters} clusters (model.salad.num_clusters); use at least {patch * (math.isqrt(clusters) + 1)}")
    _positive(cfg, "data.places_per_batch", "data.images_per_place", "data.max_tries", "run.log_every",
              "run.save_every", "validate.every", "validate.batch_size", "model.descriptor_dim", "optim.lr")
    _positive(cfg, "optim.steps", "data.workers", "data.stats_images", "optim.warmup", "optim.clip", "optim.weight_decay",
              "optim.encoder_lr_scale", "run.seed", "run.save_minutes", allow_zero=True)
    if cfg.data.images_per_place < 2:
        raise ConfigError(f"data.images_per_place: {cfg.data.images_per_place}; the loss needs at least 2 images a place")
    for key in ("data.mean", "data.std"):
        v = get_key(cfg, key)
        if v is not None and key == "data.std" and min(v) <= 0:
            raise ConfigError(f"{key}: every value must be positive, got {list(v)}")
    if (cfg.data.mean is None) != (cfg.data.std is None):
        raise ConfigError("data.mean: set data.mean and data.std together, or neither")
    lo, hi = cfg.augment.crop_scale
    if not 0 < lo <= hi <= 1:
        raise ConfigError(f"augment.crop_scale: need 0 < lo <= hi <= 1, got {[lo, hi]}")
    lo, hi = cfg.augment.crop_ratio
    if not 0 < lo <= hi:
        raise ConfigError(f"augment.crop_ratio: need 0 < lo <= hi, got {[lo, hi]}")
    if not 0 <= cfg.augment.swap_p <= 1:
        raise ConfigError(f"augment.swap_p: must lie in [0, 1], got {cfg.augment.swap_p}")
    if cfg.trainable.blocks < -1 or cfg.trainable.blocks > cfg.model.vit.depth:
        raise ConfigError(f"trainable.blocks: -1 (all) or 0..{cfg.model.vit.depth} (model.vit.depth), got {cfg.trainable.blocks}")
    if any(m < 1 for m in cfg.run.milestones):
        raise ConfigError(f"run.milestones: steps must be positive, got {cfg.run.milestones}")
    if not re.fullmatch(r"auto|cpu|cuda(:\d+)?", cfg.run.device):
        raise ConfigError(f"run.device: auto, cpu, cuda or cuda:N, got {cfg.run.device!r}")
    for i, s in enumerate(cfg.data.streams):
        key = f"data.streams.{i}"
        for name in ("groups_n", "min_views", "heading_bins", "run_length"):
            if getattr(s, name) < 1:
                raise ConfigError(f"{key}.{name}: must be positive, got {getattr(s, name)}")
        for name in ("frame_size", "min_images", "max_images", "places_per_batch", "run_gap"):
            if getattr(s, name) < 0:
                raise ConfigError(f"{key}.{name}: must be >= 0, got {getattr(s, name)}")
        if s.cell_m <= 0 or s.focal_m < 0:
            raise ConfigError(f"{key}.cell_m: the cell and focal distance must be positive, got {s.cell_m} / {s.focal_m}")
        if not 0 < s.percentile <= 100:
            raise ConfigError(f"{key}.percentile: must lie in (0, 100], got {s.percentile}")
    for i, p in enumerate(cfg.validate.pairs):
        if not p.reference or not p.query:
            raise ConfigError(f"validate.pairs.{i}: name both reference and query folders")
    return cfg


# ---------------------------------------------------------------------------- keys and overrides


def get_key(cfg: Any, key: str) -> Any:
    node = cfg
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, list) else getattr(node, part)
    return node


def _field_type(node: Any, part: str, key: str) -> Any:
    if isinstance(node, list):
        return None
    if not dataclasses.is_dataclass(node) or part not in {f.name for f in dataclasses.fields(node)}:
        known = ", ".join(f.name for f in dataclasses.fields(node)) if dataclasses.is_dataclass(node) else ""
        raise ConfigError(f"{key}: unknown key" + (f" (known here: {known})" if known else ""))
    return _hints(type(node))[part]


def parse_value(text: str, tp: Any, key: str) -> Any:
    """The command-line text of an override as the type of its key."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    stripped = text.strip()
    if origin is Union and type(None) in args:
        if stripped.lower() in ("null", "none", "~", ""):
            return None
        tp = next(a for a in args if a is not type(None))
        origin = typing.get_origin(tp)
    if tp is bool:
        low = stripped.lower()
        if low in ("true", "yes", "on", "1"):
            return True
        if low in ("false", "no", "off", "0"):
            return False
        raise ConfigError(f"{key}: expected true or false, got {text!r}")
    if tp is int:
        try:
            value = float(stripped.replace("_", ""))
        except ValueError:
            raise ConfigError(f"{key}: expected an integer, got {text!r}") from None
        if not value.is_integer():
            raise ConfigError(f"{key}: expected an integer, got {text!r}")
        return int(value)
    if tp is float:
        try:
            return float(stripped)
        except ValueError:
            raise ConfigError(f"{key}: expected a number, got {text!r}") from None
    if tp is str:
        return text
    return yaml.load(text, Loader=Loader)  # lists, tuples, mappings: checked by _convert


def apply_overrides(cfg: TrainConfig, overrides: Sequence[str]) -> TrainConfig:
    """``key=value`` overrides (``data.streams.0.path=/x``, ``optim.lr=1e-4``), each checked."""
    data = cfg.to_dict()
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"{item}: an override is key=value (e.g. optim.lr=1e-4)")
        key, text = item.split("=", 1)
        key = key.strip()
        node, parts = cfg, key.split(".")
        for part in parts[:-1]:
            if not isinstance(node, list):
                _field_type(node, part, key)
            try:
                node = node[int(part)] if isinstance(node, list) else getattr(node, part)
            except (ValueError, IndexError):
                raise ConfigError(f"{key}: no item {part} (the list has {len(node)})") from None
        last = parts[-1]
        if isinstance(node, list):
            raise ConfigError(f"{key}: set a key of the item, e.g. {key}.path=...")
        tp = _field_type(node, last, key)
        value = parse_value(text, tp, key)
        target = data
        for part in parts[:-1]:
            target = target[int(part)] if isinstance(target, list) else target[part]
        target[last] = _plain(value)
        cfg = from_dict(TrainConfig, data)  # types checked override by override, cross-key checks once
    return check(cfg)


# ---------------------------------------------------------------------------- YAML


class Loader(yaml.SafeLoader):
    """SafeLoader reading ``1e-4`` as a float, as YAML 1.2 does (PyYAML's 1.1 rules make it a string)."""


Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                  |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                  |\.[0-9_]+(?:[eE][-+][0-9]+)?
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."),
)


def _merge(base: Dict[str, Any], update: Mapping[str, Any]) -> Dict[str, Any]:
    """Mappings merge key by key; anything else (lists included) replaces."""
    out = dict(base)
    for k, v in update.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), dict) else v
    return out


def load_config(source: Union[None, PathLike, Mapping[str, Any], TrainConfig] = None, *,
                overrides: Sequence[str] = (), preset_name: Optional[str] = None) -> TrainConfig:
    """A checked :class:`TrainConfig` from a YAML file, a mapping or a config, on top of a preset.

    The base is ``preset_name``, else the file's own ``preset:`` key, else the defaults (the
    released ViT/S recipe without streams). Keys given replace the preset's; ``overrides``
    (``key=value``) come last.
    """
    from .presets import preset

    if isinstance(source, TrainConfig):
        data: Dict[str, Any] = source.to_dict()
    elif source is None:
        data = {}
    elif isinstance(source, Mapping):
        data = dict(source)
    else:
        path = Path(source)
        try:
            data = yaml.load(path.read_text(), Loader=Loader) or {}
        except OSError as exc:
            raise ConfigError(f"{path}: cannot read the config: {exc.strerror or exc}") from None
        except yaml.YAMLError as exc:
            raise ConfigError(f"{path}: not valid YAML: {exc}") from None
        if not isinstance(data, Mapping):
            raise ConfigError(f"{path}: a config is a mapping of sections (model, data, optim, ...), got {type(data).__name__}")
    name = preset_name or data.get("preset")
    if name is not None and not isinstance(name, str):
        raise ConfigError(f"preset: expected a string, got {name!r}")
    base = preset(name).to_dict() if name else TrainConfig().to_dict()
    merged = _merge(base, data)
    if name:
        merged["preset"] = name
    return apply_overrides(check(from_dict(TrainConfig, merged)), overrides)


def architecture(cfg_dict: Mapping[str, Any]) -> Dict[str, Any]:
    """The flattened architecture keys of a config dict (``model.vit.depth``: 12, ...)."""
    out: Dict[str, Any] = {}

    def walk(prefix: str, value: Any) -> None:
        if isinstance(value, Mapping):
            for k, v in value.items():
                walk(f"{prefix}.{k}", v)
        else:
            out[prefix] = value

    for key in ARCHITECTURE_KEYS:
        node: Any = cfg_dict
        for part in key.split("."):
            node = node.get(part) if isinstance(node, Mapping) else None
        walk(key, node)
    return out


__all__ = ["ARCHITECTURE_KEYS", "AugmentConfig", "ConfigError", "DataConfig", "InitConfig", "LossConfig", "ModelConfig",
           "OptimConfig", "PLACE_OFFSET", "PairConfig", "RunConfig", "STREAM_KINDS", "StreamConfig", "TrainConfig",
           "TrainableConfig", "ValidateConfig", "apply_overrides", "architecture", "check", "from_dict", "get_key",
           "load_config", "parse_value"]
