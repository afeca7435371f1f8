//! EVT 2.0 payloads: argument conversion only; indexing and decoding run without the GIL.

use crate::error::CoreError;
use crate::frames::filled_array;
use crate::threads;
use megaevent_core::evt2::{self, Index, RECORD_BYTES};
use numpy::{PyReadonlyArray1, PyUntypedArray};
use pyo3::prelude::*;

/// The sparse index of one payload (`evt2_index`), for its range reads.
#[pyclass(frozen, module = "megaevent._core")]
pub struct Evt2Index(Index);

#[pymethods]
impl Evt2Index {
    /// Whole 4-byte words in the payload.
    #[getter]
    fn words(&self) -> usize {
        self.0.words
    }

    /// CD events in the payload.
    #[getter]
    fn events(&self) -> u64 {
        self.0.events
    }

    /// Timestamp (µs) of the first event in file order, or None.
    #[getter]
    fn first_t(&self) -> Option<i64> {
        self.0.first_t
    }

    /// Timestamp (µs) of the last event in file order, or None.
    #[getter]
    fn last_t(&self) -> Option<i64> {
        self.0.last_t
    }

    /// Whether TIME_HIGH never steps back (range reads then skip the blocks outside the range).
    #[getter]
    fn monotone(&self) -> bool {
        self.0.monotone
    }
}

/// Indexes an EVT 2.0 payload (the bytes after the header, as uint8).
#[pyfunction]
pub fn evt2_index(py: Python<'_>, payload: PyReadonlyArray1<'_, u8>) -> PyResult<Evt2Index> {
    let bytes = payload.as_slice()?;
    Ok(Evt2Index(threads::detach(py, || Ok(Index::build(bytes))).map_err(CoreError)?))
}

/// The events with `t0 <= t < t1` in file order, as `13 * N` bytes of
/// `megaevent.events.EVENT_DTYPE` records (p 1 for ON, 0 for OFF).
#[pyfunction]
pub fn evt2_read<'py>(
    py: Python<'py>,
    payload: PyReadonlyArray1<'py, u8>,
    index: &Evt2Index,
    t0: i64,
    t1: i64,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let bytes = payload.as_slice()?;
    let plan = threads::detach(py, || evt2::plan(bytes, &index.0, t0, t1)).map_err(CoreError)?;
    filled_array::<u8>(py, &[plan.len() * RECORD_BYTES], |out| evt2::write(bytes, &index.0, &plan, out))
}
