//! `.npz` event files as the authors' tools read them: a zip of `x.npy` (uint16), `y.npy`
//! (uint16), `t.npy` (int64, µs), `p.npy` (int8, +1 ON / -1 OFF) and `resolution.npy`
//! (int64 `[H, W]`), what `np.savez` (stored) or `np.savez_compressed` (deflate) writes.
//!
//! Written here rather than with a zip crate: the format needed is small (no zip64, no
//! encryption), and every byte is fixed (entry times are 1980-01-01 00:00), so the same events
//! always give the same file.

use crate::error::{Error, Result};
use flate2::write::DeflateEncoder;
use std::io::Write;

/// Little-endian bytes of a slice of plain integers (a view on little-endian machines).
trait LeBytes {
    fn le_bytes(&self) -> std::borrow::Cow<'_, [u8]>;
}

macro_rules! le_bytes {
    ($($t:ty),*) => {$(
        impl LeBytes for [$t] {
            fn le_bytes(&self) -> std::borrow::Cow<'_, [u8]> {
                if cfg!(target_endian = "little") {
                    // SAFETY: plain integers have no padding and every byte pattern is valid u8;
                    // the view covers exactly the slice's memory and borrows it.
                    std::borrow::Cow::Borrowed(unsafe { std::slice::from_raw_parts(self.as_ptr() as *const u8, std::mem::size_of_val(self)) })
                } else {
                    std::borrow::Cow::Owned(self.iter().flat_map(|v| v.to_le_bytes()).collect())
                }
            }
        }
    )*};
}
le_bytes!(u16, i64, i8);

/// The `.npy` version 1.0 header of a 1-D array (padded so the data starts 64-byte aligned).
fn npy_header(descr: &str, len: usize) -> Vec<u8> {
    let dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({len},), }}");
    let unpadded = 10 + dict.len() + 1;
    let total = unpadded.div_ceil(64) * 64;
    let mut h = Vec::with_capacity(total);
    h.extend_from_slice(b"\x93NUMPY\x01\x00");
    h.extend_from_slice(&((total - 10) as u16).to_le_bytes());
    h.extend_from_slice(dict.as_bytes());
    h.resize(total - 1, b' ');
    h.push(b'\n');
    h
}

struct Entry {
    name: &'static str,
    offset: u32,
    crc: u32,
    compressed: u32,
    size: u32,
    method: u16,
}

const DOS_DATE_1980_01_01: u16 = (1 << 5) | 1;

fn u32_of(n: usize, what: &str) -> Result<u32> {
    u32::try_from(n).map_err(|_| Error::invalid(format!("{what} of {n} bytes is too large for an npz without zip64")))
}

fn local_header(out: &mut Vec<u8>, e: &Entry) {
    out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
    out.extend_from_slice(&20u16.to_le_bytes()); // version needed: 2.0
    out.extend_from_slice(&0u16.to_le_bytes()); // flags
    out.extend_from_slice(&e.method.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes()); // time 00:00
    out.extend_from_slice(&DOS_DATE_1980_01_01.to_le_bytes());
    out.extend_from_slice(&e.crc.to_le_bytes());
    out.extend_from_slice(&e.compressed.to_le_bytes());
    out.extend_from_slice(&e.size.to_le_bytes());
    out.extend_from_slice(&(e.name.len() as u16).to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes()); // extra length
    out.extend_from_slice(e.name.as_bytes());
}

fn central_header(out: &mut Vec<u8>, e: &Entry) {
    out.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
    out.extend_from_slice(&20u16.to_le_bytes()); // made by: 2.0, MS-DOS attributes
    out.extend_from_slice(&20u16.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&e.method.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&DOS_DATE_1980_01_01.to_le_bytes());
    out.extend_from_slice(&e.crc.to_le_bytes());
    out.extend_from_slice(&e.compressed.to_le_bytes());
    out.extend_from_slice(&e.size.to_le_bytes());
    out.extend_from_slice(&(e.name.len() as u16).to_le_bytes());
    out.extend_from_slice(&[0; 8]); // extra, comment, disk, internal attributes
    out.extend_from_slice(&0u32.to_le_bytes()); // external attributes
    out.extend_from_slice(&e.offset.to_le_bytes());
    out.extend_from_slice(e.name.as_bytes());
}

#[allow(clippy::too_many_arguments)]
fn add_entry(
    out: &mut Vec<u8>,
    entries: &mut Vec<Entry>,
    name: &'static str,
    descr: &str,
    len: usize,
    data: &[u8],
    compress: bool,
    scratch: &mut Vec<u8>,
) -> Result<()> {
    let header = npy_header(descr, len);
    let mut crc = crc32fast::Hasher::new();
    crc.update(&header);
    crc.update(data);
    let size = u32_of(header.len() + data.len(), name)?;
    let offset = u32_of(out.len(), "npz")?;
    let mut e = Entry { name, offset, crc: crc.finalize(), compressed: size, size, method: 0 };
    if compress {
        scratch.clear();
        let mut z = DeflateEncoder::new(std::mem::take(scratch), flate2::Compression::fast());
        let io = |err: std::io::Error| Error::invalid(format!("deflate failed: {err}"));
        z.write_all(&header).map_err(io)?;
        z.write_all(data).map_err(io)?;
        *scratch = z.finish().map_err(io)?;
        e.compressed = u32_of(scratch.len(), name)?;
        e.method = 8;
        local_header(out, &e);
        out.extend_from_slice(scratch);
    } else {
        local_header(out, &e);
        out.extend_from_slice(&header);
        out.extend_from_slice(data);
    }
    entries.push(e);
    Ok(())
}

/// Writes the npz bytes of one event stream into `out` (cleared first). `compress` deflates
/// each member (zlib level 1), as `np.savez_compressed` does; otherwise members are stored.
#[allow(clippy::too_many_arguments)]
pub fn write_npz(x: &[u16], y: &[u16], t: &[i64], p: &[i8], height: usize, width: usize, compress: bool, out: &mut Vec<u8>) -> Result<()> {
    let n = x.len();
    if y.len() != n || t.len() != n || p.len() != n {
        return Err(Error::Length(format!("event columns differ in length: x {n}, y {}, t {}, p {}", y.len(), t.len(), p.len())));
    }
    out.clear();
    out.reserve(if compress { n * 4 } else { n * 13 + 1024 });
    let mut entries = Vec::with_capacity(5);
    let mut scratch = Vec::new();
    let resolution = [height as i64, width as i64];
    add_entry(out, &mut entries, "x.npy", "<u2", n, &x.le_bytes(), compress, &mut scratch)?;
    add_entry(out, &mut entries, "y.npy", "<u2", n, &y.le_bytes(), compress, &mut scratch)?;
    add_entry(out, &mut entries, "t.npy", "<i8", n, &t.le_bytes(), compress, &mut scratch)?;
    add_entry(out, &mut entries, "p.npy", "|i1", n, &p.le_bytes(), compress, &mut scratch)?;
    add_entry(out, &mut entries, "resolution.npy", "<i8", 2, &resolution[..].le_bytes(), compress, &mut scratch)?;
    let cd_start = u32_of(out.len(), "npz")?;
    for e in &entries {
        central_header(out, e);
    }
    let cd_size = u32_of(out.len() - cd_start as usize, "npz directory")?;
    u32_of(out.len(), "npz")?;
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0; 4]); // disk numbers
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    out.extend_from_slice(&(entries.len() as u16).to_le_bytes());
    out.extend_from_slice(&cd_size.to_le_bytes());
    out.extend_from_slice(&cd_start.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes()); // comment length
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_headers_are_64_byte_aligned_and_newline_terminated() {
        for len in [0, 1, 12345, usize::MAX >> 4] {
            let h = npy_header("<i8", len);
            assert_eq!(h.len() % 64, 0);
            assert_eq!(*h.last().unwrap(), b'\n');
            assert_eq!(u16::from_le_bytes([h[8], h[9]]) as usize, h.len() - 10);
        }
    }

    #[test]
    fn same_events_give_the_same_bytes_and_mismatched_columns_fail() {
        let (x, y, t, p) = (vec![1u16, 2], vec![3u16, 4], vec![0i64, 5], vec![1i8, -1]);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        write_npz(&x, &y, &t, &p, 4, 5, true, &mut a).unwrap();
        write_npz(&x, &y, &t, &p, 4, 5, true, &mut b).unwrap();
        assert_eq!(a, b);
        assert!(a.starts_with(b"PK\x03\x04"));
        assert!(write_npz(&x, &y[..1], &t, &p, 4, 5, false, &mut a).is_err());
    }
}
