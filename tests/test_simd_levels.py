"""Every SIMD level gives the same bytes: each kernel with a SIMD path runs on the same inputs in
subprocesses capped by ``MEGAEVENT_SIMD`` at each level this CPU has, and every output's digest
must match the scalar run's. A level the CPU lacks is skipped with a reason, never faked."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from megaevent import _core

LEVELS = ["scalar", "avx2", "avx512"]

# One digest per kernel and input layout, so a mismatch names the kernel that broke.
_SCRIPT = textwrap.dedent(
    """
    import hashlib, json, sys, tempfile
    from pathlib import Path
    import numpy as np
    from megaevent import _core, frames, i2e
    from megaevent.convert import Settings, convert
    from megaevent.noise import NoiseParams
    from megaevent.samples import scene

    out = {"level": _core.simd_level()}

    def put(name, *arrays):
        h = hashlib.sha256()
        for a in arrays:
            h.update(a.tobytes() if isinstance(a, np.ndarray) else a)
        out[name] = h.hexdigest()

    rng = np.random.default_rng(5)
    W, H, n = 173, 121, 120_001  # odd sizes leave scalar tails after every vector loop
    x = rng.integers(0, W, n); y = rng.integers(0, H, n)
    # A hot corner holds counts above the vector tally's limit (7), the rest are sparse.
    x[: n // 8] %= 3; y[: n // 8] %= 2
    t = np.sort(rng.integers(0, 2_000_000, n)); p = rng.integers(0, 2, n)
    packed = np.zeros(n, [("x", "<u2"), ("y", "<u2"), ("t", "<i8"), ("p", "i1")])  # 13-byte records
    wide = np.zeros(n, [("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("pad", "V22")])  # 36: no AVX-512 window
    for a in (packed, wide):
        a["x"], a["y"], a["t"], a["p"] = x, y, t, p
    columns = {"x": x.astype(np.int32), "y": y.astype(np.int32), "t": t, "p": (2 * p - 1).astype(np.int8)}  # gathers
    for layout, ev in (("packed", packed), ("wide", wide), ("columns", columns)):
        put(f"accumulate/{layout}", frames.accumulate(ev, (W, H)))
        put(f"countmask/{layout}", frames.countmask(ev, (W, H), percentile=95.0))
        put(f"histogram/{layout}", frames.histogram(ev, (W, H)))
        put(f"time_surface/{layout}", frames.time_surface(ev, (W, H)))
        put(f"voxel_grid/{layout}", frames.voxel_grid(ev, (W, H), bins=5))
        put(f"exp_time_surface/{layout}", frames.exp_time_surface(ev, (W, H)))
        put(f"render_windows/{layout}", frames.render_windows(ev, (W, H), window_us=300_000))
    sparse = packed[:: 97]  # the sorted, pixel-by-pixel path of quiet windows
    put("voxel_grid/sparse", frames.voxel_grid(sparse, (W, H), bins=3))

    imgs = np.stack([scene(s, 37, 53) for s in range(6)])
    put("i2e/kernel", i2e.kernel(imgs, training=True, seed=3))
    put("i2e/published_events", *i2e.to_events(imgs, "published", seed=3))
    put("i2e/saccade_events", *i2e.to_events(imgs, "saccade", seed=3))
    for rep in ("accumulate", "countmask", "histogram", "voxel"):
        for variant in ("published", "saccade"):
            put(f"i2e/frames_{rep}_{variant}", i2e.to_frames(imgs, rep, variant, seed=3))

    boxes = np.array([[0, 0, 37, 53, 0], [3, 5, 20, 31, 1], [10, 2, 25, 40, 0], [0, 0, 37, 53, 1], [7, 7, 9, 11, 0], [1, 2, 30, 44, 1]],
                     np.int64)
    put("augment/noised_u8", _core.augment_frames(imgs, boxes, 28, [0.1, 0.2, 0.3], [0.5, 0.4, 0.3],
                                                   NoiseParams(), 5, 0))
    put("augment/float", _core.augment_frames(imgs.astype(np.float32) / 255, boxes, 42, [0.0] * 3, [1.0] * 3))

    rows = np.random.default_rng(4).standard_normal((3000, 8448 // 4 + 7), dtype=np.float32)  # lanes and a tail
    put("search/top_k", *_core.inner_product_top_k(rows, rows[[5, 17]] + 0.5, 20))

    photo = scene(9, 150, 211)
    jpeg = _core.encode_jpeg(photo, quality=85)
    decoded = _core.decode_image(jpeg)
    put("imaging/jpeg_decode", decoded)
    for f in ("bilinear", "bicubic", "lanczos", "box"):
        put(f"imaging/resize_{f}", _core.resize_image(decoded, 97, 61, f, "center"))
    put("imaging/png_encode", _core.encode_png(photo, "fast"))

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp, "src"); src.mkdir()
        for k in range(3):
            (src / f"{k:03d}.jpg").write_bytes(_core.encode_jpeg(scene(20 + k, 90, 120), quality=90))
        for name, s in (("convert/png_published", Settings(size=(64, 48))),
                        ("convert/npz_saccade", Settings(format="npz", size=(40, 30), variant="saccade"))):
            dst = Path(tmp, name.replace("/", "_"))
            convert(src, dst, s, workers=2, progress=False)
            files = sorted(f for f in dst.rglob("*") if f.is_file() and f.suffix in (".png", ".npz"))
            assert len(files) == 3, files
            put(name, *[f.read_bytes() for f in files])
    json.dump(out, sys.stdout)
    """
)


def _digests(level: str) -> dict:
    env = {**os.environ, "MEGAEVENT_SIMD": level, "RAYON_NUM_THREADS": "2"}
    run = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


def _available() -> list:
    # The level an uncapped process runs at is the best this CPU has.
    best = subprocess.run([sys.executable, "-c", "from megaevent import _core; print(_core.simd_level())"],
                          env={k: v for k, v in os.environ.items() if k != "MEGAEVENT_SIMD"},
                          capture_output=True, text=True, check=True).stdout.strip()
    return LEVELS[: LEVELS.index(best) + 1]


@pytest.fixture(scope="module")
def scalar() -> dict:
    got = _digests("scalar")
    assert got["level"] == "scalar"
    return got


@pytest.mark.parametrize("level", LEVELS[1:])
def test_every_kernel_gives_the_scalar_bytes_at_each_level(scalar, level):
    if level not in _available():
        pytest.skip(f"this CPU lacks {level} (it runs at most {_available()[-1]}): that level cannot be compared here")
    got = _digests(level)
    assert got["level"] == level, "MEGAEVENT_SIMD did not take effect, so the comparison would prove nothing"
    assert set(got) == set(scalar)
    differ = sorted(k for k in scalar if k != "level" and got[k] != scalar[k])
    assert differ == [], f"{level} differs from scalar on {differ}"


def test_a_bad_level_warns_and_runs_at_the_best_level():
    env = {**os.environ, "MEGAEVENT_SIMD": "sse9"}
    run = subprocess.run([sys.executable, "-W", "always", "-c", "import megaevent, megaevent._core as c; print(c.simd_level())"],
                         env=env, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert 'MEGAEVENT_SIMD="sse9" is not one of scalar, avx2, avx512' in run.stderr
    assert run.stdout.strip() == _available()[-1]


def test_the_level_is_reported_and_never_above_the_cpu():
    assert _core.simd_level() in LEVELS
    assert _core.simd_warning() is None or "MEGAEVENT_SIMD" in _core.simd_warning()
