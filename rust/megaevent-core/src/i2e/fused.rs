//! Fused I2E: per-pixel counts straight to a frame, without an event list.
//!
//! The saccade variant counts into `counts::Counts` and takes its frames from `render`'s own
//! count-to-frame code. The published variant's counts are at most 8 per polarity, so it keeps
//! per-image codes and paint tables of its own; tests pin both to `render::render` of the event
//! list (`frames_equal_render_of_the_event_list`).

use super::saccade::{self, Sink};
use super::simd::Paint;
use super::{events_ws, published, EventList, Variant, Workspace};
use crate::events::column::{Column, Dtype, Events, Sensor};
use crate::error::{Error, Result};
use crate::frames::render::{frame_from_counts, render_into, to_u8, FrameMut, Representation, Scratch};

/// The saccade variant's per-pixel counts (those every event frame is made from), or the
/// published variant's codes `16 ON + OFF`.
#[derive(Default)]
pub(crate) struct Counts {
    planes: Option<crate::frames::counts::Counts>,
    code: Vec<u8>,
}

struct CountSink<'a> {
    counts: &'a mut crate::frames::counts::Counts,
    wraps: Vec<usize>,
    events: u64,
}

impl Sink for CountSink<'_> {
    #[inline]
    fn fire(&mut self, _step: usize, x: usize, y: usize, on: bool, n: u32) {
        let key = 2 * (y * self.counts.sensor.width + x) + !on as usize;
        self.counts.add(key, n, &mut self.wraps);
        self.events += n as u64;
    }
}

pub(crate) fn check_out(rep: Representation, sensor: Sensor, out: &FrameMut) -> Result<()> {
    let len = rep.frame_len(sensor)?;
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
    let Variant::Saccade(s) = variant else { unreachable!("the published variant returned above") };
    let counts = match &mut c.planes {
        Some(counts) if counts.sensor == sensor => counts,
        slot => slot.insert(crate::frames::counts::Counts::zeros(sensor)),
    };
    counts.clear();
    let mut sink = CountSink { counts, wraps: Vec::new(), events: 0 };
    saccade::run(&mut ws.saccade, rgb, h, w, s, seed, index, &mut sink);
    let (wraps, events) = (sink.wraps, sink.events);
    counts.set_wrapped(wraps);
    frame_from_counts(rep, counts, out, false)?;
    Ok(events)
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

/// `render`'s accumulate pixel as paint tables: ON wins where `v_on >= v_off`, compared through joint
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

/// `render`'s countmask pixel as paint tables: R from ON, B from OFF on the joint scale.
fn countmask_tables(f: &impl Fn(u32) -> f32) -> Paint {
    let mut r = [0u8; 16];
    for (c, v) in r.iter_mut().enumerate().take(9) {
        *v = to_u8(f(c as u32));
    }
    Paint::CountMask { r, b: r }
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
    render_into(rep, &ev, sensor, Some(span_us), &mut Scratch::new(sensor), out, false)
}

/// `min(c, thr) / thr` in float32 (`render`'s plane normalisation); 0 for an empty plane.
fn norm(thr: Option<f64>) -> impl Fn(u32) -> f32 {
    let thr = thr.map(|t| t as f32);
    move |c| thr.map_or(0.0, |t| (c as f32).min(t) / t)
}

#[cfg(test)]
mod tests {
    use super::super::{events, frame_into, Published, Saccade};
    use super::*;
    use crate::frames::percentile::{plane_threshold, CountHist};
    use crate::frames::render::{accumulate_rgb, countmask_rgb};
    use crate::frames::render::{render, FrameBuf};

    /// The multiset of non-zero counts of a dense histogram (`dense[v]` = pixels with count `v`).
    fn multiset(dense: &[u64]) -> CountHist {
        let mut h = CountHist::new();
        for (v, &k) in dense.iter().enumerate().skip(1) {
            h.extend(std::iter::repeat_n(v as u32, k as usize));
        }
        h
    }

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
        render(rep, &ev, sensor, Some(v.span_us())).unwrap()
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
                    assert_eq!(mask.pixel(code), countmask_rgb(f_on(on), f_on(off), on + off > 0));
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
                    if state.is_multiple_of(3) {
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
                let mut got = FrameBuf::zeros(rep.dtype(), rep.frame_len(sensor).unwrap()).unwrap();
                let n = frame_into(&rgb, h, w, v, 3, 1, rep, got.as_mut()).unwrap();
                assert_eq!(got, want, "{v:?} {rep:?}");
                assert_eq!(n, events(&rgb, h, w, v, 3, 1).unwrap().x.len() as u64, "event count of {v:?} {rep:?}");
            }
        }
    }
}
