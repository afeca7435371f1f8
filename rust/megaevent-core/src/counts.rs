//! Per-pixel ON/OFF event counts.

use crate::column::{Events, Sensor};
use crate::error::Result;
use rayon::prelude::*;

/// Streams longer than this are counted by several threads.
const PARALLEL_MIN_EVENTS: usize = 1 << 18;

/// Pixels per band of the partitioned count: 32 Ki pixels of two u32 planes is 256 KiB, well
/// inside one core's L2, and a key inside a band (`2 * pixel + is_off`) fits in a u16, which
/// halves the memory traffic of the buckets.
const BAND_PIXELS: usize = 1 << 15;

/// ON and OFF counts of every pixel, interleaved (`[2 * pixel]` ON, `[2 * pixel + 1]` OFF) so an
/// event touches one cache line.
#[derive(Clone, Debug)]
pub struct Counts {
    pub sensor: Sensor,
    pub data: Vec<u32>,
}

impl Counts {
    pub fn zeros(sensor: Sensor) -> Self {
        Counts { sensor, data: vec![0; 2 * sensor.pixels()] }
    }

    /// Counts every event of `events` (single-threaded below a size where threads pay off).
    pub fn from_events(events: &Events, sensor: Sensor) -> Result<Self> {
        let mut counts = Counts::zeros(sensor);
        counts.add_parallel(events)?;
        Ok(counts)
    }

    /// [`Counts::add`], spread over the thread pool when the stream is large enough.
    pub fn add_parallel(&mut self, events: &Events) -> Result<()> {
        if events.len() < PARALLEL_MIN_EVENTS || rayon::current_num_threads() < 2 {
            self.add(events)
        } else {
            self.add_partitioned(events)
        }
    }

    /// Resets every count to zero (in parallel for large sensors).
    pub fn clear(&mut self, parallel: bool) {
        if parallel {
            self.data.par_chunks_mut(1 << 16).for_each(|c| c.fill(0));
        } else {
            self.data.fill(0);
        }
    }

    /// Parallel counting without private planes or atomics. Pass 1 (parallel over slices of the
    /// stream) turns each event into a key `2 * pixel + is_off` and files it in the bucket of its
    /// band of [`BAND_PIXELS`] pixels; pass 2 (parallel over bands) replays each band's keys into
    /// its slice of the planes, which stays in L2 instead of scattering over the whole sensor.
    fn add_partitioned(&mut self, events: &Events) -> Result<()> {
        let sensor = self.sensor;
        let n = events.len();
        let bands = sensor.pixels().div_ceil(BAND_PIXELS);
        let parts = rayon::current_num_threads() * 2;
        let bounds: Vec<usize> = (0..=parts).map(|k| k * n / parts).collect();
        let buckets = bounds
            .par_windows(2)
            .map(|w| {
                let mut local: Vec<Vec<u16>> = (0..bands).map(|_| take_bucket()).collect();
                for_each_keys(&events.slice(w[0], w[1]), sensor, |keys| {
                    for &key in keys {
                        local[key as usize / (2 * BAND_PIXELS)].push(key as u16);
                        // the key within its band: 2 * BAND_PIXELS = 2^16
                    }
                })
                .map_err(|e| offset_index(e, w[0]))?;
                Ok(local)
            })
            .collect::<Result<Vec<_>>>()?;
        self.data.par_chunks_mut(2 * BAND_PIXELS).enumerate().for_each(|(band, plane)| {
            for part in &buckets {
                for &key in &part[band] {
                    plane[key as usize] += 1;
                }
            }
        });
        let mut pool = BUCKET_POOL.lock().unwrap_or_else(|e| e.into_inner());
        pool.extend(buckets.into_iter().flatten());
        pool.truncate(MAX_POOLED);
        Ok(())
    }

    /// Adds the events to these counts; stops at the first event off the sensor.
    pub fn add(&mut self, events: &Events) -> Result<()> {
        let data = &mut self.data;
        for_each_keys(events, self.sensor, |keys| {
            for &key in keys {
                data[key as usize] += 1;
            }
        })
    }

    pub fn on(&self, pixel: usize) -> u32 {
        self.data[2 * pixel]
    }

    pub fn off(&self, pixel: usize) -> u32 {
        self.data[2 * pixel + 1]
    }
}

/// Bucket buffers kept between calls: fresh pages cost a fault each (about 2 µs here), which
/// for a few MB of keys is more than the counting itself.
static BUCKET_POOL: std::sync::Mutex<Vec<Vec<u16>>> = std::sync::Mutex::new(Vec::new());
const MAX_POOLED: usize = 256;

fn take_bucket() -> Vec<u16> {
    let mut b = BUCKET_POOL.lock().unwrap_or_else(|e| e.into_inner()).pop().unwrap_or_default();
    b.clear();
    b
}

/// Calls `f` with the count keys `2 * pixel + is_off` of each chunk of events. Bounds are
/// checked once per chunk (branch-free in the loop); the first offender becomes the error.
fn for_each_keys(events: &Events, sensor: Sensor, mut f: impl FnMut(&[u32])) -> Result<()> {
    let (w, h) = (sensor.width as u64, sensor.height as u64);
    let mut keys = [0u32; crate::column::CHUNK];
    events.for_each_chunk(|start, xs, ys, ps| {
        let mut outside = false;
        for k in 0..xs.len() {
            let (x, y) = (xs[k] as u64, ys[k] as u64);
            outside |= (x >= w) | (y >= h);
            keys[k] = (2 * (y.wrapping_mul(w).wrapping_add(x)) + (ps[k] <= 0) as u64) as u32;
        }
        if outside {
            for k in 0..xs.len() {
                sensor.index(start + k, xs[k], ys[k])?;
            }
        }
        f(&keys[..xs.len()]);
        Ok(())
    })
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
    use crate::column::testing::Owned;

    #[test]
    fn counts_split_by_polarity_sign() {
        let ev = Owned::new(&[(1, 0, 0, 1), (1, 0, 1, 0), (1, 0, 2, -1), (0, 1, 3, 1), (1, 0, 4, 1)]);
        let c = Counts::from_events(&ev.events(), Sensor::new(2, 2).unwrap()).unwrap();
        assert_eq!((c.on(1), c.off(1), c.on(2), c.off(2)), (2, 2, 1, 0));
    }

    #[test]
    fn parallel_counts_equal_serial_counts() {
        let n = PARALLEL_MIN_EVENTS * 3 + 17;
        let ev: Vec<_> = (0..n).map(|i| ((i * 7 % 31) as u16, (i * 13 % 17) as u16, i as i64, (i % 3) as i8)).collect();
        let owned = Owned::new(&ev);
        let sensor = Sensor::new(31, 17).unwrap();
        let mut serial = Counts::zeros(sensor);
        serial.add(&owned.events()).unwrap();
        let pool = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
        let parallel = pool.install(|| Counts::from_events(&owned.events(), sensor)).unwrap();
        assert_eq!(serial.data, parallel.data);
    }

    #[test]
    fn out_of_bounds_error_names_the_global_event_index() {
        let n = PARALLEL_MIN_EVENTS * 2;
        let mut ev: Vec<_> = (0..n).map(|i| (0u16, 0u16, i as i64, 1i8)).collect();
        ev[n - 5].0 = 9;
        let owned = Owned::new(&ev);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let err = pool.install(|| Counts::from_events(&owned.events(), Sensor::new(4, 4).unwrap())).unwrap_err();
        assert!(matches!(err, crate::Error::OutOfBounds { index, x: 9, .. } if index == n - 5), "{err}");
    }
}
