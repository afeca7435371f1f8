"""Evaluation figures as PNG: recall curves, a map of top-1 errors, a grid of retrieved images.

matplotlib is imported inside each function so that importing the package never loads it. The
figures are drawn on a bare :class:`matplotlib.figure.Figure` with the Agg canvas, never through
pyplot: no global backend switch in the caller's process, and nothing left open to close. Every
function writes its PNG atomically (a temporary file beside the target, then ``os.replace``) and
returns the path.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Optional, Sequence, Union

import numpy as np

from .._atomic import atomic_file
from .metrics import CONVENTIONS, check_positions

PathLike = Union[str, Path]

_GREEN = (0.0, 0.7, 0.0)
_RED = (0.85, 0.0, 0.0)
_GREY = (0.78, 0.78, 0.78)


def _figure(width_in: float, height_in: float) -> Any:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: PathLike, **kwargs: Any) -> Path:
    path = Path(path)
    with atomic_file(path) as f:
        fig.savefig(f, format="png", **kwargs)
    return path


def recall_curve_figure(
    curves: Mapping[str, Any], path: PathLike, *, title: Optional[str] = None, convention: Optional[str] = "scorable"
) -> Path:
    """Recall@N against N = 1..len(curve), one line per label, y in [0, 1]; ``convention=None``
    when the labels name the conventions themselves."""
    if not curves:
        raise ValueError("curves: no curves to draw")
    if convention is not None and convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
    data = {}
    for label, c in curves.items():
        y = np.asarray(c, dtype=np.float64)
        if y.ndim != 1 or y.size == 0:
            raise ValueError(f"curves[{label!r}]: expected a non-empty 1-D recall curve, got shape {y.shape}")
        data[label] = y
    fig = _figure(6.4, 4.2)
    ax = fig.add_subplot()
    longest = max(y.size for y in data.values())
    for label, y in data.items():
        ax.plot(np.arange(1, y.size + 1), y, marker="o", markersize=3, label=str(label))
    ax.set_xlim(0.5, longest + 0.5)
    ax.set_ylim(0.0, 1.02)
    ax.set_xticks(np.arange(1, longest + 1, 1 if longest <= 20 else max(1, longest // 10)))
    ax.set_xlabel("N")
    ax.set_ylabel(f"Recall@N ({convention})" if convention else "Recall@N")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def error_map(
    query_utm: Any,
    correct: Any,
    path: PathLike,
    *,
    reference_utm: Any = None,
    title: Optional[str] = None,
) -> Path:
    """Queries green where top-1 is correct, red where wrong, over the references as a light grey
    track; equal aspect, metres relative to the first reference (the first query without one)."""
    qry = check_positions(query_utm, "query_utm")
    ok = np.asarray(correct)
    if ok.shape != (len(qry),):
        raise ValueError(f"correct: expected shape ({len(qry)},) (one per query), got {ok.shape}")
    ok = ok.astype(bool)
    ref = None if reference_utm is None else check_positions(reference_utm, "reference_utm")
    origin = (ref if ref is not None else qry)[0]
    fig = _figure(7.0, 6.0)
    ax = fig.add_subplot()
    if ref is not None:
        r = ref - origin
        ax.scatter(r[:, 0], r[:, 1], s=1, color=_GREY, linewidths=0, label=f"references ({len(ref)})", rasterized=True)
    q = qry - origin
    # Wrong queries drawn last so that errors stay visible over a dense correct track.
    ax.scatter(q[ok, 0], q[ok, 1], s=6, color=_GREEN, linewidths=0, label=f"top-1 correct ({int(ok.sum())})")
    ax.scatter(q[~ok, 0], q[~ok, 1], s=6, color=_RED, linewidths=0, label=f"top-1 wrong ({int((~ok).sum())})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("easting (m)")
    ax.set_ylabel("northing (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small", markerscale=3)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def _image(a: Any, name: str) -> np.ndarray:
    img = np.asarray(a)
    if img.dtype != np.uint8 or not (img.ndim == 3 and img.shape[2] == 3 or img.ndim == 2) or 0 in img.shape:
        raise ValueError(f"{name}: expected a uint8 H x W x 3 (or H x W) image, got {img.dtype} {img.shape}")
    return img


def preview_grid(
    queries: Sequence[Any],
    matches: Sequence[Sequence[Any]],
    correct: Any,
    path: PathLike,
    *,
    titles: Optional[Sequence[Sequence[str]]] = None,
    query_labels: Optional[Sequence[str]] = None,
) -> Path:
    """One row per query: the query image, then its top-k retrieved images, each match framed green
    when ``correct[i, j]`` else red. ``correct`` is (rows, k) bool; ``titles[i][j]`` captions match j
    of row i (e.g. ``"12.3 m"``), ``query_labels[i]`` the query."""
    rows = len(queries)
    if rows == 0:
        raise ValueError("queries: no rows to draw")
    if len(matches) != rows:
        raise ValueError(f"matches: {len(matches)} rows but {rows} queries")
    ok = np.asarray(correct)
    if ok.ndim != 2 or ok.shape[0] != rows or ok.shape[1] < 1:
        raise ValueError(f"correct: expected shape ({rows}, k), got {ok.shape}")
    ok = ok.astype(bool)
    k = ok.shape[1]
    for i, m in enumerate(matches):
        if len(m) != k:
            raise ValueError(f"matches[{i}]: {len(m)} images but correct has k = {k} columns")
    if titles is not None and (len(titles) != rows or any(len(t) != k for t in titles)):
        raise ValueError(f"titles: expected {rows} rows of {k} captions")
    if query_labels is not None and len(query_labels) != rows:
        raise ValueError(f"query_labels: expected {rows} labels, got {len(query_labels)}")

    cell = 2.2
    fig = _figure(cell * (k + 1), cell * rows)
    axes = fig.subplots(rows, k + 1, squeeze=False)
    for i in range(rows):
        cells = [(_image(queries[i], f"queries[{i}]"), None)]
        cells += [(_image(m, f"matches[{i}][{j}]"), _GREEN if ok[i, j] else _RED) for j, m in enumerate(matches[i])]
        for j, (img, colour) in enumerate(cells):
            ax = axes[i, j]
            ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=255, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ax.spines.values():
                s.set_edgecolor(colour or "black")
                s.set_linewidth(5 if colour else 1)
            caption = (query_labels[i] if query_labels is not None else f"query {i}") if j == 0 else (
                titles[i][j - 1] if titles is not None else f"top-{j}"
            )
            ax.set_title(str(caption), fontsize=8)
    fig.tight_layout()
    return _save(fig, path)
