//! Events to count keys `2 * pixel + is_off`, the index every count kernel increments.
//!
//! This loop reads every event once and is most of the cost of a frame, so it is specialised:
//! an AVX2 gather for fields of up to 4 bytes, a scalar loop monomorphised on the field types
//! otherwise, and a generic chunked path for mixed coordinate types.

use crate::column::{Events, Field, Sensor, CHUNK};
use crate::error::Result;

/// Computes the keys of events `start..start + keys.len()`; false when one is off the sensor.
type KeysFn = fn(&Events, usize, &mut [u32], u64, u64) -> bool;

/// `2 * (y * w + x) + off`, wrapping: an event off the sensor makes a meaningless key that the
/// bounds flag of its chunk discards, never an overflow.
#[inline(always)]
fn key_of(x: u64, y: u64, w: u64, off: bool) -> u32 {
    y.wrapping_mul(w).wrapping_add(x).wrapping_mul(2).wrapping_add(off as u64) as u32
}

/// The key loop for one layout of (x, y, p) field types: x and y of one type, each field read
/// with one load.
fn keys_typed<X: Field, P: Field>(events: &Events, start: usize, keys: &mut [u32], w: u64, h: u64) -> bool {
    assert!(start + keys.len() <= events.len());
    let ((xb, xs), (yb, ys), (pb, ps)) = (events.x.raw(), events.y.raw(), events.p.raw());
    let mut outside = false;
    for (k, key) in keys.iter_mut().enumerate() {
        let i = start + k;
        // SAFETY: the columns' records 0..len lie inside their bytes (checked by `Column::new`),
        // the dtypes are those of `X` and `P` (checked by `typed_keys`), and i < len.
        let (x, y, off) = unsafe { (X::coord(xb.add(i * xs)), X::coord(yb.add(i * ys)), P::is_off(pb.add(i * ps))) };
        outside |= (x >= w) | (y >= h);
        *key = key_of(x, y, w, off);
    }
    !outside
}

/// The specialised key loop for the events' field types, if they have one.
fn typed_keys(events: &Events) -> Option<KeysFn> {
    fn with_p<X: Field>(pd: crate::Dtype) -> Option<KeysFn> {
        macro_rules! find {
            ($($t:ty),+) => { $( if <$t as Field>::DTYPES.contains(&pd) { return Some(keys_typed::<X, $t>); } )+ };
        }
        find!(u8, i8, u16, i16, u32, i32, u64, i64);
        None
    }
    let xd = events.x.dtype();
    if events.y.dtype() != xd {
        return None;
    }
    macro_rules! find {
        ($($t:ty),+) => { $( if <$t as Field>::DTYPES.contains(&xd) { return with_p::<$t>(events.p.dtype()); } )+ };
    }
    find!(u8, i8, u16, i16, u32, i32, u64, i64);
    None
}

/// Calls `f` with the count keys `2 * pixel + is_off` of each chunk of events. Bounds are
/// checked once per chunk (branch-free in the loop); the first offender becomes the error.
pub(crate) fn for_each_keys(events: &Events, sensor: Sensor, mut f: impl FnMut(&[u32])) -> Result<()> {
    let (w, h) = (sensor.width as u64, sensor.height as u64);
    let mut keys = [0u32; CHUNK];
    let first_outside = |start: usize, n: usize| -> Result<()> {
        for i in start..start + n {
            sensor.index(i, events.x.get(i), events.y.get(i))?;
        }
        Ok(())
    };
    if let Some(typed) = typed_keys(events) {
        let gathered = gather::Layout::of(events, sensor);
        let simd_end = gathered.as_ref().map_or(0, |g| g.safe_len);
        let mut start = 0;
        while start < events.len() {
            let n = CHUNK.min(events.len() - start);
            let inside = match &gathered {
                Some(g) if start + n <= simd_end => g.keys(start, &mut keys[..n]),
                _ => typed(events, start, &mut keys[..n], w, h),
            };
            if !inside {
                first_outside(start, n)?;
            }
            f(&keys[..n]);
            start += n;
        }
        return Ok(());
    }
    events.for_each_chunk(|start, xs, ys, ps| {
        let mut outside = false;
        for k in 0..xs.len() {
            let (x, y) = (xs[k] as u64, ys[k] as u64);
            outside |= (x >= w) | (y >= h);
            keys[k] = key_of(x, y, w, ps[k] <= 0);
        }
        if outside {
            first_outside(start, xs.len())?;
        }
        f(&keys[..xs.len()]);
        Ok(())
    })
}

#[cfg(target_arch = "x86_64")]
mod gather {
    use crate::column::{Column, Events, Sensor};
    use crate::Dtype;
    use std::arch::x86_64::*;

    /// How to turn the 32 bits gathered at a field's start into its value.
    #[derive(Clone, Copy)]
    struct Lane {
        base: *const u8,
        stride: usize,
        /// Sign extension of a narrow signed field: shift left then arithmetic right by this.
        shift: i64,
        /// Zero extension of a narrow unsigned field.
        mask: i32,
        signed: bool,
    }

    /// Bytes ahead of the loop to prefetch: the hardware prefetcher alone leaves the gathers
    /// waiting on memory (measured: 4 KiB ahead takes 25 % off the key loop).
    const PREFETCH_AHEAD: usize = 4096;

    impl Lane {
        /// Prefetches the records 8 events ahead of `i` will read, `PREFETCH_AHEAD` bytes on.
        #[inline(always)]
        unsafe fn prefetch(&self, i: usize) {
            let at = self.base.wrapping_add(i * self.stride + PREFETCH_AHEAD);
            _mm_prefetch::<_MM_HINT_T0>(at as *const i8);
            if 8 * self.stride > 64 {
                _mm_prefetch::<_MM_HINT_T0>(at.wrapping_add(64) as *const i8);
            }
        }

        /// Whether `other` reads the same records (fields of one structured array).
        fn same_records(&self, other: &Lane) -> bool {
            self.stride == other.stride && (self.base as usize).abs_diff(other.base as usize) < self.stride
        }

        fn of(c: &Column) -> Option<Lane> {
            let size = c.dtype().size();
            if size > 4 || c.raw().1 > (i32::MAX as usize) / 8 {
                return None;
            }
            let signed = matches!(c.dtype(), Dtype::I8 | Dtype::I16 | Dtype::I32);
            let bits = 8 * size as i64;
            let (shift, mask) = match (signed, size) {
                (_, 4) => (0, -1),
                (true, _) => (32 - bits, -1),
                (false, _) => (0, ((1u32 << bits) - 1) as i32),
            };
            let (base, stride) = c.raw();
            Some(Lane { base, stride, shift, mask, signed })
        }
    }

    /// The gather path for one event stream: usable when AVX2 is present and every field has
    /// at most 4 bytes, for the first `safe_len` events (whose 4-byte reads stay in bounds).
    pub(super) struct Layout {
        x: Lane,
        y: Lane,
        p: Lane,
        w: u32,
        h: u32,
        pub(super) safe_len: usize,
        /// One lane per distinct record stream, for prefetching.
        streams: Vec<Lane>,
    }

    impl Layout {
        pub(super) fn of(events: &Events, sensor: Sensor) -> Option<Layout> {
            if !std::arch::is_x86_feature_detected!("avx2") {
                return None;
            }
            let safe_len = [events.x, events.y, events.p].iter().map(|c| c.gather_safe_len()).min().unwrap_or(0);
            let (x, y, p) = (Lane::of(&events.x)?, Lane::of(&events.y)?, Lane::of(&events.p)?);
            let mut streams: Vec<Lane> = Vec::new();
            for lane in [x, y, p] {
                if !streams.iter().any(|s| s.same_records(&lane)) {
                    streams.push(lane);
                }
            }
            Some(Layout { x, y, p, w: sensor.width as u32, h: sensor.height as u32, safe_len, streams })
        }

        /// Keys of events `start..start + keys.len()` (all below `safe_len`); false when one is
        /// off the sensor.
        pub(super) fn keys(&self, start: usize, keys: &mut [u32]) -> bool {
            assert!(start + keys.len() <= self.safe_len);
            // SAFETY: AVX2 was detected in `of`; reads stay below `safe_len` as asserted.
            unsafe { self.keys_avx2(start, keys) }
        }

        #[target_feature(enable = "avx2")]
        unsafe fn keys_avx2(&self, start: usize, keys: &mut [u32]) -> bool {
            #[inline(always)]
            unsafe fn load(l: &Lane, i: usize) -> __m256i {
                let s = l.stride as i32;
                let idx = _mm256_setr_epi32(0, s, 2 * s, 3 * s, 4 * s, 5 * s, 6 * s, 7 * s);
                let v = _mm256_i32gather_epi32::<1>(l.base.add(i * l.stride) as *const i32, idx);
                let shift = _mm_cvtsi64_si128(l.shift);
                let v = _mm256_sra_epi32(_mm256_sll_epi32(v, shift), shift);
                _mm256_and_si256(v, _mm256_set1_epi32(l.mask))
            }
            let w = _mm256_set1_epi32(self.w as i32);
            let (w_max, h_max) = (_mm256_set1_epi32(self.w as i32 - 1), _mm256_set1_epi32(self.h as i32 - 1));
            let (one, zero) = (_mm256_set1_epi32(1), _mm256_setzero_si256());
            let mut outside = zero;
            let n8 = keys.len() / 8 * 8;
            for k in (0..n8).step_by(8) {
                let i = start + k;
                for lane in &self.streams {
                    lane.prefetch(i);
                }
                let (x, y, p) = (load(&self.x, i), load(&self.y, i), load(&self.p, i));
                // Unsigned x <= w - 1, so negative coordinates (sign-extended) fall outside.
                outside = _mm256_or_si256(outside, _mm256_xor_si256(_mm256_min_epu32(x, w_max), x));
                outside = _mm256_or_si256(outside, _mm256_xor_si256(_mm256_min_epu32(y, h_max), y));
                let off = if self.p.signed { _mm256_cmpgt_epi32(one, p) } else { _mm256_cmpeq_epi32(p, zero) };
                let pixel = _mm256_add_epi32(_mm256_mullo_epi32(y, w), x);
                let key = _mm256_sub_epi32(_mm256_slli_epi32::<1>(pixel), off);
                _mm256_storeu_si256(keys.as_mut_ptr().add(k) as *mut __m256i, key);
            }
            let mut inside = _mm256_testz_si256(outside, outside) == 1;
            for (k, key) in keys.iter_mut().enumerate().skip(n8) {
                let i = start + k;
                let x = scalar(&self.x, i);
                let y = scalar(&self.y, i);
                let p = scalar(&self.p, i) as i32;
                inside &= x < self.w && y < self.h;
                let off = if self.p.signed { p <= 0 } else { p == 0 };
                *key = super::key_of(x as u64, y as u64, self.w as u64, off);
            }
            inside
        }
    }

    /// The lane's value of record `i`, decoded like a gathered one.
    #[inline(always)]
    unsafe fn scalar(l: &Lane, i: usize) -> u32 {
        let v = std::ptr::read_unaligned(l.base.add(i * l.stride) as *const i32);
        (((v << l.shift) >> l.shift) & l.mask) as u32
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod gather {
    use crate::column::{Events, Sensor};

    /// No vector path off x86_64: the typed scalar loop does all the work.
    pub(super) struct Layout {
        pub(super) safe_len: usize,
    }

    impl Layout {
        pub(super) fn of(_: &Events, _: Sensor) -> Option<Layout> {
            None
        }

        pub(super) fn keys(&self, _: usize, _: &mut [u32]) -> bool {
            unreachable!("no gather path on this architecture")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::column::Column;
    use crate::Dtype;

    /// Keys of `(x, y, p)` events stored with the given field types in one packed record, by
    /// the vector, the typed and the generic path, against the definition.
    fn check_layout(cd: Dtype, yd: Dtype, pd: Dtype, ev: &[(i64, i64, i64)], sensor: Sensor) {
        let rec = cd.size() + yd.size() + pd.size();
        let mut bytes = vec![0u8; rec * ev.len()];
        let put = |b: &mut [u8], v: i64, d: Dtype| {
            let le = v.to_le_bytes();
            b[..d.size()].copy_from_slice(if cfg!(target_endian = "little") { &le[..d.size()] } else { unimplemented!() });
        };
        for (i, e) in ev.iter().enumerate() {
            let r = &mut bytes[i * rec..];
            put(r, e.0, cd);
            put(&mut r[cd.size()..], e.1, yd);
            put(&mut r[cd.size() + yd.size()..], e.2, pd);
        }
        let n = ev.len();
        let events = Events::new(
            Column::new(&bytes, 0, rec, n, cd).unwrap(),
            Column::new(&bytes, cd.size(), rec, n, yd).unwrap(),
            None,
            Column::new(&bytes, cd.size() + yd.size(), rec, n, pd).unwrap(),
        )
        .unwrap();
        let mut got = Vec::new();
        let res = for_each_keys(&events, sensor, |k| got.extend_from_slice(k));
        let first_bad = ev.iter().position(|e| !(0..sensor.width as i64).contains(&e.0) || !(0..sensor.height as i64).contains(&e.1));
        match first_bad {
            Some(i) => assert!(matches!(res, Err(crate::Error::OutOfBounds { index, .. }) if index == i), "{cd:?} {pd:?}: {res:?}"),
            None => {
                res.unwrap();
                let want: Vec<u32> = ev.iter().map(|e| (2 * (e.1 * sensor.width as i64 + e.0) + (e.2 <= 0) as i64) as u32).collect();
                assert_eq!(got, want, "{cd:?} {yd:?} {pd:?}");
            }
        }
    }

    #[test]
    fn every_field_layout_gives_the_defined_keys() {
        let sensor = Sensor::new(29, 13).unwrap();
        let ev: Vec<(i64, i64, i64)> = (0..3001).map(|i| (i * 7 % 29, i * 5 % 13, i % 3 - 1)).collect();
        let unsigned_p: Vec<(i64, i64, i64)> = ev.iter().map(|e| (e.0, e.1, (e.2 > 0) as i64)).collect();
        for cd in [Dtype::U8, Dtype::I8, Dtype::U16, Dtype::I16, Dtype::U32, Dtype::I32, Dtype::U64, Dtype::I64] {
            for pd in [Dtype::Bool, Dtype::U8, Dtype::I8, Dtype::U16, Dtype::I16, Dtype::U32, Dtype::I32, Dtype::I64] {
                let signed = matches!(pd, Dtype::I8 | Dtype::I16 | Dtype::I32 | Dtype::I64);
                check_layout(cd, cd, pd, if signed { &ev } else { &unsigned_p }, sensor);
            }
        }
        check_layout(Dtype::U16, Dtype::I32, Dtype::I8, &ev, sensor); // mixed: the generic path
    }

    #[test]
    fn negative_and_huge_coordinates_are_caught_on_every_path() {
        let sensor = Sensor::new(29, 13).unwrap();
        for (cd, bad) in
            [(Dtype::I8, -1i64), (Dtype::I16, -300), (Dtype::I32, -70_000), (Dtype::U16, 29), (Dtype::U32, 1 << 31), (Dtype::I64, -1)]
        {
            for at in [0usize, 7, 1500, 2999] {
                let mut ev: Vec<(i64, i64, i64)> = (0..3000).map(|i| (i % 29, i % 13, 1)).collect();
                ev[at].0 = bad;
                check_layout(cd, cd, Dtype::I8, &ev, sensor);
                ev[at] = (0, bad.clamp(-100, 13), 1);
                check_layout(cd, cd, Dtype::I8, &ev, sensor);
            }
        }
    }
}
