//! The frames made from timestamps: the linear and the exponential time surface and the voxel
//! grid. A dense frame writes every element of its output once, block of pixels by block, so one
//! large frame spreads over the thread pool; a sparse surface zeroes its output and writes only
//! the pixels its events touched.

use crate::events::column::{Column, Events, Sensor, CHUNK};
use crate::frames::counts::{is_sparse, offset_index, reset_keys};
use crate::error::Result;
use crate::frames::filing::Filing;
use crate::frames::keys::for_each_keys;
use crate::frames::pool::Pool;
use rayon::prelude::*;

/// Pixels per block: a block's share of every plane is a few hundred KiB, and a 1280 x 720
/// frame still makes dozens of blocks for the thread pool.
const BLOCK_PIXELS: usize = 1 << 14;

/// Streams at least this long on sensors larger than a band scatter their timestamps band by
/// band: one random read-modify-write per event over a 14.7 MB plane (1280 x 720) missed the
/// caches and took most of a dense time surface.
const BANDED_MIN_EVENTS: usize = 1 << 18;

/// Keys per band: a band's timestamps are 512 KiB, inside one core's L2, and a key inside a band
/// fits a u16.
const BAND_KEYS: usize = 1 << 16;

/// Pass 1 of a banded scatter whose replay needs stream order (the voxel grid sums floats, and
/// their bits depend on the order): `file(begin, end)` on each of `parts` fixed slices of a
/// stream of `n` events, over the thread pool when there are several, parts in stream order.
/// The first error in stream order names the event's own index.
fn over_fixed_slices<T: Send>(n: usize, parts: usize, file: impl Fn(usize, usize) -> Result<T> + Sync) -> Result<Vec<T>> {
    let bounds: Vec<usize> = (0..=parts).map(|k| k * n / parts).collect();
    let file = |w: &[usize]| file(w[0], w[1]).map_err(|e| offset_index(e, w[0]));
    if parts > 1 {
        let filed: Vec<Result<T>> = bounds.par_windows(2).map(file).collect();
        filed.into_iter().collect()
    } else {
        Ok(vec![file(&bounds)?])
    }
}

/// Filed keys, kept between calls: enough for frames of up to 16 Mi events.
static KEY_BUCKETS: Pool<u16> = Pool::new(32 << 20);

/// Timestamps filed with their keys, kept between calls, for as many events as `KEY_BUCKETS`.
static TIME_BUCKETS: Pool<i64> = Pool::new(128 << 20);

/// Latest timestamp per key `2 * pixel + is_off`, `i64::MIN` where no event fell (the maximum,
/// so the order of the events does not matter).
pub(crate) struct Latest {
    times: Vec<i64>,
    /// The largest timestamp of the stream (`i64::MIN` when empty), found in the same pass:
    /// the default window end of the surfaces without a second read of every record.
    pub(crate) last: i64,
    /// After a sparse stream, every key whose time is set, each once; `None` after a dense one.
    touched: Option<Vec<u32>>,
}

impl Latest {
    pub(crate) fn new() -> Self {
        Latest { times: Vec::new(), last: i64::MIN, touched: Some(Vec::new()) }
    }

    /// The window end the surfaces measure ages from: `t_end`, else the largest timestamp + 1.
    /// An event after an explicit `t_end` is an error: its negative age would give values above
    /// 1 (infinite for the decay). One at `t_end` itself has age 0, as EventCV's surfaces measure
    /// ages from the last event.
    pub(crate) fn end(&self, t_end: Option<i64>) -> Result<i64> {
        match t_end {
            Some(end) if self.last > end => Err(crate::Error::invalid(format!(
                "an event at t = {} µs comes after t_end = {end} µs, where ages are measured from",
                self.last
            ))),
            Some(end) => Ok(end),
            None => Ok(self.last.saturating_add(1)),
        }
    }
}

/// Fills `latest` from `events`; stops at the first event off the sensor. A sparse stream (as
/// for the counts, at most one event per 128 keys) resets and lists only the keys it touches,
/// so the surfaces of a quiet window visit those alone instead of a 14.7 MB plane (1280 x 720).
pub(crate) fn latest_into(events: &Events, sensor: Sensor, latest: &mut Latest, parallel: bool) -> Result<()> {
    let t = events.times()?;
    let n_keys = 2 * sensor.pixels();
    if latest.times.len() != n_keys {
        *latest = Latest { times: vec![i64::MIN; n_keys], last: i64::MIN, touched: Some(Vec::new()) };
    }
    let times = &mut latest.times;
    if !is_sparse(events.len(), n_keys) {
        latest.touched = None;
        latest.last = if banded(events, sensor) {
            latest_banded(events, sensor, times, parallel)?
        } else {
            times.fill(i64::MIN);
            for_each_timed_key(events, &t, sensor, |key, t| times[key] = times[key].max(t))?.1
        };
        return Ok(());
    }
    reset_keys(times, latest.touched.take().as_deref(), i64::MIN);
    let mut touched = Vec::new();
    let scattered = for_each_timed_key(events, &t, sensor, |key, t| {
        if times[key] == i64::MIN && t != i64::MIN {
            touched.push(key as u32);
        }
        times[key] = times[key].max(t);
    });
    // Kept even when an event off the sensor stopped the scatter, so the next reset stays sparse
    // (without it, the next call would reset the whole plane: slower, still exact).
    latest.touched = Some(touched);
    latest.last = scattered?.1;
    Ok(())
}

/// Calls `f(key, t)` with each event's key and timestamp `t`, in stream order; gives the smallest
/// and the largest timestamp (`(i64::MAX, i64::MIN)` for no event).
fn for_each_timed_key(events: &Events, t: &Column, sensor: Sensor, mut f: impl FnMut(usize, i64)) -> Result<(i64, i64)> {
    let mut span = (i64::MAX, i64::MIN);
    for_each_timed_chunk(events, t, sensor, |keys, ts| {
        span = fold_span(ts, span);
        keys.iter().zip(ts).for_each(|(&key, &t)| f(key as usize, t));
    })?;
    Ok(span)
}

/// Calls `f(keys, ts)` with the keys and the timestamps of each chunk of the stream, in order.
fn for_each_timed_chunk(events: &Events, t: &Column, sensor: Sensor, mut f: impl FnMut(&[u32], &[i64])) -> Result<()> {
    let mut ts = [0i64; CHUNK];
    let mut start = 0;
    for_each_keys(events, sensor, |keys| {
        let ts = &mut ts[..keys.len()];
        t.fill(start, ts);
        f(keys, ts);
        start += keys.len();
    })
}

/// Whether a stream scatters band by band (see [`BANDED_MIN_EVENTS`]).
fn banded(events: &Events, sensor: Sensor) -> bool {
    events.len() >= BANDED_MIN_EVENTS && 2 * sensor.pixels() > BAND_KEYS
}

/// One bucket per band.
type Bands<T> = Vec<Vec<T>>;

/// Pass 1 of a banded scatter: each event's in-band key and timestamp, filed in the buckets of
/// its band of [`BAND_KEYS`] (parallel over slices of the stream), `[part][band]`. The buckets go
/// back to their pools on drop.
struct Filed {
    parts: Vec<(Bands<u16>, Bands<i64>)>,
    /// The smallest and the largest timestamp filed, found in the same pass: the voxel grid's
    /// time span, without a pass of its own over every record.
    first: i64,
    last: i64,
}

impl Filed {
    fn new(events: &Events, sensor: Sensor, parallel: bool) -> Result<Filed> {
        let bands = (2 * sensor.pixels()).div_ceil(BAND_KEYS);
        let parts = if parallel { 2 * rayon::current_num_threads() } else { 1 };
        let parts = over_fixed_slices(events.len(), parts, |begin, end| {
            let mut key_buckets: Bands<u16> = (0..bands).map(|_| KEY_BUCKETS.take()).collect();
            let mut time_buckets: Bands<i64> = (0..bands).map(|_| TIME_BUCKETS.take()).collect();
            let (mut key_cursors, mut time_cursors) = (Vec::with_capacity(bands), Vec::with_capacity(bands));
            let mut span = (i64::MAX, i64::MIN);
            let part = events.slice(begin, end);
            for_each_timed_chunk(&part, &part.times()?, sensor, |chunk_keys, ts| {
                span = fold_span(ts, span);
                let mut keys = Filing::open(&mut key_buckets, &mut key_cursors, ts.len());
                let mut times = Filing::open(&mut time_buckets, &mut time_cursors, ts.len());
                for (&key, &t) in chunk_keys.iter().zip(ts) {
                    let band = key as usize / BAND_KEYS;
                    // SAFETY: a chunk puts at most its length into any bucket.
                    unsafe {
                        keys.put(band, (key as usize % BAND_KEYS) as u16);
                        times.put(band, t);
                    }
                }
            })?;
            Ok(((key_buckets, time_buckets), span))
        })?;
        let (first, last) = parts.iter().fold((i64::MAX, i64::MIN), |(a, b), (_, (lo, hi))| (a.min(*lo), b.max(*hi)));
        Ok(Filed { parts: parts.into_iter().map(|p| p.0).collect(), first, last })
    }

    /// The in-band keys and the timestamps of the events of `band`, slice by slice of the stream,
    /// in stream order (a loop per slice, tighter than one flattened iterator).
    fn band(&self, band: usize) -> impl Iterator<Item = (&[u16], &[i64])> + '_ {
        self.parts.iter().map(move |(keys, times)| (&keys[band][..], &times[band][..]))
    }
}

impl Drop for Filed {
    fn drop(&mut self) {
        for (keys, times) in std::mem::take(&mut self.parts) {
            KEY_BUCKETS.give(keys);
            TIME_BUCKETS.give(times);
        }
    }
}

/// Pass 2 of the banded latest timestamps (parallel over bands): each band is reset and takes
/// its maxima while it sits in L2. Every element of `latest` is written; gives the largest
/// timestamp.
fn latest_banded(events: &Events, sensor: Sensor, latest: &mut [i64], parallel: bool) -> Result<i64> {
    let filed = Filed::new(events, sensor, parallel)?;
    let replay = |(band, slots): (usize, &mut [i64])| {
        slots.fill(i64::MIN);
        for (keys, times) in filed.band(band) {
            for (&k, &t) in keys.iter().zip(times) {
                slots[k as usize] = slots[k as usize].max(t);
            }
        }
    };
    if parallel {
        latest.par_chunks_mut(BAND_KEYS).enumerate().for_each(replay);
    } else {
        latest.chunks_mut(BAND_KEYS).enumerate().for_each(replay);
    }
    Ok(filed.last)
}

/// Splits `out` (planes of `px` values) into blocks of `block` pixels and calls
/// `f(first_pixel, planes_of_the_block)` on each, over the thread pool when `parallel`.
fn for_each_block(out: &mut [f32], px: usize, block: usize, parallel: bool, f: impl Fn(usize, &mut [&mut [f32]]) + Sync) {
    let mut blocks: Vec<Vec<&mut [f32]>> = (0..px.div_ceil(block)).map(|_| Vec::new()).collect();
    for plane in out.chunks_mut(px) {
        for (planes, part) in blocks.iter_mut().zip(plane.chunks_mut(block)) {
            planes.push(part);
        }
    }
    let run = |(b, mut planes): (usize, Vec<&mut [f32]>)| f(b * block, &mut planes);
    if parallel {
        blocks.into_par_iter().enumerate().for_each(run);
    } else {
        blocks.into_iter().enumerate().for_each(run);
    }
}

/// Zeroes `out` (planes of `px` values) block by block, for the sparse surfaces.
fn zero(out: &mut [f32], px: usize, parallel: bool) {
    for_each_block(out, px, BLOCK_PIXELS, parallel, |_, planes| planes.iter_mut().for_each(|p| p.fill(0.0)));
}

/// A time's age at `t_end`, infinite when unseen.
fn age_at(t_end: i64, t: i64) -> f64 {
    if t == i64::MIN {
        f64::INFINITY
    } else {
        t_end.saturating_sub(t) as f64
    }
}

/// EventGeM's linear surface from the latest timestamps: OFF channels 0..5, ON channels 5..10,
/// channel `c` of a block `1 - age / window_c` within its window, 0 outside or unseen.
pub(crate) fn linear_surface(latest: &Latest, sensor: Sensor, t_end: i64, max_window_ms: f64, out: &mut [f32], parallel: bool) {
    let windows_us: Vec<f64> = (0..5).map(|i| max_window_ms.powf(i as f64 / 4.0) * 1000.0).collect();
    let value = |age: f64, w: f64| if age <= w { (1.0 - age / w) as f32 } else { 0.0 };
    let px = sensor.pixels();
    if let Some(keys) = &latest.touched {
        zero(out, px, parallel);
        for &key in keys {
            let (pixel, block) = (key as usize / 2, if key % 2 == 1 { 0 } else { 5 });
            let age = age_at(t_end, latest.times[key as usize]);
            for (c, &w) in windows_us.iter().enumerate() {
                out[(block + c) * px + pixel] = value(age, w);
            }
        }
        return;
    }
    for_each_block(out, px, BLOCK_PIXELS, parallel, |first, planes| {
        // Ages per polarity (infinite where unseen), so each channel is one loop the compiler
        // vectorises, instead of ten scattered stores and divisions per pixel.
        let pairs = &latest.times[2 * first..][..2 * planes[0].len()];
        let ages: [Vec<f64>; 2] = [0, 1].map(|pol| pairs.chunks_exact(2).map(|pair| age_at(t_end, pair[pol])).collect());
        for (c, plane) in planes.iter_mut().enumerate() {
            let (ages, w) = if c < 5 { (&ages[1], windows_us[c]) } else { (&ages[0], windows_us[c - 5]) };
            for (o, &a) in plane.iter_mut().zip(ages) {
                *o = value(a, w);
            }
        }
    });
}

/// `exp(-age / tau)` of the latest ON (plane 0) and OFF (plane 1) event, 0 where none fell.
pub(crate) fn exp_surface(latest: &Latest, sensor: Sensor, t_end: i64, tau_us: f64, out: &mut [f32], parallel: bool) {
    let px = sensor.pixels();
    if let Some(keys) = &latest.touched {
        zero(out, px, parallel);
        for &key in keys {
            let t = latest.times[key as usize];
            out[(key as usize % 2) * px + key as usize / 2] = exp_decay(t_end.saturating_sub(t), tau_us);
        }
        return;
    }
    // The tables cost 8 Ki exponentials at most: worth it for dense frames of large sensors.
    let table = (px >= EXP_TABLE_MIN_PIXELS).then(|| ExpTable::new(tau_us));
    let decay = |age: i64| match &table {
        Some(table) => table.get(age),
        None => exp_decay(age, tau_us),
    };
    for_each_block(out, px, BLOCK_PIXELS, parallel, |first, planes| {
        let pairs = latest.times[2 * first..].chunks_exact(2).take(planes[0].len());
        for (k, pair) in pairs.enumerate() {
            for (pol, &t) in pair.iter().enumerate() {
                planes[pol][k] = if t == i64::MIN { 0.0 } else { decay(t_end.saturating_sub(t)) };
            }
        }
    });
}

/// Sensors of at least this many pixels take the exponential from [`ExpTable`].
const EXP_TABLE_MIN_PIXELS: usize = 1 << 17;

fn exp_decay(age: i64, tau_us: f64) -> f32 {
    (-(age as f64) / tau_us).exp() as f32
}

/// `exp(-age / tau)` for whole-microsecond ages as `hi[age >> 12] * lo[age & 4095]`. Each factor
/// is a correctly rounded double, so the product is within a few f64 ulps of the exponential,
/// far below the f32 it becomes (test-checked against NumPy); a libm call per seen key took a
/// third of a dense frame. Ages past the tables (or negative) take the exponential itself.
struct ExpTable {
    lo: Vec<f64>,
    hi: Vec<f64>,
    tau_us: f64,
}

impl ExpTable {
    const LO_BITS: u32 = 12;

    fn new(tau_us: f64) -> Self {
        let step = (1u64 << Self::LO_BITS) as f64;
        // Past 104 tau an f32 exponential is 0 (below half the smallest subnormal).
        let his = ((104.0 * tau_us / step).ceil() as usize + 1).min(1 << Self::LO_BITS);
        let lo = (0..1u32 << Self::LO_BITS).map(|a| (-(a as f64) / tau_us).exp()).collect();
        let hi = (0..his).map(|h| (-(h as f64 * step) / tau_us).exp()).collect();
        ExpTable { lo, hi, tau_us }
    }

    #[inline]
    fn get(&self, age: i64) -> f32 {
        let (hi, lo) = ((age as u64) >> Self::LO_BITS, age as u64 & ((1 << Self::LO_BITS) - 1));
        match self.hi.get(hi as usize) {
            Some(h) if age >= 0 => (h * self.lo[lo as usize]) as f32,
            _ => exp_decay(age, self.tau_us),
        }
    }
}

/// Spreads an event bilinearly over the two time bins nearest its place between the first and
/// the last timestamp.
struct Spread {
    t0: i64,
    scale: f64,
    bins: usize,
    /// Whether the span fits an i64, as for any real recording: then a time converts to f64 as
    /// an i64, one instruction instead of the u64 sequence (the same value, so the same bits).
    narrow: bool,
}

impl Spread {
    fn new(t0: i64, t1: i64, bins: usize) -> Self {
        // Differences of values in [t0, t1] are exact as u64, whatever the signs.
        let span = t1.wrapping_sub(t0) as u64;
        let scale = (bins - 1) as f64 / if t1 > t0 { span as f64 } else { 1.0 };
        Spread { t0, scale, bins, narrow: span <= i64::MAX as u64 }
    }

    /// Adds the event of `key` at `t` to its two nearest bins of `sums`, where bin `b` of the
    /// event's pixel sits at `base + b * stride`.
    #[inline(always)]
    fn add(&self, sums: &mut [f64], key: usize, t: i64, base: usize, stride: usize) {
        let pol = if key.is_multiple_of(2) { 1.0 } else { -1.0 };
        let dt = t.wrapping_sub(self.t0) as u64;
        let tn = if self.narrow { dt as i64 as f64 } else { dt as f64 } * self.scale;
        // 0 <= tn <= bins - 1, so truncation is the floor (and needs no libm call without SSE4.1).
        let lo = tn as i64;
        let frac = tn - lo as f64;
        let lo = lo as usize;
        sums[base + lo * stride] += pol * (1.0 - frac);
        if lo + 1 < self.bins {
            sums[base + (lo + 1) * stride] += pol * frac;
        }
    }
}

/// The smallest and the largest value of a column of timestamps.
fn time_span(t: &Column) -> (i64, i64) {
    let mut ts = [0i64; CHUNK];
    let mut span = (i64::MAX, i64::MIN);
    for start in (0..t.len()).step_by(CHUNK) {
        let ts = &mut ts[..CHUNK.min(t.len() - start)];
        t.fill(start, ts);
        span = fold_span(ts, span);
    }
    span
}

/// The smallest and the largest of `ts` and of `(lo, hi)`. Comparisons of i64 vectorise from
/// AVX2 on; SSE2, the baseline, emulates them in a dozen instructions (a fifth of the filing of
/// a dense voxel grid here), so the loop runs as AVX2 where the CPU has it.
fn fold_span(ts: &[i64], span: (i64, i64)) -> (i64, i64) {
    #[inline(always)]
    fn fold(ts: &[i64], (lo, hi): (i64, i64)) -> (i64, i64) {
        (ts.iter().fold(lo, |a, &b| a.min(b)), ts.iter().fold(hi, |a, &b| a.max(b)))
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2")]
        fn fold_avx2(ts: &[i64], span: (i64, i64)) -> (i64, i64) {
            fold(ts, span)
        }
        if crate::sys::cpu::level() >= crate::sys::cpu::Level::Avx2 {
            // SAFETY: the level is at most what the CPU has, so AVX2 is present.
            return unsafe { fold_avx2(ts, span) };
        }
    }
    fold(ts, span)
}

/// Polarity-signed counts spread bilinearly over `bins` time bins from the first to the last
/// event. Sums in float64, in stream order, and rounds once, so a busy pixel's value does not
/// drift with event order or with the path taken.
pub(crate) fn voxel(events: &Events, sensor: Sensor, bins: usize, sums: &mut Vec<f64>, out: &mut [f32], parallel: bool) -> Result<()> {
    let t = events.times()?;
    if events.is_empty() {
        out.fill(0.0);
        return Ok(());
    }
    let px = sensor.pixels();
    if is_sparse(events.len(), 2 * px) {
        // A quiet window: its events sorted by pixel (stably, so each pixel still sums in stream
        // order), summed pixel by pixel, instead of zeroing and converting a whole f64 grid.
        let mut hits = Vec::with_capacity(events.len());
        let (t0, t1) = for_each_timed_key(events, &t, sensor, |key, t| hits.push((key, t)))?;
        let spread = Spread::new(t0, t1, bins);
        hits.sort_by_key(|&(key, _)| key / 2);
        zero(out, px, parallel);
        let mut bin_sums = vec![0f64; bins];
        for run in hits.chunk_by(|a, b| a.0 / 2 == b.0 / 2) {
            bin_sums.fill(0.0);
            for &(key, t) in run {
                spread.add(&mut bin_sums, key, t, 0, 1);
            }
            for (bin, &sum) in bin_sums.iter().enumerate() {
                out[bin * px + run[0].0 / 2] = sum as f32;
            }
        }
        return Ok(());
    }
    if banded(events, sensor) {
        // Each band's sums (bins x 2^15 pixels, 1.3 MB for 5 bins) stay in L2 while its events
        // land, instead of each event missing the caches twice over a 37 MB grid. They are
        // pixel-major, so an event's two bins share a cache line.
        let filed = Filed::new(events, sensor, parallel)?;
        let spread = Spread::new(filed.first, filed.last, bins);
        for_each_block(out, px, BAND_KEYS / 2, parallel, |first, planes| {
            let n = planes[0].len();
            let mut sums = vec![0f64; bins * n];
            for (keys, times) in filed.band(first / (BAND_KEYS / 2)) {
                for (&k, &t) in keys.iter().zip(times) {
                    spread.add(&mut sums, k as usize, t, k as usize / 2 * bins, 1);
                }
            }
            for (bin, plane) in planes.iter_mut().enumerate() {
                plane.iter_mut().zip(sums[bin..].iter().step_by(bins)).for_each(|(o, &s)| *o = s as f32);
            }
        });
        return Ok(());
    }
    let (t0, t1) = time_span(&t);
    let spread = Spread::new(t0, t1, bins);
    sums.clear();
    sums.resize(out.len(), 0.0);
    for_each_timed_key(events, &t, sensor, |key, t| spread.add(sums, key, t, key / 2, px))?;
    let sums = &sums[..];
    for_each_block(out, px, BLOCK_PIXELS, parallel, |first, planes| {
        for (bin, plane) in planes.iter_mut().enumerate() {
            let from = &sums[bin * px + first..][..plane.len()];
            plane.iter_mut().zip(from).for_each(|(o, &s)| *o = s as f32);
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::column::testing::Owned;

    #[test]
    fn voxel_spans_past_i64_spread_times_by_their_true_distance() {
        // From i64::MIN to i64::MAX the span only fits a u64: a time taken as an i64 difference
        // there would be negative, off the bins. Three bins put the ends on the first and the
        // last bin and 0, halfway, on the middle one, each with its full weight.
        let sensor = Sensor::new(3, 1).unwrap();
        let ev = Owned::new(&[(0, 0, i64::MIN, 1), (1, 0, 0, 1), (2, 0, i64::MAX, 0)]);
        let mut out = vec![f32::NAN; 3 * 3];
        voxel(&ev.events(), sensor, 3, &mut Vec::new(), &mut out, false).unwrap();
        assert_eq!(out, [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0]);
    }

    #[test]
    fn filed_bands_give_their_events_in_stream_order_for_any_thread_count() {
        // The voxel grid sums each band's events in this order, and float sums change bits with
        // the order, so it must be the stream's however many threads filed them.
        let sensor = Sensor::new(300, 250).unwrap();
        let n = 700_000;
        let ev: Vec<_> = (0..n).map(|i| ((i * 7 % 300) as u16, (i * 11 % 250) as u16, i as i64, (i % 3) as i8 - 1)).collect();
        let owned = Owned::new(&ev);
        assert!(banded(&owned.events(), sensor));
        for threads in [1, 2, 3, 8] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let filed = pool.install(|| Filed::new(&owned.events(), sensor, true)).unwrap();
            let bands = (2 * sensor.pixels()).div_ceil(BAND_KEYS);
            let mut seen = 0;
            for band in 0..bands {
                let times: Vec<i64> = filed.band(band).flat_map(|(_, t)| t.iter().copied()).collect();
                assert!(times.windows(2).all(|w| w[0] < w[1]), "{threads} threads, band {band}");
                seen += times.len();
            }
            assert_eq!((seen, filed.last), (n, n as i64 - 1), "{threads} threads");
        }
    }
}
