//! The npz writer on arbitrary events: the zip parses back (local headers, central directory,
//! CRCs, deflate) to `.npy` members holding exactly the columns written, and the bytes are the
//! same on a second write.
#![no_main]
use libfuzzer_sys::fuzz_target;
use megaevent_core::formats::write_npz;
use std::io::Read;

fn u16_at(b: &[u8], at: usize) -> usize {
    u16::from_le_bytes([b[at], b[at + 1]]) as usize
}

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize
}

/// (name, npy bytes) of every member, checked against the central directory.
fn members(zip: &[u8]) -> Vec<(String, Vec<u8>)> {
    let eocd = zip.len() - 22;
    assert_eq!(u32_at(zip, eocd), 0x0605_4b50);
    let (count, cd_size, cd_start) = (u16_at(zip, eocd + 10), u32_at(zip, eocd + 12), u32_at(zip, eocd + 16));
    assert_eq!(cd_start + cd_size, eocd);
    let mut at = cd_start;
    let mut out = Vec::new();
    for _ in 0..count {
        assert_eq!(u32_at(zip, at), 0x0201_4b50);
        let (method, crc, csize, size) = (u16_at(zip, at + 10), u32_at(zip, at + 16), u32_at(zip, at + 20), u32_at(zip, at + 24));
        let name_len = u16_at(zip, at + 28);
        let local = u32_at(zip, at + 42);
        let name = String::from_utf8(zip[at + 46..at + 46 + name_len].to_vec()).unwrap();
        at += 46 + name_len;
        assert_eq!(u32_at(zip, local), 0x0403_4b50);
        assert_eq!((u16_at(zip, local + 8), u32_at(zip, local + 14)), (method, crc));
        assert_eq!(&zip[local + 30..local + 30 + name_len], name.as_bytes());
        let start = local + 30 + name_len + u16_at(zip, local + 28);
        let raw = &zip[start..start + csize];
        let data = match method {
            0 => raw.to_vec(),
            8 => {
                let mut v = Vec::new();
                flate2::read::DeflateDecoder::new(raw).read_to_end(&mut v).unwrap();
                v
            }
            m => panic!("method {m}"),
        };
        assert_eq!(data.len(), size);
        assert_eq!(crc32fast::hash(&data) as usize, crc);
        out.push((name, data));
    }
    assert_eq!(at, eocd);
    out
}

/// The data of a 1-D `.npy`, checking its header's dtype and length.
fn npy<'a>(b: &'a [u8], descr: &str, len: usize) -> &'a [u8] {
    assert_eq!(&b[..8], b"\x93NUMPY\x01\x00");
    let hlen = u16_at(b, 8);
    let dict = std::str::from_utf8(&b[10..10 + hlen]).unwrap();
    assert_eq!(dict.trim_end(), format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': ({len},), }}"));
    assert_eq!((10 + hlen) % 64, 0);
    &b[10 + hlen..]
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 5 {
        return;
    }
    let (ctl, body) = data.split_at(5);
    let recs: Vec<&[u8]> = body.chunks_exact(13).collect();
    let x: Vec<u16> = recs.iter().map(|r| u16::from_le_bytes([r[0], r[1]])).collect();
    let y: Vec<u16> = recs.iter().map(|r| u16::from_le_bytes([r[2], r[3]])).collect();
    let t: Vec<i64> = recs.iter().map(|r| i64::from_le_bytes(r[4..12].try_into().unwrap())).collect();
    let p: Vec<i8> = recs.iter().map(|r| r[12] as i8).collect();
    let (height, width) = (u16_at(ctl, 0), u16_at(ctl, 2));
    let compress = ctl[4] & 1 == 1;
    let mut zip = Vec::new();
    if ctl[4] & 2 == 2 && !x.is_empty() {
        assert!(write_npz(&x, &y[1..], &t, &p, height, width, compress, &mut zip).is_err());
        return;
    }
    write_npz(&x, &y, &t, &p, height, width, compress, &mut zip).unwrap();
    let mut again = vec![1u8; 3];
    write_npz(&x, &y, &t, &p, height, width, compress, &mut again).unwrap();
    assert_eq!(zip, again);
    let m = members(&zip);
    let names: Vec<&str> = m.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["x.npy", "y.npy", "t.npy", "p.npy", "resolution.npy"]);
    let n = x.len();
    let le16 = |v: &[u16]| v.iter().flat_map(|a| a.to_le_bytes()).collect::<Vec<u8>>();
    assert_eq!(npy(&m[0].1, "<u2", n), le16(&x));
    assert_eq!(npy(&m[1].1, "<u2", n), le16(&y));
    assert_eq!(npy(&m[2].1, "<i8", n), t.iter().flat_map(|a| a.to_le_bytes()).collect::<Vec<u8>>());
    assert_eq!(npy(&m[3].1, "|i1", n), p.iter().map(|&a| a as u8).collect::<Vec<u8>>());
    let res: Vec<u8> = [height as i64, width as i64].iter().flat_map(|a| a.to_le_bytes()).collect();
    assert_eq!(npy(&m[4].1, "<i8", 2), res);
});
