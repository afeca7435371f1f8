//! NumPy's default (`linear`) percentile of the non-zero counts of a plane, computed exactly.
//!
//! Counts are small integers, so a counting pass replaces NumPy's sort: the k-th smallest value
//! is found by walking a histogram. Counts beyond [`SMALL`] (hot pixels) are kept aside and
//! sorted, so a single pixel with millions of events does not blow up the histogram.

/// Counts below this go into the histogram, larger ones into a sorted side list.
const SMALL: usize = 4096;

/// Multiset of the non-zero counts of one or more planes.
#[derive(Default, Clone, Debug)]
pub struct CountHist {
    small: Vec<u64>,
    big: Vec<u32>,
    n: u64,
}

impl CountHist {
    pub fn new() -> Self {
        CountHist::default()
    }

    #[inline]
    pub fn add(&mut self, c: u32) {
        if c == 0 {
            return;
        }
        self.n += 1;
        let c = c as usize;
        if c < SMALL {
            if c >= self.small.len() {
                self.small.resize(c + 1, 0);
            }
            self.small[c] += 1;
        } else {
            self.big.push(c as u32);
        }
    }

    /// Takes one occurrence of `c` back out (no-op for 0); `c` must have been added.
    pub fn remove(&mut self, c: u32) {
        if c == 0 {
            return;
        }
        self.n -= 1;
        if (c as usize) < SMALL {
            self.small[c as usize] -= 1;
        } else if let Some(i) = self.big.iter().position(|&b| b == c) {
            self.big.swap_remove(i);
        }
    }

    pub fn extend(&mut self, counts: impl IntoIterator<Item = u32>) {
        for c in counts {
            self.add(c);
        }
    }

    /// Number of non-zero counts seen.
    pub fn len(&self) -> u64 {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Largest count seen (0 when empty).
    pub fn max(&self) -> u32 {
        if let Some(m) = self.big.iter().max() {
            return *m;
        }
        self.small.iter().rposition(|&k| k > 0).unwrap_or(0) as u32
    }

    /// The k-th smallest (0-based) of `k_lo` and `k_lo + 1` at once; both must be < len.
    fn two_ranks(&mut self, k_lo: u64, k_hi: u64) -> (u32, u32) {
        let mut found = [None, None];
        let mut seen = 0u64;
        for (value, &count) in self.small.iter().enumerate() {
            if count == 0 {
                continue;
            }
            seen += count;
            for (slot, k) in found.iter_mut().zip([k_lo, k_hi]) {
                if slot.is_none() && k < seen {
                    *slot = Some(value as u32);
                }
            }
            if found[1].is_some() {
                break;
            }
        }
        if found[1].is_none() {
            self.big.sort_unstable();
        }
        let pick = |slot: Option<u32>, k: u64| slot.unwrap_or_else(|| self.big[(k - seen) as usize]);
        (pick(found[0], k_lo), pick(found[1], k_hi))
    }

    /// `np.percentile(nonzero_counts, q)` with the default `linear` method, bit for bit;
    /// `None` when there is no non-zero count.
    pub fn percentile(&mut self, q: f64) -> Option<f64> {
        if self.n == 0 {
            return None;
        }
        let n = self.n;
        // NumPy: virtual index (n - 1) * q / 100, neighbours floor and floor + 1 clipped to the end.
        let vi = (n as f64 - 1.0) * (q / 100.0);
        let (lo, hi) = if vi >= (n - 1) as f64 {
            (n - 1, n - 1)
        } else {
            let f = vi.floor() as u64;
            (f, f + 1)
        };
        let gamma = if vi >= (n - 1) as f64 { 0.0 } else { vi - vi.floor() };
        let (a, b) = self.two_ranks(lo, hi);
        Some(lerp(a as f64, b as f64, gamma))
    }
}

/// NumPy's `_lerp`: the two-sided form that is exact at both ends.
#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    let diff = b - a;
    if t >= 0.5 {
        b - diff * (1.0 - t)
    } else {
        a + diff * t
    }
}

/// Threshold of one plane by the rule of the accumulate frame: the percentile of the non-zero
/// counts, or the plane's maximum when that is not positive; `None` when the plane is empty.
pub fn plane_threshold(hist: &mut CountHist, q: f64) -> Option<f64> {
    let thr = hist.percentile(q)?;
    Some(if thr > 0.0 { thr } else { hist.max() as f64 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hist(values: &[u32]) -> CountHist {
        let mut h = CountHist::new();
        h.extend(values.iter().copied());
        h
    }

    #[test]
    fn zeros_are_ignored_and_empty_gives_none() {
        assert_eq!(hist(&[0, 0]).percentile(99.0), None);
        assert_eq!(hist(&[0, 7, 0]).percentile(50.0), Some(7.0));
    }

    #[test]
    fn linear_interpolation_matches_hand_values() {
        // np.percentile([1, 2, 3, 4], 99) = 3.97 ; [1, 10] at 50 = 5.5
        let got = hist(&[4, 1, 3, 2]).percentile(99.0).unwrap();
        assert!((got - 3.97).abs() < 1e-12, "{got}");
        assert_eq!(hist(&[10, 1]).percentile(50.0), Some(5.5));
        assert_eq!(hist(&[10, 1]).percentile(100.0), Some(10.0));
        assert_eq!(hist(&[10, 1]).percentile(0.0), Some(1.0));
    }

    #[test]
    fn pair_marginals_equal_one_by_one_adds() {
        let mut data: Vec<u16> = (0..5002u16).map(|i| (i % 13) * (1 + (i % 97 == 0) as u16 * 400)).collect();
        data[1000..1400].fill(0); // empty runs
        (data[2000], data[2001], data[2002]) = (7, 8, 7); // both sides of the vector path's edge
        check_marginals(&data);
        // More steps of all-small counts than a u16 lane can hold before a flush.
        let long: Vec<u16> = (0..2 * 600_000u32).map(|i| [1u16, 7, 3, 0][i as usize % 4]).collect();
        check_marginals(&long);
    }

    fn check_marginals(data: &[u16]) {
        let (mut on, mut off) = pair_marginals(data);
        let mut want_on = hist(&data.iter().step_by(2).map(|&c| c as u32).collect::<Vec<_>>());
        let mut want_off = hist(&data.iter().skip(1).step_by(2).map(|&c| c as u32).collect::<Vec<_>>());
        for q in [0.0, 37.5, 90.0, 99.0, 100.0] {
            assert_eq!(on.percentile(q), want_on.percentile(q));
            assert_eq!(off.percentile(q), want_off.percentile(q));
        }
        assert_eq!((on.len(), off.len(), on.max(), off.max()), (want_on.len(), want_off.len(), want_on.max(), want_off.max()));
        let (small_on, small_off) = (on.small.iter().sum::<u64>(), off.small.iter().sum::<u64>());
        assert_eq!((small_on + on.big.len() as u64, small_off + off.big.len() as u64), (want_on.len(), want_off.len()));
        let half = (data.len() / 2) & !1;
        let (mut a, _) = pair_marginals(&data[..half]);
        a.merge(&pair_marginals(&data[half..]).0);
        assert_eq!(a.percentile(99.0), want_on.percentile(99.0));
    }

    #[test]
    fn hot_pixels_beyond_the_histogram_are_ranked() {
        let got = hist(&[1, 5_000_000, 9000, 2]).percentile(90.0).unwrap();
        // sorted [1, 2, 9000, 5e6]; vi = 2.7 -> 9000 + 0.7 * (5e6 - 9000)
        let want = 5_000_000.0 - (5_000_000.0 - 9000.0) * (1.0 - (3.0f64 * 0.9 - 2.0));
        assert_eq!(got, want);
    }
}

/// The histograms of the non-zero ON and of the non-zero OFF counts of interleaved
/// `[on, off]` planes.
pub fn pair_marginals(data: &[u16]) -> (CountHist, CountHist) {
    let (mut on, mut off) = (CountHist::new(), CountHist::new());
    let done = simd::tally(data, &mut on, &mut off);
    tally_scalar(&data[done..], &mut on, &mut off);
    (on, off)
}

fn tally_scalar(pairs: &[u16], on: &mut CountHist, off: &mut CountHist) {
    for pair in pairs.chunks_exact(2) {
        on.add(pair[0] as u32);
        off.add(pair[1] as u32);
    }
}

impl CountHist {
    /// Adds every count of `other` (used to combine per-thread histograms).
    pub fn merge(&mut self, other: &CountHist) {
        if other.small.len() > self.small.len() {
            self.small.resize(other.small.len(), 0);
        }
        for (a, b) in self.small.iter_mut().zip(&other.small) {
            *a += b;
        }
        self.big.extend_from_slice(&other.big);
        self.n += other.n;
    }

    /// Adds `times` occurrences of the small non-zero count `c`.
    fn add_times(&mut self, c: usize, times: u64) {
        debug_assert!((1..SMALL).contains(&c));
        if c >= self.small.len() {
            self.small.resize(c + 1, 0);
        }
        self.small[c] += times;
        self.n += times;
    }
}

/// Counts 1 to [`simd::VECTOR_MAX`] tallied sixteen at a time (AVX2): one counter vector per
/// count value, bumped by a compare, with no branch per pixel. Real windows mix empty and busy
/// pixels at random, so a per-group "all empty" test mispredicts more than it saves
/// (`benches/NOTES.md`).
#[cfg(target_arch = "x86_64")]
mod simd {
    use super::CountHist;
    use std::arch::x86_64::*;

    /// Groups whose counts are all at most this take the vector path, others the scalar one.
    pub(super) const VECTOR_MAX: usize = 7;

    /// Tallies a leading run of `data` (a multiple of 16 values) and returns its length.
    pub(super) fn tally(data: &[u16], on: &mut CountHist, off: &mut CountHist) -> usize {
        if crate::sys::cpu::level() < crate::sys::cpu::Level::Avx2 {
            return 0;
        }
        // SAFETY: the level is at most what the CPU has, so AVX2 is present.
        unsafe { tally_avx2(data, on, off) }
    }

    #[target_feature(enable = "avx2")]
    unsafe fn tally_avx2(data: &[u16], on: &mut CountHist, off: &mut CountHist) -> usize {
        let zero = _mm256_setzero_si256();
        let above = _mm256_set1_epi16(!(VECTOR_MAX as i16));
        let values: [__m256i; VECTOR_MAX] = std::array::from_fn(|v| _mm256_set1_epi16(v as i16 + 1));
        let end = data.len() / 16 * 16;
        // Groups holding a count above VECTOR_MAX, recorded without a branch (the loop makes no
        // call, so the counters stay in registers) and finished afterwards.
        let mut big: Vec<u32> = Vec::with_capacity(end / 16);
        let slots = big.as_mut_ptr();
        let mut n_big = 0;
        // A u16 lane gains at most one per step: flush after each block of 65,535 steps.
        for (b, block) in data[..end].chunks(16 * u16::MAX as usize).enumerate() {
            let mut acc = [zero; VECTOR_MAX];
            for (g, group) in block.chunks_exact(16).enumerate() {
                // SAFETY: `group` holds 16 u16 values.
                let x = _mm256_loadu_si256(group.as_ptr() as *const __m256i);
                for (a, v) in acc.iter_mut().zip(&values) {
                    *a = _mm256_sub_epi16(*a, _mm256_cmpeq_epi16(x, *v));
                }
                // SAFETY: n_big <= the group's index < end / 16, the capacity.
                slots.add(n_big).write((b * u16::MAX as usize + g) as u32);
                n_big += (_mm256_testz_si256(x, above) == 0) as usize;
            }
            // Even lanes hold ON counts, odd lanes OFF counts.
            for (v, a) in acc.iter().enumerate() {
                let mut lanes = [0u16; 16];
                _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, *a);
                let (even, odd) = lanes.chunks_exact(2).fold((0u64, 0u64), |(e, o), l| (e + l[0] as u64, o + l[1] as u64));
                on.add_times(v + 1, even);
                off.add_times(v + 1, odd);
            }
        }
        // SAFETY: the first `n_big` slots were written above.
        big.set_len(n_big);
        for &g in &big {
            for pair in data[16 * g as usize..16 * g as usize + 16].chunks_exact(2) {
                let wide = |c: u16| if c as usize > VECTOR_MAX { c as u32 } else { 0 };
                on.add(wide(pair[0]));
                off.add(wide(pair[1]));
            }
        }
        end
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod simd {
    use super::CountHist;

    pub(super) fn tally(_: &[u16], _: &mut CountHist, _: &mut CountHist) -> usize {
        0
    }
}
