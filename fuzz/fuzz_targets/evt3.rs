//! EVT 3.0 payloads: the chunked and whole index agree, a payload is refused exactly when a naive
//! sequential decode finds a word it cannot decode, and every range read gives exactly the events
//! that decode filters to the same range.
#![no_main]
use libfuzzer_sys::fuzz_target;
use megaevent_core::formats::evt2::RECORD_BYTES;
use megaevent_core::formats::evt3::{plan, write, Chunk, Index, BLOCK_WORDS, WRAP_FALL};

type Record = (u16, u16, i64, u8);

/// The format as the module documents it, one word after another; None where it refuses one.
fn reference(payload: &[u8]) -> Option<Vec<Record>> {
    let (mut base, mut t, mut y, mut x, mut p) = (None::<i64>, 0i64, 0u16, 0u32, 0u8);
    let mut out = Vec::new();
    for c in payload.chunks_exact(2) {
        let w = u16::from_le_bytes([c[0], c[1]]);
        let (kind, d) = (w >> 12, w & 0xFFF);
        if matches!(kind, 0x1 | 0x9 | 0xB | 0xC | 0xD) {
            return None;
        }
        let Some(b) = base else {
            if kind == 0x8 {
                base = Some((d as i64) << 12);
                t = (d as i64) << 12;
            }
            continue;
        };
        match kind {
            0x0 => y = d & 0x7FF,
            0x2 => out.push((d & 0x7FF, y, t, (d >> 11) as u8)),
            0x3 => (x, p) = ((d & 0x7FF) as u32, (d >> 11) as u8),
            0x4 | 0x5 => {
                let width = if kind == 0x4 { 12 } else { 8 };
                for j in 0..width {
                    if d >> j & 1 == 1 {
                        if x + j >= 2048 {
                            return None;
                        }
                        out.push(((x + j) as u16, y, t, p));
                    }
                }
                x += width;
            }
            0x6 => t = b + d as i64,
            0x8 => {
                let prev = ((b >> 12) & 0xFFF) as u16;
                let wraps = (b >> 24) + (prev >= d && prev - d >= WRAP_FALL) as i64;
                base = Some((wraps << 24) | ((d as i64) << 12));
                t = base.unwrap();
            }
            _ => {}
        }
    }
    Some(out)
}

fn read(payload: &[u8], index: &Index, t0: i64, t1: i64) -> Vec<Record> {
    let (first_block, bytes) = index.span(t0, t1);
    let chunk = Chunk { bytes: &payload[bytes], first_block };
    let p = plan(chunk, index, t0, t1).expect("plan of unchanged bytes");
    let mut out = vec![0u8; p.len() * RECORD_BYTES];
    write(chunk, index, &p, &mut out).expect("write of unchanged bytes");
    out.chunks_exact(RECORD_BYTES)
        .map(|r| {
            let x = u16::from_le_bytes([r[0], r[1]]);
            let y = u16::from_le_bytes([r[2], r[3]]);
            (x, y, i64::from_le_bytes(r[4..12].try_into().unwrap()), r[12])
        })
        .collect()
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 18 {
        return;
    }
    let (ctl, body) = data.split_at(18);
    // Small inputs reach several blocks when each word is followed by filler (trigger) words.
    let mut spread = [1usize, 7, 64, 600][ctl[0] as usize & 3];
    if (body.len() / 2) * spread > 1 << 21 {
        spread = 1;
    }
    let mut payload = Vec::with_capacity(body.len() * spread);
    for c in body.chunks(2) {
        payload.extend_from_slice(c);
        if c.len() == 2 {
            for _ in 1..spread {
                payload.extend_from_slice(&0xA000u16.to_le_bytes());
            }
        }
    }
    let Some(all) = reference(&payload) else {
        assert!(Index::build(&payload).is_err());
        return;
    };
    let index = Index::build(&payload).expect("a payload the reference decodes");
    let mut chunked = Index::default();
    for c in payload.chunks(2 * BLOCK_WORDS * (1 + ctl[1] as usize % 3)) {
        chunked.extend(c).expect("whole-block chunks");
    }
    assert_eq!(chunked, index);
    assert_eq!(index.events as usize, all.len());
    assert_eq!(index.first_t, all.first().map(|e| e.2));
    assert_eq!(index.last_t, all.last().map(|e| e.2));
    let a = i64::from_le_bytes(ctl[2..10].try_into().unwrap());
    let b = i64::from_le_bytes(ctl[10..18].try_into().unwrap());
    let mut ranges = vec![(i64::MIN, i64::MAX), (a, b)];
    if let (Some(lo), Some(hi)) = (all.iter().map(|e| e.2).min(), all.iter().map(|e| e.2).max()) {
        // Ranges inside the data, where block skipping and whole-block counting happen.
        let span = (hi - lo + 2) as u64;
        let t0 = lo - 1 + (a as u64 % span) as i64;
        ranges.push((t0, t0 + 1 + (b as u64 % span) as i64));
        ranges.push((t0, t0 + 1 + (b as u64 % 5000) as i64));
    }
    for (t0, t1) in ranges {
        let want: Vec<Record> = all.iter().copied().filter(|e| e.2 >= t0 && e.2 < t1).collect();
        assert_eq!(read(&payload, &index, t0, t1), want, "[{t0}, {t1})");
    }
});
