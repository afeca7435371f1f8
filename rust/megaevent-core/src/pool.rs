//! Buffers kept between calls: fresh pages cost a fault each (about 2 µs here), which for a few
//! MB of filed keys is more than the counting itself.

use std::sync::Mutex;

/// Cleared vectors that keep their capacity, shared by every thread.
pub(crate) struct Pool<T>(Mutex<Vec<Vec<T>>>);

/// At most this many buffers are kept per pool (a 1280 x 720 frame files into a few hundred).
const MAX_POOLED: usize = 1024;

impl<T> Pool<T> {
    pub(crate) const fn new() -> Self {
        Pool(Mutex::new(Vec::new()))
    }

    /// An empty vector, with the capacity of one given back earlier when there is one.
    pub(crate) fn take(&self) -> Vec<T> {
        let mut v = self.0.lock().unwrap_or_else(|e| e.into_inner()).pop().unwrap_or_default();
        v.clear();
        v
    }

    pub(crate) fn give(&self, buffers: impl IntoIterator<Item = Vec<T>>) {
        let mut pool = self.0.lock().unwrap_or_else(|e| e.into_inner());
        pool.extend(buffers);
        pool.truncate(MAX_POOLED);
    }
}
