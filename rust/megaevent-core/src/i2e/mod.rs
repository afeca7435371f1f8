//! I2E: RGB images to events (`docs/i2e.md`), in two variants.
//!
//! # Published I2E (Ma et al., `Ruichen0424/I2E`), [`Published`]
//! `V = max(R, G, B) / 255` in float32 (the division is correctly rounded and monotone, so this
//! equals the reference's max over `uint8 / 255`); `thr = f32(ratio) * (max V - min V)` in
//! float32 (PyTorch casts the Python scalar to float32). Step `t = 0..8` differences two pixels
//! of the 3x3 neighbourhood with replicate padding, `D = V(y+by, x+bx) - V(y+ay, x+ax)` (one
//! float32 subtraction, which is what the reference's ±1 convolution computes), and fires
//! `ON = max(D, 0) >= thr`, `OFF = max(-D, 0) >= thr`: a constant image (thr = 0) fires every
//! cell. Evaluation mode uses the first pair of each step of [`published::PAIRS`]; training mode
//! draws, per image and per step, one pair of that step (all share the displacement) from
//! `Rng::for_item(seed, index)`. The reference draws once per batch; drawing per image keeps the
//! output independent of how a dataset is split into batches.
//!
//! For uint8 images `V` takes 256 values, so the kernel usually compares grey levels instead:
//! `ON = saturating_sub(b, a) >= k` with an integer `k` proven equivalent for every pair of
//! levels by exhaustion (see `published::integer_threshold`); images where no such `k` exists
//! (thr within rounding of a level step) take the float32 path. Both give the same bits.
//!
//! # Saccade I2E (the model MegaEvent trained on, defined here), [`Saccade`]
//! See [`saccade`]'s module documentation for the exact model: log luma, a seeded half-circle
//! micro-saccade of `radius` px sampled at `steps` positions over `saccade_ms`, bilinear
//! sampling, per-pixel reference levels `L0 + m C`, several events per step.
//!
//! # Timestamps
//! Both variants run `steps` steps over a span `T` (Published: 8 steps over
//! [`PUBLISHED_SPAN_US`]; Saccade: `steps` over `saccade_ms`). The events of step `k` (0-based)
//! are stamped `t_k = round(k * T / steps)` µs (f64, half away from zero), so every event lies in
//! `[0, T)` and a frame of the whole conversion is the window `[0, T)`.
//!
//! # Event order and polarity
//! [`EventList`] is sorted by step, then row-major by pixel; within a pixel ON comes before OFF
//! (both only for the published variant at thr = 0) and a saccade pixel crossing `n` levels
//! repeats its event `n` times. `p` is signed: `+1` ON, `-1` OFF (the fork's `.npz` layout).
//!
//! # Threads
//! The batch functions run one image per rayon task, each with a per-thread workspace of planes;
//! the single-image functions use the calling thread's. No function here spawns threads of its
//! own inside an image, so calling them from your own pool (one image per worker) is the
//! intended use for pipelines.

mod fused;
pub mod published;
pub mod saccade;
mod simd;

use crate::events::column::Sensor;
use crate::error::{Error, Result};
use rayon::prelude::*;
use std::cell::RefCell;

pub use crate::frames::render::{FrameMut, Representation};
pub use published::{PUBLISHED_SPAN_US, PUBLISHED_STEPS};

/// The published I2E. `training = false` is the evaluation mode, bit-identical to the reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Published {
    pub ratio: f32,
    pub training: bool,
}

impl Default for Published {
    fn default() -> Self {
        Published { ratio: 0.12, training: false }
    }
}

/// The saccade I2E: `steps` positions of a `radius`-pixel micro-saccade over `saccade_ms`,
/// contrast threshold `c` on log luma.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Saccade {
    pub saccade_ms: f64,
    pub steps: usize,
    pub radius: f64,
    pub c: f64,
}

impl Default for Saccade {
    fn default() -> Self {
        Saccade { saccade_ms: 30.0, steps: 24, radius: 2.0, c: 0.15 }
    }
}

/// Which I2E to run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Variant {
    Published(Published),
    Saccade(Saccade),
}

/// Largest saccade radius accepted: the image is padded by it, and micro-saccades are small.
pub const MAX_RADIUS: f64 = 64.0;
/// Smallest contrast threshold accepted (the level table grows as 1 / C).
pub const MIN_C: f64 = 0.01;
/// Most saccade steps accepted.
pub const MAX_STEPS: usize = 10_000;
/// Largest image side: event coordinates are u16.
pub const MAX_SIDE: usize = u16::MAX as usize;

impl Saccade {
    pub fn validate(&self) -> Result<()> {
        let s = self;
        if !(s.saccade_ms.is_finite() && s.saccade_ms > 0.0 && s.saccade_ms <= 1e9) {
            return Err(Error::invalid(format!("saccade_ms must be positive and finite, got {}", s.saccade_ms)));
        }
        if s.steps == 0 || s.steps > MAX_STEPS {
            return Err(Error::invalid(format!("steps must lie in [1, {MAX_STEPS}], got {}", s.steps)));
        }
        if !(s.radius.is_finite() && (0.0..=MAX_RADIUS).contains(&s.radius)) {
            return Err(Error::invalid(format!("radius must lie in [0, {MAX_RADIUS}] pixels, got {}", s.radius)));
        }
        if !(s.c.is_finite() && (MIN_C..=10.0).contains(&s.c)) {
            return Err(Error::invalid(format!("contrast threshold C must lie in [{MIN_C}, 10], got {}", s.c)));
        }
        Ok(())
    }

    fn span_us(&self) -> f64 {
        self.saccade_ms * 1000.0
    }
}

impl Published {
    pub fn validate(&self) -> Result<()> {
        if !(self.ratio.is_finite() && self.ratio >= 0.0) {
            return Err(Error::invalid(format!("ratio must be finite and non-negative, got {}", self.ratio)));
        }
        Ok(())
    }
}

impl Variant {
    /// The variant of a name (`published`, `saccade`) with the parameters of both kinds; each
    /// kind reads only its own. Validated.
    #[allow(clippy::too_many_arguments)]
    pub fn from_name(name: &str, ratio: f32, training: bool, saccade_ms: f64, steps: usize, radius: f64, c: f64) -> Result<Self> {
        let v = match name {
            "published" => Variant::Published(Published { ratio, training }),
            "saccade" => Variant::Saccade(Saccade { saccade_ms, steps, radius, c }),
            other => return Err(Error::invalid(format!("unknown I2E variant '{other}'; choose 'published' or 'saccade'"))),
        };
        v.validate()?;
        Ok(v)
    }

    pub fn validate(&self) -> Result<()> {
        match self {
            Variant::Published(p) => p.validate(),
            Variant::Saccade(s) => s.validate(),
        }
    }

    /// Number of time steps.
    pub fn steps(&self) -> usize {
        match self {
            Variant::Published(_) => PUBLISHED_STEPS,
            Variant::Saccade(s) => s.steps,
        }
    }

    /// The span `T` in µs: every event lies in `[0, T)` (rounded to whole µs).
    pub fn span_us(&self) -> i64 {
        match self {
            Variant::Published(_) => PUBLISHED_SPAN_US,
            Variant::Saccade(s) => s.span_us().round() as i64,
        }
    }

    /// Timestamp of step `k`: `round(k * T / steps)` µs.
    pub fn step_time_us(&self, k: usize) -> i64 {
        let span = match self {
            Variant::Published(_) => PUBLISHED_SPAN_US as f64,
            Variant::Saccade(s) => s.span_us(),
        };
        (k as f64 * span / self.steps() as f64).round() as i64
    }
}

/// Events of one image as columns: `t` in µs, `p` `+1` ON / `-1` OFF.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct EventList {
    pub x: Vec<u16>,
    pub y: Vec<u16>,
    pub t: Vec<i64>,
    pub p: Vec<i8>,
}

impl EventList {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    pub fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.t.clear();
        self.p.clear();
    }

    #[inline(always)]
    fn push_n(&mut self, x: usize, y: usize, t: i64, on: bool, n: u32) {
        for _ in 0..n {
            self.x.push(x as u16);
            self.y.push(y as u16);
            self.t.push(t);
            self.p.push(if on { 1 } else { -1 });
        }
    }
}

/// Reusable per-thread memory of the kernels (planes grow to the largest image seen).
#[derive(Default)]
pub(crate) struct Workspace {
    published: published::Scratch,
    saccade: saccade::Scratch,
    counts: fused::Counts,
}

thread_local! {
    static WORKSPACE: RefCell<Workspace> = RefCell::new(Workspace::default());
}

/// Runs `f` with this thread's workspace (a fresh one if it is somehow already in use).
fn with_workspace<T>(f: impl FnOnce(&mut Workspace) -> T) -> T {
    WORKSPACE.with(|cell| match cell.try_borrow_mut() {
        Ok(mut ws) => f(&mut ws),
        Err(_) => f(&mut Workspace::default()),
    })
}

/// Checks image sides: non-empty and within u16 event coordinates.
fn check_dims(height: usize, width: usize) -> Result<()> {
    if height == 0 || width == 0 {
        return Err(Error::EmptySensor { width, height });
    }
    if height > MAX_SIDE || width > MAX_SIDE {
        return Err(Error::invalid(format!("image {height} x {width} is larger than {MAX_SIDE} pixels on a side")));
    }
    Ok(())
}

/// `n` RGB images `(N, H, W, 3)` u8, stacked in one buffer; `new` checks that the sizes agree.
#[derive(Clone, Copy, Debug)]
pub struct ImageBatch<'a> {
    pixels: &'a [u8],
    n: usize,
    height: usize,
    width: usize,
}

impl<'a> ImageBatch<'a> {
    pub fn new(pixels: &'a [u8], n: usize, height: usize, width: usize) -> Result<Self> {
        check_dims(height, width)?;
        let one = height * width * 3; // sides are at most 65535, so no overflow on 64 bits
        if n.checked_mul(one) != Some(pixels.len()) {
            return Err(Error::Length(format!(
                "{n} RGB images of {height} x {width} need {} bytes, got {}",
                n as u128 * one as u128,
                pixels.len()
            )));
        }
        Ok(ImageBatch { pixels, n, height, width })
    }

    /// `(N, H, W)`.
    pub fn shape(&self) -> (usize, usize, usize) {
        (self.n, self.height, self.width)
    }

    /// Image `i`, `(H, W, 3)` bytes.
    pub fn image(&self, i: usize) -> &'a [u8] {
        let one = self.height * self.width * 3;
        &self.pixels[i * one..(i + 1) * one]
    }
}

fn check_image(rgb: &[u8], height: usize, width: usize) -> Result<()> {
    ImageBatch::new(rgb, 1, height, width).map(|_| ())
}

/// Events of one RGB image (`H * W * 3` u8, row-major). Random choices come from
/// `Rng::for_item(seed, index)`.
pub fn events(rgb: &[u8], height: usize, width: usize, variant: &Variant, seed: u64, index: u64) -> Result<EventList> {
    let mut out = EventList::default();
    events_into(rgb, height, width, variant, seed, index, &mut out)?;
    Ok(out)
}

/// [`events`] into a caller-owned list (cleared first), reusing its allocation.
pub fn events_into(rgb: &[u8], height: usize, width: usize, variant: &Variant, seed: u64, index: u64, out: &mut EventList) -> Result<()> {
    variant.validate()?;
    check_image(rgb, height, width)?;
    out.clear();
    with_workspace(|ws| events_ws(ws, rgb, height, width, variant, seed, index, out));
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn events_ws(ws: &mut Workspace, rgb: &[u8], h: usize, w: usize, variant: &Variant, seed: u64, index: u64, out: &mut EventList) {
    match variant {
        Variant::Published(p) => published::events(&mut ws.published, rgb, h, w, p, seed, index, out),
        Variant::Saccade(s) => {
            let times = (0..s.steps).map(|k| variant.step_time_us(k)).collect();
            let mut sink = saccade::ListSink::new(out, times);
            saccade::run(&mut ws.saccade, rgb, h, w, s, seed, index, &mut sink);
            sink.finish();
        }
    }
}

/// Fused: one image straight to a frame of `rep` (shape `rep.shape(Sensor { width, height })`).
/// Accumulate, countmask and histogram are built from per-pixel counts without an event list;
/// the time-based representations render the event list (window `[0, T)`, `t_end = T`).
/// Returns the number of events the frame holds.
#[allow(clippy::too_many_arguments)]
pub fn frame_into(
    rgb: &[u8],
    height: usize,
    width: usize,
    variant: &Variant,
    seed: u64,
    index: u64,
    rep: Representation,
    out: FrameMut,
) -> Result<u64> {
    variant.validate()?;
    rep.validate()?;
    check_image(rgb, height, width)?;
    let sensor = Sensor::new(width, height)?;
    fused::check_out(rep, sensor, &out)?;
    with_workspace(|ws| fused::frame_ws(ws, rgb, sensor, variant, seed, index, rep, out))
}

/// Published I2E of a batch into `out` `(8, N, 2, H, W)` bytes 0/1 (the reference's layout,
/// channel 0 = ON). Image `i` uses `Rng::for_item(seed, first_index + i)`.
pub fn published_batch(images: ImageBatch, p: &Published, seed: u64, first_index: u64, out: &mut [u8]) -> Result<()> {
    p.validate()?;
    let (n, height, width) = images.shape();
    let plane = 2 * height * width;
    if n.checked_mul(plane).and_then(|v| v.checked_mul(PUBLISHED_STEPS)) != Some(out.len()) {
        return Err(Error::Length(format!("output of {} bytes for ({PUBLISHED_STEPS}, {n}, 2, {height}, {width})", out.len())));
    }
    if n == 0 {
        return Ok(());
    }
    // Regroup the step-major buffer into each image's 8 disjoint (2, H, W) blocks.
    let mut per_image: Vec<Vec<&mut [u8]>> = (0..n).map(|_| Vec::with_capacity(PUBLISHED_STEPS)).collect();
    for step in out.chunks_mut(n * plane) {
        for (i, block) in step.chunks_mut(plane).enumerate() {
            per_image[i].push(block);
        }
    }
    per_image.into_par_iter().enumerate().for_each(|(i, mut blocks)| {
        let rgb = images.image(i);
        with_workspace(|ws| published::planes(&mut ws.published, rgb, height, width, p, seed, first_index + i as u64, &mut blocks));
    });
    Ok(())
}

/// Events of a batch, parallel over images; image `i` uses index `first_index + i`.
pub fn events_batch(images: ImageBatch, variant: &Variant, seed: u64, first_index: u64) -> Result<Vec<EventList>> {
    variant.validate()?;
    let (n, h, w) = images.shape();
    Ok((0..n)
        .into_par_iter()
        .map(|i| {
            let mut out = EventList::default();
            with_workspace(|ws| events_ws(ws, images.image(i), h, w, variant, seed, first_index + i as u64, &mut out));
            out
        })
        .collect())
}

/// Fused frames of a batch into `out`, the `N` frames of `rep` stacked; parallel over images.
pub fn frames_batch(images: ImageBatch, variant: &Variant, seed: u64, first_index: u64, rep: Representation, out: FrameMut) -> Result<()> {
    variant.validate()?;
    rep.validate()?;
    let (n, height, width) = images.shape();
    let sensor = Sensor::new(width, height)?;
    let len = rep.frame_len(sensor)?;
    let run = |i: usize, frame: FrameMut| {
        with_workspace(|ws| fused::frame_ws(ws, images.image(i), sensor, variant, seed, first_index + i as u64, rep, frame)).map(|_| ())
    };
    macro_rules! stacked {
        ($buf:expr, $variant:ident) => {{
            if n.checked_mul(len) != Some($buf.len()) {
                return Err(Error::Length(format!("output of {} values for {n} frames of {len}", $buf.len())));
            }
            if n == 0 {
                return Ok(());
            }
            $buf.par_chunks_mut(len).enumerate().try_for_each(|(i, f)| run(i, FrameMut::$variant(f)))
        }};
    }
    match out {
        FrameMut::U8(b) => stacked!(b, U8),
        FrameMut::U32(b) => stacked!(b, U32),
        FrameMut::F32(b) => stacked!(b, F32),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_times_cover_the_span_half_open() {
        let v = Variant::Saccade(Saccade::default());
        let t: Vec<i64> = (0..24).map(|k| v.step_time_us(k)).collect();
        assert_eq!(t[0], 0);
        assert_eq!(t[1], 1250);
        assert_eq!(t[23], 28_750);
        let p = Variant::Published(Published::default());
        assert_eq!((0..8).map(|k| p.step_time_us(k)).collect::<Vec<_>>(), vec![0, 3750, 7500, 11250, 15000, 18750, 22500, 26250]);
    }

    #[test]
    fn bad_parameters_and_buffers_are_errors() {
        assert!(Variant::Saccade(Saccade { steps: 0, ..Default::default() }).validate().is_err());
        assert!(Variant::Saccade(Saccade { c: 0.0, ..Default::default() }).validate().is_err());
        assert!(Variant::Saccade(Saccade { radius: f64::NAN, ..Default::default() }).validate().is_err());
        assert!(Variant::Published(Published { ratio: -0.1, training: false }).validate().is_err());
        let v = Variant::Published(Published::default());
        assert!(events(&[0; 5], 1, 2, &v, 0, 0).is_err());
        assert!(events(&[], 0, 2, &v, 0, 0).is_err());
        let mut out = vec![0u8; 3];
        assert!(ImageBatch::new(&[0; 5], 1, 1, 2).is_err());
        let images = ImageBatch::new(&[0; 6], 1, 1, 2).unwrap();
        assert!(published_batch(images, &Published::default(), 0, 0, &mut out).is_err());
    }

    #[test]
    fn batch_output_is_independent_of_thread_count() {
        let (n, h, w) = (5, 13, 17);
        let images: Vec<u8> = (0..n * h * w * 3).map(|i| (crate::rng::splitmix64(i as u64) % 256) as u8).collect();
        let p = Published { ratio: 0.12, training: true };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let mut out = vec![0u8; 8 * n * 2 * h * w];
            pool.install(|| published_batch(ImageBatch::new(&images, n, h, w).unwrap(), &p, 9, 3, &mut out)).unwrap();
            out
        };
        assert_eq!(run(1), run(3));
    }
}
