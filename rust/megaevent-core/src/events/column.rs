//! Zero-copy views of event fields.
//!
//! Event arrays arrive as NumPy structured arrays (tonic, eventcv, h5py) whose fields have any
//! integer width and sit at any byte offset inside a record, possibly unaligned. A [`Column`]
//! reads one field straight out of the record bytes, so no field is ever copied out of the
//! user's array. Kernels read columns in small chunks ([`CHUNK`]) so the dtype dispatch happens
//! once per chunk rather than once per event.

use crate::error::{Error, Result};

/// Events read per dispatch; small enough to stay in L1.
pub const CHUNK: usize = 1024;

/// Bytes of one event record as megaevent stores them: x u16, y u16, t i64, p i8 (little-endian,
/// packed), `megaevent.events.EVENT_DTYPE`.
pub const RECORD_BYTES: usize = 13;

/// Storage type of one field (native byte order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dtype {
    Bool,
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    U64,
    I64,
}

impl Dtype {
    pub fn size(self) -> usize {
        match self {
            Dtype::Bool | Dtype::U8 | Dtype::I8 => 1,
            Dtype::U16 | Dtype::I16 => 2,
            Dtype::U32 | Dtype::I32 => 4,
            Dtype::U64 | Dtype::I64 => 8,
        }
    }

    /// Parses a NumPy type character (`dtype.char`-like codes: `?bBhHiIlLqQ`) or a name.
    pub fn parse(code: &str) -> Option<Dtype> {
        Some(match code {
            "?" | "bool" => Dtype::Bool,
            "B" | "u1" | "uint8" => Dtype::U8,
            "b" | "i1" | "int8" => Dtype::I8,
            "H" | "u2" | "uint16" => Dtype::U16,
            "h" | "i2" | "int16" => Dtype::I16,
            "I" | "u4" | "uint32" => Dtype::U32,
            "i" | "i4" | "int32" => Dtype::I32,
            "Q" | "L" | "u8" | "uint64" => Dtype::U64,
            "q" | "l" | "i8" | "int64" => Dtype::I64,
            _ => return None,
        })
    }
}

/// One field of `len` records: the value of record `i` starts at `offset + i * stride`.
#[derive(Clone, Copy, Debug)]
pub struct Column<'a> {
    bytes: &'a [u8],
    offset: usize,
    stride: usize,
    len: usize,
    dtype: Dtype,
}

macro_rules! read_as {
    ($self:ident, $i:expr, $t:ty) => {{
        let at = $self.offset + $i * $self.stride;
        <$t>::from_ne_bytes($self.bytes[at..at + std::mem::size_of::<$t>()].try_into().unwrap())
    }};
}

impl<'a> Column<'a> {
    /// Checks that every record of the field lies inside `bytes`.
    pub fn new(bytes: &'a [u8], offset: usize, stride: usize, len: usize, dtype: Dtype) -> Result<Self> {
        if len > 0 {
            let last_end = (len - 1).checked_mul(stride).and_then(|v| v.checked_add(offset)).and_then(|v| v.checked_add(dtype.size()));
            if stride < dtype.size() || last_end.is_none_or(|end| end > bytes.len()) {
                return Err(Error::Length(format!(
                    "a column of {len} {dtype:?} values (offset {offset}, stride {stride}) does not fit in {} bytes",
                    bytes.len()
                )));
            }
        }
        Ok(Column { bytes, offset, stride, len, dtype })
    }

    /// A densely packed column of native values (e.g. a plain `Vec<u16>` turned into bytes).
    pub fn dense(bytes: &'a [u8], dtype: Dtype) -> Result<Self> {
        if !bytes.len().is_multiple_of(dtype.size()) {
            return Err(Error::Length(format!("{} bytes is not a whole number of {dtype:?}", bytes.len())));
        }
        Column::new(bytes, 0, dtype.size(), bytes.len() / dtype.size(), dtype)
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn dtype(&self) -> Dtype {
        self.dtype
    }

    /// An error for a uint64 timestamp past i64::MAX. Kernels read times as i64, where such a
    /// time would saturate and land its event in the wrong window or voxel bin.
    pub fn check_times(&self) -> Result<()> {
        if self.dtype != Dtype::U64 || self.len == 0 {
            return Ok(());
        }
        // The OR of every time, branch-free; the offender is looked for only when its top bit is set.
        let first = self.bytes[self.offset..].as_ptr();
        // SAFETY: `Column::new` checked that every record's 8 bytes lie inside `bytes`.
        let high = (0..self.len).fold(0u64, |acc, i| acc | unsafe { first.add(i * self.stride).cast::<u64>().read_unaligned() });
        if high >> 63 == 0 {
            return Ok(());
        }
        let i = (0..self.len).find(|&i| read_as!(self, i, u64) > i64::MAX as u64).expect("a time has its top bit set");
        Err(Error::invalid(format!("t[{i}] = {} µs does not fit an int64 timestamp", read_as!(self, i, u64))))
    }

    /// Value of record `i` widened to i64 (u64 beyond i64::MAX saturates).
    #[inline]
    pub fn get(&self, i: usize) -> i64 {
        match self.dtype {
            Dtype::Bool | Dtype::U8 => self.bytes[self.offset + i * self.stride] as i64,
            Dtype::I8 => self.bytes[self.offset + i * self.stride] as i8 as i64,
            Dtype::U16 => read_as!(self, i, u16) as i64,
            Dtype::I16 => read_as!(self, i, i16) as i64,
            Dtype::U32 => read_as!(self, i, u32) as i64,
            Dtype::I32 => read_as!(self, i, i32) as i64,
            Dtype::U64 => read_as!(self, i, u64).min(i64::MAX as u64) as i64,
            Dtype::I64 => read_as!(self, i, i64),
        }
    }

    /// Widens records `start .. start + out.len()` into `out`, one dtype dispatch per call.
    #[inline]
    pub fn fill(&self, start: usize, out: &mut [i64]) {
        assert!(start + out.len() <= self.len, "column read past its end");
        let base = self.bytes.as_ptr();
        macro_rules! fill_loop {
            ($t:ty, $widen:expr) => {
                for (k, o) in out.iter_mut().enumerate() {
                    // SAFETY: `new` checked that every record `< len` lies inside `bytes`, and
                    // `slice` only narrows; unaligned reads are what structured arrays need.
                    let v = unsafe { std::ptr::read_unaligned(base.add(self.offset + (start + k) * self.stride) as *const $t) };
                    *o = $widen(v);
                }
            };
        }
        match self.dtype {
            Dtype::Bool | Dtype::U8 => fill_loop!(u8, |v: u8| v as i64),
            Dtype::I8 => fill_loop!(i8, |v: i8| v as i64),
            Dtype::U16 => fill_loop!(u16, |v: u16| v as i64),
            Dtype::I16 => fill_loop!(i16, |v: i16| v as i64),
            Dtype::U32 => fill_loop!(u32, |v: u32| v as i64),
            Dtype::I32 => fill_loop!(i32, |v: i32| v as i64),
            Dtype::U64 => fill_loop!(u64, |v: u64| v.min(i64::MAX as u64) as i64),
            Dtype::I64 => fill_loop!(i64, |v: i64| v),
        }
    }

    /// Pointer to record 0's value and the record stride, for kernels monomorphised on a field
    /// type (see [`Field`]). `new` guarantees records `0..len` lie inside the bytes.
    #[inline]
    pub(crate) fn raw(&self) -> (*const u8, usize) {
        (self.bytes.as_ptr().wrapping_add(self.offset), self.stride)
    }

    /// How many leading records can be read as `width` bytes from the field's start without
    /// leaving the buffer (a 32-bit gather reads 4, a whole-record load 16).
    pub(crate) fn safe_len(&self, width: usize) -> usize {
        match self.bytes.len().checked_sub(self.offset + width) {
            Some(room) if self.len > 0 => self.len.min(room / self.stride + 1),
            _ => 0,
        }
    }

    /// The records `start..end` as a column of their own.
    pub fn slice(&self, start: usize, end: usize) -> Column<'a> {
        assert!(start <= end && end <= self.len);
        Column { offset: self.offset + start * self.stride, len: end - start, ..*self }
    }
}

/// A field type read straight out of the record bytes, for kernels specialised on a layout.
pub(crate) trait Field: Copy {
    const DTYPES: &'static [Dtype];
    /// The value as a pixel coordinate: sign-extended, so a negative one lands far off the sensor.
    ///
    /// # Safety
    /// `at` must point at `size_of::<Self>()` readable bytes.
    unsafe fn coord(at: *const u8) -> u64;
    /// Whether the value is an OFF polarity (`p <= 0`).
    ///
    /// # Safety
    /// As for `coord`.
    unsafe fn is_off(at: *const u8) -> bool;
}

macro_rules! field {
    ($t:ty, $($d:ident),+) => {
        impl Field for $t {
            const DTYPES: &'static [Dtype] = &[$(Dtype::$d),+];
            #[inline(always)]
            unsafe fn coord(at: *const u8) -> u64 {
                std::ptr::read_unaligned(at as *const $t) as i64 as u64
            }
            #[inline(always)]
            #[allow(unused_comparisons)]
            unsafe fn is_off(at: *const u8) -> bool {
                std::ptr::read_unaligned(at as *const $t) <= 0
            }
        }
    };
}
field!(u8, U8, Bool);
field!(i8, I8);
field!(u16, U16);
field!(i16, I16);
field!(u32, U32);
field!(i32, I32);
field!(i64, I64);

impl Field for u64 {
    const DTYPES: &'static [Dtype] = &[Dtype::U64];
    #[inline(always)]
    unsafe fn coord(at: *const u8) -> u64 {
        std::ptr::read_unaligned(at as *const u64)
    }
    #[inline(always)]
    unsafe fn is_off(at: *const u8) -> bool {
        std::ptr::read_unaligned(at as *const u64) == 0
    }
}

/// An event stream: pixel coordinates, optional timestamps (µs) and polarity (ON when `p > 0`).
#[derive(Clone, Copy, Debug)]
pub struct Events<'a> {
    pub x: Column<'a>,
    pub y: Column<'a>,
    pub t: Option<Column<'a>>,
    pub p: Column<'a>,
}

impl<'a> Events<'a> {
    pub fn new(x: Column<'a>, y: Column<'a>, t: Option<Column<'a>>, p: Column<'a>) -> Result<Self> {
        let n = x.len();
        let t_len = t.map_or(n, |t| t.len());
        if y.len() != n || p.len() != n || t_len != n {
            return Err(Error::Length(format!("fields have different lengths: x {n}, y {}, t {t_len}, p {}", y.len(), p.len())));
        }
        Ok(Events { x, y, t, p })
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Timestamps, or an error for kernels that need them.
    /// Checked for uint64 times past i64 here, where a kernel is about to read them (the count
    /// kernels never do, and skip that pass).
    pub fn times(&self) -> Result<Column<'a>> {
        let t = self.t.ok_or_else(|| Error::invalid("this representation needs timestamps, but the events have no 't' field"))?;
        t.check_times()?;
        Ok(t)
    }

    pub fn slice(&self, start: usize, end: usize) -> Events<'a> {
        Events {
            x: self.x.slice(start, end),
            y: self.y.slice(start, end),
            t: self.t.map(|t| t.slice(start, end)),
            p: self.p.slice(start, end),
        }
    }

    /// Calls `f(first_index, xs, ys, ps)` over chunks of at most [`CHUNK`] events.
    #[inline]
    pub fn for_each_chunk(&self, mut f: impl FnMut(usize, &[i64], &[i64], &[i64]) -> Result<()>) -> Result<()> {
        let mut xs = [0i64; CHUNK];
        let mut ys = [0i64; CHUNK];
        let mut ps = [0i64; CHUNK];
        let mut start = 0;
        while start < self.len() {
            let n = CHUNK.min(self.len() - start);
            self.x.fill(start, &mut xs[..n]);
            self.y.fill(start, &mut ys[..n]);
            self.p.fill(start, &mut ps[..n]);
            f(start, &xs[..n], &ys[..n], &ps[..n])?;
            start += n;
        }
        Ok(())
    }
}

/// A sensor of `width` x `height` pixels (tonic's `sensor_size = (W, H)`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sensor {
    pub width: usize,
    pub height: usize,
}

impl Sensor {
    pub fn new(width: usize, height: usize) -> Result<Self> {
        if width == 0 || height == 0 {
            return Err(Error::EmptySensor { width, height });
        }
        if width.checked_mul(height).is_none_or(|n| n > (1 << 31)) {
            return Err(Error::invalid(format!("sensor {width} x {height} is too large")));
        }
        Ok(Sensor { width, height })
    }

    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// Pixel index of (x, y), or the out-of-bounds error for event `index`.
    #[inline]
    pub fn index(&self, index: usize, x: i64, y: i64) -> Result<usize> {
        if (x as u64) < self.width as u64 && (y as u64) < self.height as u64 {
            Ok(y as usize * self.width + x as usize)
        } else {
            Err(Error::OutOfBounds { index, x, y, width: self.width, height: self.height })
        }
    }
}

#[cfg(test)]
pub(crate) mod testing {
    use super::*;

    /// Owns dense columns so tests can build [`Events`] quickly.
    pub struct Owned {
        pub x: Vec<u8>,
        pub y: Vec<u8>,
        pub t: Vec<u8>,
        pub p: Vec<u8>,
    }

    impl Owned {
        pub fn new(ev: &[(u16, u16, i64, i8)]) -> Self {
            Owned {
                x: ev.iter().flat_map(|e| e.0.to_ne_bytes()).collect(),
                y: ev.iter().flat_map(|e| e.1.to_ne_bytes()).collect(),
                t: ev.iter().flat_map(|e| e.2.to_ne_bytes()).collect(),
                p: ev.iter().flat_map(|e| e.3.to_ne_bytes()).collect(),
            }
        }
        pub fn events(&self) -> Events<'_> {
            Events::new(
                Column::dense(&self.x, Dtype::U16).unwrap(),
                Column::dense(&self.y, Dtype::U16).unwrap(),
                Some(Column::dense(&self.t, Dtype::I64).unwrap()),
                Column::dense(&self.p, Dtype::I8).unwrap(),
            )
            .unwrap()
        }
    }

    #[test]
    fn unaligned_strided_fields_read_back() {
        // records of 7 bytes: i16 x at offset 1, u32 t at offset 3
        let mut bytes = vec![0u8; 7 * 3];
        for i in 0..3 {
            bytes[i * 7 + 1..i * 7 + 3].copy_from_slice(&(-(i as i16) - 5).to_ne_bytes());
            bytes[i * 7 + 3..i * 7 + 7].copy_from_slice(&(1000 + i as u32).to_ne_bytes());
        }
        let x = Column::new(&bytes, 1, 7, 3, Dtype::I16).unwrap();
        let t = Column::new(&bytes, 3, 7, 3, Dtype::U32).unwrap();
        assert_eq!((0..3).map(|i| x.get(i)).collect::<Vec<_>>(), vec![-5, -6, -7]);
        let mut out = [0i64; 2];
        t.fill(1, &mut out);
        assert_eq!(out, [1001, 1002]);
    }

    #[test]
    fn column_past_the_buffer_is_rejected() {
        let bytes = [0u8; 10];
        assert!(Column::new(&bytes, 4, 4, 2, Dtype::U32).is_err());
        assert!(Column::new(&bytes, 2, 4, 2, Dtype::U32).is_ok());
        // An offset near usize::MAX must not wrap round to a small end that fits.
        assert!(Column::new(&bytes, usize::MAX, 4, 2, Dtype::U32).is_err());
        assert!(Column::new(&bytes, usize::MAX - 1, 1, 1, Dtype::U32).is_err());
    }
}
