//! Filing items into the buckets of their bands, pass 1 of every banded scatter.

use crate::sys::os::prefetch_line;

/// Raw write cursors into the spare room of a set of buckets, one chunk of items at a time.
/// Cursors rather than `push`: a push reloads and stores its Vec's length, and the next item of
/// the same bucket waits on that store. Each write also prefetches its bucket 512 B ahead, since
/// the bucket lines are cold and a store that misses stalls the stores behind it (twice as fast
/// as `push`: `benches/NOTES.md`). The buckets' lengths are set on drop.
pub(crate) struct Filing<'a, T: Copy> {
    buckets: &'a mut [Vec<T>],
    cursors: &'a mut [*mut T],
}

impl<'a, T: Copy> Filing<'a, T> {
    /// Makes room for `room` more items in every bucket; `cursors` is scratch kept by the caller.
    pub(crate) fn open(buckets: &'a mut [Vec<T>], cursors: &'a mut Vec<*mut T>, room: usize) -> Self {
        cursors.clear();
        cursors.extend(buckets.iter_mut().map(|bucket| {
            bucket.reserve(room);
            bucket.spare_capacity_mut().as_mut_ptr().cast::<T>()
        }));
        Filing { buckets, cursors: cursors.as_mut_slice() }
    }

    /// Appends `item` to bucket `b`.
    ///
    /// # Safety
    /// At most `room` items (of [`Filing::open`]) go into each bucket.
    #[inline(always)]
    pub(crate) unsafe fn put(&mut self, b: usize, item: T) {
        let slot = &mut self.cursors[b];
        // Read once: the write below could alias the slot as far as the compiler knows, which
        // would cost a reload per item.
        let at = *slot;
        // SAFETY: the caller keeps within the room reserved in `open`.
        unsafe {
            at.write(item);
            prefetch_line(at.wrapping_byte_add(512).cast());
            *slot = at.add(1);
        }
    }
}

impl<T: Copy> Drop for Filing<'_, T> {
    fn drop(&mut self) {
        for (bucket, &cursor) in self.buckets.iter_mut().zip(self.cursors.iter()) {
            // SAFETY: the items up to the cursor were written by `put`, within the reserved room.
            unsafe { bucket.set_len(cursor.offset_from(bucket.as_ptr()) as usize) };
        }
    }
}

