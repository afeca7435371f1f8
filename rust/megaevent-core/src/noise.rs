//! Sensor noise on accumulate frames (`docs/noise.md`), applied after percentile normalisation.
//!
//! Per image, in this order, from a generator seeded by (seed, image index):
//! 1. gain `g ~ U(gain)`: `x <- 1 - g (1 - x)` on every channel (scales event intensity);
//! 2. dropout `d ~ U(dropout)`: each pixel is reset to white with probability `d`;
//! 3. spurious `s ~ U(spurious)`: each pixel, with probability `s`, becomes a single event of
//!    random polarity whose intensity is the smallest non-zero event intensity of the input
//!    frame times `g` (`1/255` times `g` when the frame has no event);
//! 4. clamp to `[0, 1]`.
//!
//! The event intensity of a pixel is `1 - G`: both ON (red) and OFF (blue) pixels lose it from G.

use crate::error::{Error, Result};
use crate::rng::Rng;
use rayon::prelude::*;

/// Ranges `[lo, hi)` of the three per-image noise parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NoiseParams {
    pub gain: (f64, f64),
    pub dropout: (f64, f64),
    pub spurious: (f64, f64),
}

impl NoiseParams {
    /// The paper's setting: dropout U(0, 0.05).
    pub const PAPER: NoiseParams = NoiseParams { gain: (0.7, 1.4), dropout: (0.0, 0.05), spurious: (0.0, 0.02) };
    /// The released training recipe (v8): dropout U(0, 0.8).
    pub const V8: NoiseParams = NoiseParams { gain: (0.7, 1.4), dropout: (0.0, 0.8), spurious: (0.0, 0.02) };
    /// The presets by their names in `megaevent.noise.PRESETS`; the first is the default.
    pub const PRESETS: [(&'static str, NoiseParams); 2] = [("paper", NoiseParams::PAPER), ("v8", NoiseParams::V8)];

    pub fn validate(&self) -> Result<()> {
        let ok = |(lo, hi): (f64, f64), max: f64| lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= max;
        if !ok(self.gain, f64::MAX) || !ok(self.dropout, 1.0) || !ok(self.spurious, 1.0) {
            return Err(Error::invalid(format!(
                "noise ranges must be ordered and non-negative, with dropout and spurious within [0, 1]: {self:?}"
            )));
        }
        Ok(())
    }
}

/// One image's noise: its three draws and the values they give, ready for the per-pixel draws
/// that follow them on the same generator. Split from [`noise_frame`] so that the training
/// augmentation can noise only the rows and columns its crop keeps, drawing as the whole frame.
pub struct FrameNoise {
    /// `uniform() < d` is `next_u64() >> 11 < ceil(d 2^53)`: the uniform is `k 2^-53` exactly,
    /// so the comparison can stay in integers (and out of unpredictable branches).
    drop_below: u64,
    spurious_below: u64,
    on: [f32; 4],
    off: [f32; 4],
    /// `1 - g (1 - b / 255)` clamped, for every byte `b`: the gain depends on the image only.
    gained: [f32; 256],
}

impl FrameNoise {
    /// Draws gain, dropout and spurious rate from `rng` for `frame` (`(H, W, 3)` bytes).
    pub fn new(frame: &[u8], params: &NoiseParams, rng: &mut Rng) -> Self {
        let g = rng.range(params.gain.0, params.gain.1);
        let d = rng.range(params.dropout.0, params.dropout.1);
        let s = rng.range(params.spurious.0, params.spurious.1);
        let min_event = frame.chunks_exact(3).map(|px| 255 - px[1]).filter(|&v| v > 0).min().unwrap_or(1);
        let v = (g * min_event as f64 / 255.0).min(1.0);
        let (one, low) = (1.0f32, (1.0 - v) as f32);
        let gained = std::array::from_fn(|b| (1.0 - g * (1.0 - b as f64 / 255.0)).clamp(0.0, 1.0) as f32);
        // d and s lie in [0, 1] (validated ranges), so the thresholds are at most 2^53.
        let below = |p: f64| (p * (1u64 << 53) as f64).ceil() as u64;
        FrameNoise { drop_below: below(d), spurious_below: below(s), on: [one, low, low, 0.0], off: [low, low, one, 0.0], gained }
    }

    /// The next pixels of the frame, `src.len() / 3` of them: draws for every one, and gives
    /// `put(j, [r, g, b, 0])` for each pixel `keep.start + j` of `keep`.
    #[inline]
    pub fn pixels_with(&self, rng: &mut Rng, src: &[u8], keep: std::ops::Range<usize>, mut put: impl FnMut(usize, [f32; 4])) {
        Self::skip(rng, keep.start);
        let white = 1.0f32.to_bits();
        for (j, px) in src[keep.start * 3..keep.end * 3].chunks_exact(3).enumerate() {
            // Two draws per pixel, always, so a pixel's fate does not shift the stream of the next.
            let drop = (rng.next_u64() >> 11) < self.drop_below;
            let spur = rng.next_u64();
            let hit = (spur >> 11) < self.spurious_below;
            // Masks instead of branches: dropout and spurious pixels are random, so branches on
            // them miss about as often as they hit.
            let m_hit = 0u32.wrapping_sub(hit as u32);
            let m_drop = 0u32.wrapping_sub((drop & !hit) as u32);
            let m_keep = !(m_hit | m_drop);
            let m_on = 0u32.wrapping_sub((spur & 1) as u32);
            let kept = [self.gained[px[0] as usize], self.gained[px[1] as usize], self.gained[px[2] as usize], 0.0];
            put(
                j,
                std::array::from_fn(|c| {
                    let event = (self.on[c].to_bits() & m_on) | (self.off[c].to_bits() & !m_on);
                    f32::from_bits((kept[c].to_bits() & m_keep) | (event & m_hit) | (white & m_drop))
                }),
            );
        }
        Self::skip(rng, src.len() / 3 - keep.end);
    }

    /// [`Self::pixels_with`] into `dst`, `keep.len() * 3` floats.
    #[inline]
    pub fn pixels(&self, rng: &mut Rng, src: &[u8], keep: std::ops::Range<usize>, dst: &mut [f32]) {
        self.pixels_with(rng, src, keep, |j, v| dst[j * 3..j * 3 + 3].copy_from_slice(&v[..3]));
    }

    /// Advances `rng` past `pixels` pixels without computing them.
    #[inline]
    pub fn skip(rng: &mut Rng, pixels: usize) {
        for _ in 0..2 * pixels {
            rng.next_u64();
        }
    }
}

/// Noise of one `(H, W, 3)` uint8 frame into a float32 frame, with generator `rng`.
pub fn noise_frame(frame: &[u8], params: &NoiseParams, rng: &mut Rng, out: &mut [f32]) {
    let noise = FrameNoise::new(frame, params, rng);
    noise.pixels(rng, frame, 0..frame.len() / 3, out);
}

/// Noise over a batch of `n` frames of `frame_len` bytes; image `i` uses the generator of
/// `(seed, first_index + i)`, so results do not depend on threads or on how a batch is split.
pub fn noise_batch(frames: &[u8], frame_len: usize, params: &NoiseParams, seed: u64, first_index: u64, out: &mut [f32]) -> Result<()> {
    params.validate()?;
    if frame_len == 0 || !frame_len.is_multiple_of(3) || !frames.len().is_multiple_of(frame_len) || out.len() != frames.len() {
        return Err(Error::Length(format!(
            "noise needs whole (H, W, 3) frames: {} bytes in, {} floats out, frame of {frame_len}",
            frames.len(),
            out.len()
        )));
    }
    frames.par_chunks(frame_len).zip(out.par_chunks_mut(frame_len)).enumerate().for_each(|(i, (src, dst))| {
        let mut rng = Rng::for_item(seed, first_index + i as u64);
        noise_frame(src, params, &mut rng, dst);
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_noise_is_identity_up_to_scale() {
        let p = NoiseParams { gain: (1.0, 1.0), dropout: (0.0, 0.0), spurious: (0.0, 0.0) };
        let frame = [255u8, 10, 10, 30, 30, 255];
        let mut out = [0f32; 6];
        noise_batch(&frame, 6, &p, 1, 0, &mut out).unwrap();
        for (a, b) in frame.iter().zip(out) {
            assert!((*a as f32 / 255.0 - b).abs() < 1e-6);
        }
    }

    #[test]
    fn full_dropout_whitens_every_pixel() {
        let p = NoiseParams { gain: (1.0, 1.0), dropout: (1.0, 1.0), spurious: (0.0, 0.0) };
        let frame = [0u8; 30];
        let mut out = [0f32; 30];
        noise_batch(&frame, 30, &p, 3, 0, &mut out).unwrap();
        assert!(out.iter().all(|&v| v == 1.0));
    }

    #[test]
    fn batch_split_does_not_change_bytes() {
        let frames: Vec<u8> = (0..4 * 12).map(|i| (i * 37 % 256) as u8).collect();
        let mut whole = vec![0f32; frames.len()];
        noise_batch(&frames, 12, &NoiseParams::V8, 9, 0, &mut whole).unwrap();
        let mut split = vec![0f32; frames.len()];
        let (a, b) = split.split_at_mut(24);
        noise_batch(&frames[..24], 12, &NoiseParams::V8, 9, 0, a).unwrap();
        noise_batch(&frames[24..], 12, &NoiseParams::V8, 9, 2, b).unwrap();
        assert_eq!(whole, split);
    }
}
