//! Events to count keys `2 * pixel + is_off`, the index every count kernel increments.
//!
//! This loop reads every event once and is most of the cost of a frame, so it is specialised:
//! an AVX2 gather for fields of up to 4 bytes, a scalar loop monomorphised on the field types
//! otherwise, and a generic chunked path for mixed coordinate types.

use crate::events::column::{Events, Field, Sensor, CHUNK};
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
    use crate::events::column::{Column, Events, Sensor};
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
    /// waiting on memory.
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
        /// The shuffle path, when the layout allows it.
        packed: Option<Packed>,
    }

    /// Records whose x and y are 2-byte fields and whose p has 1 or 2 bytes, all three within
    /// 16 bytes of one record (eventcv's and tonic's dtypes): one 16-byte load per record and a
    /// byte shuffle replace the three gathers, which bound the key loop here (a 2 M-event frame
    /// rendered 1.04 to 1.10 times as fast, in-process A/B).
    struct Packed {
        /// The lowest of the three fields of record 0, where each record's load starts.
        base: *const u8,
        stride: usize,
        /// Per 128-bit lane: x to word 0, y to word 1, p to word 2 (a 1-byte p in its high
        /// byte, so the word keeps p's sign), zeros elsewhere.
        shuffle: [i8; 16],
        p_signed: bool,
        safe_len: usize,
        /// The AVX-512 path, when the CPU has it and 8 records fit in 128 bytes.
        window: Option<Window>,
    }

    /// Eight records read as two 64-byte loads and one two-source byte permute (AVX-512 VBMI)
    /// that moves their x, y and p to words, instead of eight 16-byte loads, four inserts and
    /// four shuffles: fewer instructions in a loop that mostly waits on memory.
    struct Window {
        /// Output byte b takes byte `index[b]` of the 128 loaded; bytes outside `keep` are zero.
        index: [u8; 64],
        keep: u64,
        /// Events below this read 128 bytes from their record's start within the buffer.
        safe_len: usize,
    }

    impl Window {
        /// Words 2r and 2r + 1 of the permuted block are x and y of record r, word 16 + 2r
        /// its p (a 1-byte p in the high byte, as in `Packed::shuffle`), for r in 0..8.
        fn of(shuffle: &[i8; 16], stride: usize, low: &Column) -> Option<Window> {
            let end = shuffle.iter().map(|&b| b as i64 + 1).max().unwrap_or(0) as usize;
            if 7 * stride + end > 128 || crate::sys::cpu::level() < crate::sys::cpu::Level::Avx512 {
                return None;
            }
            let (mut index, mut keep) = ([0u8; 64], 0u64);
            for r in 0..8 {
                // (first output byte, word of `shuffle`) for x, y and p; -1 in `shuffle` is a zero.
                for (out, word) in [(4 * r, 0), (4 * r + 2, 1), (32 + 4 * r, 2)] {
                    for b in 0..2 {
                        if let Ok(from) = u8::try_from(shuffle[2 * word + b]) {
                            index[out + b] = (r * stride) as u8 + from;
                            keep |= 1 << (out + b);
                        }
                    }
                }
            }
            Some(Window { index, keep, safe_len: low.safe_len(128) })
        }
    }

    impl Packed {
        fn of(events: &Events, sensor: Sensor) -> Option<Packed> {
            // x + y * w is formed by a signed 16-bit multiply-add.
            if sensor.width > i16::MAX as usize || sensor.height > i16::MAX as usize {
                return None;
            }
            let (x, y, p) = (&events.x, &events.y, &events.p);
            if x.dtype().size() != 2 || y.dtype().size() != 2 || p.dtype().size() > 2 {
                return None;
            }
            let cols = [x, y, p];
            let stride = x.raw().1;
            let low = cols.iter().min_by_key(|c| c.raw().0 as usize).expect("three columns");
            let base = low.raw().0;
            let mut shuffle = [-1i8; 16];
            for (word, c) in cols.iter().enumerate() {
                let rel = (c.raw().0 as usize).wrapping_sub(base as usize);
                if c.raw().1 != stride || rel + c.dtype().size() > 16 {
                    return None;
                }
                match c.dtype().size() {
                    1 => shuffle[2 * word + 1] = rel as i8,
                    _ => [shuffle[2 * word], shuffle[2 * word + 1]] = [rel as i8, rel as i8 + 1],
                }
            }
            let p_signed = matches!(p.dtype(), Dtype::I8 | Dtype::I16);
            let window = Window::of(&shuffle, stride, low);
            let safe_len = window.as_ref().map_or(low.safe_len(16), |win| win.safe_len).min(x.len());
            Some(Packed { base, stride, shuffle, p_signed, safe_len, window })
        }
    }

    impl Layout {
        pub(super) fn of(events: &Events, sensor: Sensor) -> Option<Layout> {
            if crate::sys::cpu::level() < crate::sys::cpu::Level::Avx2 {
                return None;
            }
            let safe_len = [events.x, events.y, events.p].iter().map(|c| c.safe_len(4)).min().unwrap_or(0);
            let (x, y, p) = (Lane::of(&events.x)?, Lane::of(&events.y)?, Lane::of(&events.p)?);
            let mut streams: Vec<Lane> = Vec::new();
            for lane in [x, y, p] {
                if !streams.iter().any(|s| s.same_records(&lane)) {
                    streams.push(lane);
                }
            }
            let packed = Packed::of(events, sensor);
            // The packed loop reads 16 bytes a record (128 from every eighth on the permute path),
            // its tail 4 bytes a field.
            let safe_len = packed.as_ref().map_or(safe_len, |k| k.safe_len.min(safe_len));
            Some(Layout { x, y, p, w: sensor.width as u32, h: sensor.height as u32, safe_len, streams, packed })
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
            // The gathers, for the layouts the shuffle or permute of `Packed` does not cover.
            let gathered = if self.packed.is_some() { 0 } else { n8 };
            if let Some(packed) = &self.packed {
                outside = packed.keys(&self.streams, start, &mut keys[..n8], self.w as i16, self.h as i16);
            }
            for k in (0..gathered).step_by(8) {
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

    impl Packed {
        /// Keys of events `start..start + keys.len()` (a multiple of 8, below `safe_len`); the
        /// returned vector is non-zero when one is off the sensor.
        #[target_feature(enable = "avx2")]
        unsafe fn keys(&self, streams: &[Lane], start: usize, keys: &mut [u32], w: i16, h: i16) -> __m256i {
            if let Some(window) = &self.window {
                // SAFETY: a Window exists only where AVX-512 F, BW and VBMI were detected, and
                // `safe_len` (which the caller keeps to) is its own: 128-byte reads stay inside.
                return self.keys_avx512(window, streams, start, keys, w, h);
            }
            let shuffle = _mm256_broadcastsi128_si256(_mm_loadu_si128(self.shuffle.as_ptr() as *const __m128i));
            // Word 0 * 1 + word 1 * w = the pixel; word 2 * 1 = p, sign-extended.
            let madd = _mm256_setr_epi16(1, w, 1, 0, 0, 0, 0, 0, 1, w, 1, 0, 0, 0, 0, 0);
            // A coordinate above its limit (negative ones read as unsigned) survives the
            // saturating subtraction; p and the zeroed words never do.
            let m = -1i16;
            let limit = _mm256_setr_epi16(w - 1, h - 1, m, m, m, m, m, m, w - 1, h - 1, m, m, m, m, m, m);
            let (one, zero) = (_mm256_set1_epi32(1), _mm256_setzero_si256());
            let mut outside = zero;
            // No software prefetch here: the regular 16-byte loads keep the hardware prefetcher
            // ahead, and a prefetch per 8 records made a 2 M-event frame slower on Zen 3
            // (in-process A/B, 1.07 to 1.17 times the median time).
            for k in (0..keys.len()).step_by(8) {
                let i = start + k;
                let rec = |j: usize| self.base.add((i + j) * self.stride) as *const __m128i;
                // Lane 0 holds record j, lane 1 record j + 4, so the unpacks below keep order.
                let mut v = [zero; 4];
                for (j, v) in v.iter_mut().enumerate() {
                    let words = _mm256_shuffle_epi8(_mm256_loadu2_m128i(rec(j + 4), rec(j)), shuffle);
                    outside = _mm256_or_si256(outside, _mm256_subs_epu16(words, limit));
                    *v = _mm256_madd_epi16(words, madd);
                }
                let (a, c) = (_mm256_unpacklo_epi32(v[0], v[1]), _mm256_unpacklo_epi32(v[2], v[3]));
                let (pixel, p) = (_mm256_unpacklo_epi64(a, c), _mm256_unpackhi_epi64(a, c));
                let off = if self.p_signed { _mm256_cmpgt_epi32(one, p) } else { _mm256_cmpeq_epi32(p, zero) };
                let key = _mm256_sub_epi32(_mm256_slli_epi32::<1>(pixel), off);
                _mm256_storeu_si256(keys.as_mut_ptr().add(k) as *mut __m256i, key);
            }
            outside
        }
    }

    impl Packed {
        /// [`Packed::keys`] eight records per permute ([`Window`]).
        #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vbmi")]
        unsafe fn keys_avx512(&self, window: &Window, streams: &[Lane], start: usize, keys: &mut [u32], w: i16, h: i16) -> __m256i {
            let index = _mm512_loadu_si512(window.index.as_ptr() as *const __m512i);
            // Words 0..16 pair (x, y) into the pixel, words 16..32 pair (p, 0) into p.
            let pair = |a: i16, b: i16| _mm512_set1_epi32(((b as u16 as i32) << 16) | a as u16 as i32);
            let madd = _mm512_mask_blend_epi32(0xff00, pair(1, w), pair(1, 0));
            let limit = _mm512_mask_blend_epi32(0xff00, pair(w - 1, h - 1), _mm512_set1_epi32(-1));
            let (one, zero) = (_mm256_set1_epi32(1), _mm256_setzero_si256());
            let mut outside = _mm512_setzero_si512();
            for k in (0..keys.len()).step_by(8) {
                let i = start + k;
                for lane in streams {
                    lane.prefetch(i);
                }
                let at = self.base.add(i * self.stride);
                let (lo, hi) = (_mm512_loadu_si512(at as *const __m512i), _mm512_loadu_si512(at.add(64) as *const __m512i));
                let words = _mm512_maskz_permutex2var_epi8(window.keep, lo, index, hi);
                outside = _mm512_or_si512(outside, _mm512_subs_epu16(words, limit));
                let v = _mm512_madd_epi16(words, madd);
                let (pixel, p) = (_mm512_castsi512_si256(v), _mm512_extracti64x4_epi64::<1>(v));
                let off = if self.p_signed { _mm256_cmpgt_epi32(one, p) } else { _mm256_cmpeq_epi32(p, zero) };
                let key = _mm256_sub_epi32(_mm256_slli_epi32::<1>(pixel), off);
                _mm256_storeu_si256(keys.as_mut_ptr().add(k) as *mut __m256i, key);
            }
            _mm256_or_si256(_mm512_castsi512_si256(outside), _mm512_extracti64x4_epi64::<1>(outside))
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
    use crate::events::column::{Events, Sensor};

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
    use crate::events::column::Column;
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
        for (cd, bad) in [
            (Dtype::I8, -1i64),
            (Dtype::I16, -300),
            (Dtype::I32, -70_000),
            (Dtype::U16, 29),
            (Dtype::U16, 40_000),
            (Dtype::U32, 1 << 31),
            (Dtype::I64, -1),
        ] {
            for at in [0usize, 7, 1500, 2999] {
                let mut ev: Vec<(i64, i64, i64)> = (0..3000).map(|i| (i % 29, i % 13, 1)).collect();
                ev[at].0 = bad;
                check_layout(cd, cd, Dtype::I8, &ev, sensor);
                ev[at] = (0, bad.clamp(-100, 13), 1);
                check_layout(cd, cd, Dtype::I8, &ev, sensor);
            }
        }
    }

    /// eventcv's record (x, y u16, t i64, p i8: 13 bytes, p 12 bytes after x) takes the
    /// permute path where the CPU has AVX-512 VBMI (eight records in 128 bytes), the same
    /// record padded to 24 bytes the shuffle path, and a sensor too wide for their 16-bit
    /// multiply the gathers. All must give the defined keys, to the last record of the buffer.
    #[test]
    fn records_with_a_timestamp_inside_give_the_defined_keys() {
        for (width, height, stride) in [(1280usize, 720usize, 13usize), (1280, 720, 24), (40_000, 3, 13)] {
            let sensor = Sensor::new(width, height).unwrap();
            let ev: Vec<(u16, u16, i8)> = (0..2053u32)
                .map(|i| ((i * 7919 % width as u32) as u16, (i * 31 % height as u32) as u16, [1, 0, -1][i as usize % 3]))
                .collect();
            let mut bytes = Vec::new();
            for (i, e) in ev.iter().enumerate() {
                bytes.extend_from_slice(&e.0.to_le_bytes());
                bytes.extend_from_slice(&e.1.to_le_bytes());
                bytes.extend_from_slice(&(i as i64).to_le_bytes());
                bytes.push(e.2 as u8);
                bytes.resize((i + 1) * stride, 0xff);
            }
            let n = ev.len();
            let col = |offset, dtype| Column::new(&bytes, offset, stride, n, dtype).unwrap();
            let events = Events::new(col(0, Dtype::U16), col(2, Dtype::U16), Some(col(4, Dtype::I64)), col(12, Dtype::I8)).unwrap();
            let mut got = Vec::new();
            for_each_keys(&events, sensor, |k| got.extend_from_slice(k)).unwrap();
            let want: Vec<u32> = ev.iter().map(|e| 2 * (e.1 as u32 * width as u32 + e.0 as u32) + (e.2 <= 0) as u32).collect();
            assert_eq!(got, want, "{width} x {height}, {stride}-byte records");
        }
    }
}
