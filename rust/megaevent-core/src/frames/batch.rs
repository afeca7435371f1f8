//! Rendering every window of a stream in one call, parallel over windows.

use crate::error::{Error, Result};
use crate::events::column::{Events, Sensor};
use crate::events::window::Window;
use crate::frames::render::{render_into, with_scratch, FrameBuf, Representation};
use rayon::prelude::*;

/// Renders each window into a stacked `(K, *frame_shape)` buffer. Each window is rendered by one
/// thread with that thread's scratch planes, so the output is the same whatever the thread count;
/// so is an error, the first window's that has one (its first bad event is the stream's first
/// among the windows' events, as window starts only grow).
pub fn render_windows(rep: Representation, events: &Events, sensor: Sensor, windows: &[Window]) -> Result<FrameBuf> {
    rep.validate()?;
    if rep.needs_time() {
        events.times()?;
    }
    let len = rep.frame_len(sensor)?;
    let total = len
        .checked_mul(windows.len())
        .ok_or_else(|| Error::Memory(format!("{} frames of {len} elements do not fit in memory", windows.len())))?;
    let mut buf = FrameBuf::zeros(rep.dtype(), total).map_err(|e| match e {
        Error::Memory(m) => {
            Error::Memory(format!("{m} for {} frames of shape {:?} (is a timestamp corrupt?)", windows.len(), rep.shape(sensor)))
        }
        other => other,
    })?;
    macro_rules! run {
        ($v:expr, $variant:ident) => {
            match $v.par_chunks_mut(len.max(1)).zip(windows.par_iter()).find_map_first(|(frame, w)| {
                let ev = events.slice(w.begin, w.end);
                with_scratch(sensor, |scratch| {
                    render_into(rep, &ev, sensor, Some(w.t_end), scratch, crate::frames::render::FrameMut::$variant(frame), false)
                })
                .err()
                .map(|e| crate::frames::counts::offset_index(e, w.begin))
            }) {
                Some(e) => Err(e),
                None => Ok(()),
            }
        };
    }
    match &mut buf {
        FrameBuf::U8(v) => run!(v, U8),
        FrameBuf::U32(v) => run!(v, U32),
        FrameBuf::F32(v) => run!(v, F32),
    }?;
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::column::testing::Owned;

    #[test]
    fn the_error_is_the_first_windows_whatever_the_thread_count() {
        // Events off a 4 x 4 sensor in windows 1 and 3 (and one late in window 0's tail).
        let mut ev: Vec<(u16, u16, i64, i8)> = (0..400).map(|i| ((i % 4) as u16, (i / 4 % 4) as u16, i as i64, 1)).collect();
        for &i in &[180, 150, 399, 320] {
            ev[i].0 = 9;
        }
        let owned = Owned::new(&ev);
        let wins: Vec<Window> =
            (0..4).map(|k| Window { begin: 100 * k, end: 100 * k + 100, t_start: 100 * k as i64, t_end: 100 * k as i64 + 100 }).collect();
        for threads in [1, 4] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let err =
                pool.install(|| render_windows(Representation::Histogram, &owned.events(), Sensor::new(4, 4).unwrap(), &wins)).unwrap_err();
            assert!(matches!(err, Error::OutOfBounds { index: 150, x: 9, .. }), "{err}");
        }
    }
}
