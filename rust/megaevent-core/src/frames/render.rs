//! Event frames: every representation of `docs/representations.md`, rendered into caller-owned buffers so that a
//! batch of windows writes straight into one stacked array.

use crate::error::{Error, Result};
use crate::events::column::{Events, Sensor};
use crate::frames::counts::Counts;
use crate::frames::paint::paint;
use crate::frames::percentile::plane_threshold;
use crate::frames::surfaces::{exp_surface, latest_into, linear_surface, voxel, Latest};

/// How a window of events becomes a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Representation {
    /// Red (ON) / blue (OFF) on white, each polarity normalised by its own percentile;
    /// `(H, W, 3)` uint8. The frame the backbone was aligned on.
    Accumulate { percentile: f64 },
    /// Paper Eq. 1 as EventCV implements it: one joint percentile, G marks any event, black
    /// background; `(H, W, 3)` uint8.
    CountMask { percentile: f64 },
    /// Raw counts `[ON, OFF]`; `(2, H, W)` uint32.
    Histogram,
    /// EventGeM's multi-channel linear time surface: 5 windows `max_window_ms^(i/4)` ms,
    /// OFF channels first then ON; `(10, H, W)` float32.
    TimeSurface { max_window_ms: f64 },
    /// Polarity-signed counts spread bilinearly over `bins` time bins spanning the window's first
    /// to last event; `(bins, H, W)` float32.
    Voxel { bins: usize },
    /// `exp(-age / tau)` of the latest event per pixel and polarity `[ON, OFF]`; `(2, H, W)` float32.
    ExpTimeSurface { tau_us: f64 },
}

/// Element type of a representation's frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameDtype {
    U8,
    U32,
    F32,
}

impl FrameDtype {
    /// NumPy's name of the type.
    pub fn name(self) -> &'static str {
        match self {
            FrameDtype::U8 => "uint8",
            FrameDtype::U32 => "uint32",
            FrameDtype::F32 => "float32",
        }
    }

    /// Bytes of one element.
    pub fn size(self) -> usize {
        match self {
            FrameDtype::U8 => 1,
            FrameDtype::U32 | FrameDtype::F32 => 4,
        }
    }
}

/// A caller-owned output buffer for one frame.
pub enum FrameMut<'a> {
    U8(&'a mut [u8]),
    U32(&'a mut [u32]),
    F32(&'a mut [f32]),
}

/// Every representation's name, in the order `megaevent.frames.REPRESENTATIONS` lists them.
pub const NAMES: [&str; 6] = ["accumulate", "countmask", "histogram", "timesurface", "voxel", "exp_timesurface"];

/// The parameters of the representations, each read only by those that have it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    pub percentile: f64,
    pub max_window_ms: f64,
    pub bins: usize,
    pub tau_us: f64,
}

impl Params {
    /// The defaults of `megaevent.frames` (`DEFAULTS`) and of the command line.
    pub const DEFAULT: Params = Params { percentile: 99.0, max_window_ms: 30.0, bins: 5, tau_us: 5_000.0 };
}

impl Default for Params {
    fn default() -> Self {
        Params::DEFAULT
    }
}

impl Representation {
    /// The representation of a name of [`NAMES`], validated.
    pub fn from_name(name: &str, params: &Params) -> Result<Self> {
        let Params { percentile, max_window_ms, bins, tau_us } = *params;
        let rep = match name {
            "accumulate" => Representation::Accumulate { percentile },
            "countmask" => Representation::CountMask { percentile },
            "histogram" => Representation::Histogram,
            "timesurface" => Representation::TimeSurface { max_window_ms },
            "voxel" => Representation::Voxel { bins },
            "exp_timesurface" => Representation::ExpTimeSurface { tau_us },
            other => return Err(Error::invalid(format!("unknown representation '{other}'; choose one of {NAMES:?}"))),
        };
        rep.validate()?;
        Ok(rep)
    }

    /// The name [`Representation::from_name`] reads.
    pub fn name(&self) -> &'static str {
        match self {
            Representation::Accumulate { .. } => "accumulate",
            Representation::CountMask { .. } => "countmask",
            Representation::Histogram => "histogram",
            Representation::TimeSurface { .. } => "timesurface",
            Representation::Voxel { .. } => "voxel",
            Representation::ExpTimeSurface { .. } => "exp_timesurface",
        }
    }

    pub fn validate(&self) -> Result<()> {
        match *self {
            Representation::Accumulate { percentile } | Representation::CountMask { percentile }
                if !(0.0..=100.0).contains(&percentile) =>
            {
                Err(Error::invalid(format!("percentile must lie in [0, 100], got {percentile}")))
            }
            Representation::TimeSurface { max_window_ms } if !(max_window_ms > 0.0 && max_window_ms.is_finite()) => {
                Err(Error::invalid(format!("max_window_ms must be positive, got {max_window_ms}")))
            }
            Representation::Voxel { bins: 0 } => Err(Error::invalid("a voxel grid needs at least one bin")),
            Representation::ExpTimeSurface { tau_us } if !(tau_us > 0.0 && tau_us.is_finite()) => {
                Err(Error::invalid(format!("tau_us must be positive, got {tau_us}")))
            }
            _ => Ok(()),
        }
    }

    /// Frame shape for a sensor: channels last for RGB images, channels first for tensors.
    pub fn shape(&self, sensor: Sensor) -> Vec<usize> {
        let (h, w) = (sensor.height, sensor.width);
        match *self {
            Representation::Accumulate { .. } | Representation::CountMask { .. } => vec![h, w, 3],
            Representation::Histogram | Representation::ExpTimeSurface { .. } => vec![2, h, w],
            Representation::TimeSurface { .. } => vec![10, h, w],
            Representation::Voxel { bins } => vec![bins, h, w],
        }
    }

    /// Elements of one frame; an error when the frame could not be held in memory (a voxel grid
    /// of a huge number of bins).
    pub fn frame_len(&self, sensor: Sensor) -> Result<usize> {
        let shape = self.shape(sensor);
        let len = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        len.filter(|&n| n.checked_mul(self.dtype().size()).is_some_and(|b| b <= isize::MAX as usize))
            .ok_or_else(|| Error::Memory(format!("a frame of shape {shape:?} does not fit in memory")))
    }

    pub fn dtype(&self) -> FrameDtype {
        match self {
            Representation::Accumulate { .. } | Representation::CountMask { .. } => FrameDtype::U8,
            Representation::Histogram => FrameDtype::U32,
            _ => FrameDtype::F32,
        }
    }

    /// Needs `t`: the surfaces and the voxel grid.
    pub fn needs_time(&self) -> bool {
        self.dtype() == FrameDtype::F32
    }
}

/// Reusable per-thread memory for rendering one frame after another.
pub struct Scratch {
    counts: Counts,
    latest: Latest,
    sums: Vec<f64>,
}

impl Scratch {
    pub fn new(sensor: Sensor) -> Self {
        Scratch { counts: Counts::zeros(sensor), latest: Latest::new(), sums: Vec::new() }
    }
}

/// Renders `events` as one frame into `out`. `t_end` is the exclusive end of the window, the
/// instant from which the time surfaces measure ages; `None` takes the largest timestamp + 1,
/// found while the events are scattered. `parallel` spreads one frame over the
/// thread pool (for one large frame); batches leave it off and parallelise over frames.
pub fn render_into(
    rep: Representation,
    events: &Events,
    sensor: Sensor,
    t_end: Option<i64>,
    scratch: &mut Scratch,
    out: FrameMut,
    parallel: bool,
) -> Result<()> {
    rep.validate()?;
    let len = rep.frame_len(sensor)?;
    let out_len = match &out {
        FrameMut::U8(b) => b.len(),
        FrameMut::U32(b) => b.len(),
        FrameMut::F32(b) => b.len(),
    };
    if out_len != len || scratch.counts.sensor != sensor {
        return Err(Error::Length(format!("frame buffer of {out_len} for a frame of {len}")));
    }
    match (rep, out) {
        (Representation::Accumulate { .. } | Representation::CountMask { .. } | Representation::Histogram, out) => {
            scratch.counts.count(events, parallel)?;
            frame_from_counts(rep, &scratch.counts, out, parallel)?
        }
        (Representation::TimeSurface { max_window_ms }, FrameMut::F32(out)) => {
            latest_into(events, sensor, &mut scratch.latest, parallel)?;
            linear_surface(&scratch.latest, sensor, scratch.latest.end(t_end)?, max_window_ms, out, parallel);
        }
        (Representation::ExpTimeSurface { tau_us }, FrameMut::F32(out)) => {
            latest_into(events, sensor, &mut scratch.latest, parallel)?;
            exp_surface(&scratch.latest, sensor, scratch.latest.end(t_end)?, tau_us, out, parallel);
        }
        (Representation::Voxel { bins }, FrameMut::F32(out)) => voxel(events, sensor, bins, &mut scratch.sums, out, parallel)?,
        _ => return Err(Error::invalid("output buffer type does not match the representation")),
    }
    Ok(())
}

/// The frames made from per-pixel counts alone (accumulate, countmask, histogram); also the
/// fused I2E path's, which counts without an event list.
pub(crate) fn frame_from_counts(rep: Representation, counts: &Counts, out: FrameMut, parallel: bool) -> Result<()> {
    match (rep, out) {
        (Representation::Accumulate { percentile }, FrameMut::U8(out)) => accumulate_frame(counts, percentile, out, parallel),
        (Representation::CountMask { percentile }, FrameMut::U8(out)) => countmask_frame(counts, percentile, out, parallel),
        (Representation::Histogram, FrameMut::U32(out)) => {
            let (on, off) = out.split_at_mut(counts.sensor.pixels());
            for (px, pair) in counts.data.chunks_exact(2).enumerate() {
                on[px] = pair[0] as u32;
                off[px] = pair[1] as u32;
            }
            for &(key, count) in &counts.wrapped {
                if key % 2 == 0 {
                    on[key / 2] = count
                } else {
                    off[key / 2] = count
                }
            }
        }
        _ => return Err(Error::invalid("output buffer type does not match the representation")),
    }
    Ok(())
}

/// Plane value lookup: `min(c, thr) / thr` for every count, cached for the small counts.
/// The arithmetic is float32, as in EventCV, so frames agree with its `redblue` byte for byte
/// (the threshold itself is NumPy's float64 percentile, rounded once to float32).
struct PlaneNorm {
    thr: Option<f32>,
    values: Vec<f32>,
}

const LUT_LEN: usize = 1024;

impl PlaneNorm {
    fn new(thr: Option<f64>) -> Self {
        let thr = thr.map(|t| t as f32);
        let values = (0..LUT_LEN as u32).map(|c| Self::compute(thr, c)).collect();
        PlaneNorm { thr, values }
    }

    #[inline]
    fn compute(thr: Option<f32>, c: u32) -> f32 {
        thr.map_or(0.0, |t| (c as f32).min(t) / t)
    }

    #[inline]
    fn value(&self, c: u32) -> f32 {
        match self.values.get(c as usize) {
            Some(v) => *v,
            None => Self::compute(self.thr, c),
        }
    }
}

/// A [0, 1] value on the 0..255 scale, clipped and truncated like
/// `(np.clip(x, 0, 1) * np.float32(255)).astype(np.uint8)`.
#[inline]
pub(crate) fn to_u8(x: f32) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0) as u8
}

/// The accumulate pixel of normalised ON and OFF values: the dominant polarity wins, ties go to
/// ON (red). The I2E fused frames paint with the same rule.
#[inline]
pub(crate) fn accumulate_rgb(v_on: f32, v_off: f32) -> [u8; 3] {
    if v_on >= v_off {
        let gb = to_u8(1.0 - v_on);
        [255, gb, gb]
    } else {
        let rg = to_u8(1.0 - v_off);
        [rg, rg, 255]
    }
}

pub(crate) fn accumulate_frame(counts: &Counts, percentile: f64, out: &mut [u8], parallel: bool) {
    let (mut on, mut off) = counts.hists(parallel);
    let on = PlaneNorm::new(plane_threshold(&mut on, percentile));
    let off = PlaneNorm::new(plane_threshold(&mut off, percentile));
    paint(counts, out, parallel, |c_on, c_off| accumulate_rgb(on.value(c_on), off.value(c_off)));
}

fn countmask_frame(counts: &Counts, percentile: f64, out: &mut [u8], parallel: bool) {
    let (mut joint, off) = counts.hists(parallel);
    joint.merge(&off);
    let norm = PlaneNorm::new(plane_threshold(&mut joint, percentile));
    paint(counts, out, parallel, |c_on, c_off| countmask_rgb(norm.value(c_on), norm.value(c_off), c_on + c_off > 0));
}

/// Paper Eq. 1's pixel from the normalised counts: R = ON, B = OFF, G where any event fell.
pub(crate) fn countmask_rgb(v_on: f32, v_off: f32, any: bool) -> [u8; 3] {
    [to_u8(v_on), if any { 255 } else { 0 }, to_u8(v_off)]
}

/// Renders one window into a freshly allocated buffer (convenience for single frames).
pub fn render(rep: Representation, events: &Events, sensor: Sensor, t_end: Option<i64>) -> Result<FrameBuf> {
    let len = rep.frame_len(sensor)?;
    let mut buf =
        FrameBuf::zeros(rep.dtype(), len).map_err(|e| Error::Memory(format!("{e} for a frame of shape {:?}", rep.shape(sensor))))?;
    render_to(rep, events, sensor, t_end, buf.as_mut())?;
    Ok(buf)
}

/// [`render`] into a caller's buffer of `rep.frame_len(sensor)` elements, whose old contents
/// never matter: every element is written (so a binding may hand it memory it never zeroed).
pub fn render_to(rep: Representation, events: &Events, sensor: Sensor, t_end: Option<i64>, out: FrameMut) -> Result<()> {
    with_scratch(sensor, |scratch| render_into(rep, events, sensor, t_end, scratch, out, true))
}

/// Runs `f` with this thread's scratch planes for `sensor`, so frame after frame (and call after
/// call) reuses them instead of faulting in fresh pages. A thread already inside `f` (a rayon
/// worker that stole a job while waiting) gets fresh planes rather than a double borrow.
pub(crate) fn with_scratch<R>(sensor: Sensor, f: impl FnOnce(&mut Scratch) -> R) -> R {
    thread_local! {
        static SCRATCH: std::cell::RefCell<Option<Scratch>> = const { std::cell::RefCell::new(None) };
    }
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut cell) => {
            let scratch = match cell.as_mut() {
                Some(s) if s.counts.sensor == sensor => s,
                _ => cell.insert(Scratch::new(sensor)),
            };
            f(scratch)
        }
        Err(_) => f(&mut Scratch::new(sensor)),
    })
}

/// Element types whose all-zero bytes are the value zero.
trait Zeroed: Copy {}
impl Zeroed for u8 {}
impl Zeroed for u32 {}
impl Zeroed for f32 {}

/// `vec![0; len]` that reports an allocation failure instead of aborting the process. Zeroed by
/// the allocator, as `vec!` is: fresh pages come zeroed, so nothing is written twice.
fn zeroed<T: Zeroed>(len: usize) -> Result<Vec<T>> {
    let bytes = std::mem::size_of::<T>().saturating_mul(len);
    let failed = || Error::Memory(format!("cannot allocate {:.1} GB", bytes as f64 / 1e9));
    let layout = std::alloc::Layout::array::<T>(len).map_err(|_| failed())?;
    if layout.size() == 0 {
        return Ok(Vec::new());
    }
    // SAFETY: the layout has a non-zero size.
    let ptr = unsafe { std::alloc::alloc_zeroed(layout) }.cast::<T>();
    if ptr.is_null() {
        return Err(failed());
    }
    // SAFETY: `ptr` comes from the global allocator with the layout of `len` elements of T, all
    // of them initialised, since zero bytes are a valid T (`Zeroed`).
    Ok(unsafe { Vec::from_raw_parts(ptr, len, len) })
}

/// An owned frame buffer of any element type.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameBuf {
    U8(Vec<u8>),
    U32(Vec<u32>),
    F32(Vec<f32>),
}

impl FrameBuf {
    /// A zeroed buffer of `len` elements; an error, not an abort, when memory runs out (a
    /// corrupt timestamp can ask for a stack of frames larger than the machine).
    pub fn zeros(dtype: FrameDtype, len: usize) -> Result<Self> {
        let buf = match dtype {
            FrameDtype::U8 => FrameBuf::U8(zeroed(len)?),
            FrameDtype::U32 => FrameBuf::U32(zeroed(len)?),
            FrameDtype::F32 => FrameBuf::F32(zeroed(len)?),
        };
        match &buf {
            FrameBuf::U8(v) => crate::sys::os::huge_pages(v),
            FrameBuf::U32(v) => crate::sys::os::huge_pages(v),
            FrameBuf::F32(v) => crate::sys::os::huge_pages(v),
        }
        Ok(buf)
    }

    pub fn as_mut(&mut self) -> FrameMut<'_> {
        match self {
            FrameBuf::U8(v) => FrameMut::U8(v),
            FrameBuf::U32(v) => FrameMut::U32(v),
            FrameBuf::F32(v) => FrameMut::F32(v),
        }
    }

    /// Frame `k` of `len` elements inside a stacked buffer.
    pub fn frame_mut(&mut self, k: usize, len: usize) -> FrameMut<'_> {
        let r = k * len..(k + 1) * len;
        match self {
            FrameBuf::U8(v) => FrameMut::U8(&mut v[r]),
            FrameBuf::U32(v) => FrameMut::U32(&mut v[r]),
            FrameBuf::F32(v) => FrameMut::F32(&mut v[r]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::events::column::testing::Owned;

    #[test]
    fn every_name_builds_the_representation_that_bears_it() {
        for name in NAMES {
            assert_eq!(Representation::from_name(name, &Params::DEFAULT).unwrap().name(), name);
        }
        assert!(Representation::from_name("rgb", &Params::DEFAULT).is_err());
    }

    fn frame_u8(rep: Representation, ev: &[(u16, u16, i64, i8)], w: usize, h: usize) -> Vec<u8> {
        let owned = Owned::new(ev);
        match render(rep, &owned.events(), Sensor::new(w, h).unwrap(), None).unwrap() {
            FrameBuf::U8(v) => v,
            _ => unreachable!(),
        }
    }

    #[test]
    fn empty_accumulate_frame_is_white() {
        let f = frame_u8(Representation::Accumulate { percentile: 99.0 }, &[], 3, 2);
        assert!(f.iter().all(|&v| v == 255));
    }

    #[test]
    fn on_renders_red_off_renders_blue_ties_go_to_on() {
        // pixel 0: ON only; pixel 1: OFF only; pixel 2: one of each (tie).
        let f = frame_u8(Representation::Accumulate { percentile: 99.0 }, &[(0, 0, 0, 1), (1, 0, 1, 0), (2, 0, 2, 1), (2, 0, 3, 0)], 3, 1);
        assert_eq!(f, vec![255, 0, 0, 0, 0, 255, 255, 0, 0]);
    }

    #[test]
    fn countmask_marks_green_where_any_event_fell() {
        let f = frame_u8(Representation::CountMask { percentile: 99.0 }, &[(0, 0, 0, 1), (1, 0, 1, 0)], 3, 1);
        assert_eq!(f, vec![255, 255, 0, 0, 255, 255, 0, 0, 0]);
    }

    #[test]
    fn a_thread_rendering_inside_a_render_gets_fresh_planes() {
        // What a rayon worker does when it steals another frame's job while waiting on its own.
        let sensor = Sensor::new(3, 1).unwrap();
        let outer = with_scratch(sensor, |_| frame_u8(Representation::Accumulate { percentile: 99.0 }, &[(1, 0, 0, 0)], 3, 1));
        assert_eq!(outer, vec![255, 255, 255, 0, 0, 255, 255, 255, 255]);
    }

    #[test]
    fn every_representation_overwrites_the_whole_buffer() {
        // What `render_to`'s callers rely on when they pass memory that was never zeroed. The
        // larger sensor splits the time frames into pixel blocks, the last one partial.
        for (w, h) in [(5u16, 3u16), (150, 120)] {
            overwrites_the_whole_buffer(Sensor::new(w as usize, h as usize).unwrap(), w - 1, h - 1);
        }
    }

    fn overwrites_the_whole_buffer(sensor: Sensor, x_max: u16, y_max: u16) {
        let reps = [
            Representation::Accumulate { percentile: 99.0 },
            Representation::CountMask { percentile: 99.0 },
            Representation::Histogram,
            Representation::TimeSurface { max_window_ms: 30.0 },
            Representation::Voxel { bins: 3 },
            Representation::ExpTimeSurface { tau_us: 5000.0 },
        ];
        for ev in [vec![], vec![(0u16, 0u16, 10i64, 1i8), (x_max, y_max, 20, 0), (x_max, y_max, 30, -1), (x_max / 2, y_max / 2, 40, 1)]] {
            let owned = Owned::new(&ev);
            for rep in reps {
                let len = rep.frame_len(sensor).unwrap();
                let mut frames = [FrameBuf::zeros(rep.dtype(), len).unwrap(), FrameBuf::zeros(rep.dtype(), len).unwrap()];
                match &mut frames[1] {
                    FrameBuf::U8(v) => v.fill(0xAB),
                    FrameBuf::U32(v) => v.fill(0xDEAD_BEEF),
                    FrameBuf::F32(v) => v.fill(f32::NAN),
                }
                for f in &mut frames {
                    render_to(rep, &owned.events(), sensor, Some(50), f.as_mut()).unwrap();
                }
                let bits = |f: &FrameBuf| match f {
                    FrameBuf::U8(v) => v.iter().map(|&x| x as u32).collect::<Vec<_>>(),
                    FrameBuf::U32(v) => v.clone(),
                    FrameBuf::F32(v) => v.iter().map(|x| x.to_bits()).collect(),
                };
                assert_eq!(bits(&frames[0]), bits(&frames[1]), "{rep:?}, {} events", ev.len());
            }
        }
    }

    #[test]
    fn bad_percentile_is_rejected() {
        let owned = Owned::new(&[]);
        let err = render(Representation::Accumulate { percentile: 101.0 }, &owned.events(), Sensor::new(1, 1).unwrap(), None);
        assert!(err.is_err());
    }
}
