//! The frames made from timestamps: the linear and the exponential time surface and the voxel
//! grid. Each writes every element of its output once, plane block by plane block, so one large
//! frame spreads over the thread pool and no pass zeroes the output first.

use crate::column::{Events, Sensor, CHUNK};
use crate::error::Result;
use crate::keys::for_each_keys;
use rayon::prelude::*;

/// Pixels per block: a block's share of every plane is a few hundred KiB, and a 1280 x 720
/// frame still makes dozens of blocks for the thread pool.
const BLOCK_PIXELS: usize = 1 << 14;

/// Latest timestamp per key `2 * pixel + is_off`, `i64::MIN` where no event fell (the maximum,
/// so the order of the events does not matter).
pub(crate) fn latest_into(events: &Events, sensor: Sensor, latest: &mut Vec<i64>) -> Result<()> {
    latest.clear();
    latest.resize(2 * sensor.pixels(), i64::MIN);
    let t = events.times()?;
    let mut ts = [0i64; CHUNK];
    let mut start = 0;
    for_each_keys(events, sensor, |keys| {
        t.fill(start, &mut ts[..keys.len()]);
        for (&key, &t) in keys.iter().zip(&ts) {
            let slot = &mut latest[key as usize];
            *slot = (*slot).max(t);
        }
        start += keys.len();
    })
}

/// Splits `out` (`planes` planes of `px` values) into blocks of [`BLOCK_PIXELS`] pixels and calls
/// `f(first_pixel, planes_of_the_block)` on each, over the thread pool when `parallel`.
fn for_each_block(out: &mut [f32], px: usize, parallel: bool, f: impl Fn(usize, &mut [&mut [f32]]) + Sync) {
    if !parallel {
        let mut planes: Vec<&mut [f32]> = out.chunks_mut(px).collect();
        return f(0, &mut planes);
    }
    let mut blocks: Vec<Vec<&mut [f32]>> = (0..px.div_ceil(BLOCK_PIXELS)).map(|_| Vec::new()).collect();
    for plane in out.chunks_mut(px) {
        for (block, part) in blocks.iter_mut().zip(plane.chunks_mut(BLOCK_PIXELS)) {
            block.push(part);
        }
    }
    blocks.into_par_iter().enumerate().for_each(|(b, mut planes)| f(b * BLOCK_PIXELS, &mut planes));
}

/// EventGeM's linear surface from the latest timestamps: OFF channels 0..5, ON channels 5..10,
/// channel `c` of a block `max(0, 1 - age / window_c)` within its window, 0 outside or unseen.
pub(crate) fn linear_surface(latest: &[i64], sensor: Sensor, t_end: i64, max_window_ms: f64, out: &mut [f32], parallel: bool) {
    let windows_us: Vec<f64> = (0..5).map(|i| max_window_ms.powf(i as f64 / 4.0) * 1000.0).collect();
    for_each_block(out, sensor.pixels(), parallel, |first, planes| {
        let pairs = latest[2 * first..].chunks_exact(2).take(planes[0].len());
        for (k, pair) in pairs.enumerate() {
            for (block, t) in [(0usize, pair[1]), (5, pair[0])] {
                let age = t_end.saturating_sub(t) as f64;
                for (c, w) in windows_us.iter().enumerate() {
                    planes[block + c][k] = if t != i64::MIN && age <= *w { (1.0 - age / w) as f32 } else { 0.0 };
                }
            }
        }
    });
}

/// `exp(-age / tau)` of the latest ON (plane 0) and OFF (plane 1) event, 0 where none fell.
pub(crate) fn exp_surface(latest: &[i64], sensor: Sensor, t_end: i64, tau_us: f64, out: &mut [f32], parallel: bool) {
    for_each_block(out, sensor.pixels(), parallel, |first, planes| {
        let pairs = latest[2 * first..].chunks_exact(2).take(planes[0].len());
        for (k, pair) in pairs.enumerate() {
            for (pol, &t) in pair.iter().enumerate() {
                planes[pol][k] = if t == i64::MIN { 0.0 } else { (-(t_end.saturating_sub(t) as f64) / tau_us).exp() as f32 };
            }
        }
    });
}

/// Polarity-signed counts spread bilinearly over `bins` time bins from the first to the last
/// event. Sums in float64 and rounds once, so a busy pixel's value does not drift with event
/// order.
pub(crate) fn voxel(events: &Events, sensor: Sensor, bins: usize, sums: &mut Vec<f64>, out: &mut [f32], parallel: bool) -> Result<()> {
    let t = events.times()?;
    if events.is_empty() {
        out.fill(0.0);
        return Ok(());
    }
    let mut ts = [0i64; CHUNK];
    let (mut t0, mut t1) = (i64::MAX, i64::MIN);
    for start in (0..t.len()).step_by(CHUNK) {
        let ts = &mut ts[..CHUNK.min(t.len() - start)];
        t.fill(start, ts);
        t0 = ts.iter().fold(t0, |m, &v| m.min(v));
        t1 = ts.iter().fold(t1, |m, &v| m.max(v));
    }
    // Differences of values in [t0, t1] are exact as u64, whatever the signs.
    let span = if t1 > t0 { t1.wrapping_sub(t0) as u64 as f64 } else { 1.0 };
    let scale = (bins - 1) as f64 / span;
    let px = sensor.pixels();
    sums.clear();
    sums.resize(out.len(), 0.0);
    let mut start = 0;
    for_each_keys(events, sensor, |keys| {
        t.fill(start, &mut ts[..keys.len()]);
        for (&key, &t) in keys.iter().zip(&ts) {
            let (idx, pol) = (key as usize / 2, if key % 2 == 0 { 1.0 } else { -1.0 });
            let tn = t.wrapping_sub(t0) as u64 as f64 * scale;
            let lo = tn.floor();
            let frac = tn - lo;
            let lo = lo as usize;
            sums[lo * px + idx] += pol * (1.0 - frac);
            if lo + 1 < bins {
                sums[(lo + 1) * px + idx] += pol * frac;
            }
        }
        start += keys.len();
    })?;
    let sums = &sums[..];
    for_each_block(out, px, parallel, |first, planes| {
        for (bin, plane) in planes.iter_mut().enumerate() {
            let from = &sums[bin * px + first..][..plane.len()];
            plane.iter_mut().zip(from).for_each(|(o, &s)| *o = s as f32);
        }
    });
    Ok(())
}
