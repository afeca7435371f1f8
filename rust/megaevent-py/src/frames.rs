//! Windowing, rendering and noise: argument conversion only, work runs without the GIL.

use crate::columns::{ColumnSpec, EventSpec};
use crate::error::{CoreError, PyCoreResult};
use crate::params::{to_numpy, RepresentationArgs};
use crate::threads;
use megaevent_core::events::window::{self, windows, Plan, WindowSpec};
use megaevent_core::frames::render::FrameMut;
use megaevent_core::frames::render::Params;
use megaevent_core::frames::{batch, render};
use megaevent_core::noise::{noise_batch, NoiseParams};
use megaevent_core::{Error, FrameBuf, FrameDtype, Representation, Sensor, Window};
use numpy::npyffi::{self, npy_intp, PY_ARRAY_API};
use numpy::{Element, PyArray1, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyUntypedArray};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::ffi::c_int;
use std::ptr;

/// `(K, 4)` int64 rows of (begin, end, t_start, t_end).
#[pyfunction]
#[pyo3(signature = (t, duration_us, stride_us, start_us=None, stop_us=None, keep_partial=false))]
pub fn window_table<'py>(
    py: Python<'py>,
    t: ColumnSpec<'py>,
    duration_us: i64,
    stride_us: i64,
    start_us: Option<i64>,
    stop_us: Option<i64>,
    keep_partial: bool,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let col = t.column("t").map_err(crate::error::CoreError)?;
    let spec = WindowSpec { duration_us, stride_us, start_us, stop_us, keep_partial };
    let rows = threads::detach(py, || windows(&col, spec)).map_err(crate::error::CoreError)?;
    let mut flat: Vec<i64> = Vec::new();
    // The window count was checked, but four columns of it may still not fit: an error, not an abort.
    flat.try_reserve_exact(4 * rows.len())
        .map_err(|_| CoreError(Error::Memory(format!("cannot allocate the table of {} windows (is a timestamp corrupt?)", rows.len()))))?;
    flat.extend(rows.iter().flat_map(|w| [w.begin as i64, w.end as i64, w.t_start, w.t_end]));
    let n = rows.len();
    Ok(PyArray1::from_vec(py, flat).reshape([n, 4])?.into_any().cast_into::<PyUntypedArray>()?)
}

/// `(name, dtype, needs_time)` of every representation, in `megaevent.frames.REPRESENTATIONS` order.
#[pyfunction]
pub fn representations() -> Vec<(&'static str, &'static str, bool)> {
    render::NAMES
        .iter()
        .map(|&name| {
            let rep = Representation::from_name(name, &Params::DEFAULT).expect("the defaults are valid");
            (name, rep.dtype().name(), rep.needs_time())
        })
        .collect()
}

/// The default parameters of the representations, by name.
#[pyfunction]
pub fn representation_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let Params { percentile, max_window_ms, bins, tau_us } = Params::DEFAULT;
    let d = PyDict::new(py);
    d.set_item("percentile", percentile)?;
    d.set_item("max_window_ms", max_window_ms)?;
    d.set_item("bins", bins)?;
    d.set_item("tau_us", tau_us)?;
    Ok(d)
}

/// The shape and NumPy dtype name of one frame on a `width` x `height` sensor.
#[pyfunction]
pub fn frame_layout(representation: RepresentationArgs, width: usize, height: usize) -> PyResult<(Vec<usize>, &'static str)> {
    let rep = representation.build()?;
    Ok((rep.shape(Sensor::new(width, height).map_err(CoreError)?), rep.dtype().name()))
}

/// `(K, 2)` int64 rows of (t_start, t_end): the windows of a stream whose timestamps run from
/// `first` to `last` (None for one without events), by the rule of `window_table`.
#[pyfunction]
#[pyo3(signature = (first_last, duration_us, stride_us, start_us=None, stop_us=None, keep_partial=false))]
pub fn window_times<'py>(
    py: Python<'py>,
    first_last: Option<(i64, i64)>,
    duration_us: i64,
    stride_us: i64,
    start_us: Option<i64>,
    stop_us: Option<i64>,
    keep_partial: bool,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let spec = WindowSpec { duration_us, stride_us, start_us, stop_us, keep_partial };
    let plan = Plan::new(first_last, spec).map_err(CoreError)?;
    let mut flat: Vec<i64> = Vec::new();
    flat.try_reserve_exact(2 * plan.len())
        .map_err(|_| CoreError(Error::Memory(format!("cannot allocate the table of {} windows", plan.len()))))?;
    flat.extend((0..plan.len()).flat_map(|k| <[i64; 2]>::from(plan.times(k))));
    Ok(PyArray1::from_vec(py, flat).reshape([plan.len(), 2])?.into_any().cast_into::<PyUntypedArray>()?)
}

/// The noise presets by name, each a dict of its `gain`, `dropout` and `spurious` ranges.
#[pyfunction]
pub fn noise_presets(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let presets = PyDict::new(py);
    for (name, p) in NoiseParams::PRESETS {
        let d = PyDict::new(py);
        d.set_item("gain", p.gain)?;
        d.set_item("dropout", p.dropout)?;
        d.set_item("spurious", p.spurious)?;
        presets.set_item(name, d)?;
    }
    Ok(presets)
}

/// Renders one frame (parallel inside the frame); `t_end = None` is the largest timestamp + 1.
#[pyfunction]
#[pyo3(signature = (events, width, height, representation, t_end))]
pub fn render_frame<'py>(
    py: Python<'py>,
    events: EventSpec<'py>,
    width: usize,
    height: usize,
    representation: RepresentationArgs,
    t_end: Option<i64>,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let rep = representation.build()?;
    let ev = events.events().map_err(CoreError)?;
    let sensor = Sensor::new(width, height).map_err(CoreError)?;
    rep.frame_len(sensor).map_err(CoreError)?;
    let shape = rep.shape(sensor);
    let draw = |out: FrameMut| render::render_to(rep, &ev, sensor, t_end, out);
    match rep.dtype() {
        FrameDtype::U8 => filled_array(py, &shape, |s| draw(FrameMut::U8(s))),
        FrameDtype::U32 => filled_array(py, &shape, |s| draw(FrameMut::U32(s))),
        FrameDtype::F32 => filled_array(py, &shape, |s| draw(FrameMut::F32(s))),
    }
}

/// A new array of `shape` that `fill` writes whole, without the GIL. NumPy's memory is not
/// zeroed first: zeroing a 1280 x 720 frame cost a tenth of a millisecond, all of it wasted.
pub(crate) fn filled_array<'py, T: Element + Send>(
    py: Python<'py>,
    shape: &[usize],
    fill: impl FnOnce(&mut [T]) -> megaevent_core::Result<()> + Send,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let array = empty_array::<T>(py, shape)?;
    {
        let mut rw = array.readwrite();
        let slice = rw.as_slice_mut()?;
        threads::detach(py, || fill(slice)).map_err(CoreError)?;
    }
    Ok(array.into_any().cast_into::<PyUntypedArray>()?)
}

/// An uninitialised C-order array of `shape`: NumPy's own `MemoryError` when it cannot be
/// allocated (`PyArray::new` panics instead).
fn empty_array<'py, T: Element>(py: Python<'py>, shape: &[usize]) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let mut dims = shape.iter().map(|&d| d as npy_intp).collect::<Vec<_>>();
    // SAFETY: the arguments are those `PyArray::new` passes (a type, a new reference to a dtype
    // that NumPy steals, `dims.len()` dimensions); a null result carries NumPy's exception.
    // No element is read before it is written: every `fill` given to `filled_array` writes
    // every element (`render_to` and `augment_batch`, tested in the core crate), and on an error
    // the array is dropped unread; T is a plain number, so dropping it unwritten is sound.
    unsafe {
        let ptr = PY_ARRAY_API.PyArray_NewFromDescr(
            py,
            npyffi::get_type_object(py, npyffi::NpyTypes::PyArray_Type),
            T::get_dtype(py).into_dtype_ptr(),
            dims.len() as c_int,
            dims.as_mut_ptr(),
            ptr::null_mut(),
            ptr::null_mut(),
            0,
            ptr::null_mut(),
        );
        Ok(Bound::from_owned_ptr_or_err(py, ptr)?.cast_into_unchecked())
    }
}

/// The first index whose timestamp goes backwards, or None for a sorted column.
#[pyfunction]
pub fn first_unsorted(py: Python<'_>, t: ColumnSpec<'_>) -> PyResult<Option<usize>> {
    let col = t.column("t").map_err(CoreError)?;
    match threads::detach(py, || Ok(window::check_sorted(&col))).map_err(CoreError)? {
        Err(Error::Unsorted { index, .. }) => Ok(Some(index)),
        Err(e) => Err(CoreError(e).into()),
        Ok(()) => Ok(None),
    }
}

/// `numpy.searchsorted(t, values, side="left")` on a sorted (possibly strided) time column.
#[pyfunction]
pub fn search_sorted<'py>(py: Python<'py>, t: ColumnSpec<'py>, values: PyReadonlyArray1<'py, i64>) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let col = t.column("t").map_err(CoreError)?;
    let values = values.as_slice()?;
    let found = threads::detach(py, || Ok(window::search_sorted(&col, values))).map_err(CoreError)?;
    Ok(PyArray1::from_iter(py, found.into_iter().map(|i| i as i64)))
}

/// Renders every window given as `(K, 4)` rows of `window_table`, stacked on a new first axis.
#[pyfunction]
#[pyo3(signature = (events, width, height, table, representation))]
pub fn render_table<'py>(
    py: Python<'py>,
    events: EventSpec<'py>,
    width: usize,
    height: usize,
    table: PyReadonlyArray1<'py, i64>,
    representation: RepresentationArgs,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let rep = representation.build()?;
    let result: PyCoreResult<(FrameBuf, Vec<usize>)> = (|| {
        let ev = events.events()?;
        let sensor = Sensor::new(width, height)?;
        let flat = table.as_slice().map_err(|_| Error::invalid("window table must be contiguous"))?;
        if flat.len() % 4 != 0 {
            return Err(Error::Length("window table must have 4 columns".into()).into());
        }
        let wins = flat
            .chunks_exact(4)
            .map(|r| {
                let (b, e) = (r[0], r[1]);
                if b < 0 || e < b || e as usize > ev.len() {
                    return Err(Error::invalid(format!("window [{b}, {e}) is outside the {} events", ev.len())));
                }
                Ok(Window { begin: b as usize, end: e as usize, t_start: r[2], t_end: r[3] })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let buf = threads::detach(py, || batch::render_windows(rep, &ev, sensor, &wins))?;
        let mut shape = vec![wins.len()];
        shape.extend(rep.shape(sensor));
        Ok((buf, shape))
    })();
    let (buf, shape) = result?;
    to_numpy(py, buf, shape)
}

/// `megaevent.noise.NoiseParams`: the `[lo, hi)` ranges, read by attribute name.
#[derive(FromPyObject)]
pub struct NoiseArgs {
    gain: (f64, f64),
    dropout: (f64, f64),
    spurious: (f64, f64),
}

impl NoiseArgs {
    pub fn params(&self) -> NoiseParams {
        NoiseParams { gain: self.gain, dropout: self.dropout, spurious: self.spurious }
    }
}

/// Noise over `(N, H, W, 3)` uint8 frames passed flat with the size of one frame.
#[pyfunction]
#[pyo3(signature = (frames, frame_len, params, seed, first_index))]
pub fn noise<'py>(
    py: Python<'py>,
    frames: PyReadonlyArray1<'py, u8>,
    frame_len: usize,
    params: NoiseArgs,
    seed: u64,
    first_index: u64,
) -> PyResult<Bound<'py, PyArray1<f32>>> {
    let src = frames.as_slice().map_err(|_| crate::error::CoreError(Error::invalid("frames must be contiguous")))?;
    let params = params.params();
    let mut out = vec![0f32; src.len()];
    threads::detach(py, || noise_batch(src, frame_len, &params, seed, first_index, &mut out)).map_err(crate::error::CoreError)?;
    Ok(PyArray1::from_vec(py, out))
}
