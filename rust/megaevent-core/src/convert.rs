//! Dataset conversion, one batch at a time: each job reads an image file, decodes it, resizes it,
//! runs I2E and writes either the event stream (`.npz`) or the rendered frame (PNG), in parallel
//! over the jobs on the current rayon pool.
//!
//! Guarantees, whatever the input: every job gets a status (ok with its event count, skipped,
//! failed with a reason naming what is wrong, or cancelled); nothing panics out of
//! [`convert_batch`]; an output appears only complete, by writing a temporary file in the output's
//! folder and renaming it into place ([`TEMP_SUFFIX`] marks the temporary files a killed run
//! leaves, which the driver removes on the next run).

use crate::events::column::{Column, Dtype, Events, Sensor};
use crate::error::{Error, Result};
use crate::i2e::{self, EventList, Variant};
use crate::imaging::png::{encode_png, Level, Pixels};
use crate::formats::write_npz;
use crate::imaging::{decode_rgb, decode_rgb_draft, Crop, Filter, Geometry, Resizer, RgbImage, Size};
use crate::frames::render::{render_into, FrameMut, Representation, Scratch};
use crate::FrameDtype;
use rayon::prelude::*;
use std::ffi::OsString;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Instant;

/// What each job writes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Output {
    /// The event stream: keys `x, y, t, p, resolution`; `compress` deflates the members.
    Npz { compress: bool },
    /// The rendered frame of an RGB representation (accumulate or countmask) as PNG.
    Png { representation: Representation, level: Level },
}

/// Options shared by every job of a conversion.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Options {
    pub size: Size,
    pub crop: Crop,
    pub filter: Filter,
    /// Decode JPEGs at 1/2, 1/4 or 1/8 scale in the DCT domain when the crop box stays at least
    /// the output size (Pillow's `draft`): faster, but not the pixels of a full decode + resize.
    pub draft: bool,
    pub variant: Variant,
    /// Seeds the I2E's random choices; job `index` uses `Rng::for_item(seed, index)`.
    pub seed: u64,
    pub output: Output,
    /// PNG: run I2E straight into the frame (no event list). `false` builds the event list and
    /// renders it, which gives the same frame and lets a benchmark time I2E and rendering apart.
    pub fused: bool,
    /// Flush each output to disk before renaming it (survives power loss, costs a sync per file).
    pub fsync: bool,
    /// Replace existing outputs; otherwise a job whose output exists is skipped.
    pub overwrite: bool,
}

impl Options {
    pub fn validate(&self) -> Result<()> {
        self.variant.validate()?;
        match self.size {
            Size::Exact { width, height } if width == 0 || height == 0 || width > i2e::MAX_SIDE || height > i2e::MAX_SIDE => {
                return Err(Error::invalid(format!("output size {width} x {height} must lie in [1, {}] on each side", i2e::MAX_SIDE)))
            }
            Size::ShortSide(n) if n == 0 || n > i2e::MAX_SIDE => {
                return Err(Error::invalid(format!("short side {n} must lie in [1, {}]", i2e::MAX_SIDE)))
            }
            _ => {}
        }
        if let Output::Png { representation, .. } = self.output {
            representation.validate()?;
            if representation.dtype() != FrameDtype::U8 {
                return Err(Error::invalid(format!(
                    "PNG output renders accumulate or countmask frames, not '{}'; write npz event streams instead",
                    representation.name()
                )));
            }
        }
        Ok(())
    }
}

/// One image to convert; `index` picks its random stream (stable per image, not per batch).
#[derive(Clone, Debug)]
pub struct Job {
    pub src: PathBuf,
    pub dst: PathBuf,
    pub index: u64,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Written; the event count (`None` for fused PNG frames, which never list the events).
    Ok { events: Option<u64> },
    /// The output already existed and `overwrite` is off.
    Skipped,
    /// Not written; the reason names what was wrong (the path is the driver's to add).
    Failed(String),
    /// Not started because the batch was cancelled.
    Cancelled,
}

/// Stage names of [`Report::nanos`], in pipeline order.
pub const STAGES: [&str; 7] = ["read", "decode", "resize", "i2e", "render", "encode", "write"];

#[derive(Clone, Debug)]
pub struct Report {
    pub outcome: Outcome,
    /// Wall time spent in each of [`STAGES`] for this job (the fused path counts I2E and
    /// rendering together under `i2e`).
    pub nanos: [u64; 7],
    /// CPU time of the worker thread in each stage: unlike wall time, it does not grow when
    /// other processes share the cores (on non-Unix systems it equals the wall time).
    pub cpu_nanos: [u64; 7],
}

/// Suffix of the temporary files outputs are written to before their rename.
pub const TEMP_SUFFIX: &str = ".megaevent-tmp";

/// Reused buffers of one worker thread.
#[derive(Default)]
struct Worker {
    file: Vec<u8>,
    decoded: RgbImage,
    resized: Vec<u8>,
    events: EventList,
    frame: Vec<u8>,
    encoded: Vec<u8>,
    resizer: Resizer,
    scratch: Option<(Sensor, Scratch)>,
}

impl Worker {
    /// Drops the buffers after an unusually large image, so one panorama does not pin hundreds
    /// of megabytes per thread for the rest of the run.
    fn trim(&mut self) {
        const KEEP: usize = 64 << 20;
        let big = self.file.capacity() > KEEP
            || self.decoded.data.capacity() > KEEP
            || self.resized.capacity() > KEEP
            || self.frame.capacity() > KEEP
            || self.encoded.capacity() > KEEP
            || self.events.x.capacity() > KEEP / 2;
        if big {
            *self = Worker::default();
        }
    }
}

struct Clock {
    nanos: [u64; 7],
    cpu_nanos: [u64; 7],
    last: Instant,
    last_cpu: u64,
}


impl Clock {
    fn new() -> Self {
        Clock { nanos: [0; 7], cpu_nanos: [0; 7], last: Instant::now(), last_cpu: crate::sys::os::thread_cpu_nanos().unwrap_or(0) }
    }

    fn lap(&mut self, stage: usize) {
        let now = Instant::now();
        let wall = (now - self.last).as_nanos() as u64;
        self.nanos[stage] += wall;
        self.last = now;
        match crate::sys::os::thread_cpu_nanos() {
            Some(cpu) => {
                self.cpu_nanos[stage] += cpu.saturating_sub(self.last_cpu);
                self.last_cpu = cpu;
            }
            None => self.cpu_nanos[stage] += wall,
        }
    }
}

/// Converts every job, in parallel on the current rayon pool. Results are in job order.
/// `cancel` is polled before each job: once set, jobs not yet started report `Cancelled`.
pub fn convert_batch(jobs: &[Job], options: &Options, cancel: &AtomicBool) -> Result<Vec<Report>> {
    options.validate()?;
    Ok(jobs
        .par_iter()
        .with_max_len(1) // one job per task: images differ in cost, so let idle threads steal
        .map(|job| {
            if cancel.load(Ordering::Relaxed) {
                return Report { outcome: Outcome::Cancelled, nanos: [0; 7], cpu_nanos: [0; 7] };
            }
            let mut clock = Clock::new();
            let outcome = with_worker(|worker| {
                let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| convert_one(worker, job, options, &mut clock)));
                let outcome = match run {
                    Ok(Ok(outcome)) => outcome,
                    Ok(Err(e)) => Outcome::Failed(e.to_string()),
                    Err(panic) => {
                        // A worker that panicked may hold half-updated buffers: start afresh.
                        *worker = Worker::default();
                        let msg = panic
                            .downcast_ref::<&str>()
                            .map(|s| s.to_string())
                            .or_else(|| panic.downcast_ref::<String>().cloned())
                            .unwrap_or_else(|| "unknown".into());
                        Outcome::Failed(format!("internal error (panic: {msg})"))
                    }
                };
                worker.trim();
                outcome
            });
            Report { outcome, nanos: clock.nanos, cpu_nanos: clock.cpu_nanos }
        })
        .collect())
}

thread_local! {
    // Per pool thread, kept across batches: the buffers of one image are reused by the next.
    static WORKER: std::cell::RefCell<Worker> = std::cell::RefCell::new(Worker::default());
}

fn with_worker<T>(f: impl FnOnce(&mut Worker) -> T) -> T {
    WORKER.with(|cell| match cell.try_borrow_mut() {
        Ok(mut w) => f(&mut w),
        Err(_) => f(&mut Worker::default()), // re-entered (a nested pool): use a fresh one
    })
}

fn convert_one(w: &mut Worker, job: &Job, o: &Options, clock: &mut Clock) -> Result<Outcome> {
    if !o.overwrite && job.dst.exists() {
        return Ok(Outcome::Skipped);
    }
    let (resized, h, wd) = load_rgb(w, &job.src, o, clock)?;
    let rgb: &[u8] = if resized { &w.resized } else { &w.decoded.data };
    let events = match o.output {
        Output::Npz { compress } => {
            i2e::events_into(rgb, h, wd, &o.variant, o.seed, job.index, &mut w.events)?;
            clock.lap(3);
            let ev = &w.events;
            write_npz(&ev.x, &ev.y, &ev.t, &ev.p, h, wd, compress, &mut w.encoded)?;
            Some(ev.len() as u64)
        }
        Output::Png { representation, level } => {
            let sensor = Sensor::new(wd, h)?;
            w.frame.resize(representation.frame_len(sensor)?, 0);
            let count = if o.fused {
                let n = i2e::frame_into(rgb, h, wd, &o.variant, o.seed, job.index, representation, FrameMut::U8(&mut w.frame))?;
                clock.lap(3);
                Some(n)
            } else {
                i2e::events_into(rgb, h, wd, &o.variant, o.seed, job.index, &mut w.events)?;
                clock.lap(3);
                let scratch = match &mut w.scratch {
                    Some((s, scratch)) if *s == sensor => scratch,
                    slot => &mut slot.insert((sensor, Scratch::new(sensor))).1,
                };
                let ev = &w.events;
                let events = Events::new(
                    Column::dense(as_bytes_u16(&ev.x), Dtype::U16)?,
                    Column::dense(as_bytes_u16(&ev.y), Dtype::U16)?,
                    Some(Column::dense(as_bytes_i64(&ev.t), Dtype::I64)?),
                    Column::dense(as_bytes_i8(&ev.p), Dtype::I8)?,
                )?;
                render_into(representation, &events, sensor, Some(o.variant.span_us()), scratch, FrameMut::U8(&mut w.frame), false)?;
                clock.lap(4);
                Some(ev.len() as u64)
            };
            encode_png(Pixels::U8(&w.frame), wd, h, 3, level, &mut w.encoded)?;
            count
        }
    };
    clock.lap(5);
    write_atomic(&job.dst, &w.encoded, o.fsync).map_err(|e| Error::invalid(format!("cannot write {}: {e}", job.dst.display())))?;
    clock.lap(6);
    Ok(Outcome::Ok { events })
}

/// Reads, decodes and resizes `src` into the worker's buffers: the image is `w.resized` when
/// the first value is true, else `w.decoded` (already the output size); then its height, width.
fn load_rgb(w: &mut Worker, src: &Path, o: &Options, clock: &mut Clock) -> Result<(bool, usize, usize)> {
    read_into(src, &mut w.file).map_err(|e| Error::invalid(format!("cannot read: {e}")))?;
    clock.lap(0);
    let (full_w, full_h) = if o.draft {
        decode_rgb_draft(&w.file, |fw, fh| draft_factor(fw, fh, o), &mut w.decoded)?
    } else {
        decode_rgb(&w.file, &mut w.decoded)?;
        (w.decoded.width, w.decoded.height)
    };
    clock.lap(1);
    let (sw, sh) = (w.decoded.width, w.decoded.height);
    // The output size comes from the full image; a reduced decode only rescales the box.
    let mut geo = Geometry::plan(full_w, full_h, o.size, o.crop)?;
    if (sw, sh) != (full_w, full_h) {
        let (fx, fy) = (sw as f64 / full_w as f64, sh as f64 / full_h as f64);
        geo.left *= fx;
        geo.box_width = (geo.box_width * fx).min(sw as f64 - geo.left);
        geo.top *= fy;
        geo.box_height = (geo.box_height * fy).min(sh as f64 - geo.top);
    }
    let resized = !geo.is_identity(sw, sh);
    if resized {
        w.resizer.resize(&w.decoded, &geo, o.filter, &mut w.resized)?;
    }
    clock.lap(2);
    Ok((resized, geo.height, geo.width))
}

/// The frames of `sources` in memory, as [`convert_batch`] would write them as PNG (the same
/// reading, decoding, resizing and fused I2E, image `i` seeded by `indices[i]`), stacked into
/// `out`: `N` frames of `height` x `width` x 3 bytes, for an exact output size and an RGB
/// representation. Parallel over the images on the current rayon pool. Per image: `Ok` with the
/// event count, or why it failed (its frame is then zeros); an error only for bad arguments.
pub fn frames_batch(
    sources: &[PathBuf],
    indices: &[u64],
    options: &Options,
    out: &mut [u8],
) -> Result<Vec<std::result::Result<u64, String>>> {
    options.validate()?;
    let Size::Exact { width, height } = options.size else {
        return Err(Error::invalid(format!("frames in memory need an exact output size, not {:?}", options.size)));
    };
    let Output::Png { representation, .. } = options.output else {
        return Err(Error::invalid("frames in memory are RGB frames (accumulate or countmask), not npz event streams"));
    };
    let len = width * height * 3;
    if sources.len() != indices.len() || sources.len().checked_mul(len) != Some(out.len()) {
        return Err(Error::Length(format!(
            "{} sources, {} indices and {} bytes for frames of {len}",
            sources.len(),
            indices.len(),
            out.len()
        )));
    }
    if sources.is_empty() {
        return Ok(Vec::new());
    }
    Ok(out
        .par_chunks_mut(len)
        .with_max_len(1) // images differ in cost: let idle threads steal
        .zip(sources.par_iter().zip(indices.par_iter()))
        .map(|(frame, (src, &index))| {
            let mut clock = Clock::new();
            let result = with_worker(|w| {
                let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| -> Result<u64> {
                    let (resized, h, wd) = load_rgb(w, src, options, &mut clock)?;
                    let rgb: &[u8] = if resized { &w.resized } else { &w.decoded.data };
                    i2e::frame_into(rgb, h, wd, &options.variant, options.seed, index, representation, FrameMut::U8(frame))
                }));
                let result = match run {
                    Ok(r) => r.map_err(|e| e.to_string()),
                    Err(_) => {
                        *w = Worker::default();
                        Err("internal error (panic)".to_string())
                    }
                };
                w.trim();
                result
            });
            if result.is_err() {
                frame.fill(0);
            }
            result
        })
        .collect())
}

/// The largest JPEG reduction (8, 4, 2 or 1) that still leaves at least one source pixel per
/// output pixel across the crop box.
fn draft_factor(width: usize, height: usize, o: &Options) -> usize {
    let Ok(geo) = Geometry::plan(width, height, o.size, o.crop) else { return 1 };
    [8, 4, 2]
        .into_iter()
        .find(|&d| {
            let (sw, sh) = (width.div_ceil(d) as f64 / width as f64, height.div_ceil(d) as f64 / height as f64);
            (geo.box_width * sw).floor() >= geo.width as f64 && (geo.box_height * sh).floor() >= geo.height as f64
        })
        .unwrap_or(1)
}

/// Largest image file read (bytes): no JPEG or PNG within [`crate::imaging::MAX_PIXELS`] needs more.
pub const MAX_FILE_BYTES: u64 = 1 << 30;

fn read_into(path: &Path, buf: &mut Vec<u8>) -> std::io::Result<()> {
    use std::io::Read;
    let f = std::fs::File::open(path)?;
    buf.clear();
    if let Ok(meta) = f.metadata() {
        if meta.is_dir() {
            return Err(std::io::Error::other("is a directory"));
        }
        if meta.len() > MAX_FILE_BYTES {
            return Err(std::io::Error::other(format!("file of {} bytes is larger than the {MAX_FILE_BYTES}-byte limit", meta.len())));
        }
        buf.reserve(meta.len() as usize);
    }
    // `take` bounds a file that grows while it is read (or lies about its size).
    f.take(MAX_FILE_BYTES + 1).read_to_end(buf)?;
    if buf.len() as u64 > MAX_FILE_BYTES {
        return Err(std::io::Error::other(format!("file is larger than the {MAX_FILE_BYTES}-byte limit")));
    }
    Ok(())
}

macro_rules! as_bytes {
    ($name:ident, $t:ty) => {
        fn $name(v: &[$t]) -> &[u8] {
            // SAFETY: plain integers have no padding; the byte view covers the same memory and
            // lives as long as the borrow of `v`.
            unsafe { std::slice::from_raw_parts(v.as_ptr() as *const u8, std::mem::size_of_val(v)) }
        }
    };
}
as_bytes!(as_bytes_u16, u16);
as_bytes!(as_bytes_i64, i64);
as_bytes!(as_bytes_i8, i8);

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Longest output name whose temporary name keeps it whole: the temporary adds up to 44 bytes
/// (a dot, `.{pid}-{n}` and the suffix) and a name may have 255.
const TEMP_NAME_WHOLE: usize = 255 - 48;

/// The name a temporary file of `name` is made from: `name` itself, or, for a name too long to
/// take the temporary's additions, its first 180 bytes, `~` and a hash of the whole name (so
/// the driver can still tell which output a leftover belongs to).
pub fn temp_stem(name: &std::ffi::OsStr) -> OsString {
    let bytes = name.as_encoded_bytes();
    if bytes.len() <= TEMP_NAME_WHOLE {
        return name.to_owned();
    }
    // FNV-1a: stable across builds and platforms, unlike the std hasher.
    let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3));
    // Cut at a character boundary of a UTF-8 name, else right after an ASCII byte.
    let cut = match std::str::from_utf8(bytes) {
        Ok(s) => (0..=180).rev().find(|&i| s.is_char_boundary(i)),
        Err(_) => (1..=180).rev().find(|&i| bytes[i - 1].is_ascii()),
    };
    // SAFETY: `OsStr` may be split right after any valid UTF-8 substring, which a char boundary
    // and an ASCII byte both end.
    let mut stem = unsafe { std::ffi::OsStr::from_encoded_bytes_unchecked(&bytes[..cut.unwrap_or(0)]) }.to_owned();
    stem.push(format!("~{hash:016x}"));
    stem
}

/// The temporary name of `dst`: `.{stem}.{pid}-{n}.megaevent-tmp` in the same folder (see
/// [`temp_stem`]), so the rename never crosses file systems and the driver can tell which output
/// a leftover belongs to.
pub fn temp_path(dst: &Path) -> PathBuf {
    let mut name = OsString::from(".");
    name.push(temp_stem(dst.file_name().unwrap_or_default()));
    name.push(format!(".{}-{}{TEMP_SUFFIX}", std::process::id(), TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)));
    dst.with_file_name(name)
}

/// Writes `bytes` to `dst` through a temporary file and a rename: readers, and a rerun after a
/// crash, see either no file or the whole file.
pub fn write_atomic(dst: &Path, bytes: &[u8], fsync: bool) -> std::io::Result<()> {
    let dir = dst.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let tmp = temp_path(dst);
    let open = || std::fs::OpenOptions::new().write(true).create_new(true).open(&tmp);
    // Folders are created on the first miss only: one syscall fewer per file in the common case.
    let mut f = match open() {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            std::fs::create_dir_all(dir)?;
            open()?
        }
        other => other?,
    };
    let result = (|| {
        f.write_all(bytes)?;
        if fsync {
            f.sync_all()?;
        }
        drop(f);
        std::fs::rename(&tmp, dst)?;
        if fsync {
            // The rename itself is durable only once the folder is.
            std::fs::File::open(dir)?.sync_all()?;
        }
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::i2e::{Published, Saccade};
    use crate::imaging::jpeg::encode_jpeg;

    #[test]
    fn outputs_with_names_up_to_the_limit_are_written_atomically() {
        // 255 bytes is the longest name most file systems take; the temporary adds ~25.
        let dir = std::env::temp_dir().join(format!("megaevent-longname-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for name in ["a".repeat(207), "b".repeat(251) + ".png", "é".repeat(125) + ".png"] {
            let dst = dir.join(&name);
            write_atomic(&dst, b"data", false).unwrap();
            assert_eq!(std::fs::read(&dst).unwrap(), b"data", "{} bytes", name.len());
            let stem = temp_stem(std::ffi::OsStr::new(&name));
            assert!(temp_path(&dst).file_name().unwrap().len() <= 255);
            assert_eq!(stem == *name, name.len() <= TEMP_NAME_WHOLE);
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn scene(w: usize, h: usize) -> Vec<u8> {
        (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                let v = if (x / 7 + y / 5) % 2 == 0 { 40 } else { 210 };
                [v, (x * 255 / w) as u8, (y * 255 / h) as u8]
            })
            .collect()
    }

    fn options(output: Output) -> Options {
        Options {
            size: Size::Exact { width: 32, height: 24 },
            crop: Crop::None,
            filter: Filter::Bicubic,
            draft: false,
            variant: Variant::Saccade(Saccade::default()),
            seed: 7,
            output,
            fused: true,
            fsync: false,
            overwrite: false,
        }
    }

    fn tempdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("megaevent-convert-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn bad_files_fail_with_reasons_good_ones_are_written_and_no_temp_files_remain() {
        let d = tempdir("mixed");
        std::fs::write(d.join("good.jpg"), encode_jpeg(&scene(64, 48), 64, 48, 3, 90).unwrap()).unwrap();
        std::fs::write(d.join("empty.jpg"), b"").unwrap();
        std::fs::write(d.join("text.jpg"), b"not an image").unwrap();
        let jobs: Vec<Job> = ["good", "empty", "text", "missing"]
            .iter()
            .enumerate()
            .map(|(i, n)| Job { src: d.join(format!("{n}.jpg")), dst: d.join("out").join(format!("{n}.npz")), index: i as u64 })
            .collect();
        let reports = convert_batch(&jobs, &options(Output::Npz { compress: false }), &AtomicBool::new(false)).unwrap();
        assert!(matches!(reports[0].outcome, Outcome::Ok { events: Some(n) } if n > 0));
        let reason = |i: usize| match &reports[i].outcome {
            Outcome::Failed(r) => r.clone(),
            other => panic!("job {i}: {other:?}"),
        };
        assert!(reason(1).contains("empty file"));
        assert!(reason(2).contains("not a JPEG or PNG"));
        assert!(reason(3).contains("cannot read"));
        let names: Vec<_> = std::fs::read_dir(d.join("out")).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![OsString::from("good.npz")]);
        // A rerun skips what exists.
        let again = convert_batch(&jobs[..1], &options(Output::Npz { compress: false }), &AtomicBool::new(false)).unwrap();
        assert_eq!(again[0].outcome, Outcome::Skipped);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn fused_and_unfused_png_frames_are_identical() {
        let d = tempdir("fused");
        std::fs::write(d.join("a.jpg"), encode_jpeg(&scene(64, 48), 64, 48, 3, 90).unwrap()).unwrap();
        for variant in [Variant::Saccade(Saccade::default()), Variant::Published(Published::default())] {
            let mut bytes = Vec::new();
            for fused in [true, false] {
                let dst = d.join(format!("{fused}.png"));
                let mut o = options(Output::Png { representation: Representation::Accumulate { percentile: 99.0 }, level: Level::Fast });
                o.variant = variant;
                o.fused = fused;
                let r = convert_batch(&[Job { src: d.join("a.jpg"), dst: dst.clone(), index: 3 }], &o, &AtomicBool::new(false)).unwrap();
                assert!(matches!(r[0].outcome, Outcome::Ok { .. }), "{:?}", r[0].outcome);
                bytes.push(std::fs::read(&dst).unwrap());
                std::fs::remove_file(&dst).unwrap();
            }
            assert_eq!(bytes[0], bytes[1]);
        }
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn frames_in_memory_are_the_frames_convert_writes() {
        let d = tempdir("memory");
        std::fs::write(d.join("a.jpg"), encode_jpeg(&scene(64, 48), 64, 48, 3, 90).unwrap()).unwrap();
        std::fs::write(d.join("bad.jpg"), b"not an image").unwrap();
        let o = options(Output::Png { representation: Representation::Accumulate { percentile: 99.0 }, level: Level::Fast });
        let jobs =
            [Job { src: d.join("a.jpg"), dst: d.join("a5.png"), index: 5 }, Job { src: d.join("a.jpg"), dst: d.join("a6.png"), index: 6 }];
        assert!(convert_batch(&jobs, &o, &AtomicBool::new(false)).unwrap().iter().all(|r| matches!(r.outcome, Outcome::Ok { .. })));
        let sources = [d.join("a.jpg"), d.join("bad.jpg"), d.join("a.jpg")];
        let mut out = vec![1u8; 3 * 32 * 24 * 3];
        let r = frames_batch(&sources, &[5, 0, 6], &o, &mut out).unwrap();
        assert!(r[0].is_ok() && r[2].is_ok());
        assert!(r[1].as_ref().unwrap_err().contains("not a JPEG or PNG"), "{:?}", r[1]);
        let frame = 32 * 24 * 3;
        assert!(out[frame..2 * frame].iter().all(|&v| v == 0));
        for (k, name) in [(0, "a5.png"), (2, "a6.png")] {
            let mut img = RgbImage::default();
            decode_rgb(&std::fs::read(d.join(name)).unwrap(), &mut img).unwrap();
            assert_eq!(img.data, &out[k * frame..(k + 1) * frame], "{name}");
        }
        assert_ne!(out[..frame], out[2 * frame..], "each index draws its own saccade");
        assert!(frames_batch(&sources, &[5, 0], &o, &mut out).is_err());
        assert!(frames_batch(&sources, &[5, 0, 6], &options(Output::Npz { compress: false }), &mut out).is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn draft_decoding_keeps_the_output_size_and_picks_the_largest_safe_reduction() {
        let mut o = options(Output::Npz { compress: false });
        o.size = Size::Exact { width: 224, height: 224 };
        assert_eq!(draft_factor(640, 480, &o), 2);
        assert_eq!(draft_factor(1920, 1080, &o), 4);
        assert_eq!(draft_factor(300, 300, &o), 1);
        o.crop = Crop::Center;
        o.size = Size::ShortSide(100);
        assert_eq!(draft_factor(1600, 900, &o), 8);
        let d = tempdir("draft");
        std::fs::write(d.join("a.jpg"), encode_jpeg(&scene(640, 480), 640, 480, 3, 90).unwrap()).unwrap();
        o.draft = true;
        o.output = Output::Png { representation: Representation::Accumulate { percentile: 99.0 }, level: Level::Fast };
        let r = convert_batch(&[Job { src: d.join("a.jpg"), dst: d.join("a.png"), index: 0 }], &o, &AtomicBool::new(false)).unwrap();
        assert!(matches!(r[0].outcome, Outcome::Ok { .. }), "{:?}", r[0].outcome);
        let mut img = RgbImage::default();
        decode_rgb(&std::fs::read(d.join("a.png")).unwrap(), &mut img).unwrap();
        assert_eq!((img.width, img.height), (100, 100));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn cancelled_batches_start_nothing_and_png_needs_an_rgb_representation() {
        let jobs = vec![Job { src: "nowhere.jpg".into(), dst: "nowhere.npz".into(), index: 0 }];
        let r = convert_batch(&jobs, &options(Output::Npz { compress: true }), &AtomicBool::new(true)).unwrap();
        assert_eq!(r[0].outcome, Outcome::Cancelled);
        let o = options(Output::Png { representation: Representation::Histogram, level: Level::Fast });
        assert!(convert_batch(&jobs, &o, &AtomicBool::new(false)).is_err());
    }
}
