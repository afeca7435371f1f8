//! The saccade I2E: an ideal event pixel watching the image move along a micro-saccade.
//!
//! The authors' fork is not public; this is the model megaevent defines (`docs/i2e.md`), exactly:
//!
//! 1. **Luma** per pixel, float32 on the 0..255 scale: `Y = (0.299 R + 0.587 G) + 0.114 B`.
//! 2. **Path.** From `Rng::for_item(seed, index)`: `theta = 2 pi u` with `u = rng.uniform()`,
//!    then `s = +1` if the next `next_u64()` is odd, else `-1`. The gaze rests at `(0, 0)` before
//!    the saccade and visits, at step `k = 0..steps`, `phi_k = pi (k + 1) / steps` and
//!    `p_k = (r / 2) (cos theta - cos(theta + s phi_k), sin theta - sin(theta + s phi_k))`
//!    (f64, `(dx, dy)`): half a circle of diameter `r = radius` from the rest position to the
//!    point at distance `r` in direction `theta`, at constant speed. The motion direction turns
//!    by 180 degrees, so edges of every orientation move; the path never leaves the disc of
//!    radius `r` around the rest position.
//! 3. **Sampling.** At step `k` pixel `(x, y)` sees the scene point `(x + dx, y + dy)`, sampled
//!    bilinearly with the border replicated: `ox = floor(dx)`, `fx = f32(dx - ox)`,
//!    `gx = 1 - fx` (and likewise for y); with `a, b` the luma at columns `x + ox`, `x + ox + 1`
//!    of row `y + oy` and `c, d` those of row `y + oy + 1` (indices clamped to the image),
//!    `S = gy (gx a + fx b) + fy (gx c + fx d)` in float32, in this order.
//! 4. **Levels.** Log intensity is `ln(Y + EPS)`, `EPS = 5` grey levels (keeps dark noise from
//!    flooding). A pixel's reference level is `ln(Y_rest + EPS) + m C` with an integer `m`
//!    starting at 0. Computed in the linear domain: `base = Y_rest + EPS`,
//!    `E[j] = f32(exp(j C))` (f64 `exp`), `s = S + EPS`, products `base * E[j]` in float32.
//!    If `s >= base * E[m + 1]`, the pixel emits `n` ON events, `n` the largest `j >= 1` with
//!    `s >= base * E[m + j]`, and `m += n`; else if `s <= base * E[m - 1]`, `n` OFF events with
//!    `n` the largest `j >= 1` with `s <= base * E[m - j]`, and `m -= n`. The level moves by
//!    whole multiples of `C`, keeping the residual, as an ideal DVS pixel does.
//! 5. **Time.** The events of step `k` are stamped `round(k * saccade_us / steps)` µs; with the
//!    defaults (30 ms, 24 steps) they span 0 .. 28.75 ms.
//!
//! A flat image gives no events (every sample equals the rest value to within rounding, far
//! from a level `C` away). The net displacement is `r`, so an edge's two sides move in opposite
//! directions of intensity: a symmetric pattern gives as many ON as OFF events.

use super::simd::{self, Level};
use super::{EventList, Saccade};
use crate::rng::Rng;

/// Offset added to the luma (0..255 scale) before the logarithm.
pub const EPS: f32 = 5.0;

/// Bilinear position of one step: integer offsets and float32 fractions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Position {
    pub ox: i64,
    pub oy: i64,
    pub fx: f32,
    pub fy: f32,
}

/// The `steps` sub-pixel displacements `(dx, dy)` of image `index` under `seed`.
pub fn path(s: &Saccade, seed: u64, index: u64) -> Vec<(f64, f64)> {
    let mut rng = Rng::for_item(seed, index);
    let theta = std::f64::consts::TAU * rng.uniform();
    let sense = if rng.next_u64() & 1 == 1 { 1.0 } else { -1.0 };
    let half = s.radius / 2.0;
    (0..s.steps)
        .map(|k| {
            let phi = std::f64::consts::PI * (k + 1) as f64 / s.steps as f64;
            let a = theta + sense * phi;
            (half * (theta.cos() - a.cos()), half * (theta.sin() - a.sin()))
        })
        .collect()
}

fn position((dx, dy): (f64, f64)) -> Position {
    let (ox, oy) = (dx.floor(), dy.floor());
    Position { ox: ox as i64, oy: oy as i64, fx: (dx - ox) as f32, fy: (dy - oy) as f32 }
}

/// `E[j] = f32(exp(j C))` for `j` in `-M..=M`, stored at `j + M`; `M` covers any ratio of two
/// values in `[EPS, 255 + EPS]` with two levels to spare.
fn level_table(c: f64) -> (Vec<f32>, i32) {
    let span = ((255.0 + EPS as f64) / EPS as f64).ln();
    let m = (span / c).ceil() as i32 + 2;
    ((-m..=m).map(|j| (j as f64 * c).exp() as f32).collect(), m)
}

/// Receives the events of a run: `n` events of one polarity at pixel `(x, y)` in step `k`.
pub(crate) trait Sink {
    fn fire(&mut self, step: usize, x: usize, y: usize, on: bool, n: u32);
}

/// Collects events per step, then appends them to a list in step order (the kernel visits
/// the image in bands of rows, every step of a band before the next band).
pub(crate) struct ListSink<'a> {
    out: &'a mut EventList,
    times: Vec<i64>,
    steps: Vec<Vec<(u16, u16, bool, u32)>>,
}

impl<'a> ListSink<'a> {
    pub fn new(out: &'a mut EventList, times: Vec<i64>) -> Self {
        let steps = vec![Vec::new(); times.len()];
        ListSink { out, times, steps }
    }

    /// Writes the collected events, sorted by step, then row-major.
    pub fn finish(self) {
        for (events, &t) in self.steps.iter().zip(&self.times) {
            for &(x, y, on, n) in events {
                self.out.push_n(x as usize, y as usize, t, on, n);
            }
        }
    }
}

impl Sink for ListSink<'_> {
    #[inline]
    fn fire(&mut self, step: usize, x: usize, y: usize, on: bool, n: u32) {
        self.steps[step].push((x as u16, y as u16, on, n));
    }
}

/// Per-thread planes of a run.
#[derive(Default)]
pub(crate) struct Scratch {
    /// Luma with a border of `pad` replicated pixels.
    lp: Vec<f32>,
    base: Vec<f32>,
    m: Vec<i32>,
    hi: Vec<f32>,
    lo: Vec<f32>,
    h0: Vec<f32>,
    h1: Vec<f32>,
    /// Pixels of the row that reach a level this step, one bit each.
    bits: Vec<u64>,
}

/// Fills the padded luma plane (`pad` pixels replicated on every side).
fn luma(lp: &mut Vec<f32>, rgb: &[u8], h: usize, w: usize, pad: usize) {
    let pw = w + 2 * pad;
    let level = simd::level();
    lp.resize((h + 2 * pad) * pw, 0.0);
    for y in 0..h {
        let row = &mut lp[(y + pad) * pw..(y + pad + 1) * pw];
        simd::luma_row(level, &rgb[y * w * 3..(y + 1) * w * 3], &mut row[pad..pad + w]);
        let (first, last) = (row[pad], row[pad + w - 1]);
        row[..pad].fill(first);
        row[pad + w..].fill(last);
    }
    for y in 0..pad {
        lp.copy_within(pad * pw..(pad + 1) * pw, y * pw);
        lp.copy_within((pad + h - 1) * pw..(pad + h) * pw, (pad + h + y) * pw);
    }
}

/// Runs the model on one image, reporting every firing to `sink`. Pixels evolve independently,
/// so the image is processed in bands of rows small enough for their levels to stay in L1,
/// every step of a band before the next; `sink` sees each band's events in step order.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run(sc: &mut Scratch, rgb: &[u8], h: usize, w: usize, p: &Saccade, seed: u64, index: u64, sink: &mut impl Sink) {
    let level = simd::level();
    let pad = p.radius.ceil() as usize + 1;
    let pw = w + 2 * pad;
    let (table, m_max) = level_table(p.c);
    luma(&mut sc.lp, rgb, h, w, pad);
    sc.base.clear();
    for y in 0..h {
        sc.base.extend(sc.lp[(y + pad) * pw + pad..][..w].iter().map(|&v| v + EPS));
    }
    let (e_up, e_down) = (table[(m_max + 1) as usize], table[(m_max - 1) as usize]);
    sc.hi.clear();
    sc.hi.extend(sc.base.iter().map(|&b| b * e_up));
    sc.lo.clear();
    sc.lo.extend(sc.base.iter().map(|&b| b * e_down));
    sc.m.clear();
    sc.m.resize(h * w, 0);
    for buf in [&mut sc.h0, &mut sc.h1] {
        buf.resize(w, 0.0);
    }
    sc.bits.resize(w.div_ceil(64), 0);
    let lv = Levels::new(&table, m_max);
    let positions: Vec<Position> = path(p, seed, index).into_iter().map(position).collect();
    // About 24 KiB of `hi` and `lo` per band.
    let band = (3072 / w).clamp(4, 64);
    for y0 in (0..h).step_by(band) {
        let rows = y0..(y0 + band).min(h);
        for (k, &pos) in positions.iter().enumerate() {
            step(sc, level, &lv, pos, rows.clone(), w, pad, k, sink);
        }
    }
}

/// The level table as the two factors a pixel at level `m` compares against: `up[m + M]` is
/// `E[m + 1]`, `down[m + M]` is `E[m - 1]`, infinite (of the sign no sample reaches) beyond the
/// table, so `base * up` and `base * down` are a pixel's `hi` and `lo` without a branch.
struct Levels {
    up: Vec<f32>,
    down: Vec<f32>,
    m_max: i32,
}

impl Levels {
    fn new(table: &[f32], m_max: i32) -> Self {
        let e = |j: i32| table.get((j + m_max) as usize).copied();
        let (up, down) = (-m_max..=m_max).map(|m| (e(m + 1).unwrap_or(f32::INFINITY), e(m - 1).unwrap_or(f32::NEG_INFINITY))).unzip();
        Levels { up, down, m_max }
    }
}

/// One step on a band of rows: sample each row at `pos` and fire the pixels that reach a level.
#[allow(clippy::too_many_arguments)]
fn step(
    sc: &mut Scratch,
    level: Level,
    lv: &Levels,
    pos: Position,
    rows: std::ops::Range<usize>,
    w: usize,
    pad: usize,
    k: usize,
    sink: &mut impl Sink,
) {
    let pw = w + 2 * pad;
    let (gx, gy) = (1.0 - pos.fx, 1.0 - pos.fy);
    // Padded luma row `r` from column `x + ox`: the `a` (and, one further, `b`) samples.
    let row0 = (pad as i64 + pos.oy) as usize;
    let start = |r: usize| r * pw + (pad as i64 + pos.ox) as usize;
    let at = start(row0 + rows.start);
    simd::lerp_row(level, &sc.lp[at..at + w], &sc.lp[at + 1..at + 1 + w], gx, pos.fx, &mut sc.h0);
    for y in rows {
        let at = start(row0 + y + 1);
        let r = y * w..(y + 1) * w;
        let (c, d) = (&sc.lp[at..at + w], &sc.lp[at + 1..at + 1 + w]);
        let any = simd::sample_row(
            level,
            c,
            d,
            gx,
            pos.fx,
            &sc.h0,
            &mut sc.h1,
            gy,
            pos.fy,
            EPS,
            &sc.hi[r.clone()],
            &sc.lo[r.clone()],
            &mut sc.bits,
        );
        if any {
            let (base, m, hi, lo) = (&sc.base[r.clone()], &mut sc.m[r.clone()], &mut sc.hi[r.clone()], &mut sc.lo[r]);
            let (h0, h1) = (&sc.h0, &sc.h1);
            simd::for_each_bit(&sc.bits, |x| {
                // The same float32 operations as `sample_row`, so the same sample.
                let s = (gy * h0[x] + pos.fy * h1[x]) + EPS;
                let (on, n) = cross(s, base[x], &mut m[x], &mut hi[x], &mut lo[x], lv);
                sink.fire(k, x, y, on, n);
            });
        }
        std::mem::swap(&mut sc.h0, &mut sc.h1);
    }
}

/// Levels crossed by sample `s` from level `m`, whose bounds `hi` or `lo` it reaches (a
/// flagged pixel): `(is_on, n)`, with `m` moved by `n` and the bounds with it. The first level
/// is taken without a branch (ON after OFF is as likely as not, and those mispredictions
/// showed in the profile); a second level in one step is rare. An ON cannot turn OFF on the
/// way: after one, `lo` is the level below the old `hi`, under `s` (the table rises by at
/// least 1 % a level).
#[inline(always)]
fn cross(s: f32, base: f32, m: &mut i32, hi: &mut f32, lo: &mut f32, lv: &Levels) -> (bool, u32) {
    debug_assert!(s >= *hi || s <= *lo, "cross of a pixel that reaches no level");
    let on = s >= *hi;
    let mut n = 0;
    loop {
        n += 1;
        *m += 2 * on as i32 - 1;
        let i = (*m + lv.m_max) as usize;
        (*hi, *lo) = (base * lv.up[i], base * lv.down[i]);
        if !((s >= *hi) | (s <= *lo)) {
            return (on, n);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Collect(Vec<(usize, usize, usize, bool, u32)>);
    impl Sink for Collect {
        fn fire(&mut self, step: usize, x: usize, y: usize, on: bool, n: u32) {
            self.0.push((step, x, y, on, n));
        }
    }

    fn fire_all(rgb: &[u8], h: usize, w: usize, p: &Saccade, seed: u64) -> Vec<(usize, usize, usize, bool, u32)> {
        let mut sink = Collect(Vec::new());
        run(&mut Scratch::default(), rgb, h, w, p, seed, 0, &mut sink);
        sink.0
    }

    #[test]
    fn path_is_a_half_circle_from_rest_to_the_radius() {
        let p = Saccade::default();
        let pts = path(&p, 3, 4);
        assert_eq!(pts.len(), 24);
        let end = pts[23];
        assert!(((end.0 * end.0 + end.1 * end.1).sqrt() - 2.0).abs() < 1e-12);
        assert!(pts.iter().all(|(x, y)| (x * x + y * y).sqrt() <= 2.0 + 1e-12));
        let first = pts[0];
        assert!((first.0 * first.0 + first.1 * first.1).sqrt() < 0.3);
    }

    #[test]
    fn flat_image_fires_nothing() {
        assert!(fire_all(&[77u8; 20 * 30 * 3], 20, 30, &Saccade::default(), 1).is_empty());
    }

    #[test]
    fn a_big_contrast_fires_several_levels_in_one_step() {
        // A black/white vertical edge moved by up to 8 px: crossing pixels jump many levels.
        let (h, w) = (4, 40);
        let rgb: Vec<u8> = (0..h * w).flat_map(|i| if i % w < 20 { [0u8; 3] } else { [255u8; 3] }).collect();
        let p = Saccade { radius: 8.0, steps: 4, ..Default::default() };
        let fired = (0..8).flat_map(|seed| fire_all(&rgb, h, w, &p, seed)).collect::<Vec<_>>();
        assert!(fired.iter().any(|e| e.4 > 1), "{fired:?}");
        assert!(fired.iter().all(|e| (e.1 as i64 - 19).abs() <= 9), "events away from the edge");
    }

    #[test]
    fn crossing_counts_match_the_log_definition() {
        let (table, m_max) = level_table(0.15);
        let lv = Levels::new(&table, m_max);
        let base = 50.0f32;
        for s in [50.0f32, 57.0, 58.5, 60.0, 120.0, 30.0, 43.0, 5.5] {
            let (mut m, mut hi, mut lo) = (0, base * lv.up[m_max as usize], base * lv.down[m_max as usize]);
            let (on, n) = if s >= hi || s <= lo { cross(s, base, &mut m, &mut hi, &mut lo, &lv) } else { (true, 0) };
            assert_eq!(m, if on { n as i32 } else { -(n as i32) });
            let e = |j: i32| table[(j + m_max) as usize];
            assert_eq!((hi, lo), (base * e(m + 1), base * e(m - 1)));
            let q = ((s / base) as f64).ln() / 0.15;
            let want = if q >= 0.0 { q.floor() } else { (-q).floor() } as u32;
            assert_eq!(n, want, "s={s}");
            if n > 0 {
                assert_eq!(on, q > 0.0);
            }
        }
    }
}
