//! Fused I2E: per-pixel counts straight to a frame, without an event list.
//!
//! The frame rules are those of `render` (brief §3) applied to counts; `render`'s frame helpers
//! are private, so the few lines that paint a frame from counts are restated here and pinned to
//! `render::render` of the event list by tests (`frames_equal_render_of_the_event_list`).

use super::saccade::{self, Sink};
use super::simd::Paint;
use super::{events_ws, published, EventList, Variant, Workspace};
use crate::column::{Column, Dtype, Events, Sensor};
use crate::error::{Error, Result};
use crate::percentile::{plane_threshold, CountHist};
use crate::render::{accumulate_rgb, render_into, to_u8, FrameMut, Representation, Scratch};

/// ON and OFF counts per pixel (`H * W` each), or the published variant's codes `9 ON + OFF`.
#[derive(Default)]
pub(crate) struct Counts {
    on: Vec<u32>,
    off: Vec<u32>,
    code: Vec<u8>,
}

struct CountSink<'a> {
    on: &'a mut [u32],
    off: &'a mut [u32],
    w: usize,
}

impl Sink for CountSink<'_> {
    #[inline]
    fn fire(&mut self, _step: usize, x: usize, y: usize, on: bool, n: u32) {
        let plane = if on { &mut *self.on } else { &mut *self.off };
        plane[y * self.w + x] += n;
    }
}

pub(crate) fn check_out(rep: Representation, sensor: Sensor, out: &FrameMut) -> Result<()> {
    let len = rep.frame_len(sensor);
    let (got, dtype_ok) = match out {
        FrameMut::U8(b) => (b.len(), rep.dtype() == crate::FrameDtype::U8),
        FrameMut::U32(b) => (b.len(), rep.dtype() == crate::FrameDtype::U32),
        FrameMut::F32(b) => (b.len(), rep.dtype() == crate::FrameDtype::F32),
    };
    if !dtype_ok {
        return Err(Error::invalid("output buffer type does not match the representation"));
    }
    if got != len {
        return Err(Error::Length(format!("frame buffer of {got} for a frame of {len}")));
    }
    Ok(())
}

/// One image to one frame with this thread's workspace.
#[allow(clippy::too_many_arguments)]
pub(crate) fn frame_ws(
    ws: &mut Workspace,
    rgb: &[u8],
    sensor: Sensor,
    variant: &Variant,
    seed: u64,
    index: u64,
    rep: Representation,
    out: FrameMut,
) -> Result<u64> {
    check_out(rep, sensor, &out)?;
    let (h, w) = (sensor.height, sensor.width);
    if rep.needs_time() {
        let mut list = EventList::default();
        events_ws(ws, rgb, h, w, variant, seed, index, &mut list);
        render_list(rep, &list, sensor, variant.span_us(), out)?;
        return Ok(list.x.len() as u64);
    }
    let c = &mut ws.counts;
    if let Variant::Published(p) = variant {
        c.code.resize(h * w, 0);
        published::codes(&mut ws.published, rgb, h, w, p, seed, index, &mut c.code);
        let [on, off] = super::simd::code_hist(super::simd::level(), &c.code);
        frame_from_codes(rep, &c.code, &on, &off, out)?;
        // Index k of a histogram counts the pixels with k events of that polarity.
        return Ok((1..on.len()).map(|k| k as u64 * (on[k] + off[k])).sum());
    }
    for plane in [&mut c.on, &mut c.off] {
        plane.clear();
        plane.resize(h * w, 0);
    }
    if let Variant::Saccade(s) = variant {
        let mut sink = CountSink { on: &mut c.on, off: &mut c.off, w };
        saccade::run(&mut ws.saccade, rgb, h, w, s, seed, index, &mut sink);
    }
    match (rep, out) {
        (Representation::Accumulate { percentile }, FrameMut::U8(out)) => accumulate(&c.on, &c.off, percentile, out),
        (Representation::CountMask { percentile }, FrameMut::U8(out)) => countmask(&c.on, &c.off, percentile, out),
        (Representation::Histogram, FrameMut::U32(out)) => {
            out[..h * w].copy_from_slice(&c.on);
            out[h * w..].copy_from_slice(&c.off);
        }
        _ => return Err(Error::invalid("output buffer type does not match the representation")),
    }
    Ok(c.on.iter().chain(&c.off).map(|&v| v as u64).sum())
}

/// Codes `16 ON + OFF` (both at most 8) to a frame through per-image tables; `on` and `off` are
/// the dense histograms of each plane's counts (index = count, index 0 unused).
fn frame_from_codes(rep: Representation, code: &[u8], on: &[u64; 9], off: &[u64; 9], out: FrameMut) -> Result<()> {
    let level = super::simd::level();
    match (rep, out) {
        (Representation::Accumulate { percentile }, FrameMut::U8(out)) => {
            let f_on = norm(dense_threshold(on, percentile));
            let f_off = norm(dense_threshold(off, percentile));
            super::simd::paint(level, code, &accumulate_tables(&f_on, &f_off), out);
        }
        (Representation::CountMask { percentile }, FrameMut::U8(out)) => {
            let joint: [u64; 9] = std::array::from_fn(|v| on[v] + off[v]);
            let f = norm(dense_threshold(&joint, percentile));
            super::simd::paint(level, code, &countmask_tables(&f), out);
        }
        (Representation::Histogram, FrameMut::U32(out)) => {
            let (on, off) = out.split_at_mut(code.len());
            for ((&c, a), b) in code.iter().zip(on).zip(off) {
                (*a, *b) = ((c >> 4) as u32, (c & 15) as u32);
            }
        }
        _ => return Err(Error::invalid("output buffer type does not match the representation")),
    }
    Ok(())
}

/// [`accumulate_rgb`] as paint tables: ON wins where `v_on >= v_off`, compared through joint
/// ranks of the 18 values.
fn accumulate_tables(f_on: &impl Fn(u32) -> f32, f_off: &impl Fn(u32) -> f32) -> Paint {
    let (v_on, v_off): (Vec<f32>, Vec<f32>) = ((0..9).map(f_on).collect(), (0..9).map(f_off).collect());
    let mut all: Vec<f32> = v_on.iter().chain(&v_off).copied().collect();
    all.sort_by(f32::total_cmp);
    all.dedup();
    let rank = |v: f32| all.partition_point(|&x| x < v) as u8;
    let (mut rank_on, mut rank_off, mut gb, mut rg) = ([0u8; 16], [0u8; 16], [0u8; 16], [0u8; 16]);
    for c in 0..9 {
        (rank_on[c], rank_off[c]) = (rank(v_on[c]), rank(v_off[c]));
        (gb[c], rg[c]) = (to_u8(1.0 - v_on[c]), to_u8(1.0 - v_off[c]));
    }
    Paint::Accumulate { rank_on, rank_off, gb, rg }
}

/// [`countmask_pixel`] as paint tables: R from ON, B from OFF on the joint scale.
fn countmask_tables(f: &impl Fn(u32) -> f32) -> Paint {
    let mut r = [0u8; 16];
    for (c, v) in r.iter_mut().enumerate().take(9) {
        *v = to_u8(f(c as u32));
    }
    Paint::CountMask { r, b: r }
}

/// The multiset of non-zero counts of a dense histogram (`dense[v]` = pixels with count `v`).
fn multiset(dense: &[u64]) -> CountHist {
    let mut h = CountHist::new();
    for (v, &k) in dense.iter().enumerate().skip(1) {
        h.extend(std::iter::repeat_n(v as u32, k as usize));
    }
    h
}

/// `plane_threshold` of the non-zero counts of a dense histogram, without expanding it: NumPy's
/// `linear` percentile (virtual index `(n - 1) q / 100`, two-sided lerp), or the largest count
/// when that is not positive. Pinned to `plane_threshold` by `dense_threshold_matches_count_hist`.
fn dense_threshold(dense: &[u64], q: f64) -> Option<f64> {
    let n: u64 = dense.iter().skip(1).sum();
    if n == 0 {
        return None;
    }
    let vi = (n as f64 - 1.0) * (q / 100.0);
    let (lo, hi, gamma) =
        if vi >= (n - 1) as f64 { (n - 1, n - 1, 0.0) } else { (vi.floor() as u64, vi.floor() as u64 + 1, vi - vi.floor()) };
    let max = dense.iter().rposition(|&k| k > 0).unwrap_or(0);
    let rank = |k: u64| {
        let mut seen = 0;
        dense.iter().enumerate().skip(1).find_map(|(v, &c)| {
            seen += c;
            (k < seen).then_some(v)
        })
    };
    let (a, b) = (rank(lo).unwrap_or(max) as f64, rank(hi).unwrap_or(max) as f64);
    let diff = b - a;
    let thr = if gamma >= 0.5 { b - diff * (1.0 - gamma) } else { a + diff * gamma };
    Some(if thr > 0.0 { thr } else { max as f64 })
}

/// The time-based representations: render the list over the window `[0, span)`.
fn render_list(rep: Representation, list: &EventList, sensor: Sensor, span_us: i64, out: FrameMut) -> Result<()> {
    let x: Vec<u8> = list.x.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let y: Vec<u8> = list.y.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let t: Vec<u8> = list.t.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let p: Vec<u8> = list.p.iter().map(|&v| v as u8).collect();
    let ev = Events::new(
        Column::dense(&x, Dtype::U16)?,
        Column::dense(&y, Dtype::U16)?,
        Some(Column::dense(&t, Dtype::I64)?),
        Column::dense(&p, Dtype::I8)?,
    )?;
    render_into(rep, &ev, sensor, span_us, &mut Scratch::new(sensor), out, false)
}

/// `min(c, thr) / thr` in float32 (`render`'s plane normalisation); 0 for an empty plane.
fn norm(thr: Option<f64>) -> impl Fn(u32) -> f32 {
    let thr = thr.map(|t| t as f32);
    move |c| thr.map_or(0.0, |t| (c as f32).min(t) / t)
}

/// Non-zero counts of a plane: counted densely below `DENSE` in eight interleaved partial
/// histograms (so runs of zeros do not serialise on one counter), larger ones one by one.
fn hist(plane: &[u32]) -> CountHist {
    const DENSE: usize = 256;
    let mut part = [[0u32; DENSE]; 8];
    let mut big = Vec::new();
    let mut chunks = plane.chunks_exact(8);
    for c in &mut chunks {
        if c.iter().fold(0, |a, &v| a | v) == 0 {
            continue; // most pixels of a frame have no event; zero counts are not counted
        }
        for (lane, &v) in c.iter().enumerate() {
            match part[lane].get_mut(v as usize) {
                Some(k) => *k += 1,
                None => big.push(v),
            }
        }
    }
    for &v in chunks.remainder() {
        match part[0].get_mut(v as usize) {
            Some(k) => *k += 1,
            None => big.push(v),
        }
    }
    let dense: Vec<u64> = (0..DENSE).map(|v| part.iter().map(|p| p[v] as u64).sum()).collect();
    let mut h = multiset(&dense);
    h.extend(big);
    h
}

/// Values of `f(c)` for `c < LUT`, so the paint loop needs no division.
const LUT: usize = 256;

fn lut(f: &impl Fn(u32) -> f32) -> Vec<f32> {
    (0..LUT as u32).map(f).collect()
}

#[inline]
fn lookup(table: &[f32], f: &impl Fn(u32) -> f32, c: u32) -> f32 {
    table.get(c as usize).copied().unwrap_or_else(|| f(c))
}

fn accumulate(on: &[u32], off: &[u32], percentile: f64, out: &mut [u8]) {
    let f_on = norm(plane_threshold(&mut hist(on), percentile));
    let f_off = norm(plane_threshold(&mut hist(off), percentile));
    let (t_on, t_off) = (lut(&f_on), lut(&f_off));
    out.fill(255);
    for_each_event_pixel(on, off, |i, a, b| {
        out[3 * i..3 * i + 3].copy_from_slice(&accumulate_rgb(lookup(&t_on, &f_on, a), lookup(&t_off, &f_off, b)));
    });
}

/// Calls `f(pixel, on, off)` for the pixels with an event, skipping empty runs of eight.
#[inline(always)]
fn for_each_event_pixel(on: &[u32], off: &[u32], mut f: impl FnMut(usize, u32, u32)) {
    for (k, (a8, b8)) in on.chunks(8).zip(off.chunks(8)).enumerate() {
        if a8.iter().chain(b8).fold(0, |acc, &v| acc | v) == 0 {
            continue;
        }
        for (j, (&a, &b)) in a8.iter().zip(b8).enumerate() {
            if a | b != 0 {
                f(8 * k + j, a, b);
            }
        }
    }
}

/// `render`'s countmask pixel: R = ON, B = OFF on the joint scale, G where any event fell.
#[inline]
fn countmask_pixel(f: &impl Fn(u32) -> f32, on: u32, off: u32) -> [u8; 3] {
    if on | off == 0 {
        return [0, 0, 0];
    }
    [to_u8(f(on)), 255, to_u8(f(off))]
}

fn countmask(on: &[u32], off: &[u32], percentile: f64, out: &mut [u8]) {
    let mut joint = hist(on);
    joint.merge(&hist(off));
    let f = norm(plane_threshold(&mut joint, percentile));
    let t = lut(&f);
    out.fill(0);
    for_each_event_pixel(on, off, |i, a, b| out[3 * i..3 * i + 3].copy_from_slice(&countmask_pixel(&|c| lookup(&t, &f, c), a, b)));
}

#[cfg(test)]
mod tests {
    use super::super::{events, frame_into, Published, Saccade};
    use super::*;
    use crate::render::{render, FrameBuf};

    fn image(h: usize, w: usize) -> Vec<u8> {
        // Smooth gradient plus texture, so counts vary across pixels.
        (0..h * w)
            .flat_map(|i| {
                let (y, x) = ((i / w) as f64, (i % w) as f64);
                let v = 128.0 + 60.0 * (x / 5.0).sin() * (y / 7.0).cos() + (crate::rng::splitmix64(i as u64) % 40) as f64;
                let v = v.clamp(0.0, 255.0) as u8;
                [v, v / 2, 255 - v]
            })
            .collect()
    }

    fn via_list(rgb: &[u8], sensor: Sensor, v: &Variant, rep: Representation) -> FrameBuf {
        let list = events(rgb, sensor.height, sensor.width, v, 3, 1).unwrap();
        let x: Vec<u8> = list.x.iter().flat_map(|v| v.to_ne_bytes()).collect();
        let y: Vec<u8> = list.y.iter().flat_map(|v| v.to_ne_bytes()).collect();
        let t: Vec<u8> = list.t.iter().flat_map(|v| v.to_ne_bytes()).collect();
        let p: Vec<u8> = list.p.iter().map(|&v| v as u8).collect();
        let ev = Events::new(
            Column::dense(&x, Dtype::U16).unwrap(),
            Column::dense(&y, Dtype::U16).unwrap(),
            Some(Column::dense(&t, Dtype::I64).unwrap()),
            Column::dense(&p, Dtype::I8).unwrap(),
        )
        .unwrap();
        render(rep, &ev, sensor, v.span_us()).unwrap()
    }

    #[test]
    fn paint_tables_give_the_per_pixel_rules() {
        for (t_on, t_off) in [(Some(3.0), Some(3.0)), (Some(2.5), Some(7.0)), (None, Some(1.0)), (Some(8.0), None), (None, None)] {
            let (f_on, f_off) = (norm(t_on), norm(t_off));
            let (acc, mask) = (accumulate_tables(&f_on, &f_off), countmask_tables(&f_on));
            for on in 0..9u32 {
                for off in 0..9u32 {
                    let code = (16 * on + off) as u8;
                    assert_eq!(acc.pixel(code), accumulate_rgb(f_on(on), f_off(off)), "{t_on:?} {t_off:?} {on} {off}");
                    assert_eq!(mask.pixel(code), countmask_pixel(&f_on, on, off));
                }
            }
        }
    }

    #[test]
    fn dense_threshold_matches_count_hist() {
        let mut state = 1u64;
        for case in 0..300 {
            let len = 2 + case % 12;
            let dense: Vec<u64> = (0..len)
                .map(|_| {
                    state = crate::rng::splitmix64(state);
                    if state % 3 == 0 {
                        0
                    } else {
                        state % 50
                    }
                })
                .collect();
            for q in [0.0, 1.0, 37.5, 50.0, 90.0, 95.0, 99.0, 99.9, 100.0] {
                assert_eq!(dense_threshold(&dense, q), plane_threshold(&mut multiset(&dense), q), "{dense:?} q={q}");
            }
        }
    }

    #[test]
    fn frames_equal_render_of_the_event_list() {
        let (h, w) = (23, 31);
        let rgb = image(h, w);
        let sensor = Sensor::new(w, h).unwrap();
        let variants =
            [Variant::Published(Published { ratio: 0.12, training: true }), Variant::Saccade(Saccade { c: 0.05, ..Default::default() })];
        let reps = [
            Representation::Accumulate { percentile: 99.0 },
            Representation::Accumulate { percentile: 50.0 },
            Representation::CountMask { percentile: 90.0 },
            Representation::Histogram,
            Representation::TimeSurface { max_window_ms: 30.0 },
        ];
        for v in &variants {
            for rep in reps {
                let want = via_list(&rgb, sensor, v, rep);
                let mut got = FrameBuf::zeros(rep.dtype(), rep.frame_len(sensor));
                let n = frame_into(&rgb, h, w, v, 3, 1, rep, got.as_mut()).unwrap();
                assert_eq!(got, want, "{v:?} {rep:?}");
                assert_eq!(n, events(&rgb, h, w, v, 3, 1).unwrap().x.len() as u64, "event count of {v:?} {rep:?}");
            }
        }
    }
}
