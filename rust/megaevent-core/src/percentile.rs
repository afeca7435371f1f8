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
    fn pair_hist_planes_equal_one_by_one_adds() {
        let mut data: Vec<u16> = (0..5002u16).map(|i| (i % 13) * (1 + (i % 97 == 0) as u16 * 400)).collect();
        data[1000..1400].fill(0); // empty runs are skipped, not lost
        (data[2000], data[2001], data[2002]) = (31, 31, 32); // both sides of the table's edge
        let (mut on, mut off) = PairHist::of(&data).planes();
        let mut want_on = hist(&data.iter().step_by(2).map(|&c| c as u32).collect::<Vec<_>>());
        let mut want_off = hist(&data.iter().skip(1).step_by(2).map(|&c| c as u32).collect::<Vec<_>>());
        for q in [0.0, 37.5, 90.0, 99.0, 100.0] {
            assert_eq!(on.percentile(q), want_on.percentile(q));
            assert_eq!(off.percentile(q), want_off.percentile(q));
        }
        assert_eq!((on.len(), off.len(), on.max(), off.max()), (want_on.len(), want_off.len(), want_on.max(), want_off.max()));
        let mut halves = PairHist::of(&data[..2000]);
        halves.merge(&PairHist::of(&data[2000..]));
        let (mut on2, _) = halves.planes();
        assert_eq!(on2.percentile(99.0), want_on.percentile(99.0));
    }

    #[test]
    fn hot_pixels_beyond_the_histogram_are_ranked() {
        let got = hist(&[1, 5_000_000, 9000, 2]).percentile(90.0).unwrap();
        // sorted [1, 2, 9000, 5e6]; vi = 2.7 -> 9000 + 0.7 * (5e6 - 9000)
        let want = 5_000_000.0 - (5_000_000.0 - 9000.0) * (1.0 - (3.0f64 * 0.9 - 2.0));
        assert_eq!(got, want);
    }
}

/// Pairs with both counts below this are tallied in [`PairHist`]'s table (and painted from a
/// table of ready-made pixels); the rest are kept aside.
pub const PAIR: usize = 32;

/// Tally lanes of [`PairHist::of`]: as many as pixels in one vector step, so a run of equal
/// pairs (the empty background) increments each lane's bin once a step. 32 KiB, inside L1d.
const LANES: usize = 8;
type Lanes = [[u32; PAIR * PAIR]; LANES];

/// Joint histogram of the (ON, OFF) count pairs of interleaved planes: one tally per pixel
/// instead of one per polarity, and the table index is the one painting looks up.
#[derive(Clone, Debug)]
pub struct PairHist {
    bins: Vec<u64>,
    /// Pairs with a count of `PAIR` or more.
    big: Vec<(u32, u32)>,
}

impl PairHist {
    /// Tallies every pixel of `data` (`[on, off]` pairs); bin 0 (empty pixels) is left out of the
    /// planes. Alternating lanes keep runs of equal pairs from waiting on each other's increments.
    pub fn of(data: &[u16]) -> Self {
        let mut lanes = [[0u32; PAIR * PAIR]; LANES];
        let mut big = Vec::new();
        let done = simd::tally(data, &mut lanes, &mut big);
        let mut groups = data[2 * done..].chunks_exact(2 * LANES);
        let mut tally = |lane: &mut [u32; PAIR * PAIR], on: u16, off: u16| {
            if ((on | off) as usize) < PAIR {
                lane[on as usize * PAIR + off as usize] += 1;
            } else {
                big.push((on as u32, off as u32));
            }
        };
        for g in &mut groups {
            for (k, lane) in lanes.iter_mut().enumerate() {
                tally(lane, g[2 * k], g[2 * k + 1]);
            }
        }
        for pair in groups.remainder().chunks_exact(2) {
            tally(&mut lanes[0], pair[0], pair[1]);
        }
        let bins = (0..PAIR * PAIR).map(|i| lanes.iter().map(|l| l[i] as u64).sum()).collect();
        PairHist { bins, big }
    }

    pub fn merge(&mut self, other: &PairHist) {
        for (a, b) in self.bins.iter_mut().zip(&other.bins) {
            *a += b;
        }
        self.big.extend_from_slice(&other.big);
    }

    /// The histograms of the non-zero ON and of the non-zero OFF counts.
    pub fn planes(&self) -> (CountHist, CountHist) {
        let (mut on, mut off) = (CountHist::new(), CountHist::new());
        on.small.resize(PAIR, 0);
        off.small.resize(PAIR, 0);
        for (i, &k) in self.bins.iter().enumerate() {
            on.small[i / PAIR] += k;
            off.small[i % PAIR] += k;
        }
        (on.small[0], off.small[0]) = (0, 0);
        on.n = on.small.iter().sum();
        off.n = off.small.iter().sum();
        for &(a, b) in &self.big {
            on.add(a);
            off.add(b);
        }
        (on, off)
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
}

/// Table indices of eight pixels at a time (AVX2). Eight empty pixels are one test and one
/// tally: empty runs are long in real windows (a quarter of a DAVIS window's pixels have events),
/// so the branch predicts well, where per-pixel skipping in scalar code did not.
#[cfg(target_arch = "x86_64")]
mod simd {
    use super::{Lanes, LANES, PAIR};
    use std::arch::x86_64::*;

    /// Tallies a leading run of the pixels of `data` and returns how many; pairs off the table
    /// go to `big`.
    pub(super) fn tally(data: &[u16], lanes: &mut Lanes, big: &mut Vec<(u32, u32)>) -> usize {
        if !std::arch::is_x86_feature_detected!("avx2") {
            return 0;
        }
        // SAFETY: AVX2 is present; loads stay inside `data` by the loop bound.
        unsafe { tally_avx2(data, lanes, big) }
    }

    #[target_feature(enable = "avx2")]
    unsafe fn tally_avx2(data: &[u16], lanes: &mut Lanes, big: &mut Vec<(u32, u32)>) -> usize {
        let low = _mm256_set1_epi32(0xFFFF);
        let off_table = _mm256_set1_epi32(!((PAIR as u32 - 1) | ((PAIR as u32 - 1) << 16)) as i32);
        let mut idx = [0u32; 8];
        let mut px = 0;
        while px + 8 <= data.len() / 2 {
            let v = _mm256_loadu_si256(data.as_ptr().add(2 * px) as *const __m256i);
            if _mm256_testz_si256(v, v) == 1 {
                lanes[0][0] += 8;
            } else if _mm256_testz_si256(v, off_table) == 1 {
                let i = _mm256_add_epi32(_mm256_slli_epi32::<5>(_mm256_and_si256(v, low)), _mm256_srli_epi32::<16>(v));
                _mm256_storeu_si256(idx.as_mut_ptr() as *mut __m256i, i);
                for (k, &i) in idx.iter().enumerate() {
                    // Every index is below PAIR * PAIR; the mask says so to the compiler.
                    lanes[k % LANES][i as usize & (PAIR * PAIR - 1)] += 1;
                }
            } else {
                for pair in data[2 * px..2 * px + 16].chunks_exact(2) {
                    let (on, off) = (pair[0] as usize, pair[1] as usize);
                    if (on | off) < PAIR {
                        lanes[0][on * PAIR + off] += 1;
                    } else {
                        big.push((on as u32, off as u32));
                    }
                }
            }
            px += 8;
        }
        px
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod simd {
    use super::Lanes;

    pub(super) fn tally(_: &[u16], _: &mut Lanes, _: &mut Vec<(u32, u32)>) -> usize {
        0
    }
}
