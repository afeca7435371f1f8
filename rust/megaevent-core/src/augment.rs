//! The training augmentation's pixel work in one pass per sample (`docs/train.md`): noise on the uint8
//! accumulate frame ([`crate::noise`], optional), red/blue swap, RandomResizedCrop with the
//! antialiased bicubic filter of torch's `interpolate(mode="bicubic", antialias=True)` (Pillow's
//! separable convolution: Keys a = -0.5, the support widened by the scale when reducing, weights
//! cut at the border and renormalised), then `(x - mean) / std`, into planar `(3, S, S)` float32.
//!
//! The random crop boxes and swaps are the caller's (drawn per sample, as torchvision draws
//! them). Noise of sample `i` draws from `Rng::for_item(seed, first_index + i)` exactly as
//! [`crate::noise::noise_batch`] does, but only the crop's rows and columns are computed. Each
//! sample is one thread's work, so the output does not depend on the thread count.

use crate::error::{Error, Result};
use crate::noise::{FrameNoise, NoiseParams};
use crate::rng::Rng;
use rayon::prelude::*;
use std::cell::RefCell;

/// Largest output side: far beyond any training size, small enough that the scratch of one
/// sample cannot overflow.
pub const MAX_SIZE: usize = 8192;

/// Noise of uint8 frames: the ranges, and the seed and index of the batch's first sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Noise {
    pub params: NoiseParams,
    pub seed: u64,
    pub first_index: u64,
}

/// The frames of a batch, `(N, H, W, 3)` row-major.
#[derive(Clone, Copy, Debug)]
pub enum Frames<'a> {
    /// Accumulate frames as bytes: noised first when `noise` is set, else `x / 255`.
    U8 { pixels: &'a [u8], noise: Option<Noise> },
    /// Frames in `[0, 1]` already (noised by the caller, say). Finite values only: the
    /// horizontal pass multiplies pixels next to a window by zero weights.
    F32(&'a [f32]),
}

/// The crop of one sample, in pixels of its frame, and whether its red and blue swap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CropBox {
    pub top: usize,
    pub left: usize,
    pub height: usize,
    pub width: usize,
    pub swap: bool,
}

/// Output side and the per-channel normalisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spec {
    pub size: usize,
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

/// The taps of a 1-D resampling from `input` to `output` samples: output `i` is
/// `sum_k weights[i * max + k] * in[start[i] + k]` for `k < len[i]`.
#[derive(Default)]
struct Taps {
    start: Vec<usize>,
    len: Vec<usize>,
    weights: Vec<f32>,
    max: usize,
    /// The same taps, every output over `pad` inputs from `padded_start` (zero weights fill the
    /// rest): a loop of one trip count per sample, where a count varying with the output
    /// mispredicts its exit. Adding zero times a pixel in [0, 1] leaves every sum as it is.
    pad: usize,
    padded_start: Vec<usize>,
    padded: Vec<f32>,
}

/// Keys' cubic with a = -0.5, as torch's antialiased bicubic and Pillow's `BICUBIC` use it.
fn cubic(x: f64) -> f64 {
    const A: f64 = -0.5;
    let x = x.abs();
    if x < 1.0 {
        ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0
    } else if x < 2.0 {
        ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A
    } else {
        0.0
    }
}

impl Taps {
    /// torch's `_compute_weights_aa` (`align_corners=False`): the same windows, the weights
    /// computed in f64 and rounded once, where torch keeps float32 throughout.
    fn plan(&mut self, input: usize, output: usize) {
        let scale = input as f64 / output as f64;
        let (support, invscale) = if scale >= 1.0 { (2.0 * scale, 1.0 / scale) } else { (2.0, 1.0) };
        self.max = support.ceil() as usize * 2 + 1;
        self.start.clear();
        self.len.clear();
        self.weights.clear();
        self.weights.resize(output * self.max, 0.0);
        let mut w = vec![0f64; self.max];
        for i in 0..output {
            let center = scale * (i as f64 + 0.5);
            // Truncation toward zero, as torch's cast to int64.
            let lo = ((center - support + 0.5) as i64).max(0) as usize;
            let hi = ((center + support + 0.5) as i64).min(input as i64).max(lo as i64) as usize;
            let n = (hi - lo).min(self.max);
            let mut total = 0.0;
            for (j, wj) in w[..n].iter_mut().enumerate() {
                *wj = cubic(((j + lo) as f64 - center + 0.5) * invscale);
                total += *wj;
            }
            let row = &mut self.weights[i * self.max..i * self.max + n];
            for (dst, &wj) in row.iter_mut().zip(&w[..n]) {
                *dst = if total != 0.0 { (wj / total) as f32 } else { wj as f32 };
            }
            self.start.push(lo);
            self.len.push(n);
        }
        self.pad = self.max.min(input);
        self.padded_start.clear();
        self.padded.clear();
        self.padded.resize(output * self.pad, 0.0);
        for i in 0..output {
            let (lo, n) = (self.start[i], self.len[i]);
            let at = lo.min(input - self.pad);
            let row = &mut self.padded[i * self.pad..(i + 1) * self.pad];
            row[lo - at..lo - at + n].copy_from_slice(&self.weights[i * self.max..i * self.max + n]);
            self.padded_start.push(at);
        }
    }
}

/// Reused buffers of one thread.
#[derive(Default)]
struct Scratch {
    /// One crop row, a pixel per 16 bytes: the horizontal pass loads a pixel at a time.
    row: Vec<[f32; 4]>,
    /// The horizontally resampled crop, planar `(3, h, S)`.
    rows: Vec<f32>,
    x: Taps,
    y: Taps,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn with_scratch<T>(f: impl FnOnce(&mut Scratch) -> T) -> T {
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut s) => f(&mut s),
        Err(_) => f(&mut Scratch::default()),
    })
}

/// Augments `n` frames of `height` x `width` into `out`, `n` planar `(3, S, S)` images.
#[allow(clippy::too_many_arguments)]
pub fn augment_batch(frames: Frames, n: usize, height: usize, width: usize, boxes: &[CropBox], spec: &Spec, out: &mut [f32]) -> Result<()> {
    let s = spec.size;
    if s == 0 || s > MAX_SIZE {
        return Err(Error::invalid(format!("output size {s} must lie in [1, {MAX_SIZE}]")));
    }
    if height == 0 || width == 0 {
        return Err(Error::EmptySensor { width, height });
    }
    for c in 0..3 {
        if !spec.mean[c].is_finite() || !spec.std[c].is_finite() || spec.std[c] == 0.0 {
            return Err(Error::invalid(format!(
                "mean and std must be finite and std non-zero, got mean {:?}, std {:?}",
                spec.mean, spec.std
            )));
        }
    }
    let frame_len = height
        .checked_mul(width)
        .and_then(|v| v.checked_mul(3))
        .ok_or_else(|| Error::invalid(format!("frames of {height} x {width} are too large")))?;
    let have = match frames {
        Frames::U8 { pixels, .. } => pixels.len(),
        Frames::F32(pixels) => pixels.len(),
    };
    if n.checked_mul(frame_len) != Some(have) {
        return Err(Error::Length(format!("{have} values for {n} frames of {height} x {width} x 3")));
    }
    if boxes.len() != n {
        return Err(Error::Length(format!("{} crop boxes for {n} frames", boxes.len())));
    }
    if n.checked_mul(3 * s * s) != Some(out.len()) {
        return Err(Error::Length(format!("output of {} floats for {n} images of 3 x {s} x {s}", out.len())));
    }
    for (i, b) in boxes.iter().enumerate() {
        let inside = b.height > 0
            && b.width > 0
            && b.top.checked_add(b.height).is_some_and(|v| v <= height)
            && b.left.checked_add(b.width).is_some_and(|v| v <= width);
        if !inside {
            return Err(Error::invalid(format!(
                "crop box {i} (top {}, left {}, {} x {}) is empty or outside the {height} x {width} frame",
                b.top, b.left, b.height, b.width
            )));
        }
    }
    if let Frames::U8 { noise: Some(nz), .. } = frames {
        nz.params.validate()?;
    }
    if n == 0 {
        return Ok(());
    }
    out.par_chunks_mut(3 * s * s).enumerate().for_each(|(i, dst)| {
        let src = match frames {
            Frames::U8 { pixels, noise } => {
                let frame = &pixels[i * frame_len..(i + 1) * frame_len];
                match noise {
                    Some(nz) => {
                        let mut rng = Rng::for_item(nz.seed, nz.first_index + i as u64);
                        let fx = FrameNoise::new(frame, &nz.params, &mut rng);
                        FrameNoise::skip(&mut rng, boxes[i].top * width);
                        Source::Noised(frame, fx, rng)
                    }
                    None => Source::Bytes(frame),
                }
            }
            Frames::F32(pixels) => Source::Floats(&pixels[i * frame_len..(i + 1) * frame_len]),
        };
        with_scratch(|sc| sample(sc, src, width, &boxes[i], spec, dst));
    });
    Ok(())
}

/// Where a sample's rows come from.
// One lives on a thread's stack per sample, never in a collection: the noise tables may be large.
#[allow(clippy::large_enum_variant)]
enum Source<'a> {
    /// Bytes noised row by row, the generator already past the rows above the crop.
    Noised(&'a [u8], FrameNoise, Rng),
    Bytes(&'a [u8]),
    Floats(&'a [f32]),
}

/// One sample: each crop row resampled horizontally as soon as it is made (planar, so the
/// vertical pass runs over contiguous rows), then vertically into the output planes.
fn sample(sc: &mut Scratch, mut src: Source, width: usize, b: &CropBox, spec: &Spec, dst: &mut [f32]) {
    let s = spec.size;
    let (h, w) = (b.height, b.width);
    sc.x.plan(w, s);
    sc.y.plan(h, s);
    sc.row.resize(w, [0.0; 4]);
    sc.rows.resize(3 * h * s, 0.0);
    let bytes_to_unit: [f32; 256] = std::array::from_fn(|v| v as f32 / 255.0);
    let span = |r: usize| ((b.top + r) * width + b.left) * 3..((b.top + r) * width + b.left + w) * 3;
    for r in 0..h {
        let row = &mut sc.row;
        match &mut src {
            Source::Noised(frame, fx, rng) => {
                let line = &frame[(b.top + r) * width * 3..(b.top + r + 1) * width * 3];
                fx.pixels_with(rng, line, b.left..b.left + w, |j, v| row[j] = v);
            }
            Source::Bytes(frame) => {
                for (o, px) in row.iter_mut().zip(frame[span(r)].chunks_exact(3)) {
                    *o = [bytes_to_unit[px[0] as usize], bytes_to_unit[px[1] as usize], bytes_to_unit[px[2] as usize], 0.0];
                }
            }
            Source::Floats(frame) => {
                for (o, px) in row.iter_mut().zip(frame[span(r)].chunks_exact(3)) {
                    *o = [px[0], px[1], px[2], 0.0];
                }
            }
        }
        horizontal(&sc.x, &sc.row, r, h, s, &mut sc.rows);
    }
    for c in 0..3 {
        // The swap exchanges red and blue before the normalisation, which is per output channel.
        let oc = if b.swap { 2 - c } else { c };
        let plane = &sc.rows[c * h * s..(c + 1) * h * s];
        vertical(&sc.y, plane, s, spec.mean[oc], spec.std[oc], &mut dst[oc * s * s..(oc + 1) * s * s]);
    }
}

/// The planar `(h, s)` rows resampled to `(s, s)` and normalised, into `out`; built for AVX2
/// too where the CPU has it (element-wise multiplies and adds: the same bits either way).
fn vertical(y: &Taps, plane: &[f32], s: usize, mean: f32, std: f32, out: &mut [f32]) {
    #[inline(always)]
    fn imp(y: &Taps, plane: &[f32], s: usize, mean: f32, std: f32, out: &mut [f32]) {
        for (i, line) in out.chunks_exact_mut(s).enumerate() {
            let (lo, n) = (y.start[i], y.len[i]);
            line.fill(0.0);
            for (k, &wk) in y.weights[i * y.max..i * y.max + n].iter().enumerate() {
                for (o, &v) in line.iter_mut().zip(&plane[(lo + k) * s..(lo + k + 1) * s]) {
                    *o += wk * v;
                }
            }
            for o in line.iter_mut() {
                *o = (*o - mean) / std;
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(y: &Taps, plane: &[f32], s: usize, mean: f32, std: f32, out: &mut [f32]) {
            imp(y, plane, s, mean, std, out)
        }
        // The same additions and multiplications in wider registers (no fused multiply-add): the
        // same bytes at every level, as tests/test_simd_levels.py checks.
        if crate::sys::cpu::level() >= crate::sys::cpu::Level::Avx2 {
            // SAFETY: the level never exceeds what the CPU has (cpu::level).
            return unsafe { avx2(y, plane, s, mean, std, out) };
        }
    }
    imp(y, plane, s, mean, std, out)
}

/// Row `r` of `h` resampled to `s` samples into the planar `rows`.
#[inline]
fn horizontal(x: &Taps, row: &[[f32; 4]], r: usize, h: usize, s: usize, rows: &mut [f32]) {
    let (p0, rest) = rows.split_at_mut(h * s);
    let (p1, p2) = rest.split_at_mut(h * s);
    let (o0, o1, o2) = (&mut p0[r * s..(r + 1) * s], &mut p1[r * s..(r + 1) * s], &mut p2[r * s..(r + 1) * s]);
    let pad = x.pad;
    for i in 0..s {
        let lo = x.padded_start[i];
        let acc = taps(&row[lo..lo + pad], &x.padded[i * pad..(i + 1) * pad]);
        o0[i] = acc[0];
        o1[i] = acc[1];
        o2[i] = acc[2];
    }
}

/// `sum_k weights[k] * pixels[k]`, lane by lane, in order from `k = 0`. Left to itself the
/// compiler works channel by channel; on x86_64 a pixel is one SSE vector instead (SSE is part
/// of the baseline). Both multiply then add each lane in the same order: the same bits.
#[inline(always)]
fn taps(pixels: &[[f32; 4]], weights: &[f32]) -> [f32; 4] {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_add_ps, _mm_loadu_ps, _mm_mul_ps, _mm_set1_ps, _mm_setzero_ps, _mm_storeu_ps};
        let mut out = [0f32; 4];
        // SAFETY: SSE is always available on x86_64; each load and the store cover one whole
        // `[f32; 4]`.
        unsafe {
            let mut acc = _mm_setzero_ps();
            for (px, &wk) in pixels.iter().zip(weights) {
                acc = _mm_add_ps(acc, _mm_mul_ps(_mm_set1_ps(wk), _mm_loadu_ps(px.as_ptr())));
            }
            _mm_storeu_ps(out.as_mut_ptr(), acc);
        }
        out
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let mut acc = [0f32; 4];
        for (px, &wk) in pixels.iter().zip(weights) {
            for c in 0..4 {
                acc[c] += wk * px[c];
            }
        }
        acc
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::noise_batch;

    fn frames(n: usize, h: usize, w: usize) -> Vec<u8> {
        (0..n * h * w * 3).map(|i| ((i * 2_654_435_761usize) >> 7) as u8).collect()
    }

    fn boxes() -> Vec<CropBox> {
        vec![
            CropBox { top: 3, left: 5, height: 17, width: 23, swap: false },
            CropBox { top: 0, left: 0, height: 30, width: 40, swap: true },
            CropBox { top: 10, left: 1, height: 9, width: 12, swap: true },
        ]
    }

    const SPEC: Spec = Spec { size: 16, mean: [0.9, 0.8, 0.7], std: [0.2, 0.3, 0.4] };

    fn run(f: Frames, bx: &[CropBox], spec: &Spec) -> Vec<f32> {
        let mut out = vec![0f32; bx.len() * 3 * spec.size * spec.size];
        augment_batch(f, bx.len(), 30, 40, bx, spec, &mut out).unwrap();
        out
    }

    #[test]
    fn fused_noise_equals_noising_the_whole_frame_first() {
        let px = frames(3, 30, 40);
        let params = NoiseParams { gain: (0.7, 1.4), dropout: (0.1, 0.5), spurious: (0.05, 0.2) };
        let mut noised = vec![0f32; px.len()];
        noise_batch(&px, 30 * 40 * 3, &params, 5, 11, &mut noised).unwrap();
        let fused = run(Frames::U8 { pixels: &px, noise: Some(Noise { params, seed: 5, first_index: 11 }) }, &boxes(), &SPEC);
        assert_eq!(fused, run(Frames::F32(&noised), &boxes(), &SPEC));
    }

    #[test]
    fn bytes_without_noise_are_their_value_over_255() {
        let px = frames(3, 30, 40);
        let unit: Vec<f32> = px.iter().map(|&v| v as f32 / 255.0).collect();
        assert_eq!(run(Frames::U8 { pixels: &px, noise: None }, &boxes(), &SPEC), run(Frames::F32(&unit), &boxes(), &SPEC));
    }

    #[test]
    fn a_crop_of_the_output_size_is_the_normalised_swapped_crop() {
        let px = frames(1, 30, 40);
        let b = [CropBox { top: 4, left: 7, height: 16, width: 16, swap: true }];
        let out = run(Frames::U8 { pixels: &px, noise: None }, &b, &SPEC);
        for c in 0..3 {
            for y in 0..16 {
                for x in 0..16 {
                    let v = px[((4 + y) * 40 + 7 + x) * 3 + (2 - c)] as f32 / 255.0;
                    assert_eq!(out[(c * 16 + y) * 16 + x], (v - SPEC.mean[c]) / SPEC.std[c]);
                }
            }
        }
    }

    #[test]
    fn constant_frames_stay_constant_when_enlarged_or_reduced() {
        let px = [40u8, 128, 250].repeat(30 * 40);
        for size in [5, 16, 64] {
            let spec = Spec { size, mean: [0.0; 3], std: [1.0; 3] };
            let out = run(Frames::U8 { pixels: &px, noise: None }, &boxes()[..1], &spec);
            for (c, v) in [40f32, 128.0, 250.0].iter().enumerate() {
                assert!(out[c * size * size..(c + 1) * size * size].iter().all(|o| (o - v / 255.0).abs() < 1e-6), "size {size}");
            }
        }
    }

    #[test]
    fn output_is_independent_of_the_thread_count() {
        let px = frames(3, 30, 40);
        let f = Frames::U8 { pixels: &px, noise: Some(Noise { params: NoiseParams::V8, seed: 1, first_index: 0 }) };
        let on = |t: usize| rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap().install(|| run(f, &boxes(), &SPEC));
        assert_eq!(on(1), on(3));
    }

    #[test]
    fn bad_arguments_are_errors() {
        let px = frames(3, 30, 40);
        let f = Frames::U8 { pixels: &px, noise: None };
        let mut out = vec![0f32; 3 * 3 * 16 * 16];
        let outside = [boxes()[0], CropBox { top: 20, left: 0, height: 11, width: 4, swap: false }, boxes()[2]];
        let err = augment_batch(f, 3, 30, 40, &outside, &SPEC, &mut out).unwrap_err().to_string();
        assert!(err.contains("crop box 1"), "{err}");
        let empty = [boxes()[0], boxes()[1], CropBox { top: 0, left: 0, height: 0, width: 4, swap: false }];
        assert!(augment_batch(f, 3, 30, 40, &empty, &SPEC, &mut out).is_err());
        assert!(augment_batch(f, 3, 30, 40, &boxes()[..2], &SPEC, &mut out).is_err());
        assert!(augment_batch(f, 3, 30, 40, &boxes(), &Spec { std: [1.0, 0.0, 1.0], ..SPEC }, &mut out).is_err());
        assert!(augment_batch(f, 3, 30, 40, &boxes(), &Spec { size: 15, ..SPEC }, &mut out).is_err());
        assert!(augment_batch(f, 2, 30, 40, &boxes()[..2], &SPEC, &mut out[..2 * 768]).is_err());
    }
}
