//! Buffers kept between calls: fresh pages cost a fault each, which for a few MB of filed keys
//! is more than the counting itself.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Cleared vectors that keep their capacity, shared by every thread, up to a budget of bytes:
/// without one, a single frame of a whole recording would leave the process holding as much
/// memory as the recording's events, for good.
pub(crate) struct Pool<T> {
    kept: Mutex<Kept<T>>,
    budget: usize,
}

struct Kept<T> {
    buffers: Vec<Vec<T>>,
    /// Capacity of `buffers`, in bytes.
    bytes: usize,
}

/// At most this many buffers are kept per pool (a 1280 x 720 frame files into a few hundred).
const MAX_POOLED: usize = 1024;

impl<T> Pool<T> {
    /// A pool that keeps at most `budget` bytes of capacity.
    pub(crate) const fn new(budget: usize) -> Self {
        Pool { kept: Mutex::new(Kept { buffers: Vec::new(), bytes: 0 }), budget }
    }

    /// An empty vector, with the capacity of one given back earlier when there is one.
    pub(crate) fn take(&self) -> Vec<T> {
        let mut kept = self.kept.lock().unwrap_or_else(|e| e.into_inner());
        let mut v = kept.buffers.pop().unwrap_or_default();
        kept.bytes -= bytes(&v);
        drop(kept);
        v.clear();
        v
    }

    /// Keeps `buffers` while they fit the budget; the rest are freed.
    pub(crate) fn give(&self, buffers: impl IntoIterator<Item = Vec<T>>) {
        let mut freed = Vec::new();
        let mut kept = self.kept.lock().unwrap_or_else(|e| e.into_inner());
        for b in buffers {
            if kept.buffers.len() < MAX_POOLED && kept.bytes + bytes(&b) <= self.budget {
                kept.bytes += bytes(&b);
                kept.buffers.push(b);
            } else {
                freed.push(b);
            }
        }
        // Returning pages to the system takes a while: not while other threads wait on the lock.
        drop(kept);
        let freed_bytes: usize = freed.iter().map(bytes).sum();
        drop(freed);
        if freed_bytes > 0 && FREED.fetch_add(freed_bytes, Ordering::Relaxed) + freed_bytes >= TRIM_AFTER {
            FREED.store(0, Ordering::Relaxed);
            crate::sys::os::malloc_trim();
        }
    }

    #[cfg(test)]
    fn kept_bytes(&self) -> usize {
        self.kept.lock().unwrap().bytes
    }
}

/// Freeing this much (over every pool, since the last time) also hands the allocator's free
/// memory back to the system.
const TRIM_AFTER: usize = 64 << 20;
static FREED: AtomicUsize = AtomicUsize::new(0);

fn bytes<T>(v: &Vec<T>) -> usize {
    v.capacity() * std::mem::size_of::<T>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pool_keeps_no_more_capacity_than_its_budget() {
        let pool: Pool<u16> = Pool::new(1000);
        pool.give((0..10).map(|_| Vec::with_capacity(200)));
        // Two 400-byte buffers fit 1000 bytes, a third does not.
        assert_eq!(pool.kept_bytes(), 800);
        let taken = pool.take();
        assert!(taken.is_empty() && taken.capacity() >= 200);
        assert_eq!(pool.kept_bytes(), 800 - taken.capacity() * 2);
        pool.give([Vec::with_capacity(10_000)]);
        assert_eq!(pool.kept_bytes(), 400, "a buffer over the budget is freed, not kept");
        pool.give([taken]);
        assert_eq!(pool.kept_bytes(), 800);
    }

    #[test]
    fn taken_buffers_come_back_empty_with_their_capacity() {
        let pool: Pool<i64> = Pool::new(1 << 20);
        let mut v = pool.take();
        v.extend(0..1000);
        let cap = v.capacity();
        pool.give([v]);
        let again = pool.take();
        assert!(again.is_empty());
        assert_eq!(again.capacity(), cap);
        assert_eq!(pool.kept_bytes(), 0);
    }
}
