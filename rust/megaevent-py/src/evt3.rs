//! EVT 3.0 payloads: argument conversion only; indexing and decoding run without the GIL.

use crate::error::CoreError;
use crate::frames::filled_array;
use crate::threads;
use megaevent_core::formats::evt2::RECORD_BYTES;
use megaevent_core::formats::evt3::{self, Chunk, Index};
use numpy::{PyReadonlyArray1, PyUntypedArray};
use pyo3::prelude::*;

/// The sparse index of one payload, extended chunk by chunk as the file is read.
#[pyclass(module = "megaevent._core")]
pub struct Evt3Index(Index);

#[pymethods]
impl Evt3Index {
    /// An empty index of a payload that starts at byte `origin` of its file (errors name
    /// file offsets).
    #[new]
    #[pyo3(signature = (origin = 0))]
    fn new(origin: u64) -> Self {
        Self(Index::new(origin))
    }

    /// Indexes the payload's next bytes (uint8); every chunk but the last holds whole blocks
    /// of 32 Ki words. A damaged payload raises ValueError and leaves the index as it was.
    fn extend(&mut self, py: Python<'_>, chunk: PyReadonlyArray1<'_, u8>) -> PyResult<()> {
        let bytes = chunk.as_slice()?;
        let index = &mut self.0;
        Ok(threads::detach(py, || index.extend(bytes)).map_err(CoreError)?)
    }

    /// `(first block, payload byte start, payload byte stop)`: the bytes a read of `[t0, t1)`
    /// decodes, to pass to `evt3_read`.
    fn span(&self, t0: i64, t1: i64) -> (usize, usize, usize) {
        let (first, bytes) = self.0.span(t0, t1);
        (first, bytes.start, bytes.end)
    }

    /// Whole 2-byte words indexed.
    #[getter]
    fn words(&self) -> usize {
        self.0.words
    }

    /// CD events indexed (those after the first TIME_HIGH).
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
}

/// The events with `t0 <= t < t1` in file order, as `13 * N` bytes of
/// `megaevent.events.EVENT_DTYPE` records (p 1 for ON, 0 for OFF). `chunk` holds the payload
/// bytes of `index.span(t0, t1)`, from block `first_block`.
#[pyfunction]
pub fn evt3_read<'py>(
    py: Python<'py>,
    chunk: PyReadonlyArray1<'py, u8>,
    index: PyRef<'py, Evt3Index>,
    first_block: usize,
    t0: i64,
    t1: i64,
) -> PyResult<Bound<'py, PyUntypedArray>> {
    let chunk = Chunk { bytes: chunk.as_slice()?, first_block };
    let index = &index.0;
    let plan = threads::detach(py, || evt3::plan(chunk, index, t0, t1)).map_err(CoreError)?;
    filled_array::<u8>(py, &[plan.len() * RECORD_BYTES], |out| evt3::write(chunk, index, &plan, out))
}
