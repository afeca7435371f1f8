//! The training augmentation: argument conversion only; the work runs in the core without the GIL.

use crate::error::{CoreError, PyCoreResult};
use crate::frames::{filled_array, NoiseArgs};
use crate::threads;
use megaevent_core::augment::{self, CropBox, Frames, Noise, Spec};
use megaevent_core::Error;
use numpy::{PyArray4, PyArrayMethods, PyReadonlyArray2, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::prelude::*;


/// `(N, H, W, 3)` uint8 or float32 frames -> `(N, 3, S, S)` float32: noise (uint8 only, when
/// `noise` is given), swap, crop and resize, normalise. `boxes` is `(N, 5)` int64 rows of
/// (top, left, height, width, swap). `out`, when given, is written and returned.
#[pyfunction]
#[pyo3(signature = (frames, boxes, size, mean, std, noise=None, seed=0, first_index=0, out=None))]
#[allow(clippy::too_many_arguments)]
pub fn augment_frames<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyUntypedArray>,
    boxes: PyReadonlyArray2<'py, i64>,
    size: usize,
    mean: [f32; 3],
    std: [f32; 3],
    noise: Option<NoiseArgs>,
    seed: u64,
    first_index: u64,
    out: Option<Bound<'py, PyArray4<f32>>>,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let shape = frames.shape().to_vec();
    let [n, height, width, 3] = shape[..] else {
        return Err(CoreError(Error::invalid(format!("frames must be (N, H, W, 3), got shape {shape:?}"))).into());
    };
    let boxes = crop_boxes(&boxes, n)?;
    let spec = Spec { size, mean, std };
    let noise = noise.map(|n| Noise { params: n.params(), seed, first_index });
    let u8s = frames.cast::<numpy::PyArray4<u8>>().ok().map(|a| a.readonly());
    let f32s = frames.cast::<numpy::PyArray4<f32>>().ok().map(|a| a.readonly());
    let contiguous = || CoreError(Error::invalid("frames must be a C-contiguous array"));
    let source = match (&u8s, &f32s) {
        (Some(a), _) => Frames::U8 { pixels: a.as_slice().ok().filter(|_| a.is_c_contiguous()).ok_or_else(contiguous)?, noise },
        (None, Some(a)) if noise.is_none() => Frames::F32(a.as_slice().ok().filter(|_| a.is_c_contiguous()).ok_or_else(contiguous)?),
        (None, Some(_)) => return Err(CoreError(Error::invalid("noise applies to uint8 accumulate frames, not float32 ones")).into()),
        _ => return Err(CoreError(Error::Dtype { field: "frames".into(), dtype: frames.dtype().to_string() }).into()),
    };
    let run = |dst: &mut [f32]| augment::augment_batch(source, n, height, width, &boxes, &spec, dst);
    match out {
        None => filled_array(py, &[n, 3, size, size], run),
        Some(array) => {
            if array.shape() != [n, 3, size, size] || !array.is_c_contiguous() {
                return Err(CoreError(Error::invalid(format!(
                    "out must be a C-contiguous float32 array of shape ({n}, 3, {size}, {size}), got {:?}",
                    array.shape()
                )))
                .into());
            }
            {
                let mut rw = array.try_readwrite().map_err(|e| CoreError(Error::invalid(format!("out is not writeable: {e}"))))?;
                let dst = rw.as_slice_mut()?;
                threads::detach(py, || run(dst)).map_err(CoreError)?;
            }
            Ok(array.into_any().cast_into::<PyUntypedArray>()?)
        }
    }
}

fn crop_boxes(boxes: &PyReadonlyArray2<'_, i64>, n: usize) -> PyCoreResult<Vec<CropBox>> {
    let view = boxes.as_array();
    if view.shape() != [n, 5] {
        return Err(
            Error::Length(format!("boxes must be ({n}, 5) rows of (top, left, height, width, swap), got {:?}", view.shape())).into()
        );
    }
    view.rows()
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            if r.iter().any(|&v| v < 0) || r[4] > 1 {
                return Err(Error::invalid(format!("crop box {i} {:?}: values must be non-negative and swap 0 or 1", r.to_vec())).into());
            }
            Ok(CropBox { top: r[0] as usize, left: r[1] as usize, height: r[2] as usize, width: r[3] as usize, swap: r[4] == 1 })
        })
        .collect()
}
