"""Evaluation: ground truth, Recall@N, descriptors of frame sets, reports and latency (``docs/protocols.md``).

    >>> from megaevent import eval as me
    >>> pos = me.positives(reference_utm, query_utm, radius_m=25.0)
    >>> me.recall_at(ids, pos, ns=(1, 5, 10, 20), convention="scorable")   # or "all"

Ground truth, metrics and sets need NumPy and SciPy only; :mod:`.descriptors`, :mod:`.evaluate`
and :mod:`.latency` need torch (the ``model`` extra) and are imported when first used.
"""

from __future__ import annotations

import importlib
from typing import Any

from .metrics import (
    CONVENTIONS,
    NS,
    RADIUS_M,
    distance_quantiles,
    first_hit,
    has_positive,
    markdown_table,
    positives,
    recall_at,
    recall_at_distances,
    recall_curve,
    retrieved_distances,
    summary,
)
from .sets import FrameSet, SetError, export_set, image_folder, open_set, window_set

_LAZY = {"describe": "descriptors", "describe_frames": "descriptors", "checkpoint_sha256": "descriptors",
         "score_pair": "evaluate", "write_report": "evaluate", "PairResult": "evaluate", "measure_latency": "latency"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, "measure" if name == "measure_latency" else name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["CONVENTIONS", "NS", "RADIUS_M", "FrameSet", "SetError", "distance_quantiles", "export_set", "first_hit",
           "has_positive", "image_folder", "markdown_table", "open_set", "positives", "recall_at", "recall_at_distances", "recall_curve",
           "retrieved_distances", "summary", "window_set", *_LAZY]
