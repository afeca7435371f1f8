//! EVT 2.0 payloads: the chunked and whole index agree, and every range read gives exactly the
//! events a naive sequential decode filters to the same range.
#![no_main]
use libfuzzer_sys::fuzz_target;
use megaevent_core::formats::evt2::{plan, write, Chunk, Index, BLOCK_WORDS, RECORD_BYTES};

type Record = (u16, u16, i64, u8);

/// The format as the module documents it, one word after another.
fn reference(payload: &[u8]) -> Vec<Record> {
    let mut high = None;
    let mut out = Vec::new();
    for c in payload.chunks_exact(4) {
        let w = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
        match w >> 28 {
            0 | 1 => {
                if let Some(h) = high {
                    let t = ((h as i64) << 6) | ((w >> 22) & 63) as i64;
                    out.push((((w >> 11) & 0x7FF) as u16, (w & 0x7FF) as u16, t, (w >> 28) as u8));
                }
            }
            8 => high = Some(w & 0x0FFF_FFFF),
            _ => {}
        }
    }
    out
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
    let mut spread = [1usize, 7, 64, 300][ctl[0] as usize & 3];
    if (body.len() / 4) * spread > 1 << 20 {
        spread = 1;
    }
    let mut payload = Vec::with_capacity(body.len() * spread);
    for c in body.chunks(4) {
        payload.extend_from_slice(c);
        if c.len() == 4 {
            for _ in 1..spread {
                payload.extend_from_slice(&0xA000_0000u32.to_le_bytes());
            }
        }
    }
    let index = Index::build(&payload);
    let mut chunked = Index::default();
    for c in payload.chunks(4 * BLOCK_WORDS * (1 + ctl[1] as usize % 3)) {
        chunked.extend(c).expect("whole-block chunks");
    }
    assert_eq!(chunked, index);
    let all = reference(&payload);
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
        ranges.push((t0, t0 + 1 + (b as u64 % 200) as i64));
    }
    for (t0, t1) in ranges {
        let want: Vec<Record> = all.iter().copied().filter(|e| e.2 >= t0 && e.2 < t1).collect();
        assert_eq!(read(&payload, &index, t0, t1), want, "[{t0}, {t1})");
    }
});
