//! Painting RGB frames from interleaved (ON, OFF) count pairs.
//!
//! Nearly every pixel of a frame holds a few events of each polarity, so its colour comes from a
//! table of ready-made pixels for the pairs below [`PAIR`]; eight pixels at a time are looked up
//! with one AVX2 gather and packed to 24 bytes with one shuffle.

use crate::frames::counts::Counts;
use rayon::prelude::*;

/// Pixels whose ON and OFF counts are both below this are painted from [`PairTable`].
const PAIR: usize = 32;

/// Pixels of every pair with both counts below [`PAIR`], as little-endian `[r, g, b, 0]` words
/// at `on * PAIR + off`.
struct PairTable([u32; PAIR * PAIR]);

impl PairTable {
    fn new(pixel: &impl Fn(u32, u32) -> [u8; 3]) -> Self {
        let mut t = [0u32; PAIR * PAIR];
        for (i, word) in t.iter_mut().enumerate() {
            let [r, g, b] = pixel((i / PAIR) as u32, (i % PAIR) as u32);
            *word = u32::from_le_bytes([r, g, b, 0]);
        }
        PairTable(t)
    }

    /// The pixel of a pair below [`PAIR`], if it is one.
    #[inline]
    fn get(&self, on: usize, off: usize) -> Option<[u8; 3]> {
        ((on | off) < PAIR).then(|| self.colour(on, off))
    }

    #[inline]
    fn colour(&self, on: usize, off: usize) -> [u8; 3] {
        let [r, g, b, _] = self.0[on * PAIR + off].to_le_bytes();
        [r, g, b]
    }
}

/// Fills `out` with one pixel over and over (a memset for the grey backgrounds every frame has).
fn fill_pixels(out: &mut [u8], colour: [u8; 3]) {
    if colour[0] == colour[1] && colour[1] == colour[2] {
        out.fill(colour[0]);
    } else {
        out.chunks_exact_mut(3).for_each(|px| px.copy_from_slice(&colour));
    }
}

/// Writes `pixel(on, off)` for every pixel of `counts` into `out` (3 bytes a pixel), in parallel
/// blocks when asked; pixels whose count wrapped are repainted from their true count.
pub(crate) fn paint(counts: &Counts, out: &mut [u8], parallel: bool, pixel: impl Fn(u32, u32) -> [u8; 3] + Sync) {
    const PIXELS: usize = 16384;
    let table = PairTable::new(&pixel);
    if let Some(keys) = counts.nonzero_keys() {
        // Sparse counts: the background everywhere, then the listed pixels (a pixel with both
        // polarities is listed twice and painted twice, the same way).
        fill_pixels(out, table.colour(0, 0));
        for &key in keys {
            let px = key as usize / 2;
            let (on, off) = (counts.data[2 * px] as usize, counts.data[2 * px + 1] as usize);
            out[3 * px..3 * px + 3].copy_from_slice(&table.get(on, off).unwrap_or_else(|| pixel(on as u32, off as u32)));
        }
    } else {
        let block = |(rgb, pairs): (&mut [u8], &[u16])| paint_block(rgb, pairs, &table, &pixel);
        if parallel {
            out.par_chunks_mut(3 * PIXELS).zip(counts.data.par_chunks(2 * PIXELS)).for_each(block);
        } else {
            block((out, &counts.data));
        }
    }
    for &(key, _) in &counts.wrapped {
        let px = key / 2;
        out[3 * px..3 * px + 3].copy_from_slice(&pixel(counts.on(px), counts.off(px)));
    }
}

fn paint_block(rgb: &mut [u8], pairs: &[u16], table: &PairTable, pixel: &impl Fn(u32, u32) -> [u8; 3]) {
    let done = simd::paint(rgb, pairs, table, pixel);
    paint_scalar(&mut rgb[3 * done..], &pairs[2 * done..], table, pixel);
}

#[inline]
fn paint_scalar(rgb: &mut [u8], pairs: &[u16], table: &PairTable, pixel: &impl Fn(u32, u32) -> [u8; 3]) {
    for (px, pair) in rgb.chunks_exact_mut(3).zip(pairs.chunks_exact(2)) {
        let (on, off) = (pair[0] as usize, pair[1] as usize);
        px.copy_from_slice(&table.get(on, off).unwrap_or_else(|| pixel(on as u32, off as u32)));
    }
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use super::{paint_scalar, PairTable, PAIR};
    use std::arch::x86_64::*;

    /// Paints a leading run of pixels with AVX2 and returns how many; the caller paints the rest.
    pub(super) fn paint(rgb: &mut [u8], pairs: &[u16], table: &PairTable, pixel: &impl Fn(u32, u32) -> [u8; 3]) -> usize {
        if crate::sys::cpu::level() < crate::sys::cpu::Level::Avx2 {
            return 0;
        }
        assert!(rgb.len() / 3 == pairs.len() / 2);
        // SAFETY: AVX2 is present; the loop bounds keep every load and store inside the slices.
        unsafe { paint_avx2(rgb, pairs, table, pixel) }
    }

    #[target_feature(enable = "avx2")]
    unsafe fn paint_avx2(rgb: &mut [u8], pairs: &[u16], table: &PairTable, pixel: &impl Fn(u32, u32) -> [u8; 3]) -> usize {
        let n = pairs.len() / 2;
        let low = _mm256_set1_epi32(0xFFFF);
        // A pair is in the table when neither count has a bit at or above PAIR = 32.
        let big = _mm256_set1_epi32(!((PAIR as u32 - 1) | ((PAIR as u32 - 1) << 16)) as i32);
        // Each 128-bit lane packs its 4 words to 12 bytes; the permute joins the lanes to 24.
        let pack = _mm256_setr_epi8(
            0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1, 0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
        );
        let join = _mm256_setr_epi32(0, 1, 2, 4, 5, 6, 3, 7);
        // Empty pixels take the gather too: real windows mix empty and busy groups of eight at
        // random, and a branch to skip the empty ones mispredicted more than the gather costs.
        let mut px = 0;
        // A group stores 32 bytes for 24, so it needs 3 more pixels of room behind it.
        while px + 11 <= n {
            let v = _mm256_loadu_si256(pairs.as_ptr().add(2 * px) as *const __m256i);
            if _mm256_testz_si256(v, big) == 1 {
                let idx = _mm256_add_epi32(_mm256_slli_epi32::<5>(_mm256_and_si256(v, low)), _mm256_srli_epi32::<16>(v));
                let words = _mm256_i32gather_epi32::<4>(table.0.as_ptr() as *const i32, idx);
                let packed = _mm256_permutevar8x32_epi32(_mm256_shuffle_epi8(words, pack), join);
                _mm256_storeu_si256(rgb.as_mut_ptr().add(3 * px) as *mut __m256i, packed);
            } else {
                paint_scalar(&mut rgb[3 * px..3 * px + 24], &pairs[2 * px..2 * px + 16], table, pixel);
            }
            px += 8;
        }
        px
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod simd {
    use super::PairTable;

    pub(super) fn paint(_: &mut [u8], _: &[u16], _: &PairTable, _: &impl Fn(u32, u32) -> [u8; 3]) -> usize {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pixel that encodes its pair, so any mix-up of pixels or channels shows.
    fn code(on: u32, off: u32) -> [u8; 3] {
        [(on % 251) as u8, (off % 251) as u8, ((on * 7 + off) % 256) as u8]
    }

    #[test]
    fn sparse_counts_paint_like_dense_ones() {
        use crate::events::column::testing::Owned;
        use crate::events::column::Sensor;
        // A non-grey background, pairs past the table, and a pixel past 2^16 events.
        let bright = |on: u32, off: u32| [(on % 200) as u8 + 40, (off % 200) as u8 + 7, ((on * 3 + off) % 256) as u8];
        // 8.4 M keys: up to 65,625 events count sparsely.
        let sensor = Sensor::new(2100, 2000).unwrap();
        let mut ev: Vec<(u16, u16, i64, i8)> =
            (0..30).map(|i| ((i * 37 % 1000) as u16, (i * 11 % 300) as u16, i as i64, (i % 3) as i8 - 1)).collect();
        ev.extend((0..40).map(|i| (5u16, 5u16, i as i64, 1i8))); // past the table
        ev.extend((0..65_536 + 1).map(|i| (999u16, 299u16, i as i64, 0i8)));
        let mut counts = Counts::from_events(&Owned::new(&ev).events(), sensor).unwrap();
        assert!(counts.nonzero_keys().is_some(), "the stream is sparse on this sensor");
        let mut sparse = vec![0u8; 3 * sensor.pixels()];
        paint(&counts, &mut sparse, true, bright);
        counts.forget_sparse();
        let mut dense = vec![0u8; 3 * sensor.pixels()];
        paint(&counts, &mut dense, true, bright);
        assert!(sparse == dense);
        assert_eq!(sparse[3 * (299 * 2100 + 999)..][..3], bright(0, 65_537));
    }

    #[test]
    fn every_pixel_gets_the_colour_of_its_pair_at_any_length() {
        for n in [0usize, 1, 7, 8, 10, 11, 12, 19, 64, 1001] {
            let mut pairs: Vec<u16> = (0..2 * n).map(|i| ((i * 37 + i / 7) % 45) as u16 * if i % 97 == 5 { 900 } else { 1 }).collect();
            pairs[n / 3..n].fill(0); // runs of empty pixels
            let mut rgb = vec![0xAAu8; 3 * n];
            paint_block(&mut rgb, &pairs, &PairTable::new(&code), &code);
            let want: Vec<u8> = pairs.chunks(2).flat_map(|p| code(p[0] as u32, p[1] as u32)).collect();
            assert_eq!(rgb, want, "{n} pixels");
        }
    }
}
