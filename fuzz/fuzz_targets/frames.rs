//! Frame kernels on arbitrary record layouts, sensors, representations and windows: a frame or
//! an error, never a panic; histograms count exactly the events of their window.
#![no_main]
mod common;
use common::{representation, Ctl};
use libfuzzer_sys::fuzz_target;
use megaevent_core::frames::batch::render_windows;
use megaevent_core::frames::render::{render, FrameBuf};
use megaevent_core::events::window::{windows, WindowSpec};
use megaevent_core::{Column, Dtype, Events, Representation, Sensor};

const DTYPES: [Dtype; 9] = [Dtype::Bool, Dtype::U8, Dtype::I8, Dtype::U16, Dtype::I16, Dtype::U32, Dtype::I32, Dtype::U64, Dtype::I64];

fuzz_target!(|data: &[u8]| {
    let mut c = Ctl(data.get(..48).unwrap_or(data));
    let body = data.get(48..).unwrap_or(&[]);
    let sensor = match Sensor::new(c.u8() as usize % 70, c.u8() as usize % 70) {
        Ok(s) => s,
        Err(_) => return,
    };
    // One record layout over the body: a stride and, per field, an offset and a type.
    let stride = 1 + c.u8() as usize % 24;
    let len = body.len() / stride;
    let field = |c: &mut Ctl| {
        let (offset, dtype) = (c.u8() as usize % stride, DTYPES[c.u8() as usize % DTYPES.len()]);
        Column::new(body, offset, stride, len, dtype)
    };
    let (x, y, t, p) = (field(&mut c), field(&mut c), field(&mut c), field(&mut c));
    let (Ok(x), Ok(y), Ok(t), Ok(p)) = (x, y, t, p) else { return };
    let with_t = c.u8() & 3 != 0;
    let events = Events::new(x, y, with_t.then_some(t), p).unwrap();
    let rep = representation(&mut c);
    let t_end = match c.u8() % 3 {
        0 => None,
        1 => Some(c.u64() as i64),
        _ => Some(t.len().checked_sub(1).map_or(0, |i| t.get(i)).saturating_add(c.u8() as i64)),
    };
    let frame = render(rep, &events, sensor, t_end);
    if let (Ok(FrameBuf::U32(h)), Representation::Histogram) = (&frame, rep) {
        assert_eq!(h.iter().map(|&v| v as usize).sum::<usize>(), len);
    }
    let spec = WindowSpec {
        duration_us: c.u64() as i64 % 5000,
        stride_us: c.u64() as i64 % 5000,
        start_us: (c.u8() & 1 == 1).then(|| c.u64() as i64),
        stop_us: (c.u8() & 1 == 1).then(|| c.u64() as i64),
        keep_partial: c.u8() & 1 == 1,
    };
    // Window lists are as long as the data's time span asks; only a bounded prefix is rendered.
    let Ok(ws) = windows(&t, spec) else { return };
    let ws = &ws[..ws.len().min(64)];
    for w in ws {
        assert!(w.begin <= w.end && w.end <= len && w.t_start < w.t_end.max(w.t_start + 1));
    }
    if let Ok(FrameBuf::U32(h)) = render_windows(rep, &events, sensor, ws) {
        let total: usize = ws.iter().map(|w| w.end - w.begin).sum();
        assert_eq!(h.iter().map(|&v| v as usize).sum::<usize>(), total);
    }
});
