//! Rendering every window of a stream in one call, parallel over windows.

use crate::events::column::{Events, Sensor};
use crate::error::{Error, Result};
use crate::frames::render::{render_into, with_scratch, FrameBuf, Representation};
use crate::events::window::Window;
use rayon::prelude::*;

/// Renders each window into a stacked `(K, *frame_shape)` buffer. Each window is rendered by one
/// thread with that thread's scratch planes, so the output is the same whatever the thread count.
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
            $v.par_chunks_mut(len.max(1)).zip(windows.par_iter()).try_for_each(|(frame, w)| {
                let ev = events.slice(w.begin, w.end);
                with_scratch(sensor, |scratch| {
                    render_into(rep, &ev, sensor, Some(w.t_end), scratch, crate::frames::render::FrameMut::$variant(frame), false)
                })
                .map_err(|e| crate::frames::counts::offset_index(e, w.begin))
            })
        };
    }
    match &mut buf {
        FrameBuf::U8(v) => run!(v, U8),
        FrameBuf::U32(v) => run!(v, U32),
        FrameBuf::F32(v) => run!(v, F32),
    }?;
    Ok(buf)
}
