//! The one place where core errors become Python exceptions.

use megaevent_core::Error;
use pyo3::exceptions::{PyMemoryError, PyOSError, PyTypeError, PyValueError};
use pyo3::PyErr;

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
            Error::Dtype { .. } => PyTypeError::new_err(msg),
            Error::File { .. } => PyOSError::new_err(msg),
            Error::Memory(_) => PyMemoryError::new_err(msg),
            _ => PyValueError::new_err(msg),
        }
    }
}

pub type PyCoreResult<T> = Result<T, CoreError>;
