//! I2E on arbitrary images, shapes and parameters: events on the image, inside `[0, T)` and in
//! step order; the fused frame equals the frame rendered from the event list.
#![no_main]
mod common;
use common::{representation, Ctl};
use libfuzzer_sys::fuzz_target;
use megaevent_core::i2e::{events, frame_into, Published, Saccade, Variant};
use megaevent_core::frames::render::{render, FrameBuf};
use megaevent_core::{Column, Dtype, Events, Sensor};

fn bytes_of<T: Copy>(v: &[T]) -> &[u8] {
    // SAFETY: plain integers, viewed as their bytes for a dense column.
    unsafe { std::slice::from_raw_parts(v.as_ptr() as *const u8, std::mem::size_of_val(v)) }
}

fuzz_target!(|data: &[u8]| {
    let mut c = Ctl(data.get(..40).unwrap_or(data));
    let pixels = data.get(40..).unwrap_or(&[]);
    let (h, w) = (1 + c.u8() as usize % 40, 1 + c.u8() as usize % 40);
    let rgb: Vec<u8> = (0..h * w * 3).map(|i| if pixels.is_empty() { 0 } else { pixels[i % pixels.len()] }).collect();
    let variant = if c.u8() & 1 == 0 {
        Variant::Published(Published { ratio: c.f64_in(0.0, 1.0) as f32, training: c.u8() & 1 == 1 })
    } else {
        let saccade_ms = c.f64_in(0.0, 100.0);
        let steps = c.u8() as usize % 65;
        Variant::Saccade(Saccade { saccade_ms, steps, radius: c.f64_in(0.0, 70.0), c: c.f64_in(0.0, 1.0) })
    };
    let (seed, index) = (c.u64(), c.u8() as u64);
    let Ok(list) = events(&rgb, h, w, &variant, seed, index) else {
        assert!(variant.validate().is_err(), "valid {variant:?} refused");
        return;
    };
    let span = variant.span_us();
    for i in 0..list.len() {
        assert!((list.x[i] as usize) < w && (list.y[i] as usize) < h, "event {i} off the image");
        assert!(list.t[i] >= 0 && list.t[i] < span.max(1), "t {} outside [0, {span})", list.t[i]);
        assert!(list.p[i] == 1 || list.p[i] == -1);
        assert!(i == 0 || list.t[i - 1] <= list.t[i], "steps out of order");
    }
    let rep = representation(&mut c);
    let sensor = Sensor::new(w, h).unwrap();
    let Ok(len) = rep.frame_len(sensor) else { return };
    let mut fused = FrameBuf::zeros(rep.dtype(), len).unwrap();
    let n = match frame_into(&rgb, h, w, &variant, seed, index, rep, fused.as_mut()) {
        Ok(n) => n,
        Err(_) => {
            assert!(rep.validate().is_err(), "valid {rep:?} refused");
            return;
        }
    };
    assert_eq!(n as usize, list.len());
    let ev = Events::new(
        Column::dense(bytes_of(&list.x), Dtype::U16).unwrap(),
        Column::dense(bytes_of(&list.y), Dtype::U16).unwrap(),
        Some(Column::dense(bytes_of(&list.t), Dtype::I64).unwrap()),
        Column::dense(bytes_of(&list.p), Dtype::I8).unwrap(),
    )
    .unwrap();
    let from_list = render(rep, &ev, sensor, Some(span)).unwrap();
    let same = match (&fused, &from_list) {
        (FrameBuf::U8(a), FrameBuf::U8(b)) => a == b,
        (FrameBuf::U32(a), FrameBuf::U32(b)) => a == b,
        (FrameBuf::F32(a), FrameBuf::F32(b)) => a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits()),
        _ => false,
    };
    assert!(same, "fused {rep:?} frame differs from the frame of the event list");
});
