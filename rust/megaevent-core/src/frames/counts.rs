//! Per-pixel ON/OFF event counts.

use crate::events::column::{Events, Sensor};
use crate::error::Result;
use crate::sys::os::prefetch_line;
use crate::frames::keys::for_each_keys;
use crate::frames::percentile::{pair_marginals, CountHist};
use crate::frames::pool::Pool;
use rayon::prelude::*;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Streams at least this long on sensors larger than [`PRIVATE_MIN_PIXELS`] are counted in
/// private planes (see [`Counts::count_private`]); shorter ones straight into the counts.
const PRIVATE_MIN_EVENTS: usize = 1 << 18;
const PRIVATE_MIN_PIXELS: usize = 1 << 15;

/// Bytes of private planes a count may hold at once, over all its threads: a count uses fewer
/// threads rather than more memory (one 1280 x 720 plane is 1.8 MB).
const PRIVATE_BUDGET: usize = 64 << 20;

/// At most this many private planes per count: their byte residues, at most 255 each, then sum
/// to at most 65,280 and cannot wrap a u16.
const PRIVATE_MAX_THREADS: usize = 256;

/// Private planes kept between calls (see [`crate::frames::pool`]).
static PRIVATE_PLANES: Pool<u8> = Pool::new(PRIVATE_BUDGET);

/// How many keys ahead the private count asks for its plane's line: the one event in five off
/// the scene's edges lands on a line outside L2, and the prefetch overlaps those misses.
const PREFETCH_KEYS: usize = 16;

/// Keys per step of the merge of private planes: a step's counts (256 KiB) stay in L2 from the
/// sum to the tally of their histograms.
const MERGE_KEYS: usize = 1 << 17;

/// Streams with at most one event per this many keys are counted sparsely: the keys they touch
/// are listed, so the histogram, the paint and the next count's reset visit those keys alone
/// instead of the whole sensor (three passes over 3.7 MB at 1280 x 720).
const SPARSE_KEYS_PER_EVENT: usize = 128;

/// Whether `events` events on `keys` keys make a sparse stream (see [`SPARSE_KEYS_PER_EVENT`]).
pub(crate) fn is_sparse(events: usize, keys: usize) -> bool {
    events.saturating_mul(SPARSE_KEYS_PER_EVENT) <= keys
}

/// Resets a plane to `empty`: only the `listed` keys after a sparse stream, else all of it.
pub(crate) fn reset_keys<T: Copy>(plane: &mut [T], listed: Option<&[u32]>, empty: T) {
    match listed {
        Some(keys) => keys.iter().for_each(|&k| plane[k as usize] = empty),
        None => plane.fill(empty),
    }
}

/// Events per slice of [`over_slices`]: about a tenth of a millisecond of counting, so the
/// threads finish within that of each other.
const SLICE_EVENTS: usize = 1 << 16;

/// `work(&mut part, begin, end)` over slices of a stream of `n` events, dealt out in order to
/// whichever of at most `threads` threads of the pool comes free, each thread working into its
/// own part made by `part()`. Fixed slices would leave one thread idle while the other
/// finishes: a worker woken from sleep joins late, and on shared machines one vCPU often runs
/// slower than another. Gives the parts of the threads that took a slice; an error is the
/// one at the stream's first bad event, whatever the timing, with the event's own index.
fn over_slices<T: Send>(
    n: usize,
    threads: usize,
    part: impl Fn() -> T + Sync,
    work: impl Fn(&mut T, usize, usize) -> Result<()> + Sync,
) -> Result<Vec<T>> {
    let slices = n.div_ceil(SLICE_EVENTS);
    let threads = threads.min(rayon::current_num_threads()).min(slices);
    if threads <= 1 {
        let mut one = part();
        work(&mut one, 0, n)?;
        return Ok(vec![one]);
    }
    let next = AtomicUsize::new(0);
    // The failed slice with the lowest index so far, and its error: a thread takes no slice
    // after it, but every slice before it is still filed, so the error kept is the stream's first.
    let failure: Mutex<Option<(usize, crate::Error)>> = Mutex::new(None);
    let failed_before = |s: usize| failure.lock().unwrap_or_else(|e| e.into_inner()).as_ref().is_some_and(|(k, _)| *k < s);
    let parts: Vec<Option<T>> = (0..threads)
        .into_par_iter()
        .with_max_len(1)
        .map(|_| {
            let mut mine = None;
            loop {
                let s = next.fetch_add(1, Ordering::Relaxed);
                if s >= slices || failed_before(s) {
                    break mine;
                }
                let (begin, end) = (s * SLICE_EVENTS, ((s + 1) * SLICE_EVENTS).min(n));
                if let Err(e) = work(mine.get_or_insert_with(&part), begin, end) {
                    let mut kept = failure.lock().unwrap_or_else(|e| e.into_inner());
                    if kept.as_ref().is_none_or(|(k, _)| s < *k) {
                        *kept = Some((s, offset_index(e, begin)));
                    }
                    break mine;
                }
            }
        })
        .collect();
    match failure.into_inner().unwrap_or_else(|e| e.into_inner()) {
        Some((_, e)) => Err(e),
        None => Ok(parts.into_iter().flatten().collect()),
    }
}

/// ON and OFF counts of every pixel, interleaved (`[2 * pixel]` ON, `[2 * pixel + 1]` OFF) so an
/// event touches one cache line. Counts are kept modulo 2^16, which halves the memory every pass
/// reads; the rare pixel that passes 65,535 events keeps its true count in `wrapped`.
#[derive(Clone, Debug)]
pub struct Counts {
    pub sensor: Sensor,
    pub(crate) data: Vec<u16>,
    /// `(key, true count)` of every key whose count wrapped, sorted by key.
    pub wrapped: Vec<(usize, u32)>,
    /// After a sparse count, every key whose count is not zero, each once; `None` after a dense
    /// count, when any key may be non-zero.
    nonzero: Option<Vec<u32>>,
    /// The ON and OFF histograms of `data` as it stands (counts modulo 2^16), when the count
    /// that wrote it made them: the private-plane count tallies each step while it is in L2,
    /// which spares the histogram a pass over the planes.
    marginals: Option<(CountHist, CountHist)>,
}

impl Counts {
    pub fn zeros(sensor: Sensor) -> Self {
        Counts { sensor, data: vec![0; 2 * sensor.pixels()], wrapped: Vec::new(), nonzero: Some(Vec::new()), marginals: None }
    }

    /// The only keys with a non-zero count, when the last count was sparse.
    pub fn nonzero_keys(&self) -> Option<&[u32]> {
        self.nonzero.as_deref()
    }

    /// Treats the counts as dense, as after a dense count (for tests of the sparse paths).
    #[cfg(test)]
    pub(crate) fn forget_sparse(&mut self) {
        self.nonzero = None;
    }

    /// Counts every event of `events` (over the thread pool for long streams).
    pub fn from_events(events: &Events, sensor: Sensor) -> Result<Self> {
        let mut counts = Counts::zeros(sensor);
        counts.count(events, true)?;
        Ok(counts)
    }

    /// Replaces the counts with those of `events`; stops at the first event off the sensor.
    /// `parallel` lets one long stream use the thread pool (batches leave it off and
    /// parallelise over frames).
    pub fn count(&mut self, events: &Events, parallel: bool) -> Result<()> {
        self.marginals = None;
        if is_sparse(events.len(), self.data.len()) {
            let wraps = self.count_sparse(events);
            self.set_wrapped(wraps?);
            return Ok(());
        }
        self.nonzero = None;
        let wraps = if events.len() >= PRIVATE_MIN_EVENTS && self.sensor.pixels() > PRIVATE_MIN_PIXELS {
            let threads = if parallel { rayon::current_num_threads() } else { 1 };
            self.count_private(events, threads)?
        } else {
            self.count_direct(events)?
        };
        self.set_wrapped(wraps);
        Ok(())
    }

    /// Zeroes the keys the last count touched (or everything, after a dense count), then counts
    /// directly, listing each key as it leaves zero. The list stays exact when counting stops
    /// early at an event off the sensor, so the next count still starts from zeros.
    fn count_sparse(&mut self, events: &Events) -> Result<Vec<usize>> {
        let (data, sensor) = (&mut self.data, self.sensor);
        reset_keys(data, self.nonzero.as_deref(), 0);
        let nonzero = self.nonzero.get_or_insert_with(Vec::new);
        nonzero.clear();
        let mut wraps = Vec::new();
        let counted = for_each_keys(events, sensor, |keys| {
            for &key in keys {
                let c = &mut data[key as usize];
                if *c == 0 {
                    nonzero.push(key);
                }
                bump(c, key as usize, &mut wraps);
            }
        });
        if !wraps.is_empty() {
            // A count that wrapped to zero was listed again when it left zero the second time.
            nonzero.sort_unstable();
            nonzero.dedup();
        }
        counted.map(|()| wraps)
    }

    /// One pass of increments straight into the planes (small sensors and short streams,
    /// whose planes stay in cache).
    fn count_direct(&mut self, events: &Events) -> Result<Vec<usize>> {
        let data = &mut self.data;
        data.fill(0);
        let mut wraps = Vec::new();
        for_each_keys(events, self.sensor, |keys| {
            for &key in keys {
                bump(&mut data[key as usize], key as usize, &mut wraps);
            }
        })?;
        Ok(wraps)
    }

    /// Counting without atomics: each thread counts the slices of the stream it takes (see
    /// [`over_slices`]) into a private u8 plane, noting the keys whose byte wraps; a pass
    /// parallel over steps of keys then sums the planes into the u16 counts, adds 256 per note,
    /// and tallies the histograms while the step is in L2. Bytes rather than u16 halve the
    /// memory the increments scatter over; their wraps are rare outside hot pixels. Measured
    /// here (Zen 3, 2 vCPUs) against filing keys into 128 KiB bands and replaying each band:
    /// 1.4 times as fast for 2 M events on 1280 x 720, 4 times on 346 x 260 (filing into few
    /// bands chains each write on the one before it through the band's cursor).
    fn count_private(&mut self, events: &Events, threads: usize) -> Result<Vec<usize>> {
        let (sensor, keys) = (self.sensor, self.data.len());
        let new_part = || -> (Vec<u8>, Vec<usize>) {
            let mut plane = PRIVATE_PLANES.take();
            plane.resize(keys, 0);
            (plane, Vec::new())
        };
        let threads = threads.min(PRIVATE_BUDGET / keys).clamp(1, PRIVATE_MAX_THREADS);
        let parts = over_slices(events.len(), threads, new_part, |(plane, notes), begin, end| {
            for_each_keys(&events.slice(begin, end), sensor, |chunk| {
                for (i, &k) in chunk.iter().enumerate() {
                    if let Some(&ahead) = chunk.get(i + PREFETCH_KEYS) {
                        prefetch_line(plane.as_ptr().wrapping_add(ahead as usize).cast());
                    }
                    let c = &mut plane[k as usize];
                    *c = c.wrapping_add(1);
                    if *c == 0 {
                        notes.push(k as usize);
                    }
                }
            })
        })?;
        let (planes, notes): (Vec<Vec<u8>>, Vec<Vec<usize>>) = parts.into_iter().unzip();
        let mut notes: Vec<usize> = notes.into_iter().flatten().collect();
        notes.sort_unstable();
        let merge = |(step, out): (usize, &mut [u16])| -> (Vec<usize>, CountHist, CountHist) {
            let base = step * MERGE_KEYS;
            let range = base..base + out.len();
            match planes.as_slice() {
                [a] => out.iter_mut().zip(&a[range]).for_each(|(o, &x)| *o = x as u16),
                [a, b] => out.iter_mut().zip(a[range.clone()].iter().zip(&b[range])).for_each(|(o, (&x, &y))| *o = x as u16 + y as u16),
                _ => {
                    out.fill(0);
                    for plane in &planes {
                        // No overflow: see PRIVATE_MAX_THREADS.
                        out.iter_mut().zip(&plane[range.clone()]).for_each(|(o, &x)| *o += x as u16);
                    }
                }
            }
            let mut wraps = Vec::new();
            let (first, end) = (notes.partition_point(|&k| k < base), base + out.len());
            for &k in notes[first..].iter().take_while(|&&k| k < end) {
                let (sum, wrapped) = out[k - base].overflowing_add(256);
                out[k - base] = sum;
                if wrapped {
                    wraps.push(k);
                }
            }
            let (on, off) = pair_marginals(out);
            (wraps, on, off)
        };
        let steps: Vec<_> = if threads > 1 {
            self.data.par_chunks_mut(MERGE_KEYS).enumerate().map(merge).collect()
        } else {
            self.data.chunks_mut(MERGE_KEYS).enumerate().map(merge).collect()
        };
        PRIVATE_PLANES.give(planes);
        let (mut on, mut off, mut wraps) = (CountHist::new(), CountHist::new(), Vec::new());
        for (step_wraps, step_on, step_off) in steps {
            wraps.extend(step_wraps);
            on.merge(&step_on);
            off.merge(&step_off);
        }
        self.marginals = Some((on, off));
        Ok(wraps)
    }

    /// Zeroes the counts for [`Counts::add`]: counting by hand, as the fused I2E path does
    /// (which may touch any key, so the counts are dense from here on).
    pub(crate) fn clear(&mut self) {
        self.data.fill(0);
        self.marginals = None;
        self.wrapped.clear();
        self.nonzero = None;
    }

    /// Adds `n` events to `key`, noting in `wraps` each time the count passes a multiple of
    /// 2^16; [`Counts::set_wrapped`] turns the notes into true counts. Follows [`Counts::clear`]
    /// (or a fresh `Counts`), which drops the tallied histograms: a reset per call here would sit
    /// in the fused I2E loop.
    #[inline]
    pub(crate) fn add(&mut self, key: usize, n: u32, wraps: &mut Vec<usize>) {
        debug_assert!(self.marginals.is_none(), "Counts::add without Counts::clear");
        let total = self.data[key] as u64 + n as u64;
        self.data[key] = total as u16;
        for _ in 0..total >> 16 {
            wraps.push(key);
        }
    }

    /// Records the true count of every key that wrapped (`wraps` holds a key once per wrap).
    pub(crate) fn set_wrapped(&mut self, mut wraps: Vec<usize>) {
        self.wrapped.clear();
        wraps.sort_unstable();
        for run in wraps.chunk_by(|a, b| a == b) {
            let key = run[0];
            self.wrapped.push((key, self.data[key] as u32 + ((run.len() as u32) << 16)));
        }
    }

    /// The count of `key` (`2 * pixel + is_off`).
    pub fn get(&self, key: usize) -> u32 {
        match self.wrapped.binary_search_by_key(&key, |w| w.0) {
            Ok(i) => self.wrapped[i].1,
            Err(_) => self.data[key] as u32,
        }
    }

    pub fn on(&self, pixel: usize) -> u32 {
        self.get(2 * pixel)
    }

    pub fn off(&self, pixel: usize) -> u32 {
        self.get(2 * pixel + 1)
    }

    /// Histograms of the non-zero ON and OFF counts.
    pub fn hists(&self, parallel: bool) -> (CountHist, CountHist) {
        let (mut on, mut off) = match (&self.marginals, &self.nonzero) {
            (Some(tallied), _) => tallied.clone(),
            (None, Some(keys)) => {
                let (mut on, mut off) = (CountHist::new(), CountHist::new());
                for &k in keys {
                    if k % 2 == 0 { &mut on } else { &mut off }.add(self.data[k as usize] as u32);
                }
                (on, off)
            }
            (None, None) if parallel => self
                .data
                .par_chunks(2 * 65536)
                .map(pair_marginals)
                .reduce_with(|(mut on, mut off), (b_on, b_off)| {
                    on.merge(&b_on);
                    off.merge(&b_off);
                    (on, off)
                })
                .expect("a sensor has at least one pixel"),
            (None, None) => pair_marginals(&self.data),
        };
        for &(key, count) in &self.wrapped {
            let hist = if key % 2 == 0 { &mut on } else { &mut off };
            hist.remove(self.data[key] as u32);
            hist.add(count);
        }
        (on, off)
    }
}

/// Increments a count modulo 2^16, noting `key` when it wraps (a branch that is never taken
/// outside hot pixels, so it predicts perfectly).
#[inline(always)]
fn bump(c: &mut u16, key: usize, wraps: &mut Vec<usize>) {
    *c = c.wrapping_add(1);
    if *c == 0 {
        wraps.push(key);
    }
}

/// Re-bases the event index of an out-of-bounds error found in a slice of the stream.
pub(crate) fn offset_index(e: crate::Error, offset: usize) -> crate::Error {
    match e {
        crate::Error::OutOfBounds { index, x, y, width, height } => {
            crate::Error::OutOfBounds { index: index + offset, x, y, width, height }
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::column::testing::Owned;
    use crate::events::column::{Column, Dtype};

    #[test]
    fn counts_split_by_polarity_sign() {
        let ev = Owned::new(&[(1, 0, 0, 1), (1, 0, 1, 0), (1, 0, 2, -1), (0, 1, 3, 1), (1, 0, 4, 1)]);
        let c = Counts::from_events(&ev.events(), Sensor::new(2, 2).unwrap()).unwrap();
        assert_eq!((c.on(1), c.off(1), c.on(2), c.off(2)), (2, 2, 1, 0));
    }

    fn serial_counts(ev: &[(u16, u16, i64, i8)], sensor: Sensor) -> Vec<u32> {
        let mut want = vec![0u32; 2 * sensor.pixels()];
        for e in ev {
            want[2 * (e.1 as usize * sensor.width + e.0 as usize) + (e.3 <= 0) as usize] += 1;
        }
        want
    }

    #[test]
    fn private_plane_counts_equal_plain_counts_for_any_thread_count() {
        let n = PRIVATE_MIN_EVENTS * 3 + 17;
        let sensor = Sensor::new(311, 171).unwrap();
        let mut ev: Vec<_> = (0..n).map(|i| ((i * 7 % 311) as u16, (i * 13 % 171) as u16, i as i64, (i % 3) as i8)).collect();
        // Pixels whose bytes wrap within a slice, and pixels whose residues in two planes sum
        // past 255 (200 events in every slice): the merge must carry both into the u16 counts.
        for (i, e) in ev.iter_mut().enumerate() {
            match i % SLICE_EVENTS {
                0..700 => (e.0, e.1, e.3) = (5, 9, 1),
                700..900 => (e.0, e.1, e.3) = (6, 9, 0),
                _ => {}
            }
        }
        let owned = Owned::new(&ev);
        let want = serial_counts(&ev, sensor);
        assert!(want[2 * (9 * 311 + 5)] > 5 * 256 && !want[2 * (9 * 311 + 6) + 1].is_multiple_of(256));
        for threads in [1, 2, 3] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            for _ in 0..3 {
                let got = pool.install(|| Counts::from_events(&owned.events(), sensor)).unwrap();
                assert_eq!((0..want.len()).map(|k| got.get(k)).collect::<Vec<_>>(), want, "{threads} threads");
                assert_hists_match(&got, &want);
            }
        }
    }

    /// The histograms `counts.hists` gives (tallied step by step on the private-plane path)
    /// against those of the true counts `want`, at every rank that matters.
    fn assert_hists_match(counts: &Counts, want: &[u32]) {
        let (mut on, mut off) = counts.hists(false);
        let (mut want_on, mut want_off) = (CountHist::new(), CountHist::new());
        want_on.extend(want.iter().step_by(2).copied());
        want_off.extend(want.iter().skip(1).step_by(2).copied());
        assert_eq!((on.len(), off.len(), on.max(), off.max()), (want_on.len(), want_off.len(), want_on.max(), want_off.max()));
        for q in [0.0, 10.0, 50.0, 99.0, 100.0] {
            assert_eq!((on.percentile(q), off.percentile(q)), (want_on.percentile(q), want_off.percentile(q)), "q = {q}");
        }
    }

    #[test]
    fn counts_past_u16_keep_their_true_value_on_every_path() {
        // A hot pixel with 3 * 65536 + 5 ON events among others, on sensors small and large
        // enough for the direct and for the private-plane count.
        for (w, h) in [(4usize, 4usize), (200, 100), (300, 200)] {
            let sensor = Sensor::new(w, h).unwrap();
            let hot = 3 * 65536 + 5;
            let mut ev: Vec<_> = (0..hot).map(|i| (1u16, 1u16, i as i64, 1i8)).collect();
            ev.extend((0..70_000).map(|i| ((i % w) as u16, 0u16, i as i64, 0i8)));
            let owned = Owned::new(&ev);
            let c = Counts::from_events(&owned.events(), sensor).unwrap();
            let want = serial_counts(&ev, sensor);
            assert_eq!((0..want.len()).map(|k| c.get(k)).collect::<Vec<_>>(), want, "{w}x{h}");
            let (on, _) = c.hists(false);
            assert_eq!((on.len(), on.max()), (1, hot as u32));
            assert_hists_match(&c, &want);
        }
    }

    #[test]
    fn one_counts_reused_for_sparse_and_dense_streams_stays_exact() {
        // Sparse counts reset only the keys they listed, so each stream must still see zeros
        // wherever it has no event, whatever was counted before (including a stream that stopped
        // at an event off the sensor, and a hot pixel that wraps past 2^16 while sparse). The
        // sensor's 8.4 M keys count up to 65,625 events sparsely: room for one pixel to wrap.
        let sensor = Sensor::new(2100, 2000).unwrap();
        let stream = |n: usize, step: usize, off: i8| -> Vec<(u16, u16, i64, i8)> {
            (0..n).map(|i| ((i * step % 2100) as u16, (i * 7 % 2000) as u16, i as i64, (i % 2) as i8 - off)).collect()
        };
        let mut hot = stream(80, 13, 0);
        hot.extend((0..65536 + 5).map(|i| (17u16, 3u16, i as i64, 1i8)));
        let mut bad = stream(5000, 3, 1);
        bad[4000].0 = 5000;
        let streams = [stream(400_000, 1, 0), stream(3000, 29, 1), hot, bad, stream(1000, 31, 0), stream(200_000, 3, 1), stream(10, 1, 0)];
        let mut c = Counts::zeros(sensor);
        for (i, ev) in streams.iter().enumerate() {
            let owned = Owned::new(ev);
            if i == 3 {
                assert!(c.count(&owned.events(), true).is_err());
                continue;
            }
            c.count(&owned.events(), true).unwrap();
            let want = serial_counts(ev, sensor);
            assert_eq!((0..want.len()).map(|k| c.get(k)).collect::<Vec<_>>(), want, "stream {i}");
            assert_eq!(c.nonzero_keys().is_some(), ev.len() * SPARSE_KEYS_PER_EVENT <= want.len(), "stream {i}");
            if let Some(keys) = c.nonzero_keys() {
                let mut listed = keys.to_vec();
                listed.sort_unstable();
                let truth: Vec<u32> = (0..want.len() as u32).filter(|&k| want[k as usize] > 0).collect();
                assert_eq!(listed, truth, "stream {i} lists each non-zero key once");
            }
            let (on, off) = c.hists(false);
            let mut dense = c.clone();
            dense.forget_sparse();
            let (d_on, d_off) = dense.hists(false);
            assert_eq!((on.len(), on.max(), off.len(), off.max()), (d_on.len(), d_on.max(), d_off.len(), d_off.max()), "stream {i}");
        }
    }

    #[test]
    fn counts_added_by_hand_keep_their_true_value_past_u16() {
        let mut c = Counts::zeros(Sensor::new(3, 2).unwrap());
        c.data[4] = 9; // cleared below
        c.clear();
        let mut wraps = Vec::new();
        for _ in 0..50 {
            c.add(3, 3001, &mut wraps); // 150,050: wraps twice, on adds of more than one
        }
        c.add(5, 200_000, &mut wraps); // one add past three multiples of 2^16
        c.add(0, 1, &mut wraps);
        c.set_wrapped(wraps);
        assert_eq!((0..12).map(|k| c.get(k)).collect::<Vec<_>>(), [1, 0, 0, 150_050, 0, 200_000, 0, 0, 0, 0, 0, 0]);
    }

    #[test]
    fn every_field_type_gives_the_same_keys() {
        let ev: Vec<(u16, u16, i64, i8)> = (0..3000).map(|i| ((i * 7 % 29) as u16, (i * 5 % 13) as u16, 0, (i % 3) as i8 - 1)).collect();
        let sensor = Sensor::new(29, 13).unwrap();
        let want = serial_counts(&ev, sensor);
        for (cd, pd) in [
            (Dtype::U8, Dtype::Bool),
            (Dtype::I16, Dtype::I8),
            (Dtype::U32, Dtype::I64),
            (Dtype::I64, Dtype::I32),
            (Dtype::U64, Dtype::U16),
        ] {
            let enc = |v: i64, d: Dtype| -> Vec<u8> {
                let b = v.to_ne_bytes();
                if cfg!(target_endian = "little") {
                    b[..d.size()].to_vec()
                } else {
                    b[8 - d.size()..].to_vec()
                }
            };
            let pol = |p: i8| {
                if matches!(pd, Dtype::Bool | Dtype::U16) {
                    (p > 0) as i64
                } else {
                    p as i64
                }
            };
            let x: Vec<u8> = ev.iter().flat_map(|e| enc(e.0 as i64, cd)).collect();
            let y: Vec<u8> = ev.iter().flat_map(|e| enc(e.1 as i64, cd)).collect();
            let p: Vec<u8> = ev.iter().flat_map(|e| enc(pol(e.3), pd)).collect();
            let events =
                Events::new(Column::dense(&x, cd).unwrap(), Column::dense(&y, cd).unwrap(), None, Column::dense(&p, pd).unwrap()).unwrap();
            let c = Counts::from_events(&events, sensor).unwrap();
            assert_eq!((0..want.len()).map(|k| c.get(k)).collect::<Vec<_>>(), want, "{cd:?} {pd:?}");
        }
    }

    #[test]
    fn out_of_bounds_error_names_the_first_bad_event_for_any_thread_count() {
        // A bad event near the end of every slice of the private-plane pass but the first (and
        // on the direct path of the small sensor), so threads fail side by side, each late in
        // its slice: whichever fails first, the error is the stream's first bad event.
        let n = SLICE_EVENTS * 12 + 5;
        let first = 2 * SLICE_EVENTS - 50;
        for (w, bad) in [(4u16, 9u16), (400, 400)] {
            let mut ev: Vec<_> = (0..n).map(|i| ((i % w as usize) as u16, (i % 300) as u16, i as i64, 1i8)).collect();
            for at in (first..n).step_by(SLICE_EVENTS) {
                ev[at].0 = bad;
            }
            let owned = Owned::new(&ev);
            for threads in [1, 2, 3, 8] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let err = pool.install(|| Counts::from_events(&owned.events(), Sensor::new(w as usize, 300).unwrap())).unwrap_err();
                assert!(
                    matches!(err, crate::Error::OutOfBounds { index, x, .. } if index == first && x == bad as i64),
                    "{threads} threads: {err}"
                );
            }
        }
    }
}
