"""Type stubs of the Rust extension. Call it through ``megaevent.frames`` and ``megaevent.noise``."""

from typing import Dict, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

from ._checks import RepresentationOptions
from .i2e import Published, Saccade
from .noise import NoiseParams

__version__: str

class EventOutOfBoundsError(ValueError):
    """An event whose pixel is not on the sensor: ``index`` (in the events given), ``x``, ``y``,
    and the sensor's ``width`` and ``height``."""

    index: int
    x: int
    y: int
    width: int
    height: int

def simd_level() -> str: ...
def simd_warning() -> Optional[str]: ...

ColumnSpec = Tuple[npt.NDArray[np.uint8], int, int, int, str]
EventSpec = Tuple[ColumnSpec, ColumnSpec, Optional[ColumnSpec], ColumnSpec]
# Read by attribute name (name, percentile, max_window_ms, bins, tau_us), as megaevent._checks.representation builds it.
RepresentationArgs = RepresentationOptions
# Read by attribute name (ratio, training; or saccade_ms, steps, radius, C), as megaevent.i2e._checked builds it.
VariantArgs = Union[Published, Saccade]

def representations() -> list[Tuple[str, str, bool]]:
    """``(name, NumPy dtype, needs timestamps)`` of every representation."""
    ...
def representation_defaults() -> Dict[str, float]: ...
def frame_layout(representation: RepresentationArgs, width: int, height: int) -> Tuple[list[int], str]:
    """The shape and NumPy dtype name of one frame on a ``width`` x ``height`` sensor."""
    ...
def window_times(
    first_last: Optional[Tuple[int, int]],
    duration_us: int,
    stride_us: int,
    start_us: Optional[int] = None,
    stop_us: Optional[int] = None,
    keep_partial: bool = False,
) -> npt.NDArray[np.int64]:
    """``(K, 2)`` rows ``(t_start, t_end)`` of the windows of a stream from ``first`` to ``last``."""
    ...
def noise_presets() -> Dict[str, Dict[str, Tuple[float, float]]]: ...
def i2e_defaults() -> Dict[str, Dict[str, Union[float, int, bool]]]: ...
def i2e_timing(variant: VariantArgs) -> Tuple[int, npt.NDArray[np.int64]]:
    """The span ``T`` (µs) of a variant and each step's timestamp."""
    ...

def window_table(
    t: ColumnSpec,
    duration_us: int,
    stride_us: int,
    start_us: Optional[int] = None,
    stop_us: Optional[int] = None,
    keep_partial: bool = False,
) -> npt.NDArray[np.int64]: ...
def render_frame(
    events: EventSpec,
    width: int,
    height: int,
    representation: RepresentationArgs,
    t_end: Optional[int],
) -> np.ndarray: ...
def render_table(
    events: EventSpec,
    width: int,
    height: int,
    table: npt.NDArray[np.int64],
    representation: RepresentationArgs,
) -> np.ndarray: ...
def first_unsorted(t: ColumnSpec) -> Optional[int]: ...
def search_sorted(t: ColumnSpec, values: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]: ...

class Evt2Index:
    """The sparse index of one EVT 2.0 payload, extended chunk by chunk as the file is read."""

    def __init__(self) -> None: ...
    def extend(self, chunk: npt.NDArray[np.uint8]) -> None: ...
    def span(self, t0: int, t1: int) -> Tuple[int, int, int]: ...
    @property
    def words(self) -> int: ...
    @property
    def events(self) -> int: ...
    @property
    def first_t(self) -> Optional[int]: ...
    @property
    def last_t(self) -> Optional[int]: ...
    @property
    def monotone(self) -> bool: ...

def evt2_read(chunk: npt.NDArray[np.uint8], index: Evt2Index, first_block: int, t0: int, t1: int) -> npt.NDArray[np.uint8]: ...

class Evt3Index:
    """The sparse index of one EVT 3.0 payload (starting at byte ``origin`` of its file), extended chunk by chunk."""

    def __init__(self, origin: int = 0) -> None: ...
    def extend(self, chunk: npt.NDArray[np.uint8]) -> None: ...
    def span(self, t0: int, t1: int) -> Tuple[int, int, int]: ...
    @property
    def words(self) -> int: ...
    @property
    def events(self) -> int: ...
    @property
    def first_t(self) -> Optional[int]: ...
    @property
    def last_t(self) -> Optional[int]: ...

def evt3_read(chunk: npt.NDArray[np.uint8], index: Evt3Index, first_block: int, t0: int, t1: int) -> npt.NDArray[np.uint8]: ...
def noise(
    frames: npt.NDArray[np.uint8],
    frame_len: int,
    params: NoiseParams,
    seed: int,
    first_index: int,
) -> npt.NDArray[np.float32]:
    """Noise of ``(N, H, W, 3)`` frames passed flat; ``params`` is read by attribute name
    (``gain``, ``dropout``, ``spurious``)."""
    ...
def augment_frames(
    frames: np.ndarray,
    boxes: npt.NDArray[np.int64],
    size: int,
    mean: Sequence[float],
    std: Sequence[float],
    noise: Optional[NoiseParams] = None,
    seed: int = 0,
    first_index: int = 0,
    out: Optional[npt.NDArray[np.float32]] = None,
) -> npt.NDArray[np.float32]:
    """(N, H, W, 3) uint8 (or float32 in [0, 1]) frames -> (N, 3, size, size) float32: noise
    (uint8 only, a NoiseParams read by attribute, sample i from (seed, first_index + i)), then per
    row of ``boxes`` (top, left, height, width, swap): red/blue swap, crop, torch's antialiased
    bicubic resize, (x - mean) / std. Written into ``out`` when given."""
    ...
def i2e_kernel(
    images: npt.NDArray[np.uint8],
    ratio: float,
    training: bool,
    seed: int,
    first_index: int,
    out: npt.NDArray[np.uint8],
) -> None: ...
def i2e_events(
    images: npt.NDArray[np.uint8],
    variant: VariantArgs,
    seed: int,
    first_index: int,
) -> Tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64]]: ...
def i2e_frames(
    images: npt.NDArray[np.uint8],
    variant: VariantArgs,
    representation: RepresentationArgs,
    seed: int,
    first_index: int,
) -> np.ndarray: ...

# --- dataset conversion and image files (megaevent.convert) ---

import os
from typing import List, Sequence, Union

class CancelFlag:
    """Set to stop a running ``convert_batch`` between images."""

    def __init__(self) -> None: ...
    def set(self) -> None: ...
    def is_set(self) -> bool: ...

class ConvertOptions:
    """Validated conversion options (raises ValueError on bad values)."""

    def __init__(
        self,
        *,
        size: Optional[Tuple[int, int]] = None,
        short_side: Optional[int] = None,
        crop: str = "none",
        filter: str = "bicubic",
        draft: bool = False,
        variant: str = "published",
        ratio: float = 0.12,
        training: bool = False,
        saccade_ms: float = 30.0,
        steps: int = 24,
        radius: float = 2.0,
        c: float = 0.15,
        seed: int = 0,
        output: str = "png",
        compress: bool = False,
        representation: str = "accumulate",
        percentile: float = 99.0,
        png_compression: str = "fast",
        fused: bool = True,
        fsync: bool = False,
        overwrite: bool = False,
    ) -> None: ...

def convert_batch(
    sources: Sequence[Union[str, "os.PathLike[str]"]],
    outputs: Sequence[Union[str, "os.PathLike[str]"]],
    indices: Sequence[int],
    options: ConvertOptions,
    workers: int = 0,
    cancel: Optional[CancelFlag] = None,
) -> Tuple[npt.NDArray[np.uint8], npt.NDArray[np.int64], List[Optional[str]], npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Per job: status (0 ok, 1 skipped, 2 failed, 3 cancelled), event count (-1 unknown),
    failure reason, and (N, 7) wall and CPU nanoseconds per stage of ``convert_stages()``."""
    ...
def convert_frames(
    sources: Sequence[Union[str, "os.PathLike[str]"]],
    indices: Sequence[int],
    options: ConvertOptions,
    workers: int = 0,
) -> Tuple[npt.NDArray[np.uint8], List[Optional[str]]]:
    """The frames ``convert_batch`` would write as PNG, in memory: (N, H, W, 3) uint8 for an
    exact ``size``, image i seeded by ``indices[i]``; per image None or why it failed (zeros)."""
    ...
def convert_stages() -> List[str]: ...
def temp_suffix() -> str: ...
def temp_stem(name: str) -> str: ...
def temp_path(path: Union[str, os.PathLike[str]]) -> str: ...
def decode_image(data: bytes) -> npt.NDArray[np.uint8]: ...
def resize_image(image: npt.NDArray[np.uint8], width: int, height: int, filter: str = "bicubic", crop: str = "none") -> npt.NDArray[np.uint8]: ...
def encode_png(image: np.ndarray, compression: str = "default") -> bytes: ...
def encode_jpeg(image: npt.NDArray[np.uint8], quality: int = 90) -> bytes: ...
def inner_product_top_k(
    database: npt.NDArray[np.float32], queries: npt.NDArray[np.float32], k: int
) -> Tuple[npt.NDArray[np.float32], npt.NDArray[np.int64]]:
    """The k best rows of each query by inner product, (Q, k), best first, ties to the lower row;
    one scan of the C-contiguous database."""
    ...
