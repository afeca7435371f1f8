"""Weights from local files, in each layout the MegaEvent network meets. Nothing is downloaded.

Reading is safe: safetensors, or ``torch.load(weights_only=True)`` (which refuses arbitrary
pickled objects). Each layout is mapped onto this package's parameter names
(``backbone.*`` DINOv2 names, ``aggregator.*`` SALAD names, ``proj.*``), then checked key by
key against the model: anything missing, unexpected or mis-shaped is an error naming the
keys and the layout assumed (``strict=False`` tolerates missing / unexpected, never shapes).

Layouts, and where they were read from:

``dinov2``
    facebookresearch/dinov2 ``DinoVisionTransformer``: ``cls_token (1,1,D)``,
    ``pos_embed (1,1+37*37,D)``, optional ``register_tokens (1,R,D)``, ``mask_token (1,D)``
    (dropped: pretraining only), ``patch_embed.proj``, ``blocks.N.*`` (or FSDP-chunked
    ``blocks.C.N.*``), ``norm``. Backbone only; its position embedding is interpolated as
    ``DinoVisionTransformer`` does by default (offset 0.1, no antialias), as in the code that
    trained GEPT and MegaEvent.
``dinov2-hub``
    The same tensors from torch.hub's register models (``dinov2_vit*14_reg4_pretrain.pth``),
    which interpolate with offset 0 and antialias. A bare DINOv2 dict with registers is taken for
    one when its name is the hub's; one trained at another size than their 518 px is not; any
    other is taken for one with a warning, as its tensors cannot tell it from a GEPT or MegaEvent
    backbone saved on its own (``layout="dinov2"`` says it is one).
``gept``
    GEPT event encoders: a ``dinov2`` state dict under ``"event_encoder"`` (GEPT builds
    ``vit_small`` / ``vit_base(num_register_tokens=4)`` with ``block_chunks=0``). Backbone only.
``megaloc``
    gmberton/MegaLoc: ``backbone.*`` (its own DINOv2 port; the older torch.hub weights nest it as
    ``backbone.model.*`` with ``mask_token``), SALAD under ``aggregator.agg.*``, the projection
    as ``aggregator.linear.*``. ViT-B/14 without registers.
``megaevent-release``
    AdamDHines/megaevent exports (``megaevent_vits14.pt``, ``megaevent_vitb14.pt``):
    ``{"format_version", "model", "config", "meta"}`` with ``model`` holding ``encoder.*``
    (DINOv2 layout), ``aggregator.*`` (SALAD) and ``proj.*``; ``config`` holds the geometry
    (``n_head``, ``num_register_tokens``, ``salad_*``, ``tencode_mean/std``, ``representation``).
    Trained with ``salad_proj: false`` (the authors' default) it has no ``proj.*``: SALAD's output
    is the descriptor (64 x 128 + 256 = 8448), and the model is built without a projection.
``megaevent``
    This package's ``MegaEvent.save``: ``model.safetensors`` (config in its metadata) and
    ``config.json`` beside it (an unreadable ``config.json`` is ignored with a warning).

A file that cannot be read at all (truncated or corrupt) is a ``ValueError`` naming it.
"""

from __future__ import annotations

import json
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor

PathLike = Union[str, Path]

LAYOUTS: Dict[str, str] = {
    "megaevent": "MegaEvent.save(): model.safetensors (+ config.json) with backbone.* / aggregator.* / proj.*",
    "megaevent-release": "released MegaEvent .pt: {'model': encoder.* / aggregator.* / proj.*, 'config', 'meta'}",
    "megaloc": "MegaLoc weights: backbone.* (or backbone.model.*) + aggregator.agg.* + aggregator.linear.*",
    "gept": "GEPT event encoder: a DINOv2 backbone under 'event_encoder'",
    "dinov2": "facebookresearch/dinov2 backbone: cls_token, pos_embed, [register_tokens,] patch_embed, blocks, norm",
    "dinov2-hub": "torch.hub DINOv2 with registers (dinov2_vit*14_reg4_pretrain.pth): a dinov2 backbone, offset 0 + antialias",
}
BACKBONE_ONLY = ("dinov2", "dinov2-hub", "gept")
#: torch.hub's DINOv2 register models: their file names, and the grid all of them were trained at (518 px).
_HUB_REG_FILE = re.compile(r"dinov2_vit[sblg]14_reg4_pretrain\.pth")
_HUB_GRID = 37
PARTS = ("backbone", "aggregator", "proj")
_CHUNKED = re.compile(r"^blocks\.\d+\.(\d+)\.")
_LIST_LIMIT = 12


class CheckpointMismatchError(ValueError):
    """The checkpoint's tensors do not fit the model; the message lists the offending keys."""

    def __init__(self, message: str, missing: Sequence[str] = (), unexpected: Sequence[str] = (),
                 misshaped: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.missing, self.unexpected, self.misshaped = list(missing), list(unexpected), list(misshaped)


@dataclass
class Checkpoint:
    """What a file holds: its top-level object, safetensors metadata and any config found beside it."""

    path: Path
    obj: Dict[str, Any]
    config: Optional[Dict[str, Any]] = None


@dataclass
class Mapped:
    """A checkpoint's tensors renamed to this package's keys."""

    layout: str
    state: Dict[str, Tensor]
    origin: Dict[str, str]  # our key -> the checkpoint's key
    parts: Tuple[str, ...]
    dropped: List[str] = field(default_factory=list)  # known-unused tensors (mask_token)
    ignored: List[str] = field(default_factory=list)  # non-weight entries of a wrapper
    hints: Dict[str, Any] = field(default_factory=dict)  # geometry shapes cannot tell


@dataclass
class LoadReport:
    layout: str
    path: str
    parts: Tuple[str, ...]
    loaded: int
    missing: List[str]
    unexpected: List[str]
    dropped: List[str]
    ignored: List[str]


# --------------------------------------------------------------------------- reading


def _numpy_globals() -> list:
    core = getattr(np, "_core", None) or np.core
    allow = [core.multiarray._reconstruct, np.ndarray, np.dtype]
    allow += [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")] if hasattr(np, "dtypes") else []
    return allow


def _torch_load(path: Path) -> Any:
    # Released configs hold numpy arrays (the authors' own loader allow-lists the same types).
    try:
        if hasattr(torch.serialization, "safe_globals"):
            with torch.serialization.safe_globals(_numpy_globals()):
                return torch.load(path, map_location="cpu", weights_only=True)
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # UnpicklingError for pickled objects, RuntimeError for a broken file
        first = _first_line(exc)
        raise ValueError(
            f"{path}: cannot be read safely as a tensor checkpoint (torch.load(weights_only=True): {first}); "
            "only plain tensor checkpoints and safetensors files are accepted, nothing is unpickled"
        ) from exc


def _is_safetensors(path: Path) -> bool:
    with open(path, "rb") as fh:
        head = fh.read(9)
    return len(head) == 9 and head[8:9] == b"{"


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _read_safetensors(path: Path) -> Tuple[Dict[str, Any], Dict[str, str]]:
    """Tensors and metadata of a safetensors file; a truncated or corrupt one is a ValueError naming it."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    try:
        with safe_open(str(path), framework="pt") as fh:
            metadata = fh.metadata() or {}
        return dict(load_file(str(path))), metadata
    except Exception as exc:  # SafetensorError (truncated / corrupt header or data), OSError
        raise ValueError(
            f"{path}: cannot be read as a safetensors file ({type(exc).__name__}: {_first_line(exc)}); "
            "it may be truncated or corrupt"
        ) from exc


def _read_sidecar(sidecar: Path) -> Optional[Any]:
    """The ``config.json`` beside a safetensors file, or None (with a warning) when it cannot be read."""
    try:
        return json.loads(sidecar.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:  # JSONDecodeError is a ValueError
        warnings.warn(
            f"{sidecar}: ignoring an unreadable config.json ({type(exc).__name__}: {_first_line(exc)}); "
            "using the config in the safetensors metadata, or the tensor shapes where it holds none",
            UserWarning,
            stacklevel=3,
        )
        return None


def read_checkpoint(path: PathLike) -> Checkpoint:
    """Read a checkpoint file (or a directory written by ``MegaEvent.save``) without unpickling code.

    A file that cannot be read (a truncated or corrupt safetensors file, a broken or pickled
    ``.pt``) raises ``ValueError`` naming the path and the reason. A ``config.json`` beside a
    safetensors file is taken when it is a MegaEvent config (it overrides the copy in the
    metadata); one that is not valid JSON (or not readable text) is ignored with a
    ``UserWarning`` naming it, since ``MegaEvent.save`` also writes the config into the
    safetensors metadata, which is then used (or, failing that, the tensor shapes).
    """
    path = Path(path)
    if path.is_dir():
        inner = path / "model.safetensors"
        if not inner.is_file():
            raise FileNotFoundError(f"checkpoint directory {path} has no model.safetensors")
        path = inner
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if _is_safetensors(path):
        obj, metadata = _read_safetensors(path)
        config = None
        if metadata.get("format") == "megaevent":
            try:
                config = json.loads(metadata["config"])
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(
                    f"{path}: its safetensors metadata says format 'megaevent' but holds no readable config "
                    f"({type(exc).__name__}: {_first_line(exc)})"
                ) from exc
        sidecar = path.with_name("config.json")
        if sidecar.is_file():  # other tools (MegaLoc's hub mixin) write a config.json too: take ours only
            found = _read_sidecar(sidecar)
            if isinstance(found, dict) and found.get("format") == "megaevent":
                config = found
        return Checkpoint(path, obj, config)
    obj = _torch_load(path)
    if not isinstance(obj, Mapping):
        raise ValueError(f"{path}: expected a dict of tensors, got {type(obj).__name__}")
    return Checkpoint(path, dict(obj))


# --------------------------------------------------------------------------- layouts


def _tensors(d: Mapping[str, Any]) -> bool:
    return bool(d) and all(isinstance(v, Tensor) for v in d.values())


def _first_keys(d: Mapping[str, Any], n: int = 6) -> str:
    keys = list(d)
    return ", ".join(keys[:n]) + (", ..." if len(keys) > n else "")


def detect_layout(ckpt: Checkpoint) -> str:
    obj = ckpt.obj
    if isinstance(obj.get("event_encoder"), Mapping):
        return "gept"
    if isinstance(obj.get("model"), Mapping) and any(str(k).startswith("encoder.") for k in obj["model"]):
        return "megaevent-release"
    keys = [str(k) for k in obj]
    if any(k.startswith("aggregator.agg.") for k in keys):
        return "megaloc"
    if any(k.startswith("backbone.") for k in keys) and any(k.startswith(("aggregator.", "proj.")) for k in keys):
        return "megaevent"
    if any(k.startswith("encoder.") for k in keys) and any(k.startswith("aggregator.") for k in keys):
        return "megaevent-release"  # the release's bare state dict
    if "pos_embed" in obj and any(k.startswith("blocks.") for k in keys):
        return _dinov2_kind(ckpt)
    raise ValueError(
        f"{ckpt.path}: cannot tell the checkpoint layout from its keys ({_first_keys(obj)}); "
        f"known layouts: " + "; ".join(f"{k} = {v}" for k, v in LAYOUTS.items())
    )


def _dinov2_kind(ckpt: Checkpoint) -> str:
    """``dinov2`` or ``dinov2-hub`` for a bare DINOv2 dict (the two differ only with registers)."""
    obj = ckpt.obj
    pos = obj["pos_embed"]
    if "register_tokens" not in obj or not isinstance(pos, Tensor) or pos.ndim != 3 or pos.shape[1] != 1 + _HUB_GRID ** 2:
        return "dinov2"
    if _HUB_REG_FILE.fullmatch(ckpt.path.name):
        return "dinov2-hub"
    warnings.warn(
        f"{ckpt.path}: a DINOv2 backbone with registers, which may be a torch.hub *_reg model (position embedding "
        "interpolated with offset 0 and antialias) or a GEPT or MegaEvent backbone saved on its own (offset 0.1, no "
        "antialias); neither its name nor its tensors tell, so it loads as the hub model. Pass layout='dinov2' if it is "
        "a GEPT or MegaEvent backbone, or layout='dinov2-hub' to confirm",
        UserWarning,
        stacklevel=5,  # from_checkpoint's caller
    )
    return "dinov2-hub"


def _plain(v: Any) -> Any:
    if isinstance(v, (np.ndarray, np.generic, Tensor)):
        return v.tolist()
    return v


def _backbone(src: Mapping[str, Tensor], prefix: str, m: Mapped) -> None:
    """DINOv2 names -> ``backbone.*`` (they are the same names; chunked blocks are flattened)."""
    for key, value in src.items():
        key = str(key)
        if not key.startswith(prefix):
            continue
        name = key[len(prefix):]
        if name == "mask_token":
            m.dropped.append(key)
            continue
        ours = "backbone." + _CHUNKED.sub(r"blocks.\1.", name)
        m.state[ours], m.origin[ours] = value, key


def _rename(src: Mapping[str, Tensor], skip: str, rules: Sequence[Tuple[str, str]], m: Mapped) -> None:
    """Head tensors by prefix rules; keys under ``skip`` were mapped by ``_backbone``."""
    for key, value in src.items():
        key = str(key)
        if key.startswith(skip):
            continue
        # A key no rule knows keeps its name, so the check reports it as unexpected.
        ours = next((new + key[len(old):] for old, new in rules if key.startswith(old)), key)
        m.state[ours], m.origin[ours] = value, key


def map_checkpoint(ckpt: Checkpoint, layout: Optional[str] = None) -> Mapped:
    """Rename a checkpoint's tensors to this package's keys under ``layout`` (detected if None)."""
    layout = layout or detect_layout(ckpt)
    if layout not in LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; choose one of {sorted(LAYOUTS)}")
    obj = ckpt.obj
    parts = ("backbone",) if layout in BACKBONE_ONLY else PARTS
    m = Mapped(layout, {}, {}, parts)
    if layout in ("dinov2", "dinov2-hub"):
        src = obj
    elif layout == "gept":
        src = obj.get("event_encoder")
        if not isinstance(src, Mapping):
            raise CheckpointMismatchError(f"{ckpt.path}: layout 'gept' needs a state dict under 'event_encoder'")
        m.ignored = [k for k in obj if k != "event_encoder"]
    elif layout == "megaevent-release":
        src = obj["model"] if isinstance(obj.get("model"), Mapping) else obj
        m.ignored = [k for k in obj if k != "model"] if src is not obj else []
        config = obj.get("config") if isinstance(obj.get("config"), Mapping) else {}
        m.hints["release_config"] = {str(k): _plain(v) for k, v in config.items()}
    else:
        src = obj
    if not _tensors(src):
        bad = [k for k, v in src.items() if not isinstance(v, Tensor)][:5]
        raise CheckpointMismatchError(
            f"{ckpt.path}: layout {layout!r} ({LAYOUTS[layout]}) expects tensors only; non-tensor entries: {bad}"
        )
    if layout in BACKBONE_ONLY:
        _backbone(src, "", m)
    elif layout == "megaloc":
        prefix = "backbone.model." if any(str(k).startswith("backbone.model.") for k in src) else "backbone."
        _backbone(src, prefix, m)
        _rename(src, prefix, [("aggregator.agg.", "aggregator."), ("aggregator.linear.", "proj.")], m)
    elif layout == "megaevent-release":
        _backbone(src, "encoder.", m)
        _rename(src, "encoder.", [("aggregator.", "aggregator."), ("proj.", "proj.")], m)
    else:  # megaevent: already our names
        m.state, m.origin = dict(src), {k: k for k in src}
    return m


# --------------------------------------------------------------------------- geometry


def _shape(state: Mapping[str, Tensor], key: str) -> Optional[Tuple[int, ...]]:
    return tuple(state[key].shape) if key in state else None


def infer_geometry(m: Mapped) -> Dict[str, Any]:
    """Model shapes read off the tensors (and the release config where shapes are silent).

    Used only to build a model; a tensor that contradicts the result still fails the check.
    """
    s = m.state
    out: Dict[str, Any] = {}
    dim = next((sh[i] for key, i in (("backbone.patch_embed.proj.weight", 0), ("backbone.cls_token", -1),
                                      ("backbone.pos_embed", -1), ("backbone.norm.weight", 0))
                if (sh := _shape(s, key))), None)
    if dim is not None:
        out["embed_dim"] = dim
    if (sh := _shape(s, "backbone.patch_embed.proj.weight")) and len(sh) == 4:
        out["patch_size"] = sh[-1]
    blocks = {int(k.split(".")[2]) for k in s if k.startswith("backbone.blocks.") and k.split(".")[2].isdigit()}
    if blocks:
        out["depth"] = max(blocks) + 1
    out["num_register_tokens"] = sh[1] if (sh := _shape(s, "backbone.register_tokens")) else 0
    if (sh := _shape(s, "backbone.pos_embed")) and len(sh) == 3:
        grid = math.isqrt(sh[1] - 1)
        if grid * grid == sh[1] - 1:
            out["pos_grid"] = grid
    if dim and (sh := _shape(s, "backbone.blocks.0.mlp.fc1.weight")):
        out["mlp_ratio"] = sh[0] / dim
    if dim:
        out["num_heads"] = max(1, dim // 64)  # DINOv2 heads are 64 wide; shapes cannot tell
    if m.layout == "dinov2-hub":
        out["interpolate_offset"], out["interpolate_antialias"] = 0.0, True  # the hub's *_reg models

    salad: Dict[str, Any] = {}
    for name, key in (("hidden_dim", "aggregator.score.0.weight"), ("num_clusters", "aggregator.score.3.weight"),
                      ("cluster_dim", "aggregator.cluster_features.3.weight"),
                      ("token_dim", "aggregator.token_features.2.weight")):
        if sh := _shape(s, key):
            salad[name] = sh[0]
    model: Dict[str, Any] = {}
    if sh := _shape(s, "proj.weight"):
        model["descriptor_dim"] = sh[0]
    cfg = m.hints.get("release_config") or {}
    if m.layout == "megaevent-release" and (cfg.get("salad_proj") is False or ("salad_proj" not in cfg and "proj.weight" not in s)):
        model["descriptor_dim"] = None  # the authors' salad_proj: false: SALAD's output is the descriptor

    if cfg:
        if cfg.get("aggregator", "salad") != "salad":
            raise ValueError(f"release config describes aggregator={cfg.get('aggregator')!r}; this network's aggregator is SALAD")
        for ours, theirs in (("embed_dim", "n_embed"), ("num_heads", "n_head"), ("depth", "n_layer"),
                             ("num_register_tokens", "num_register_tokens"), ("patch_size", "P")):
            if theirs in cfg:
                out[ours] = int(cfg[theirs])
        if "backbone_img_size" in cfg and "P" in cfg:
            out["pos_grid"] = int(cfg["backbone_img_size"]) // int(cfg["P"])
        if "salad_dropout" in cfg:
            salad["dropout"] = float(cfg["salad_dropout"])
        if "tencode_mean" in cfg and "tencode_std" in cfg:
            model["mean"], model["std"] = tuple(map(float, cfg["tencode_mean"])), tuple(map(float, cfg["tencode_std"]))
        if cfg.get("representation"):
            model["representation"] = str(cfg["representation"])
        if cfg.get("eval_img_size"):
            model["image_size"] = int(cfg["eval_img_size"])
    return {"vit": out, "salad": salad, "model": model}


# --------------------------------------------------------------------------- checking


def _listing(label: str, items: Sequence[str]) -> str:
    more = f", ... ({len(items) - _LIST_LIMIT} more)" if len(items) > _LIST_LIMIT else ""
    shown = ", ".join(items[:_LIST_LIMIT]) + more
    return f"\n  {label} ({len(items)}): {shown}"


def check_and_load(model: torch.nn.Module, m: Mapped, path: PathLike, strict: bool = True,
                   describe: str = "") -> LoadReport:
    """Compare the mapped tensors with ``model`` part by part; load them if they fit."""
    own = model.state_dict()
    expected = {k for k in own if k.split(".", 1)[0] in m.parts}
    missing = sorted(expected - m.state.keys())
    unexpected = sorted(m.origin.get(k, k) for k in m.state.keys() - expected)
    misshaped = sorted(
        f"{m.origin.get(k, k)} (checkpoint {tuple(m.state[k].shape)}, model {tuple(own[k].shape)})"
        for k in m.state.keys() & expected if m.state[k].shape != own[k].shape
    )
    if misshaped or (strict and (missing or unexpected)):
        msg = (f"{path}: checkpoint does not fit {describe or type(model).__name__} "
               f"(layout assumed: {m.layout!r} = {LAYOUTS[m.layout]}; parts: {', '.join(m.parts)})")
        for label, items in (("missing", missing), ("unexpected", unexpected), ("mis-shaped", misshaped)):
            if items:
                msg += _listing(label, items)
        raise CheckpointMismatchError(msg, missing, unexpected, misshaped)
    fit = {k: v for k, v in m.state.items() if k in expected}
    model.load_state_dict(fit, strict=False)
    return LoadReport(m.layout, str(path), m.parts, len(fit), missing, unexpected, m.dropped, m.ignored)
