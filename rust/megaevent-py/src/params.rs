//! Options read from the Python objects by attribute name (`megaevent._checks.RepresentationOptions`,
//! `megaevent.i2e.Published` and `Saccade`), so no binding depends on an argument order; and
//! the one conversion of finished frames to NumPy that the bindings share.

use crate::error::CoreError;
use megaevent_core::frames::render::Params;
use megaevent_core::i2e::{Published, Saccade, Variant};
use megaevent_core::{FrameBuf, Representation};
use numpy::{PyArray1, PyArrayMethods, PyUntypedArray};
use pyo3::prelude::*;

/// A representation by `name` with the parameters of `megaevent.frames`.
#[derive(FromPyObject)]
pub struct RepresentationArgs {
    name: String,
    percentile: f64,
    max_window_ms: f64,
    bins: usize,
    tau_us: f64,
}

impl RepresentationArgs {
    pub fn build(&self) -> Result<Representation, CoreError> {
        let params = Params { percentile: self.percentile, max_window_ms: self.max_window_ms, bins: self.bins, tau_us: self.tau_us };
        Ok(Representation::from_name(&self.name, &params)?)
    }
}

/// `megaevent.i2e.Published(ratio, training)` or `Saccade(saccade_ms, steps, radius, C)`.
#[derive(FromPyObject)]
pub enum VariantArgs {
    Published {
        ratio: f32,
        training: bool,
    },
    Saccade {
        saccade_ms: f64,
        steps: usize,
        radius: f64,
        #[pyo3(attribute("C"))]
        c: f64,
    },
}

impl VariantArgs {
    pub fn build(&self) -> Result<Variant, CoreError> {
        let v = match *self {
            VariantArgs::Published { ratio, training } => Variant::Published(Published { ratio, training }),
            VariantArgs::Saccade { saccade_ms, steps, radius, c } => Variant::Saccade(Saccade { saccade_ms, steps, radius, c }),
        };
        v.validate()?;
        Ok(v)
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
