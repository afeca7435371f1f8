//! I2E: argument conversion only; the kernels run in the core without the GIL.

use crate::error::CoreError;
use crate::params::{to_numpy, RepresentationArgs, VariantArgs};
use crate::threads;
use megaevent_core::events::column::RECORD_BYTES as RECORD;
use megaevent_core::i2e::{self, EventList, ImageBatch, Published, Saccade};
use megaevent_core::{Error, FrameBuf, Sensor};
use numpy::{PyArray1, PyReadonlyArray4, PyReadwriteArray1, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use rayon::prelude::*;

/// Packed records and per-image offsets, as `i2e_events` returns them.
type PackedEvents<'py> = (Bound<'py, PyArray1<u8>>, Bound<'py, PyArray1<i64>>);

/// A C-contiguous `(N, H, W, 3)` uint8 array as a batch, without a copy.
fn image_batch<'a>(a: &'a PyReadonlyArray4<'_, u8>) -> Result<ImageBatch<'a>, CoreError> {
    let [n, height, width, channels] = a.shape() else { unreachable!("a 4-d array has 4 axes") };
    if *channels != 3 {
        return Err(Error::invalid(format!("images must be (N, H, W, 3) RGB, got {channels} channels")).into());
    }
    // `as_slice` also accepts Fortran order, whose bytes are not (N, H, W, 3) in sequence.
    let pixels =
        a.as_slice().ok().filter(|_| a.is_c_contiguous()).ok_or_else(|| Error::invalid("images must be a C-contiguous uint8 array"))?;
    Ok(ImageBatch::new(pixels, *n, *height, *width)?)
}

/// The span `T` (µs) of a variant and the timestamp of each of its steps.
/// The default parameters of the two variants, as `megaevent.i2e.Published` and `Saccade` take
/// them: `{"published": {...}, "saccade": {...}}`. The f32 ratio goes out as the shortest decimal
/// that reads back to it (0.12, not 0.11999999731779099).
#[pyfunction]
pub fn i2e_defaults(py: Python<'_>) -> PyResult<Bound<'_, pyo3::types::PyDict>> {
    use pyo3::types::PyDict;
    let (p, s) = (Published::default(), Saccade::default());
    let published = PyDict::new(py);
    published.set_item("ratio", p.ratio.to_string().parse::<f64>().unwrap_or(p.ratio as f64))?;
    published.set_item("training", p.training)?;
    let saccade = PyDict::new(py);
    saccade.set_item("saccade_ms", s.saccade_ms)?;
    saccade.set_item("steps", s.steps)?;
    saccade.set_item("radius", s.radius)?;
    saccade.set_item("c", s.c)?;
    let out = PyDict::new(py);
    out.set_item("published", published)?;
    out.set_item("saccade", saccade)?;
    Ok(out)
}

#[pyfunction]
pub fn i2e_timing<'py>(py: Python<'py>, variant: VariantArgs) -> PyResult<(i64, Bound<'py, PyArray1<i64>>)> {
    let v = variant.build()?;
    Ok((v.span_us(), PyArray1::from_iter(py, (0..v.steps()).map(|k| v.step_time_us(k)))))
}

/// Published I2E of `(N, H, W, 3)` images into `out` (flat `(8, N, 2, H, W)` bytes).
#[pyfunction]
#[pyo3(signature = (images, ratio, training, seed, first_index, out))]
pub fn i2e_kernel<'py>(
    py: Python<'py>,
    images: PyReadonlyArray4<'py, u8>,
    ratio: f32,
    training: bool,
    seed: u64,
    first_index: u64,
    mut out: PyReadwriteArray1<'py, u8>,
) -> PyResult<()> {
    let batch = image_batch(&images)?;
    let dst = out.as_slice_mut().map_err(|_| CoreError(Error::invalid("out must be a contiguous array")))?;
    let p = Published { ratio, training };
    threads::detach(py, || i2e::published_batch(batch, &p, seed, first_index, dst)).map_err(CoreError)?;
    Ok(())
}

/// Events of `n` images: one buffer of packed `EVENT_DTYPE` records and `n + 1` offsets (in
/// events) where each image's events begin.
#[pyfunction]
#[pyo3(signature = (images, variant, seed, first_index))]
pub fn i2e_events<'py>(
    py: Python<'py>,
    images: PyReadonlyArray4<'py, u8>,
    variant: VariantArgs,
    seed: u64,
    first_index: u64,
) -> PyResult<PackedEvents<'py>> {
    let v = variant.build()?;
    let batch = image_batch(&images)?;
    let (records, offsets) = threads::detach(py, || -> Result<_, Error> {
        let lists = i2e::events_batch(batch, &v, seed, first_index)?;
        Ok(pack(&lists))
    })
    .map_err(CoreError)?;
    Ok((PyArray1::from_vec(py, records), PyArray1::from_vec(py, offsets)))
}

/// Packs every list into consecutive records, in parallel over lists.
fn pack(lists: &[EventList]) -> (Vec<u8>, Vec<i64>) {
    let mut offsets = Vec::with_capacity(lists.len() + 1);
    offsets.push(0i64);
    for l in lists {
        offsets.push(offsets.last().copied().unwrap_or(0) + l.len() as i64);
    }
    let mut buf = vec![0u8; *offsets.last().unwrap_or(&0) as usize * RECORD];
    let mut parts = Vec::with_capacity(lists.len());
    let mut rest = &mut buf[..];
    for l in lists {
        let (part, tail) = rest.split_at_mut(l.len() * RECORD);
        parts.push(part);
        rest = tail;
    }
    parts.into_par_iter().zip(lists.par_iter()).for_each(|(part, l)| {
        for (i, rec) in part.chunks_exact_mut(RECORD).enumerate() {
            rec[0..2].copy_from_slice(&l.x[i].to_le_bytes());
            rec[2..4].copy_from_slice(&l.y[i].to_le_bytes());
            rec[4..12].copy_from_slice(&l.t[i].to_le_bytes());
            rec[12] = l.p[i] as u8;
        }
    });
    (buf, offsets)
}

/// Fused image-to-frame of `n` images, stacked `(N, *frame_shape)`.
#[pyfunction]
#[pyo3(signature = (images, variant, representation, seed, first_index))]
pub fn i2e_frames<'py>(
    py: Python<'py>,
    images: PyReadonlyArray4<'py, u8>,
    variant: VariantArgs,
    representation: RepresentationArgs,
    seed: u64,
    first_index: u64,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let (v, rep) = (variant.build()?, representation.build()?);
    let batch = image_batch(&images)?;
    let (n, height, width) = batch.shape();
    let sensor = Sensor::new(width, height).map_err(CoreError)?;
    let len = n
        .checked_mul(rep.frame_len(sensor).map_err(CoreError)?)
        .ok_or_else(|| CoreError(Error::Memory(format!("{n} frames of {height} x {width} do not fit in memory"))))?;
    let mut buf =
        FrameBuf::zeros(rep.dtype(), len).map_err(|e| CoreError(Error::Memory(format!("{e} for {n} frames of {height} x {width}"))))?;
    threads::detach(py, || i2e::frames_batch(batch, &v, seed, first_index, rep, buf.as_mut())).map_err(CoreError)?;
    let mut shape = vec![n];
    shape.extend(rep.shape(sensor));
    to_numpy(py, buf, shape)
}
