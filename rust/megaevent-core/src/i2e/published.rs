//! The published I2E (`docs/i2e.md`): eight signed differences of the HSV value channel inside a
//! 3x3 neighbourhood, thresholded at `ratio * (max V - min V)`.

use super::simd::{self, Level};
use super::{EventList, Published};
use crate::rng::Rng;

/// Time steps of the published I2E.
pub const PUBLISHED_STEPS: usize = 8;
/// Span over which the eight steps are stamped (µs): step `k` at `k * 3750`, like a 30 ms saccade.
pub const PUBLISHED_SPAN_US: i64 = 30_000;

/// One difference `D = V(y + by, x + bx) - V(y + ay, x + ax)` as `[ay, ax, by, bx]` (dy down, dx right).
pub type Pair = [i8; 4];

/// For each output step (after the reference's `shuffle`), the offset pairs it may use; all
/// pairs of a step share the displacement `(by - ay, bx - ax)`. The first pair is the
/// evaluation-mode one; training mode draws one per step. Read from `Ruichen0424/I2E`'s
/// `selectable_directions` (3x3 cells numbered 1..9 row-major; first cell weighted -1).
pub const PAIRS: [&[Pair]; PUBLISHED_STEPS] = [
    &[[1, 1, 0, -1], [0, 1, -1, -1]],
    &[[0, -1, -1, 1], [1, -1, 0, 1]],
    &[[-1, 1, 1, 0], [-1, 0, 1, -1]],
    &[[1, 0, -1, -1], [1, 1, -1, 0]],
    &[[0, 0, 0, 1], [-1, -1, -1, 0], [-1, 0, -1, 1], [0, -1, 0, 0], [1, -1, 1, 0], [1, 0, 1, 1]],
    &[[0, 0, -1, 0], [0, -1, -1, -1], [0, 1, -1, 1], [1, -1, 0, -1], [1, 0, 0, 0], [1, 1, 0, 1]],
    &[[0, 0, -1, 1], [0, -1, -1, 0], [1, -1, 0, 0], [1, 0, 0, 1]],
    &[[0, 0, -1, -1], [0, 1, -1, 0], [1, 0, 0, -1], [1, 1, 0, 0]],
];

/// The pair of every step: the first ones in evaluation mode; in training mode one uniform
/// draw per step, `t = 0..8` in order, from `Rng::for_item(seed, index)`.
pub fn pairs(p: &Published, seed: u64, index: u64) -> [Pair; PUBLISHED_STEPS] {
    let mut rng = Rng::for_item(seed, index);
    std::array::from_fn(|t| {
        let choices = PAIRS[t];
        if !p.training {
            return choices[0];
        }
        // Multiply-shift: an unbiased-enough index in [0, len) from the top 32 bits.
        let k = ((rng.next_u64() >> 32) * choices.len() as u64) >> 32;
        choices[k as usize]
    })
}

/// Per-thread planes: the value channel with a one-pixel replicate border (as grey levels
/// `max(R, G, B)`, and as float32 `V` when the float path runs), a code row, and the staging
/// block of one step of the bool array.
#[derive(Default)]
pub(crate) struct Scratch {
    v8: Vec<u8>,
    vf: Vec<f32>,
    code: Vec<u8>,
    stage: Vec<u8>,
    /// Tests: always take the float path.
    pub(crate) force_float: bool,
}

/// How one image is thresholded; both forms give the reference's bits.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Thr {
    /// ON iff `max(b - a, 0) >= k` on grey levels (see [`integer_threshold`]).
    Int(u8),
    /// ON iff `d >= on`, OFF iff `d <= off`, on float32 `V`: `on = thr, off = -thr` (negation is
    /// exact), or `-inf, +inf` when `thr <= 0` so that every cell fires, as `max(D, 0) >= 0`.
    Float { on: f32, off: f32 },
}

/// Smallest and largest float32 `D = fl(fl(j / 255) - fl(i / 255))` over all grey-level pairs
/// with `j - i = k`, for `k = 0..=255`, computed once by exhaustion (32,896 pairs).
fn d_bounds() -> &'static [(f32, f32); 256] {
    static TABLE: std::sync::OnceLock<[(f32, f32); 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        std::array::from_fn(|k| {
            (0..256 - k).fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), i| {
                let d = (i + k) as f32 / 255.0 - i as f32 / 255.0;
                (lo.min(d), hi.max(d))
            })
        })
    })
}

/// The integer `k` with `D >= thr  <=>  j - i >= k` for every grey-level pair `(i, j)`, if one
/// exists. `D` grows with `j - i` by steps of 1/255 while rounding moves it by under 1e-7, so
/// `k` is the first difference whose smallest `D` reaches `thr`, provided the largest `D` of
/// `k - 1` stays below it (checked, not assumed). It fails when `thr` lies within rounding of a
/// grey-level step (e.g. ratio 0.1 on a range of 250 levels) or above 1: those images take the
/// float path. `thr <= 0` gives `k = 0`: every cell fires, as in the reference.
fn integer_threshold(thr: f32) -> Option<u8> {
    let table = d_bounds();
    if table.windows(2).any(|w| w[0].1 >= w[1].0) {
        return None; // never: the table is strictly increasing (unit test)
    }
    let k = table.iter().position(|&(lo, _)| lo >= thr)?;
    if k > 0 && table[k - 1].1 >= thr {
        return None;
    }
    Some(k as u8)
}

/// A prepared image: padded value plane(s) and the thresholding.
struct Prepared<'a> {
    v8: &'a [u8],
    vf: &'a [f32],
    h: usize,
    w: usize,
    thr: Thr,
    level: Level,
}

impl Prepared<'_> {
    /// Row `y` of a padded plane shifted by `(dy, dx)` with the border replicated: `W` values.
    #[inline]
    fn row<'p, T>(&self, plane: &'p [T], y: usize, dy: i8, dx: i8) -> &'p [T] {
        let start = (y as isize + 1 + dy as isize) as usize * (self.w + 2) + (1 + dx as isize) as usize;
        &plane[start..start + self.w]
    }

    /// The two rows step `pair` subtracts at output row `y`: `(a, b)`, `D = b - a`.
    #[inline]
    fn rows8(&self, y: usize, pair: Pair) -> (&[u8], &[u8]) {
        (self.row(self.v8, y, pair[0], pair[1]), self.row(self.v8, y, pair[2], pair[3]))
    }

    #[inline]
    fn rowsf(&self, y: usize, pair: Pair) -> (&[f32], &[f32]) {
        (self.row(self.vf, y, pair[0], pair[1]), self.row(self.vf, y, pair[2], pair[3]))
    }

    /// One step on output row `y` as 0/1 bytes.
    #[inline]
    fn diff(&self, y: usize, pair: Pair, on: &mut [u8], off: &mut [u8]) {
        match self.thr {
            Thr::Int(k) => {
                let (a, b) = self.rows8(y, pair);
                simd::diff8_row(self.level, a, b, k, on, off);
            }
            Thr::Float { on: t_on, off: t_off } => {
                let (a, b) = self.rowsf(y, pair);
                simd::diff_row(self.level, a, b, t_on, t_off, on, off);
            }
        }
    }
}

/// Fills the padded value planes and derives the thresholding, in float32 as the reference:
/// `thr = (fl(hi / 255) - fl(lo / 255)) * f32(ratio)`.
fn prepare<'a>(s: &'a mut Scratch, rgb: &[u8], h: usize, w: usize, ratio: f32) -> Prepared<'a> {
    let level = simd::level();
    let pw = w + 2;
    s.v8.resize((h + 2) * pw, 0);
    let mut range = (u8::MAX, u8::MIN);
    for y in 0..h {
        let row = &mut s.v8[(y + 1) * pw..(y + 2) * pw];
        simd::value8_row(level, &rgb[y * w * 3..(y + 1) * w * 3], &mut row[1..w + 1], &mut range);
        row[0] = row[1];
        row[w + 1] = row[w];
    }
    s.v8.copy_within(pw..2 * pw, 0);
    s.v8.copy_within(h * pw..(h + 1) * pw, (h + 1) * pw);
    let (lo, hi) = range;
    let thr = (hi as f32 / 255.0 - lo as f32 / 255.0) * ratio;
    let int = if s.force_float { None } else { integer_threshold(thr) };
    let thr = match int {
        Some(k) => Thr::Int(k),
        None => {
            s.vf.clear();
            s.vf.extend(s.v8.iter().map(|&m| m as f32 / 255.0));
            if thr > 0.0 {
                Thr::Float { on: thr, off: -thr }
            } else {
                Thr::Float { on: f32::NEG_INFINITY, off: f32::INFINITY }
            }
        }
    };
    Prepared { v8: &s.v8, vf: &s.vf, h, w, thr, level }
}

/// Bool output: `blocks[t]` is this image's `(2, H, W)` block of step `t`, bytes 0/1. Each block
/// is built in a cache-resident stage, then streamed out.
#[allow(clippy::too_many_arguments)]
pub(crate) fn planes(s: &mut Scratch, rgb: &[u8], h: usize, w: usize, p: &Published, seed: u64, index: u64, blocks: &mut [&mut [u8]]) {
    let pairs = pairs(p, seed, index);
    let mut stage = std::mem::take(&mut s.stage);
    stage.resize(2 * h * w, 0);
    let img = prepare(s, rgb, h, w, p.ratio);
    for (block, pair) in blocks.iter_mut().zip(pairs) {
        let (on, off) = stage.split_at_mut(h * w);
        for ((y, on), off) in on.chunks_exact_mut(w).enumerate().zip(off.chunks_exact_mut(w)) {
            img.diff(y, pair, on, off);
        }
        simd::stream_copy(block, &stage);
    }
    s.stage = stage;
}

/// Event list: step `k` stamped `k * PUBLISHED_SPAN_US / 8`, ON before OFF within a pixel.
#[allow(clippy::too_many_arguments)]
pub(crate) fn events(s: &mut Scratch, rgb: &[u8], h: usize, w: usize, p: &Published, seed: u64, index: u64, out: &mut EventList) {
    let pairs = pairs(p, seed, index);
    let mut code = std::mem::take(&mut s.code);
    code.resize(w, 0);
    let img = prepare(s, rgb, h, w, p.ratio);
    for (t, pair) in pairs.into_iter().enumerate() {
        let stamp = t as i64 * PUBLISHED_SPAN_US / PUBLISHED_STEPS as i64;
        for y in 0..img.h {
            match img.thr {
                Thr::Int(k) => {
                    let (a, b) = img.rows8(y, pair);
                    simd::mask8_row(img.level, a, b, k, &mut code);
                }
                Thr::Float { on, off } => {
                    let (a, b) = img.rowsf(y, pair);
                    simd::mask_row(img.level, a, b, on, off, &mut code);
                }
            }
            simd::for_each_set(&code, |x| {
                if code[x] & 1 != 0 {
                    out.push_n(x, y, stamp, true, 1);
                }
                if code[x] & 2 != 0 {
                    out.push_n(x, y, stamp, false, 1);
                }
            });
        }
    }
    s.code = code;
}

/// Per-pixel counts over the eight steps as `code = 16 * ON + OFF` into `code` (`H * W`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn codes(s: &mut Scratch, rgb: &[u8], h: usize, w: usize, p: &Published, seed: u64, index: u64, code: &mut [u8]) {
    let pairs = pairs(p, seed, index);
    let img = prepare(s, rgb, h, w, p.ratio);
    for (y, row) in code.chunks_exact_mut(w).enumerate() {
        match img.thr {
            Thr::Int(k) => {
                let a: [&[u8]; 8] = std::array::from_fn(|t| img.rows8(y, pairs[t]).0);
                let b: [&[u8]; 8] = std::array::from_fn(|t| img.rows8(y, pairs[t]).1);
                simd::code8_row(img.level, &a, &b, k, row);
            }
            Thr::Float { on, off } => {
                let a: [&[f32]; 8] = std::array::from_fn(|t| img.rowsf(y, pairs[t]).0);
                let b: [&[f32]; 8] = std::array::from_fn(|t| img.rowsf(y, pairs[t]).1);
                simd::code_row(img.level, &a, &b, on, off, row);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straight from the definition (`docs/i2e.md`): `V`, clamped indices, `max(D, 0) >= thr`.
    fn naive(rgb: &[u8], h: usize, w: usize, ratio: f32, pairs: &[Pair; 8]) -> Vec<u8> {
        let v: Vec<f32> = rgb.chunks_exact(3).map(|c| c.iter().map(|&k| k as f32 / 255.0).fold(0.0, f32::max)).collect();
        let (lo, hi) = v.iter().fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
        let thr = (hi - lo) * ratio;
        let at = |y: isize, x: isize| v[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize];
        let mut out = vec![0u8; 8 * 2 * h * w];
        for (t, pr) in pairs.iter().enumerate() {
            for y in 0..h as isize {
                for x in 0..w as isize {
                    let d = at(y + pr[2] as isize, x + pr[3] as isize) - at(y + pr[0] as isize, x + pr[1] as isize);
                    let i = y as usize * w + x as usize;
                    out[(2 * t) * h * w + i] = (d.max(0.0) >= thr) as u8;
                    out[(2 * t + 1) * h * w + i] = ((-d).max(0.0) >= thr) as u8;
                }
            }
        }
        out
    }

    /// The bool planes of one image by the integer path (where it applies) and the float path;
    /// asserts that they agree.
    fn run(rgb: &[u8], h: usize, w: usize, p: &Published, seed: u64) -> Vec<u8> {
        let both: Vec<Vec<u8>> = [false, true]
            .into_iter()
            .map(|force_float| {
                let mut s = Scratch { force_float, ..Default::default() };
                let mut out = vec![0u8; 8 * 2 * h * w];
                let mut blocks: Vec<&mut [u8]> = out.chunks_mut(2 * h * w).collect();
                planes(&mut s, rgb, h, w, p, seed, 0, &mut blocks);
                out
            })
            .collect();
        assert_eq!(both[0], both[1], "integer and float paths differ");
        both[0].clone()
    }

    fn image(h: usize, w: usize, salt: u64) -> Vec<u8> {
        (0..h * w * 3).map(|i| (crate::rng::splitmix64(i as u64 ^ salt) % 256) as u8).collect()
    }

    #[test]
    fn every_pair_of_a_step_shares_its_displacement() {
        for choices in PAIRS {
            let disp = |p: &Pair| (p[2] - p[0], p[3] - p[1]);
            assert!(choices.iter().all(|p| disp(p) == disp(&choices[0])));
            assert!(choices.iter().flatten().all(|o| (-1..=1).contains(o)));
        }
    }

    #[test]
    fn evaluation_mode_matches_the_naive_definition() {
        for (h, w) in [(1, 1), (1, 9), (7, 1), (5, 6), (19, 33)] {
            let rgb = image(h, w, (h * w) as u64);
            for ratio in [0.0, 0.07, 0.1, 0.12, 0.15, 0.9, 2.0] {
                let p = Published { ratio, training: false };
                assert_eq!(run(&rgb, h, w, &p, 0), naive(&rgb, h, w, ratio, &pairs(&p, 0, 0)), "{h}x{w} ratio {ratio}");
            }
        }
    }

    #[test]
    fn threshold_on_a_grey_level_step_matches_the_naive_definition() {
        // Range 250 and ratio 0.1: thr sits within rounding of 25 levels (the float path).
        let (h, w) = (16, 16);
        let rgb: Vec<u8> = (0..h * w)
            .flat_map(|i| {
                let v = ((i * 37) % 251) as u8;
                [v, v / 3, 0]
            })
            .collect();
        let p = Published { ratio: 0.1, training: false };
        assert_eq!(run(&rgb, h, w, &p, 0), naive(&rgb, h, w, 0.1, &pairs(&p, 0, 0)));
    }

    #[test]
    fn training_mode_matches_the_naive_definition_with_its_drawn_pairs() {
        let (h, w) = (11, 14);
        let rgb = image(h, w, 3);
        let p = Published { ratio: 0.07, training: true };
        for seed in 0..4 {
            assert_eq!(run(&rgb, h, w, &p, seed), naive(&rgb, h, w, 0.07, &pairs(&p, seed, 0)));
        }
    }

    #[test]
    fn integer_threshold_is_exact_or_declines() {
        let table = d_bounds();
        assert!(table.windows(2).all(|w| w[0].1 < w[1].0), "D bounds must increase strictly");
        let v: Vec<f32> = (0..256).map(|m| m as f32 / 255.0).collect();
        let mut declined = 0;
        for (lo, hi) in [(0, 255), (3, 253), (0, 250), (10, 35), (7, 7), (0, 1)] {
            for ratio in [0.0f32, 0.07, 0.1, 0.12, 0.15, 0.5, 1.0, 1.5] {
                let thr = (v[hi] - v[lo]) * ratio;
                let Some(k) = integer_threshold(thr) else {
                    declined += 1;
                    continue;
                };
                for i in 0..256 {
                    for j in 0..256 {
                        let d = v[j] - v[i];
                        let want = d.max(0.0) >= thr;
                        assert_eq!((j as i32 - i as i32).max(0) >= k as i32, want, "thr={thr} i={i} j={j}");
                    }
                }
            }
        }
        // ratio 0.1 on 250 levels puts thr on the step of 25 levels; ratio 1.5 exceeds D = 1.
        assert!(declined >= 2, "{declined}");
        assert_eq!(integer_threshold((v[250] - v[0]) * 0.1), None);
    }

    #[test]
    fn constant_image_fires_every_cell() {
        let out = run(&[90u8; 4 * 5 * 3], 4, 5, &Published::default(), 0);
        assert!(out.iter().all(|&b| b == 1));
    }

    #[test]
    fn codes_and_events_agree_with_the_planes() {
        let (h, w) = (9, 12);
        let rgb = image(h, w, 8);
        let p = Published { ratio: 0.1, training: true };
        let planes = run(&rgb, h, w, &p, 5);
        for force_float in [false, true] {
            let mut s = Scratch { force_float, ..Default::default() };
            let mut code = vec![0u8; h * w];
            codes(&mut s, &rgb, h, w, &p, 5, 0, &mut code);
            let hist = simd::code_hist(simd::level(), &code);
            let mut want = [[0u64; 9]; 2];
            for i in 0..h * w {
                let on = (0..8).map(|t| planes[2 * t * h * w + i]).sum::<u8>();
                let off = (0..8).map(|t| planes[(2 * t + 1) * h * w + i]).sum::<u8>();
                assert_eq!(code[i], 16 * on + off);
                want[0][on as usize] += 1;
                want[1][off as usize] += 1;
            }
            assert_eq!(hist[0][1..], want[0][1..]);
            assert_eq!(hist[1][1..], want[1][1..]);
            let mut list = EventList::default();
            events(&mut s, &rgb, h, w, &p, 5, 0, &mut list);
            assert_eq!(list.len(), planes.iter().map(|&b| b as usize).sum::<usize>());
            assert!(list.t.windows(2).all(|t| t[0] <= t[1]));
        }
    }
}
