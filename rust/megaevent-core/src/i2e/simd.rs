//! Row kernels of the I2E, compiled for several instruction sets and picked at run time.
//!
//! Every kernel is plain element-wise code (float32 in IEEE order; Rust never fuses a multiply
//! and an add on its own), so every instruction set gives the same bits. Levels: the x86_64
//! baseline (SSE2) and AVX2, taken at [`crate::sys::cpu`]'s level (AVX-512 runs the AVX2 variants;
//! AVX-512 ones are not written yet: `benches/NOTES.md`).

use crate::sys::cpu::detected;
pub use crate::sys::cpu::{level, Level};

/// Defines `pub fn name(level: Level, args...)` running `body` compiled for `level`.
macro_rules! multiversion {
    ($(#[$doc:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        multiversion! { $(#[$doc])* pub fn $name($($arg: $ty),*) -> () $body }
    };
    ($(#[$doc:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty $body:block) => {
        $(#[$doc])*
        #[inline]
        #[allow(clippy::too_many_arguments)]
        pub fn $name(level: Level, $($arg: $ty),*) -> $ret {
            #[inline(always)]
            #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
            fn imp($($arg: $ty),*) -> $ret $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                #[allow(clippy::too_many_arguments)]
                unsafe fn avx2($($arg: $ty),*) -> $ret { imp($($arg),*) }
                // SAFETY: `level` never exceeds what `detected()` found on this CPU.
                if level.min(detected()) >= Level::Avx2 {
                    return unsafe { avx2($($arg),*) };
                }
            }
            imp($($arg),*)
        }
    };
}

multiversion! {
    /// Published step on one row: `d = b - a`, `on = d >= on_thr`, `off = d <= off_thr` as 0/1.
    pub fn diff_row(a: &[f32], b: &[f32], on_thr: f32, off_thr: f32, on: &mut [u8], off: &mut [u8]) {
        let n = on.len();
        let (a, b, off) = (&a[..n], &b[..n], &mut off[..n]);
        for i in 0..n {
            let d = b[i] - a[i];
            on[i] = (d >= on_thr) as u8;
            off[i] = (d <= off_thr) as u8;
        }
    }
}

multiversion! {
    /// Published step on one row as one code per pixel: `1` ON, `2` OFF, `3` both, `0` none.
    pub fn mask_row(a: &[f32], b: &[f32], on_thr: f32, off_thr: f32, code: &mut [u8]) {
        let n = code.len();
        let (a, b) = (&a[..n], &b[..n]);
        for i in 0..n {
            let d = b[i] - a[i];
            code[i] = (d >= on_thr) as u8 | (((d <= off_thr) as u8) << 1);
        }
    }
}

multiversion! {
    /// All eight published steps of one row as per-pixel counts, `code = 16 * ON + OFF`.
    pub fn code_row(a: &[&[f32]; 8], b: &[&[f32]; 8], on_thr: f32, off_thr: f32, code: &mut [u8]) {
        #[inline(always)]
        fn fire(d: f32, on_thr: f32, off_thr: f32) -> u8 {
            16 * (d >= on_thr) as u8 + (d <= off_thr) as u8
        }
        // Fixed-width blocks keep the whole row in vector registers (no scalar epilogue).
        const L: usize = 16;
        let (mut blocks, mut i) = (code.chunks_exact_mut(L), 0);
        for out in &mut blocks {
            let mut c = [0u8; L];
            for t in 0..8 {
                let (a, b) = (&a[t][i..i + L], &b[t][i..i + L]);
                for l in 0..L {
                    c[l] += fire(b[l] - a[l], on_thr, off_thr);
                }
            }
            out.copy_from_slice(&c);
            i += L;
        }
        for (k, out) in blocks.into_remainder().iter_mut().enumerate() {
            *out = (0..8).map(|t| fire(b[t][i + k] - a[t][i + k], on_thr, off_thr)).sum();
        }
    }
}

multiversion! {
    /// Grey levels `max(R, G, B)` of one RGB row into `v`; widens `range` to the row's (min, max).
    pub fn value8_row(rgb: &[u8], v: &mut [u8], range: &mut (u8, u8)) {
        let (mut lo, mut hi) = *range;
        for (dst, px) in v.iter_mut().zip(rgb.chunks_exact(3)) {
            let m = px[0].max(px[1]).max(px[2]);
            lo = lo.min(m);
            hi = hi.max(m);
            *dst = m;
        }
        *range = (lo, hi);
    }
}

multiversion! {
    /// Published step on grey levels: `on = max(b - a, 0) >= k`, `off = max(a - b, 0) >= k`.
    pub fn diff8_row(a: &[u8], b: &[u8], k: u8, on: &mut [u8], off: &mut [u8]) {
        let n = on.len();
        let (a, b, off) = (&a[..n], &b[..n], &mut off[..n]);
        for i in 0..n {
            on[i] = (b[i].saturating_sub(a[i]) >= k) as u8;
            off[i] = (a[i].saturating_sub(b[i]) >= k) as u8;
        }
    }
}

multiversion! {
    /// [`diff8_row`] as one code per pixel: `1` ON, `2` OFF, `3` both, `0` none.
    pub fn mask8_row(a: &[u8], b: &[u8], k: u8, code: &mut [u8]) {
        let n = code.len();
        let (a, b) = (&a[..n], &b[..n]);
        for i in 0..n {
            code[i] = (b[i].saturating_sub(a[i]) >= k) as u8 | (((a[i].saturating_sub(b[i]) >= k) as u8) << 1);
        }
    }
}

multiversion! {
    /// All eight published steps of one row on grey levels, `code = 16 * ON + OFF`.
    pub fn code8_row(a: &[&[u8]; 8], b: &[&[u8]; 8], k: u8, code: &mut [u8]) {
        // Blocks of 32 pixels (one AVX2 register per plane), then one pixel at a time.
        let i = code8_blocks::<32>(a, b, k, 0, code);
        code8_blocks::<1>(a, b, k, i, code);
    }
}

/// [`code8_row`] on the whole blocks of `L` pixels from `start`; returns the pixels done.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // indexed loops over fixed blocks vectorise best
fn code8_blocks<const L: usize>(a: &[&[u8]; 8], b: &[&[u8]; 8], k: u8, start: usize, code: &mut [u8]) -> usize {
    let blocks = code[start..].chunks_exact_mut(L);
    let done = blocks.len() * L;
    for (n, out) in blocks.enumerate() {
        let i = start + n * L;
        let mut c = [0u8; L];
        for t in 0..8 {
            let (a, b) = (&a[t][i..i + L], &b[t][i..i + L]);
            for l in 0..L {
                c[l] += 16 * (b[l].saturating_sub(a[l]) >= k) as u8 + (a[l].saturating_sub(b[l]) >= k) as u8;
            }
        }
        out.copy_from_slice(&c);
    }
    done
}

multiversion! {
    /// Histogram of codes `16 * ON + OFF` split into each plane's counts (`[0][v]`: pixels with
    /// `v` ON events, `v = 1..=8`; index 0 not maintained).
    pub fn code_hist(code: &[u8]) -> [[u64; 9]; 2] {
        let mut hist = [[0u64; 9]; 2];
        for (plane, shift) in [(0usize, 4u32), (1, 0)] {
            let counts = plane_hist(code, shift);
            hist[plane][1..].copy_from_slice(&counts);
        }
        hist
    }
}

/// Pixels whose nibble `(code >> shift) & 15` equals `v`, for `v = 1..=8`: per-lane byte tallies
/// over blocks of 32 codes (vector registers), summed before a lane could pass 255.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // indexed loops over fixed blocks vectorise best
fn plane_hist(code: &[u8], shift: u32) -> [u64; 8] {
    const L: usize = 32;
    let mut total = [0u64; 8];
    let mut tally = [[0u8; L]; 8];
    let flush = |tally: &mut [[u8; L]; 8], total: &mut [u64; 8]| {
        for v in 0..8 {
            let mut sum = 0u64;
            for l in 0..L {
                sum += tally[v][l] as u64;
            }
            total[v] += sum;
            tally[v] = [0; L];
        }
    };
    let mut blocks = code.chunks_exact(L);
    for (n, c) in (&mut blocks).enumerate() {
        for l in 0..L {
            let x = (c[l] >> shift) & 15;
            for v in 0..8 {
                tally[v][l] += (x == v as u8 + 1) as u8;
            }
        }
        if n % 255 == 254 {
            flush(&mut tally, &mut total);
        }
    }
    flush(&mut tally, &mut total);
    for &c in blocks.remainder() {
        let x = ((c >> shift) & 15) as usize;
        if (1..=8).contains(&x) {
            total[x - 1] += 1;
        }
    }
    total
}

/// Per-image tables of the paint, indexed by a pixel's ON count (`on`) or OFF count (`off`),
/// `0..=8` (entries past 8 are never read).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Paint {
    /// `rank_on[on] >= rank_off[off]` (joint ranks of both planes' normalised values, so the
    /// byte comparison is the float one): `[255, gb[on], gb[on]]`, else `[rg[off], rg[off], 255]`.
    Accumulate { rank_on: [u8; 16], rank_off: [u8; 16], gb: [u8; 16], rg: [u8; 16] },
    /// `[r[on], 255 or 0 (any event), b[off]]`.
    CountMask { r: [u8; 16], b: [u8; 16] },
}

impl Paint {
    /// The colour of one pixel, as the SIMD path computes it.
    #[inline]
    pub fn pixel(&self, code: u8) -> [u8; 3] {
        let (on, off) = ((code >> 4) as usize & 15, (code & 15) as usize);
        match self {
            Paint::Accumulate { rank_on, rank_off, gb, rg } => {
                if rank_on[on] >= rank_off[off] {
                    [255, gb[on], gb[on]]
                } else {
                    [rg[off], rg[off], 255]
                }
            }
            Paint::CountMask { r, b } => [r[on], if code != 0 { 255 } else { 0 }, b[off]],
        }
    }
}

/// Paints `(H, W, 3)` pixels from codes `16 * ON + OFF`: 16 pixels per step with byte shuffles
/// where AVX2 is there (each pixel is [`Paint::pixel`]), else one by one.
pub fn paint(level: Level, code: &[u8], t: &Paint, out: &mut [u8]) {
    assert_eq!(out.len(), 3 * code.len(), "paint: output of the wrong size");
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if level.min(detected()) >= Level::Avx2 {
        // SAFETY: AVX2 (and so SSSE3 / SSE4.1) was detected on this CPU; lengths checked above.
        done = unsafe { paint_avx2(code, t, out) };
    }
    let _ = level;
    for (i, &c) in code.iter().enumerate().skip(done) {
        out[3 * i..3 * i + 3].copy_from_slice(&t.pixel(c));
    }
}

/// Output byte `p` of a group of 16 pixels comes from pixel `p / 3`, channel `p % 3`: the shuffle
/// of channel `ch` into output vector `v` (0x80 zeroes a byte).
const fn interleave_masks() -> [[[u8; 16]; 3]; 3] {
    let mut m = [[[0x80u8; 16]; 3]; 3];
    let mut p = 0;
    while p < 48 {
        m[p / 16][p % 3][p % 16] = (p / 3) as u8;
        p += 1;
    }
    m
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn paint_avx2(code: &[u8], t: &Paint, out: &mut [u8]) -> usize {
    use std::arch::x86_64::*;
    const MASKS: [[[u8; 16]; 3]; 3] = interleave_masks();
    // Macros, not closures: closures would not inherit this function's target features.
    macro_rules! load {
        ($b:expr) => {
            _mm_loadu_si128($b.as_ptr() as *const __m128i)
        };
    }
    macro_rules! each_block {
        (|$on:ident, $off:ident, $c:ident| $rgb:expr) => {{
            let m: [[__m128i; 3]; 3] = [
                [load!(MASKS[0][0]), load!(MASKS[0][1]), load!(MASKS[0][2])],
                [load!(MASKS[1][0]), load!(MASKS[1][1]), load!(MASKS[1][2])],
                [load!(MASKS[2][0]), load!(MASKS[2][1]), load!(MASKS[2][2])],
            ];
            let nibble = _mm_set1_epi8(0x0F);
            let n = code.len() / 16 * 16;
            let mut i = 0;
            while i < n {
                // SAFETY: `i + 16 <= code.len()` and `3 * i + 48 <= out.len()`.
                let $c = _mm_loadu_si128(code.as_ptr().add(i) as *const __m128i);
                let $on = _mm_and_si128(_mm_srli_epi16($c, 4), nibble);
                let $off = _mm_and_si128($c, nibble);
                let [r, g, b]: [__m128i; 3] = $rgb;
                let dst = out.as_mut_ptr().add(3 * i) as *mut __m128i;
                let mut v = 0;
                while v < 3 {
                    let px = _mm_or_si128(
                        _mm_or_si128(_mm_shuffle_epi8(r, m[v][0]), _mm_shuffle_epi8(g, m[v][1])),
                        _mm_shuffle_epi8(b, m[v][2]),
                    );
                    _mm_storeu_si128(dst.add(v), px);
                    v += 1;
                }
                i += 16;
            }
            n
        }};
    }
    let ff = _mm_set1_epi8(-1);
    match t {
        Paint::Accumulate { rank_on, rank_off, gb, rg } => {
            let (rank_on, rank_off, gb, rg) = (load!(rank_on), load!(rank_off), load!(gb), load!(rg));
            each_block!(|on, off, _c| {
                let (r_on, r_off) = (_mm_shuffle_epi8(rank_on, on), _mm_shuffle_epi8(rank_off, off));
                let sel = _mm_cmpeq_epi8(_mm_max_epu8(r_on, r_off), r_on);
                let (gb, rg) = (_mm_shuffle_epi8(gb, on), _mm_shuffle_epi8(rg, off));
                [_mm_blendv_epi8(rg, ff, sel), _mm_blendv_epi8(rg, gb, sel), _mm_blendv_epi8(ff, gb, sel)]
            })
        }
        Paint::CountMask { r, b } => {
            let (r, b, zero) = (load!(r), load!(b), _mm_setzero_si128());
            each_block!(|on, off, c| [_mm_shuffle_epi8(r, on), _mm_andnot_si128(_mm_cmpeq_epi8(c, zero), ff), _mm_shuffle_epi8(b, off)])
        }
    }
}

multiversion! {
    /// Luma of one RGB row, float32 on the 0..255 scale: `(0.299 R + 0.587 G) + 0.114 B`.
    pub fn luma_row(rgb: &[u8], out: &mut [f32]) {
        for (dst, px) in out.iter_mut().zip(rgb.chunks_exact(3)) {
            *dst = (0.299f32 * px[0] as f32 + 0.587f32 * px[1] as f32) + 0.114f32 * px[2] as f32;
        }
    }
}

multiversion! {
    /// `out = ga * a + fb * b`: one axis of bilinear sampling.
    pub fn lerp_row(a: &[f32], b: &[f32], ga: f32, fb: f32, out: &mut [f32]) {
        let n = out.len();
        let (a, b) = (&a[..n], &b[..n]);
        for i in 0..n {
            out[i] = ga * a[i] + fb * b[i];
        }
    }
}

/// Saccade step on one row: `h1 = gx * c + fx * d` (the next luma row's horizontal pass),
/// then flags the pixels whose sample `(gy * h0 + fy * h1) + eps` reaches `hi` or `lo`, pixel
/// `i` as bit `i % 64` of `bits[i / 64]`; returns whether any did. (The sample is recomputed,
/// bit for bit, where flagged.) AVX2 takes each vector's flags with one `movemask`; the byte
/// flags the compiler makes of the plain loop cost a chain of packs and shuffles per vector.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn sample_row(
    level: Level,
    c: &[f32],
    d: &[f32],
    gx: f32,
    fx: f32,
    h0: &[f32],
    h1: &mut [f32],
    gy: f32,
    fy: f32,
    eps: f32,
    hi: &[f32],
    lo: &[f32],
    bits: &mut [u64],
) -> bool {
    let n = h1.len();
    let (c, d, h0, hi, lo) = (&c[..n], &d[..n], &h0[..n], &hi[..n], &lo[..n]);
    let bits = &mut bits[..n.div_ceil(64)];
    #[cfg(target_arch = "x86_64")]
    if level.min(detected()) >= Level::Avx2 {
        // SAFETY: AVX2 was detected on this CPU; every slice holds `n` values (sliced above).
        return unsafe { sample_row_avx2(c, d, gx, fx, h0, h1, gy, fy, eps, hi, lo, bits) };
    }
    let _ = level;
    let mut any = 0u64;
    for (j, word) in bits.iter_mut().enumerate() {
        let r = 64 * j..(64 * j + 64).min(n);
        let mut flags = [0u8; 64];
        let (c, d, h0, h1, hi, lo) = (&c[r.clone()], &d[r.clone()], &h0[r.clone()], &mut h1[r.clone()], &hi[r.clone()], &lo[r]);
        for i in 0..h1.len() {
            let h = gx * c[i] + fx * d[i];
            h1[i] = h;
            let v = (gy * h0[i] + fy * h) + eps;
            flags[i] = ((v >= hi[i]) | (v <= lo[i])) as u8;
        }
        *word = nonzero_bits(&flags[..h1.len()]);
        any |= *word;
    }
    any != 0
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn sample_row_avx2(
    c: &[f32],
    d: &[f32],
    gx: f32,
    fx: f32,
    h0: &[f32],
    h1: &mut [f32],
    gy: f32,
    fy: f32,
    eps: f32,
    hi: &[f32],
    lo: &[f32],
    bits: &mut [u64],
) -> bool {
    use std::arch::x86_64::*;
    let n = h1.len();
    let (vgx, vfx, vgy, vfy, veps) = (_mm256_set1_ps(gx), _mm256_set1_ps(fx), _mm256_set1_ps(gy), _mm256_set1_ps(fy), _mm256_set1_ps(eps));
    let mut any = 0u64;
    for (j, word) in bits.iter_mut().enumerate() {
        let (start, end) = (64 * j, (64 * j + 64).min(n));
        let mut w = 0u64;
        let mut i = start;
        // The flags of the 8 pixels from `i` (`i + 8 <= n`; every slice holds `n` values).
        // Separate multiplies and adds in the scalar order, so the same bits as the loop below.
        macro_rules! flags8 {
            ($i:expr) => {{
                let i = $i;
                let h = _mm256_add_ps(
                    _mm256_mul_ps(vgx, _mm256_loadu_ps(c.as_ptr().add(i))),
                    _mm256_mul_ps(vfx, _mm256_loadu_ps(d.as_ptr().add(i))),
                );
                _mm256_storeu_ps(h1.as_mut_ptr().add(i), h);
                let v = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(vgy, _mm256_loadu_ps(h0.as_ptr().add(i))), _mm256_mul_ps(vfy, h)), veps);
                let f = _mm256_or_ps(
                    _mm256_cmp_ps::<_CMP_GE_OQ>(v, _mm256_loadu_ps(hi.as_ptr().add(i))),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(v, _mm256_loadu_ps(lo.as_ptr().add(i))),
                );
                _mm256_movemask_ps(f) as u32 as u64
            }};
        }
        if end - start == 64 {
            // A whole word: eight vectors at fixed shifts (unrolled).
            for k in 0..8 {
                w |= flags8!(start + 8 * k) << (8 * k);
            }
            i = end;
        }
        while i + 8 <= end {
            w |= flags8!(i) << (i - start);
            i += 8;
        }
        while i < end {
            let h = gx * c[i] + fx * d[i];
            h1[i] = h;
            let v = (gy * h0[i] + fy * h) + eps;
            w |= (((v >= hi[i]) | (v <= lo[i])) as u64) << (i - start);
            i += 1;
        }
        *word = w;
        any |= w;
    }
    any != 0
}

/// Calls `f(i)` for every set bit `i % 64` of `bits[i / 64]`, in order.
#[inline(always)]
pub fn for_each_bit(bits: &[u64], mut f: impl FnMut(usize)) {
    for (j, &word) in bits.iter().enumerate() {
        let mut m = word;
        while m != 0 {
            f(64 * j + m.trailing_zeros() as usize);
            m &= m - 1;
        }
    }
}

/// Calls `f(i)` for every non-zero byte of `flags`, in order: a bit mask per 64 bytes (byte
/// compares), then one trailing-zero count per set bit.
#[inline(always)]
pub fn for_each_set(flags: &[u8], mut f: impl FnMut(usize)) {
    let mut base = 0;
    for chunk in flags.chunks(64) {
        let mut m = nonzero_bits(chunk);
        while m != 0 {
            f(base + m.trailing_zeros() as usize);
            m &= m - 1;
        }
        base += 64;
    }
}

/// Bit `i` set where `bytes[i] != 0` (at most 64 bytes).
#[inline(always)]
pub fn nonzero_bits(bytes: &[u8]) -> u64 {
    let bytes = &bytes[..bytes.len().min(64)];
    let mut m = 0u64;
    let mut i = 0;
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128i, _mm_cmpeq_epi8, _mm_loadu_si128, _mm_movemask_epi8, _mm_setzero_si128};
        while i + 16 <= bytes.len() {
            // SAFETY: 16 bytes from `i` lie inside `bytes`; SSE2 is part of x86_64.
            let zero =
                unsafe { _mm_movemask_epi8(_mm_cmpeq_epi8(_mm_loadu_si128(bytes.as_ptr().add(i) as *const __m128i), _mm_setzero_si128())) };
            m |= ((!zero as u32 & 0xFFFF) as u64) << i;
            i += 16;
        }
    }
    for (k, &b) in bytes.iter().enumerate().skip(i) {
        m |= ((b != 0) as u64) << k;
    }
    m
}

/// Copies `src` into `dst` with non-temporal stores where `dst` is 16-byte aligned: the bool
/// array is far larger than the caches and not read back here, so this skips the read for
/// ownership of every line. Ends with a store fence, so the bytes are visible to other threads.
pub fn stream_copy(dst: &mut [u8], src: &[u8]) {
    assert_eq!(dst.len(), src.len(), "stream_copy of unequal lengths");
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{__m128i, _mm_loadu_si128, _mm_sfence, _mm_stream_si128};
        let head = dst.as_ptr().align_offset(16).min(dst.len());
        let body = (dst.len() - head) / 16 * 16;
        dst[..head].copy_from_slice(&src[..head]);
        let (d, s) = (dst[head..head + body].as_mut_ptr(), src[head..head + body].as_ptr());
        for i in (0..body).step_by(16) {
            // SAFETY: `i + 16 <= body`, both ranges lie inside the slices; `d + i` is 16-byte
            // aligned (head aligned it, steps are multiples of 16); SSE2 is part of x86_64.
            unsafe { _mm_stream_si128(d.add(i) as *mut __m128i, _mm_loadu_si128(s.add(i) as *const __m128i)) };
        }
        dst[head + body..].copy_from_slice(&src[head + body..]);
        // SAFETY: a plain store fence, always available on x86_64.
        unsafe { _mm_sfence() };
    }
    #[cfg(not(target_arch = "x86_64"))]
    dst.copy_from_slice(src);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn levels() -> Vec<Level> {
        Level::ALL.into_iter().filter(|l| *l <= detected()).collect()
    }

    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let n = 203;
        let a: Vec<f32> = (0..n).map(|i| ((i * 37) % 256) as f32 / 255.0).collect();
        let b: Vec<f32> = (0..n).map(|i| ((i * 91 + 7) % 256) as f32 / 255.0).collect();
        let mut want = None;
        for level in levels() {
            let (mut on, mut off, mut code) = (vec![0u8; n], vec![0u8; n], vec![0u8; n]);
            diff_row(level, &a, &b, 0.1, -0.1, &mut on, &mut off);
            let (rows_a, rows_b) = ([&a[..]; 8], [&b[..]; 8]);
            code_row(level, &rows_a, &rows_b, 0.1, -0.1, &mut code);
            assert!(code.iter().zip(&on).zip(&off).all(|((&c, &n), &f)| c == 8 * (16 * n + f)));
            let (mut lerp, mut h1, mut flags) = (vec![0f32; n], vec![0f32; n], vec![0u64; n.div_ceil(64)]);
            lerp_row(level, &a, &b, 0.3, 0.7, &mut lerp);
            let hi: Vec<f32> = b.iter().map(|v| 5.2 + 0.6 * v).collect();
            let lo: Vec<f32> = a.iter().map(|v| 4.8 + 0.6 * v).collect();
            sample_row(level, &b, &a, 0.4, 0.6, &a, &mut h1, 0.3, 0.7, 5.0, &hi, &lo, &mut flags);
            let mut flagged = Vec::new();
            for_each_bit(&flags, |i| flagged.push(i));
            let want_flagged: Vec<usize> = (0..n)
                .filter(|&i| {
                    let v = (0.3 * a[i] + 0.7 * (0.4 * b[i] + 0.6 * a[i])) + 5.0;
                    v >= hi[i] || v <= lo[i]
                })
                .collect();
            assert!(!want_flagged.is_empty() && want_flagged.len() < n / 2);
            assert_eq!(flagged, want_flagged, "{level:?}");
            lerp.extend(h1);
            let bits: Vec<u32> = lerp.iter().map(|v| v.to_bits()).collect();
            let (a8, b8): (Vec<u8>, Vec<u8>) =
                (a.iter().map(|v| (v * 255.0) as u8).collect(), b.iter().map(|v| (v * 255.0) as u8).collect());
            let (mut on8, mut off8, mut code8, mut mask8) = (vec![0u8; n], vec![0u8; n], vec![0u8; n], vec![0u8; n]);
            diff8_row(level, &a8, &b8, 30, &mut on8, &mut off8);
            mask8_row(level, &a8, &b8, 30, &mut mask8);
            code8_row(level, &[&a8[..]; 8], &[&b8[..]; 8], 30, &mut code8);
            let hist = code_hist(level, &code8);
            assert_eq!(hist[0][8] as usize, on8.iter().filter(|&&v| v == 1).count());
            assert_eq!(hist[1][8] as usize, off8.iter().filter(|&&v| v == 1).count());
            assert!((0..n).all(|i| mask8[i] == on8[i] | (off8[i] << 1) && code8[i] == 8 * (16 * on8[i] + off8[i])));
            let got = (on, off, code, bits, flags, on8, off8);
            match &want {
                None => want = Some(got),
                Some(w) => assert_eq!(w, &got, "{level:?}"),
            }
        }
    }

    #[test]
    fn simd_paint_equals_the_per_pixel_rule() {
        let mut state = 7u64;
        let mut next = || {
            state = crate::rng::splitmix64(state);
            state
        };
        for case in 0..40 {
            let mut tab = [[0u8; 16]; 4];
            for t in tab.iter_mut() {
                for v in t.iter_mut() {
                    *v = (next() % if case % 2 == 0 { 5 } else { 256 }) as u8;
                }
            }
            let paint_of = if case % 3 == 0 {
                Paint::CountMask { r: tab[0], b: tab[1] }
            } else {
                Paint::Accumulate { rank_on: tab[0], rank_off: tab[1], gb: tab[2], rg: tab[3] }
            };
            let code: Vec<u8> = (0..83).map(|_| ((next() % 9) * 16 + next() % 9) as u8).collect();
            let want: Vec<u8> = code.iter().flat_map(|&c| paint_of.pixel(c)).collect();
            for level in levels() {
                let mut out = vec![0u8; 3 * code.len()];
                paint(level, &code, &paint_of, &mut out);
                assert_eq!(out, want, "{level:?} {paint_of:?}");
            }
        }
    }

    #[test]
    fn stream_copy_copies_every_byte_at_any_alignment() {
        let src: Vec<u8> = (0..300).map(|i| (i * 7) as u8).collect();
        for start in 0..17 {
            let mut dst = vec![0u8; 320];
            stream_copy(&mut dst[start..start + 283], &src[..283]);
            assert_eq!(&dst[start..start + 283], &src[..283]);
            assert!(dst[..start].iter().chain(&dst[start + 283..]).all(|&b| b == 0));
        }
    }

    #[test]
    fn set_bytes_are_all_visited_in_order() {
        let mut flags = vec![0u8; 29];
        for i in [0, 7, 8, 20, 28] {
            flags[i] = 1;
        }
        let mut seen = Vec::new();
        for_each_set(&flags, |i| seen.push(i));
        assert_eq!(seen, vec![0, 7, 8, 20, 28]);
        let mut long = vec![0u8; 200];
        long[15] = 4;
        long[63] = 1;
        long[64] = 2;
        long[199] = 9;
        seen.clear();
        for_each_set(&long, |i| seen.push(i));
        assert_eq!(seen, vec![15, 63, 64, 199]);
    }
}
