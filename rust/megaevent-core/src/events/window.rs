//! Fixed-duration windows over a time-sorted stream, found by binary search.
//!
//! Window `k` covers `[start + k * stride, start + k * stride + duration)` (half-open). `start`
//! defaults to the first timestamp and `stop` (exclusive) to the last timestamp + 1. A window is
//! *complete* when its end does not pass `stop`; the trailing partial window is dropped unless
//! `keep_partial` is set, so every emitted window spans the same time.

use crate::error::{Error, Result};
use crate::events::column::Column;
use rayon::prelude::*;

#[derive(Clone, Copy, Debug)]
pub struct WindowSpec {
    pub duration_us: i64,
    pub stride_us: i64,
    pub start_us: Option<i64>,
    pub stop_us: Option<i64>,
    pub keep_partial: bool,
}

impl WindowSpec {
    pub fn new(duration_us: i64) -> Self {
        WindowSpec { duration_us, stride_us: duration_us, start_us: None, stop_us: None, keep_partial: false }
    }

    fn check(&self) -> Result<()> {
        if self.duration_us <= 0 || self.stride_us <= 0 {
            return Err(Error::invalid(format!(
                "window duration and stride must be positive, got {} and {} µs",
                self.duration_us, self.stride_us
            )));
        }
        Ok(())
    }
}

/// Most windows one call of [`windows`] lists (1 GiB of them): 9 hours at a 1 ms stride, 19 days
/// at 50 ms. More is a corrupt timestamp far more often than a real request.
pub const MAX_WINDOWS: usize = 1 << 25;

/// One window: event index range `[begin, end)` and time range `[t_start, t_end)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub begin: usize,
    pub end: usize,
    pub t_start: i64,
    pub t_end: i64,
}

/// Errors on the first timestamp that goes backwards. Long columns are checked in parallel
/// slices, each from the last time of the slice before it; the error is the column's first.
pub fn check_sorted(t: &Column) -> Result<()> {
    const SLICE: usize = 1 << 16;
    let first_back = |s: usize| -> Option<(usize, i64, i64)> {
        let (start, end) = (s * SLICE, ((s + 1) * SLICE).min(t.len()));
        let mut prev = if start == 0 { i64::MIN } else { t.get(start - 1) };
        let mut buf = [0i64; crate::events::column::CHUNK];
        let mut at = start;
        while at < end {
            let n = buf.len().min(end - at);
            t.fill(at, &mut buf[..n]);
            for (k, &v) in buf[..n].iter().enumerate() {
                if v < prev {
                    return Some((at + k, v, prev));
                }
                prev = v;
            }
            at += n;
        }
        None
    };
    let slices = t.len().div_ceil(SLICE);
    let found = if slices > 1 { (0..slices).into_par_iter().find_map_first(first_back) } else { (0..slices).find_map(first_back) };
    match found {
        Some((index, v, prev)) => Err(Error::Unsorted { index, t: v, prev_index: index - 1, prev }),
        None => Ok(()),
    }
}

/// For each of `values`, the first index whose timestamp is `>= value` in the sorted column
/// (NumPy's `searchsorted(t, values, side="left")`, without copying a strided column first).
pub fn search_sorted(t: &Column, values: &[i64]) -> Vec<usize> {
    values.iter().map(|&v| lower_bound(t, v, 0)).collect()
}

/// First index whose timestamp is `>= value` in the sorted column.
fn lower_bound(t: &Column, value: i64, lo: usize) -> usize {
    let (mut lo, mut hi) = (lo, t.len());
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if t.get(mid) < value {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

/// Where the windows lie, before any event is searched: window `k` spans
/// `[start + k * stride, start + k * stride + duration)`, its end saturated at `i64::MAX`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Plan {
    start: i128,
    stride: i128,
    duration: i128,
    count: usize,
}

impl Plan {
    /// The windows of a stream whose timestamps run from `range.0` to `range.1` (`None`: a
    /// stream without events, which has windows only when `start_us` and `stop_us` are both given).
    pub fn new(range: Option<(i64, i64)>, spec: WindowSpec) -> Result<Plan> {
        spec.check()?;
        let (duration, stride) = (spec.duration_us as i128, spec.stride_us as i128);
        let (start, stop) = match (range, spec.start_us, spec.stop_us) {
            (_, Some(a), Some(b)) => (a, b),
            (None, _, _) => return Ok(Plan { start: 0, stride, duration, count: 0 }),
            (Some((first, last)), a, b) => (a.unwrap_or(first), b.unwrap_or_else(|| last.saturating_add(1))),
        };
        // Counted in i128 before any window is made: timestamps near the ends of i64 must not wrap,
        // and a corrupt timestamp that stretches the stream must be an error, not an endless loop
        // or an allocation that aborts the process.
        let (start, stop) = (start as i128, stop as i128);
        let count = if spec.keep_partial {
            ((stop - start).max(0) + stride - 1) / stride
        } else if stop - start >= duration {
            (stop - start - duration) / stride + 1
        } else {
            0
        };
        // A fixed bound rather than the allocator's verdict: with overcommit a list of many GB is
        // granted and then filled, so a corrupt timestamp would take the machine's memory.
        match usize::try_from(count) {
            Ok(n) if n <= MAX_WINDOWS => Ok(Plan { start, stride, duration, count: n }),
            _ => Err(Error::invalid(format!(
                "{count} windows of {duration} µs every {stride} µs over [{start}, {stop}) do not fit in memory: one call lists at most \
                 {MAX_WINDOWS} (is a timestamp corrupt? a longer stride or a start/stop range gives fewer)"
            ))),
        }
    }

    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// `(t_start, t_end)` of window `k < len()`; `t_start` fits i64, a partial window's end
    /// saturates.
    pub fn times(&self, k: usize) -> (i64, i64) {
        let t_start = self.start + k as i128 * self.stride;
        (t_start as i64, (t_start + self.duration).min(i64::MAX as i128) as i64)
    }
}

/// The windows of a time-sorted stream (checked: unsorted timestamps are an error).
pub fn windows(t: &Column, spec: WindowSpec) -> Result<Vec<Window>> {
    spec.check()?;
    check_sorted(t)?;
    // Sorted as saturated i64, a uint64 column can only hold a time past i64::MAX at its end.
    if !t.is_empty() && t.get(t.len() - 1) == i64::MAX {
        t.check_times()?;
    }
    let range = (!t.is_empty()).then(|| (t.get(0), t.get(t.len() - 1)));
    let plan = Plan::new(range, spec)?;
    let mut out = Vec::new();
    out.try_reserve_exact(plan.len()).map_err(|_| Error::invalid(format!("{} windows do not fit in memory", plan.len())))?;
    let stop = spec.stop_us.unwrap_or(i64::MAX);
    let mut begin = 0;
    for k in 0..plan.len() {
        let (t_start, t_end) = plan.times(k);
        // Window starts only grow, so each search starts at the last window's first event.
        begin = lower_bound(t, t_start, begin);
        let end = lower_bound(t, t_end.min(stop), begin);
        out.push(Window { begin, end, t_start, t_end });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::column::Dtype;

    fn col(v: &[i64]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_ne_bytes()).collect()
    }

    #[test]
    fn search_sorted_finds_the_first_index_at_or_after_each_value() {
        let bytes = col(&[3, 5, 5, 9]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        assert_eq!(search_sorted(&t, &[i64::MIN, 3, 4, 5, 6, 9, 10, i64::MAX]), vec![0, 0, 1, 1, 3, 3, 4, 4]);
        assert!(search_sorted(&Column::dense(&[], Dtype::I64).unwrap(), &[1]) == vec![0]);
    }

    #[test]
    fn the_plan_of_a_time_range_is_the_rule_of_the_events() {
        let bytes = col(&[3, 10, 49, 50, 99, 120]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        for spec in [
            WindowSpec::new(50),
            WindowSpec { stride_us: 20, keep_partial: true, ..WindowSpec::new(50) },
            WindowSpec { start_us: Some(-7), stop_us: Some(200), ..WindowSpec::new(30) },
        ] {
            let plan = Plan::new(Some((3, 120)), spec).unwrap();
            let want: Vec<_> = windows(&t, spec).unwrap().iter().map(|w| (w.t_start, w.t_end)).collect();
            assert_eq!((0..plan.len()).map(|k| plan.times(k)).collect::<Vec<_>>(), want);
        }
        assert!(Plan::new(None, WindowSpec::new(5)).unwrap().is_empty());
        assert_eq!(Plan::new(None, WindowSpec { start_us: Some(0), stop_us: Some(10), ..WindowSpec::new(5) }).unwrap().len(), 2);
    }

    #[test]
    fn complete_windows_only_by_default() {
        let bytes = col(&[0, 10, 49, 50, 99, 120]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        let w = windows(&t, WindowSpec::new(50)).unwrap();
        // stop = 121: windows [0,50) and [50,100) are complete, [100,150) is not.
        assert_eq!(w.iter().map(|w| (w.begin, w.end)).collect::<Vec<_>>(), vec![(0, 3), (3, 5)]);
        let w = windows(&t, WindowSpec { keep_partial: true, ..WindowSpec::new(50) }).unwrap();
        assert_eq!(w.last().map(|w| (w.begin, w.end, w.t_end)), Some((5, 6, 150)));
    }

    #[test]
    fn uint64_times_past_i64_are_errors_not_saturated() {
        // Both would saturate to i64::MAX and look sorted and equal.
        let bytes: Vec<u8> = [5u64, (1 << 63) + 5, (1 << 63) + 1].iter().flat_map(|x| x.to_ne_bytes()).collect();
        let err = windows(&Column::dense(&bytes, Dtype::U64).unwrap(), WindowSpec::new(20)).unwrap_err();
        assert!(err.to_string().starts_with("t[1] = 9223372036854775813"), "{err}");
        let ok: Vec<u8> = [5u64, 45].iter().flat_map(|x| x.to_ne_bytes()).collect();
        assert_eq!(windows(&Column::dense(&ok, Dtype::U64).unwrap(), WindowSpec::new(20)).unwrap().len(), 2);
    }

    #[test]
    fn overlapping_stride_and_unsorted_input() {
        let bytes = col(&[0, 10, 20, 30]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        let w = windows(&t, WindowSpec { stride_us: 10, ..WindowSpec::new(20) }).unwrap();
        assert_eq!(w.iter().map(|w| (w.begin, w.end)).collect::<Vec<_>>(), vec![(0, 2), (1, 3)]);
        let bytes = col(&[0, 10, 5]);
        let err = windows(&Column::dense(&bytes, Dtype::I64).unwrap(), WindowSpec::new(20)).unwrap_err();
        assert!(matches!(err, Error::Unsorted { index: 2, .. }));
    }

    #[test]
    fn the_first_backward_step_is_found_across_parallel_slices() {
        // Steps back at a slice boundary and inside later slices: the first is reported.
        let mut v: Vec<i64> = (0..300_000).collect();
        v[1 << 16] = 5;
        v[200_000] = -1;
        let bytes = col(&v);
        let err = check_sorted(&Column::dense(&bytes, Dtype::I64).unwrap()).unwrap_err();
        assert!(matches!(err, Error::Unsorted { index: 65536, t: 5, prev: 65535, .. }), "{err}");
        let bytes = col(&(0..300_000).collect::<Vec<i64>>());
        assert!(check_sorted(&Column::dense(&bytes, Dtype::I64).unwrap()).is_ok());
    }

    #[test]
    fn windows_near_the_ends_of_i64_do_not_wrap() {
        let bytes = col(&[i64::MAX - 10, i64::MAX - 1]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        // [MAX - 10, MAX): one complete window of 10, none of 50 000 unless partial ones are kept.
        let w = windows(&t, WindowSpec::new(10)).unwrap();
        assert_eq!(w, vec![Window { begin: 0, end: 2, t_start: i64::MAX - 10, t_end: i64::MAX }]);
        assert!(windows(&t, WindowSpec::new(50_000)).unwrap().is_empty());
        let w = windows(&t, WindowSpec { keep_partial: true, ..WindowSpec::new(50_000) }).unwrap();
        assert_eq!(w, vec![Window { begin: 0, end: 2, t_start: i64::MAX - 10, t_end: i64::MAX }]);
        let bytes = col(&[i64::MIN, i64::MIN + 3]);
        let w = windows(&Column::dense(&bytes, Dtype::I64).unwrap(), WindowSpec::new(2)).unwrap();
        assert_eq!(w.iter().map(|w| (w.begin, w.end, w.t_start)).collect::<Vec<_>>(), vec![(0, 1, i64::MIN), (1, 2, i64::MIN + 2)]);
    }

    #[test]
    fn a_stream_stretched_past_memory_is_an_error() {
        let bytes = col(&[0, 1 << 62]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        let err = windows(&t, WindowSpec::new(50_000)).unwrap_err();
        assert!(err.to_string().contains("do not fit in memory"), "{err}");
        let bytes = col(&[i64::MIN, i64::MAX]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        assert!(windows(&t, WindowSpec { keep_partial: true, ..WindowSpec::new(1) }).is_err());
    }

    #[test]
    fn fuzz_windows_past_the_bound_are_refused_before_any_allocation() {
        // cargo fuzz (target `frames`) found a stream whose windows the allocator grants under
        // overcommit: 2^26 windows (2 GiB) used to be listed, and more up to the machine's memory.
        let bytes = col(&[0, 2 << 26]);
        let t = Column::dense(&bytes, Dtype::I64).unwrap();
        let err = windows(&t, WindowSpec::new(2)).unwrap_err();
        assert!(err.to_string().contains(&format!("at most {MAX_WINDOWS}")), "{err}");
        // The bound is on the count: the same span in longer windows is listed.
        assert_eq!(windows(&t, WindowSpec::new(1 << 20)).unwrap().len(), 128);
    }
}
