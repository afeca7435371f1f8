//! The one place where core errors become Python exceptions.

use megaevent_core::Error;
use pyo3::exceptions::{PyMemoryError, PyOSError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::{create_exception, PyErr};

create_exception!(
    megaevent,
    EventOutOfBoundsError,
    PyValueError,
    "An event whose pixel is not on the sensor: `index` (in the events given), `x`, `y`, and the sensor's `width` and `height`."
);

pub struct CoreError(pub Error);

impl From<Error> for CoreError {
    fn from(e: Error) -> Self {
        CoreError(e)
    }
}

impl From<CoreError> for PyErr {
    fn from(CoreError(e): CoreError) -> PyErr {
        let msg = e.to_string();
        match e {
            Error::OutOfBounds { index, x, y, width, height } => Python::attach(|py| {
                let err = EventOutOfBoundsError::new_err(msg);
                let value = err.value(py);
                let set = || -> PyResult<()> {
                    value.setattr("index", index)?;
                    value.setattr("x", x)?;
                    value.setattr("y", y)?;
                    value.setattr("width", width)?;
                    value.setattr("height", height)
                };
                match set() {
                    Ok(()) => err,
                    Err(failed) => failed,
                }
            }),
            Error::Dtype { .. } => PyTypeError::new_err(msg),
            Error::File { .. } => PyOSError::new_err(msg),
            Error::Memory(_) => PyMemoryError::new_err(msg),
            _ => PyValueError::new_err(msg),
        }
    }
}

pub type PyCoreResult<T> = Result<T, CoreError>;
