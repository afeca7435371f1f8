//! Exact top-k search: argument conversion only; the scan runs in the core without the GIL.

use crate::error::CoreError;
use crate::threads;
use megaevent_core::{search, Error};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// A C-contiguous float32 matrix as its rows, without a copy.
fn rows<'a>(a: &'a PyReadonlyArray2<'_, f32>, what: &str) -> Result<(&'a [f32], usize), CoreError> {
    let dim = a.shape()[1];
    let flat = a.as_slice().ok().filter(|_| a.is_c_contiguous()).ok_or_else(|| Error::invalid(format!("{what} must be a C-contiguous float32 array")))?;
    Ok((flat, dim))
}

/// `(scores, ids)`: the `k` best database rows of each query by inner product, `(Q, k)` float32
/// and int64, best first, ties to the lower row.
#[pyfunction]
#[pyo3(signature = (database, queries, k))]
pub fn inner_product_top_k<'py>(
    py: Python<'py>,
    database: PyReadonlyArray2<'py, f32>,
    queries: PyReadonlyArray2<'py, f32>,
    k: usize,
) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
    let (db, dim) = rows(&database, "database")?;
    let (q, qdim) = rows(&queries, "queries")?;
    if qdim != dim {
        return Err(CoreError(Error::Length(format!("queries have dimension {qdim}, the database {dim}"))).into());
    }
    let nq = queries.shape()[0];
    let (scores, ids) = threads::detach(py, || search::top_k(db, dim, q, k)).map_err(CoreError)?;
    Ok((PyArray1::from_vec(py, scores).reshape([nq, k])?.into_any(), PyArray1::from_vec(py, ids).reshape([nq, k])?.into_any()))
}
