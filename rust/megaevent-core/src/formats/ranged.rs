//! What the indexed range reads of EVT 2.0 and EVT 3.0 share: the plan of a read, the search
//! over blocks, and the error for bytes that changed since they were indexed.

use crate::error::Error;

/// The first `b` in `0..n` where `pred` is false (`pred` true then false along `b`).
pub(crate) fn partition(n: usize, pred: impl Fn(usize) -> bool) -> usize {
    let (mut lo, mut hi) = (0, n);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if pred(mid) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

/// A range read planned by `evt2::plan` or `evt3::plan`: the blocks it decodes and where each
/// block's events go.
#[derive(Clone, Debug)]
pub struct Plan {
    pub(crate) t0: i64,
    pub(crate) t1: i64,
    pub(crate) first_block: usize,
    /// Events before each planned block, then the total.
    pub(crate) offsets: Vec<usize>,
}

impl Plan {
    /// Events the read gives.
    pub fn len(&self) -> usize {
        *self.offsets.last().expect("a plan has a total")
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The error for bytes that no longer match their index.
pub(crate) fn changed(what: String) -> Error {
    Error::invalid(format!("the file changed since it was indexed ({what})"))
}
