//! Parameter tuples that the Python layer packs once (`frames._representation`,
//! `i2e._variant_args`), so each binding takes one argument instead of repeating a flat list;
//! and the one conversion of finished frames to NumPy that the bindings share.

use crate::error::CoreError;
use megaevent_core::i2e::Variant;
use megaevent_core::{FrameBuf, Representation};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArray};
use pyo3::prelude::*;

/// `(name, percentile, max_window_ms, bins, tau_us)`.
#[derive(FromPyObject)]
pub struct RepresentationArgs(String, f64, f64, usize, f64);

impl RepresentationArgs {
    pub fn build(&self) -> Result<Representation, CoreError> {
        Ok(Representation::from_name(&self.0, self.1, self.2, self.3, self.4)?)
    }
}

/// `(name, ratio, training, saccade_ms, steps, radius, c)`.
#[derive(FromPyObject)]
pub struct VariantArgs(String, f32, bool, f64, usize, f64, f64);

impl VariantArgs {
    pub fn build(&self) -> Result<Variant, CoreError> {
        Ok(Variant::from_name(&self.0, self.1, self.2, self.3, self.4, self.5, self.6)?)
    }
}

/// Frames as a NumPy array of `shape`, without a copy.
pub fn to_numpy<'py>(py: Python<'py>, buf: FrameBuf, shape: Vec<usize>) -> PyResult<Bound<'py, PyUntypedArray>> {
    Ok(match buf {
        FrameBuf::U8(v) => PyArray1::from_vec(py, v).reshape(shape)?.into_any().cast_into::<PyUntypedArray>()?,
        FrameBuf::U32(v) => PyArray1::from_vec(py, v).reshape(shape)?.into_any().cast_into::<PyUntypedArray>()?,
        FrameBuf::F32(v) => PyArray1::from_vec(py, v).reshape(shape)?.into_any().cast_into::<PyUntypedArray>()?,
    })
}
