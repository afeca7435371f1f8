//! Sensor noise on accumulate frames (brief §4), applied after percentile normalisation.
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

/// Noise of one `(H, W, 3)` uint8 frame into a float32 frame, with generator `rng`.
pub fn noise_frame(frame: &[u8], params: &NoiseParams, rng: &mut Rng, out: &mut [f32]) {
    let g = rng.range(params.gain.0, params.gain.1);
    let d = rng.range(params.dropout.0, params.dropout.1);
    let s = rng.range(params.spurious.0, params.spurious.1);
    let min_event = frame.chunks_exact(3).map(|px| 255 - px[1]).filter(|&v| v > 0).min().unwrap_or(1);
    let v = (g * min_event as f64 / 255.0).min(1.0);
    let spurious_on = [1.0, 1.0 - v, 1.0 - v];
    let spurious_off = [1.0 - v, 1.0 - v, 1.0];
    for (src, dst) in frame.chunks_exact(3).zip(out.chunks_exact_mut(3)) {
        // Two draws per pixel, always, so a pixel's fate does not shift the stream of the next.
        let drop = rng.uniform() < d;
        let spur = rng.next_u64();
        let value: [f64; 3] = if (spur >> 11) as f64 * (1.0 / (1u64 << 53) as f64) < s {
            if spur & 1 == 1 {
                spurious_on
            } else {
                spurious_off
            }
        } else if drop {
            [1.0; 3]
        } else {
            [0, 1, 2].map(|c| 1.0 - g * (1.0 - src[c] as f64 / 255.0))
        };
        for c in 0..3 {
            dst[c] = value[c].clamp(0.0, 1.0) as f32;
        }
    }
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
