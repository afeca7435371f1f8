"""Noise injection checked against ``docs/noise.md`` alone, not against a transcription of the kernel.

What §4 says, and what is measured here on many images of known content: gain g ~ U(0.7, 1.4)
per image with x <- 1 - g (1 - x) (so white stays white); dropout resets each pixel to white with
probability d, d ~ U(0, 0.05) (paper) or U(0, 0.8) (v8) per image; spurious events hit a share s
~ U(0, 0.02) of pixels, of random polarity, with the smallest non-zero event value of the image
(after the gain, which comes first); values are clamped to [0, 1]. Spurious events come after
dropout in §4's order, so a dropped pixel can still get one. Tolerances are 5 standard errors of
the sample sizes involved (pixels per image, images per test), so a correct kernel fails them
with a probability far below one in a million, whatever the seed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from megaevent import noise

N = 300  # images per preset
H = W = 128
A1, A2 = 100 / 255, 40 / 255  # event intensities (1 - G) of the two ON regions
Z = 5.0  # standard errors allowed
FLOAT = 1e-5  # float32 rounding of values in [0, 1], with room


def _frame() -> np.ndarray:
    """Left half white; right half: ON of intensity A1 (rows 0-95), ON of A2 and full ON
    (rows 96-111), full OFF (rows 112-127)."""
    f = np.full((H, W, 3), 255, np.uint8)
    f[:96, 64:] = (255, round(255 * (1 - A1)), round(255 * (1 - A1)))
    f[96:112, 64:96] = (255, round(255 * (1 - A2)), round(255 * (1 - A2)))
    f[96:112, 96:] = (255, 0, 0)
    f[112:, 64:] = (0, 0, 255)
    return f


WHITE = (slice(None), slice(0, 64))
REG_A1 = (slice(0, 96), slice(64, None))
REG_A2 = (slice(96, 112), slice(64, 96))
FULL_ON = (slice(96, 112), slice(96, None))
FULL_OFF = (slice(112, None), slice(64, None))
EVENTS = (slice(None), slice(64, None))  # every event pixel of the input


@pytest.fixture(scope="module", params=["paper", "v8"])
def noisy(request):
    preset = request.param
    out = noise.inject_noise(np.broadcast_to(_frame(), (N, H, W, 3)).copy(), preset, seed=2024)
    # Gain of each image: every A1 pixel neither dropped (white) nor spurious (at most 2 %) is
    # 1 - g * A1 in G, so the median of the pixels not dropped recovers g.
    a1 = out[(slice(None),) + REG_A1].reshape(N, -1, 3)
    g = np.nanmedian(np.where((a1 == 1).all(axis=2), np.nan, (1 - a1[..., 1]) / A1), axis=1)
    return preset, out, g


def _uniform_checks(x: np.ndarray, lo: float, hi: float, per_image_sd: float, what: str) -> None:
    """x: N per-image estimates of a U(lo, hi) parameter, each with sampling noise per_image_sd."""
    n, span = len(x), hi - lo
    assert x.min() >= lo - Z * per_image_sd and x.max() <= hi + Z * per_image_sd, f"{what}: estimates outside [{lo}, {hi})"
    sd_mean = math.sqrt(span**2 / 12 / n + per_image_sd**2 / n)
    assert abs(x.mean() - (lo + hi) / 2) <= Z * sd_mean, f"{what}: mean {x.mean():.5f}, not {(lo + hi) / 2:.5f}"
    # Spread over the whole range: the lowest and highest of N uniform draws lie within
    # delta * span of the ends unless an event of probability (1 - delta)^N = 1e-7 happened.
    delta = 1 - 1e-7 ** (1 / n)
    slack = delta * span + Z * per_image_sd
    assert x.min() <= lo + slack and x.max() >= hi - slack, f"{what}: spans [{x.min():.4f}, {x.max():.4f}], not [{lo}, {hi})"
    # Kolmogorov-Smirnov distance to U(lo, hi): 2.1 / sqrt(N) is about the 1e-4 critical value,
    # plus the CDF's shift under the per-image noise (its density is at most 1 / span).
    cdf = np.clip((np.sort(x) - lo) / span, 0, 1)
    k = np.arange(1, n + 1)
    ks = max((k / n - cdf).max(), (cdf - (k - 1) / n).max())
    assert ks <= 2.1 / math.sqrt(n) + per_image_sd / span, f"{what}: not uniform (KS distance {ks:.3f})"


def test_gain_per_image_is_uniform_in_0_7_to_1_4(noisy) -> None:
    _preset, _out, g = noisy
    _uniform_checks(g, 0.7, 1.4, 1e-5, "gain")


def test_gain_scales_event_intensity_as_one_minus_g_times_one_minus_x(noisy) -> None:
    _preset, out, g = noisy
    for i in range(N):
        a1 = out[i][REG_A1].reshape(-1, 3)
        kept = a1[~(a1 == 1).all(axis=1)]  # not dropped
        normal = np.abs(kept[:, 1] - (1 - g[i] * A1)) < FLOAT
        assert normal.mean() > 0.85  # spurious: under 9.3 % of the pixels kept even at d = 0.8, s = 0.02
        assert np.all(kept[normal, 0] == 1) and np.allclose(kept[normal, 2], kept[normal, 1], atol=FLOAT)
        # A second intensity scales by the same g: the rule is linear in the event intensity.
        a2 = out[i][REG_A2].reshape(-1, 3)
        a2 = a2[~(a2 == 1).all(axis=1)]
        assert np.median(1 - a2[:, 1]) == pytest.approx(g[i] * A2, abs=FLOAT)


def test_white_stays_white_under_gain_unless_a_spurious_event_lands(noisy) -> None:
    _preset, out, g = noisy
    v = np.minimum(g * A2, 1.0)  # the value of a spurious event: the faintest event after gain
    for i in range(N):
        px = out[i][WHITE].reshape(-1, 3)
        white = (px == 1).all(axis=1)
        red = (px[:, 0] == 1) & (np.abs(px[:, 1:] - (1 - v[i])) < FLOAT).all(axis=1)
        blue = (px[:, 2] == 1) & (np.abs(px[:, :2] - (1 - v[i])) < FLOAT).all(axis=1)
        assert np.all(white | red | blue), f"image {i}: a white pixel became something else than white or a spurious event"
        # The white channel of an ON pixel (R) stays white too, unless an OFF spurious event landed.
        on = out[i][REG_A1]
        off_spurious = (on[..., 2] == 1) & (on[..., 0] < 1)
        assert np.all(on[..., 0][~off_spurious] == 1)


def test_values_are_clamped_to_0_1(noisy) -> None:
    _preset, out, g = noisy
    assert out.min() >= 0 and out.max() <= 1
    assert (g > 1.05).sum() > N // 5 and (g < 0.95).sum() > N // 5  # both sides of 1 are exercised
    for i in range(N):
        on = out[i][FULL_ON].reshape(-1, 3)
        on = on[(on[:, 0] == 1) & (on[:, 2] < 1)]  # not dropped, not an OFF spurious event
        off = out[i][FULL_OFF].reshape(-1, 3)
        off = off[(off[:, 2] == 1) & (off[:, 0] < 1)]
        expected = max(0.0, 1 - g[i])  # a full-intensity pixel: 1 - g, below 0 for g > 1
        for px in (on[:, 1], off[:, 1]):
            assert np.median(px) == pytest.approx(expected, abs=FLOAT), f"image {i}, g {g[i]:.3f}"


def test_dropout_share_per_image_is_uniform_in_the_preset_range(noisy) -> None:
    preset, out, _g = noisy
    hi = noise.PRESETS[preset].dropout[1]
    px = out[(slice(None),) + EVENTS].reshape(N, -1, 3)
    n = px.shape[1]
    share = (px == 1).all(axis=2).mean(axis=1)  # an event pixel turned exactly white: dropped
    # Spurious events land after dropout and win over it, so the share is d (1 - s), s < 0.02.
    d = share / (1 - 0.01)
    _uniform_checks(d, 0.0, hi, math.sqrt(hi * (1 - hi) / n) + 0.01 * hi, f"dropout ({preset})")


def test_spurious_share_per_image_is_uniform_in_0_to_0_02_whatever_the_dropout(noisy) -> None:
    preset, out, g = noisy
    px = out[(slice(None),) + WHITE].reshape(N, -1, 3)
    n = px.shape[1]
    hit = ~(px == 1).all(axis=2)  # a white pixel that is not white: a spurious event
    _uniform_checks(hit.mean(axis=1), 0.0, 0.02, math.sqrt(0.02 * 0.98 / n), f"spurious ({preset})")
    red = (hit & (px[..., 0] == 1)).sum()
    total = hit.sum()
    assert abs(red / total - 0.5) <= Z * 0.5 / math.sqrt(total), f"polarity not random: {red} of {total} ON"


def test_spurious_events_of_a_frame_without_events_are_faint() -> None:
    out = noise.inject_noise(np.full((60, 64, 64, 3), 255, np.uint8), "paper", seed=7)
    hit = ~(out == 1).all(axis=3)
    assert hit.any()
    value = 1 - out[hit].min(axis=1)  # the event's intensity, lost from the non-white channels
    # 1/255 per §4; §4 leaves open whether the gain scales it, so allow either reading.
    assert value.min() >= 0.7 / 255 - FLOAT and value.max() <= 1.4 / 255 + FLOAT
    _uniform_checks(hit.reshape(60, -1).mean(axis=1), 0.0, 0.02, math.sqrt(0.02 * 0.98 / 4096), "spurious (no events)")
