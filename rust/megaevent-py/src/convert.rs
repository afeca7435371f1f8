//! Dataset conversion and image files: argument conversion only; the work runs in the core
//! without the GIL, on a thread pool of the requested size.

use crate::error::{CoreError, PyCoreResult};
use crate::threads;
use megaevent_core::convert::{self, Job, Options, Outcome, Output, STAGES};
use megaevent_core::frames::render::Params;
use megaevent_core::i2e::{Published, Saccade, Variant};
use megaevent_core::imaging::png::{self as png, Level, Pixels};
use megaevent_core::imaging::{self, Crop, Filter, Geometry, Resizer, RgbImage, Size};
use megaevent_core::{Error, Representation};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A flag the driver sets (from Ctrl-C) to stop a running batch between images.
#[pyclass(frozen, module = "megaevent._core")]
pub struct CancelFlag(Arc<AtomicBool>);

#[pymethods]
impl CancelFlag {
    #[new]
    fn new() -> Self {
        CancelFlag(Arc::new(AtomicBool::new(false)))
    }

    fn set(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

/// Validated options of a conversion (built once, shared by every batch).
#[pyclass(frozen, module = "megaevent._core")]
#[derive(Clone)]
pub struct ConvertOptions(pub Options);

#[pymethods]
impl ConvertOptions {
    #[new]
    #[pyo3(signature = (*, size=None, short_side=None, crop="none", filter="bicubic", draft=false, variant="published",
        ratio=None, training=false, saccade_ms=None, steps=None, radius=None, c=None, seed=0, output="png", compress=false,
        representation="accumulate", percentile=None, png_compression="fast", fused=true, fsync=false, overwrite=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        size: Option<(usize, usize)>,
        short_side: Option<usize>,
        crop: &str,
        filter: &str,
        draft: bool,
        variant: &str,
        ratio: Option<f32>,
        training: bool,
        saccade_ms: Option<f64>,
        steps: Option<usize>,
        radius: Option<f64>,
        c: Option<f64>,
        seed: u64,
        output: &str,
        compress: bool,
        representation: &str,
        percentile: Option<f64>,
        png_compression: &str,
        fused: bool,
        fsync: bool,
        overwrite: bool,
    ) -> PyCoreResult<Self> {
        let size = match (size, short_side) {
            (Some(_), Some(_)) => return Err(Error::invalid("give an exact size or a short side, not both").into()),
            (Some((width, height)), None) => Size::Exact { width, height },
            (None, Some(n)) => Size::ShortSide(n),
            (None, None) => Size::Original,
        };
        let crop = Crop::parse(crop)?;
        // Omitted parameters take the core's defaults (`Published::default`, `Saccade::default`).
        let (p, sd) = (Published::default(), Saccade::default());
        let variant = Variant::from_name(
            variant,
            ratio.unwrap_or(p.ratio),
            training,
            saccade_ms.unwrap_or(sd.saccade_ms),
            steps.unwrap_or(sd.steps),
            radius.unwrap_or(sd.radius),
            c.unwrap_or(sd.c),
        )?;
        let percentile = percentile.unwrap_or(Params::DEFAULT.percentile);
        let output = match output {
            "npz" => Output::Npz { compress },
            "png" => Output::Png {
                representation: Representation::from_name(representation, &Params { percentile, ..Params::DEFAULT })?,
                level: Level::parse(png_compression)?,
            },
            other => return Err(Error::invalid(format!("unknown output format '{other}' (npz, png)")).into()),
        };
        let options = Options { size, crop, filter: Filter::parse(filter)?, draft, variant, seed, output, fused, fsync, overwrite };
        options.validate()?;
        Ok(ConvertOptions(options))
    }

    fn __repr__(&self) -> String {
        format!("ConvertOptions({:?})", self.0)
    }
}

/// The per-job result columns of [`convert_batch`].
type BatchResult<'py> =
    (Bound<'py, PyArray1<u8>>, Bound<'py, PyArray1<i64>>, Vec<Option<String>>, Bound<'py, PyUntypedArray>, Bound<'py, PyUntypedArray>);

/// Converts `sources[i]` to `outputs[i]` for every `i`. Returns per job: status (0 ok, 1 skipped,
/// 2 failed, 3 cancelled), event count (-1 when unknown), the failure reason (None unless
/// failed), and `(N, 7)` wall and CPU nanoseconds per stage (see `STAGES`).
#[pyfunction]
#[pyo3(signature = (sources, outputs, indices, options, workers=0, cancel=None))]
pub fn convert_batch<'py>(
    py: Python<'py>,
    sources: Vec<PathBuf>,
    outputs: Vec<PathBuf>,
    indices: Vec<u64>,
    options: &ConvertOptions,
    workers: usize,
    cancel: Option<&CancelFlag>,
) -> PyResult<BatchResult<'py>> {
    if sources.len() != outputs.len() || sources.len() != indices.len() {
        return Err(CoreError(Error::Length(format!(
            "{} sources, {} outputs and {} indices",
            sources.len(),
            outputs.len(),
            indices.len()
        )))
        .into());
    }
    let jobs: Vec<Job> = sources.into_iter().zip(outputs).zip(indices).map(|((src, dst), index)| Job { src, dst, index }).collect();
    let flag = cancel.map(|c| c.0.clone()).unwrap_or_default();
    let opts = options.0;
    let pool = if workers == 0 { None } else { Some(threads::sized(workers).map_err(CoreError)?) };
    let reports = threads::detach(py, || match &pool {
        Some(p) => p.install(|| convert::convert_batch(&jobs, &opts, &flag)),
        None => convert::convert_batch(&jobs, &opts, &flag),
    })
    .map_err(CoreError)?;
    let n = reports.len();
    let mut status = Vec::with_capacity(n);
    let mut events = Vec::with_capacity(n);
    let mut reasons = Vec::with_capacity(n);
    let mut nanos = Vec::with_capacity(n * STAGES.len());
    let mut cpu = Vec::with_capacity(n * STAGES.len());
    for r in reports {
        let (s, e, why) = match r.outcome {
            Outcome::Ok { events } => (0u8, events.map_or(-1, |e| e as i64), None),
            Outcome::Skipped => (1, -1, None),
            Outcome::Failed(reason) => (2, -1, Some(reason)),
            Outcome::Cancelled => (3, -1, None),
        };
        status.push(s);
        events.push(e);
        reasons.push(why);
        nanos.extend(r.nanos.iter().map(|&v| v as i64));
        cpu.extend(r.cpu_nanos.iter().map(|&v| v as i64));
    }
    let shape = [n, STAGES.len()];
    Ok((
        PyArray1::from_vec(py, status),
        PyArray1::from_vec(py, events),
        reasons,
        PyArray1::from_vec(py, nanos).reshape(shape)?.into_any().cast_into::<PyUntypedArray>()?,
        PyArray1::from_vec(py, cpu).reshape(shape)?.into_any().cast_into::<PyUntypedArray>()?,
    ))
}

/// The frames `convert_batch` would write as PNG, in memory: `(N, H, W, 3)` uint8 for an exact
/// `size`, image `i` seeded by `indices[i]`, and per image None or why it failed (its frame is
/// then zeros).
#[pyfunction]
#[pyo3(signature = (sources, indices, options, workers=0))]
pub fn convert_frames<'py>(
    py: Python<'py>,
    sources: Vec<PathBuf>,
    indices: Vec<u64>,
    options: &ConvertOptions,
    workers: usize,
) -> PyResult<(Bound<'py, PyUntypedArray>, Vec<Option<String>>)> {
    let opts = options.0;
    let Size::Exact { width, height } = opts.size else {
        return Err(CoreError(Error::invalid("frames in memory need an exact output size (size=(width, height))")).into());
    };
    let len = sources
        .len()
        .checked_mul(width * height * 3)
        .ok_or_else(|| CoreError(Error::Memory(format!("{} frames of {width} x {height} do not fit in memory", sources.len()))))?;
    let mut out = vec![0u8; len];
    let pool = if workers == 0 { None } else { Some(threads::sized(workers).map_err(CoreError)?) };
    let results = threads::detach(py, || match &pool {
        Some(p) => p.install(|| convert::frames_batch(&sources, &indices, &opts, &mut out)),
        None => convert::frames_batch(&sources, &indices, &opts, &mut out),
    })
    .map_err(CoreError)?;
    let reasons = results.into_iter().map(|r| r.err()).collect();
    let frames = PyArray1::from_vec(py, out).reshape([sources.len(), height, width, 3])?.into_any().cast_into::<PyUntypedArray>()?;
    Ok((frames, reasons))
}

/// Stage names of the timing columns.
#[pyfunction]
pub fn convert_stages() -> Vec<&'static str> {
    STAGES.to_vec()
}

/// The temporary-file suffix of atomic writes (leftovers of a killed run end with it).
#[pyfunction]
pub fn temp_suffix() -> &'static str {
    convert::TEMP_SUFFIX
}

/// The name the temporary files of an output named `name` are made from (`name` itself unless
/// it is too long to take the temporary's additions).
#[pyfunction]
pub fn temp_stem(name: std::ffi::OsString) -> std::ffi::OsString {
    convert::temp_stem(&name)
}

/// The temporary name, beside `path`, of a file written whole and renamed onto it:
/// `.{stem}.{pid}-{n}` and [`temp_suffix`], `n` counted by the core so that the core's writers
/// and the package's Python ones never pick the same name.
#[pyfunction]
pub fn temp_path(path: std::path::PathBuf) -> std::path::PathBuf {
    convert::temp_path(&path)
}

fn rgb_array<'py>(py: Python<'py>, img: RgbImage) -> PyResult<Bound<'py, PyUntypedArray>> {
    let shape = [img.height, img.width, 3];
    Ok(PyArray1::from_vec(py, img.data).reshape(shape)?.into_any().cast_into::<PyUntypedArray>()?)
}

/// Decodes JPEG or PNG bytes to `(H, W, 3)` uint8 (the conversion's decoder).
#[pyfunction]
pub fn decode_image<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyUntypedArray>> {
    let mut img = RgbImage::default();
    threads::detach(py, || imaging::decode_rgb(data, &mut img)).map_err(CoreError)?;
    rgb_array(py, img)
}

/// Resizes `(H, W, 3)` uint8 to `width` x `height` with a Pillow filter (the conversion's resizer).
#[pyfunction]
#[pyo3(signature = (image, width, height, filter="bicubic", crop="none"))]
pub fn resize_image<'py>(
    py: Python<'py>,
    image: numpy::PyReadonlyArray3<'py, u8>,
    width: usize,
    height: usize,
    filter: &str,
    crop: &str,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let shape = image.shape().to_vec();
    let result: PyCoreResult<RgbImage> = (|| {
        if shape[2] != 3 {
            return Err(Error::invalid(format!("image must be (H, W, 3), got {shape:?}")).into());
        }
        let data: Vec<u8> = image.as_array().iter().copied().collect();
        let src = RgbImage { width: shape[1], height: shape[0], data };
        let geo = Geometry::plan(src.width, src.height, Size::Exact { width, height }, Crop::parse(crop)?)?;
        let filter = Filter::parse(filter)?;
        let mut out = Vec::new();
        threads::detach(py, || Resizer::new().resize(&src, &geo, filter, &mut out))?;
        Ok(RgbImage { width, height, data: out })
    })();
    rgb_array(py, result?)
}

/// PNG bytes of a uint8 or uint16 array `(H, W)` or `(H, W, C)` with C in 1..=4.
#[pyfunction]
#[pyo3(signature = (image, compression="default"))]
pub fn encode_png<'py>(py: Python<'py>, image: &Bound<'py, PyUntypedArray>, compression: &str) -> PyResult<Bound<'py, PyBytes>> {
    let shape = image.shape().to_vec();
    let (h, w, c) = match shape.as_slice() {
        [h, w] => (*h, *w, 1),
        [h, w, c] => (*h, *w, *c),
        _ => return Err(CoreError(Error::invalid(format!("PNG needs an (H, W) or (H, W, C) array, got shape {shape:?}"))).into()),
    };
    let level = Level::parse(compression).map_err(CoreError)?;
    let mut out = Vec::new();
    // `as_standard_layout` copies only arrays that are not C-contiguous (slices, views).
    if let Ok(a) = image.as_any().cast::<numpy::PyArrayDyn<u8>>() {
        let ro = a.readonly();
        let arr = ro.as_array();
        let std = arr.as_standard_layout();
        let s = std.as_slice().ok_or_else(|| CoreError(Error::invalid("image is not contiguous")))?;
        threads::detach(py, || png::encode_png(Pixels::U8(s), w, h, c, level, &mut out)).map_err(CoreError)?;
    } else if let Ok(a) = image.as_any().cast::<numpy::PyArrayDyn<u16>>() {
        let ro = a.readonly();
        let arr = ro.as_array();
        let std = arr.as_standard_layout();
        let s = std.as_slice().ok_or_else(|| CoreError(Error::invalid("image is not contiguous")))?;
        threads::detach(py, || png::encode_png(Pixels::U16(s), w, h, c, level, &mut out)).map_err(CoreError)?;
    } else {
        return Err(CoreError(Error::Dtype { field: "image".into(), dtype: image.dtype().to_string() }).into());
    }
    Ok(PyBytes::new(py, &out))
}

/// Baseline JPEG bytes of a uint8 `(H, W)` or `(H, W, 3)` array.
#[pyfunction]
#[pyo3(signature = (image, quality=90))]
pub fn encode_jpeg<'py>(py: Python<'py>, image: numpy::PyReadonlyArrayDyn<'py, u8>, quality: u8) -> PyResult<Bound<'py, PyBytes>> {
    let shape = image.shape().to_vec();
    let (h, w, c) = match shape.as_slice() {
        [h, w] => (*h, *w, 1),
        [h, w, c] => (*h, *w, *c),
        _ => return Err(CoreError(Error::invalid(format!("JPEG needs an (H, W) or (H, W, 3) array, got shape {shape:?}"))).into()),
    };
    let arr = image.as_array();
    let std = arr.as_standard_layout();
    let s = std.as_slice().ok_or_else(|| CoreError(Error::invalid("image is not contiguous")))?;
    let out = threads::detach(py, || imaging::jpeg::encode_jpeg(s, w, h, c, quality)).map_err(CoreError)?;
    Ok(PyBytes::new(py, &out))
}
