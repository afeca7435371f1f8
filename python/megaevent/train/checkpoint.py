"""Training checkpoints: written atomically, read safely, exported as a model folder.

A checkpoint (``latest.pt``, ``best.pt``, ``step-NNNNNN.pt``) is one ``torch.save`` dict of
plain values and tensors, so ``torch.load(weights_only=True)`` reads it: the model's state
and its ``MegaEvent.config()`` (mean / std included), optimiser, scheduler, gradient scaler,
the step, the resolved config, the dataset statistics, the best score and the validation
history, and the torch / numpy / python RNG states. It appears by ``os.replace`` of a
temporary file in the same folder, so a crash never leaves half a ``latest.pt``.
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any, Dict, List, Mapping, Union

import numpy as np
import torch

from .._atomic import atomic_file
from ..model import MegaEvent
from .config import architecture

PathLike = Union[str, Path]
FORMAT = "megaevent-train"
VERSION = 1
LATEST, BEST = "latest.pt", "best.pt"


class CheckpointError(ValueError):
    """A checkpoint that cannot be read or written, or that does not fit the run resuming from it."""


def milestone_name(step: int) -> str:
    return f"step-{step:06d}.pt"


def rng_state() -> Dict[str, Any]:
    np_state = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)),
                                                        int(np_state[2]), int(np_state[3]), float(np_state[4])],
             "python": random.getstate()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save(path: PathLike, state: Dict[str, Any]) -> Path:
    """``torch.save`` into a temporary file beside ``path``, then ``os.replace``. A checkpoint
    that cannot be written (a full disk, a read-only folder) is a :class:`CheckpointError`
    naming ``path``; the previous file there is left as it was."""
    path = Path(path)
    try:
        with atomic_file(path, fsync=True) as fh:
            torch.save({"format": FORMAT, "version": VERSION, **state}, fh)
    except (OSError, RuntimeError) as exc:  # RuntimeError: torch's zip writer words some failed writes as its own error
        raise CheckpointError(f"{path}: cannot write the checkpoint: {_write_error(exc)}; the previous {path.name}, "
                              "if there is one, is kept") from None
    return path


def _write_error(exc: BaseException) -> str:
    """The OS's words for a failed write (``File too large``), also when torch raised its own error from it."""
    seen: "BaseException | None" = exc
    while seen is not None:
        if isinstance(seen, OSError) and seen.strerror:
            return seen.strerror
        seen = seen.__cause__ or seen.__context__
    return str(exc).splitlines()[0]


def load(path: PathLike) -> Dict[str, Any]:
    path = Path(path)
    if path.is_dir():
        for name in (BEST, LATEST):
            if (path / name).is_file():
                path = path / name
                break
        else:
            raise CheckpointError(f"{path}: no {BEST} or {LATEST} in this folder")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError, EOFError, ValueError) as exc:
        raise CheckpointError(f"{path}: cannot read the training checkpoint: {str(exc).splitlines()[0]}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a megaevent training checkpoint (no format {FORMAT!r}); "
                              "MegaEvent.from_checkpoint reads model files")
    if int(ckpt.get("version", 0)) > VERSION:
        raise CheckpointError(f"{path}: checkpoint version {ckpt.get('version')} is newer than this megaevent reads ({VERSION})")
    ckpt["path"] = str(path)
    return ckpt


def check_architecture(ckpt: Mapping[str, Any], config: Mapping[str, Any]) -> None:
    """Refuse to resume a run whose network shapes differ, naming every changed key."""
    old, new = architecture(ckpt["config"]), architecture(config)
    changed = sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))
    if changed:
        detail = ", ".join(f"{k}: {old.get(k)!r} -> {new.get(k)!r}" for k in changed)
        raise CheckpointError(f"{ckpt.get('path', 'checkpoint')}: cannot resume, the architecture changed ({detail}); "
                              "start a new run in another folder, or set these keys back")


def model_from(ckpt: Mapping[str, Any]) -> MegaEvent:
    """The network a training checkpoint holds, with its weights and normalisation."""
    net = MegaEvent.from_config(dict(ckpt["model_config"]))
    net.load_state_dict(ckpt["model"], strict=True)
    return net.eval()


def export(checkpoint: PathLike, out: PathLike) -> Path:
    """Writes ``out/model.safetensors`` + ``config.json`` (``MegaEvent.save``) from a training
    checkpoint (a run folder means its ``best.pt``, else ``latest.pt``)."""
    return model_from(load(checkpoint)).save(out)


def history(ckpt: Mapping[str, Any]) -> List[Dict[str, Any]]:
    return list(ckpt.get("history") or [])


__all__ = ["BEST", "CheckpointError", "LATEST", "check_architecture", "export", "load", "milestone_name", "model_from",
           "rng_state", "save", "set_rng_state"]
