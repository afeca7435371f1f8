//! Prophesee EVT 2.0 payloads: 32-bit little-endian words decoded to events, with a sparse
//! index for reading a time range without decoding the whole file.
//!
//! A word's top 4 bits are its type. CD_OFF (0) and CD_ON (1) are events: bits 27..22 the low
//! 6 bits of the timestamp (µs), 21..11 x, 10..0 y. EVT_TIME_HIGH (8) sets the timestamp's upper
//! 28 bits (bits 27..0); events before the first one take 0, as eventcv and Metavision do. Every
//! other type (triggers, OTHERS, CONTINUED) carries no CD event and is skipped.
//!
//! The only decoder state is the TIME_HIGH in effect, so the payload splits into blocks of
//! [`BLOCK_WORDS`] decoded in parallel, each from the TIME_HIGH in effect at its first word.

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Words per block of the index: 256 KiB of payload, decoded by one task.
pub const BLOCK_WORDS: usize = 1 << 16;

/// Bytes of one event record as megaevent stores them: x u16, y u16, t i64, p i8 (little-endian,
/// packed), `megaevent.events.EVENT_DTYPE`.
pub const RECORD_BYTES: usize = 13;

const TIME_HIGH: u32 = 8;

#[inline(always)]
fn word(payload: &[u8], i: usize) -> u32 {
    u32::from_le_bytes([payload[4 * i], payload[4 * i + 1], payload[4 * i + 2], payload[4 * i + 3]])
}

/// Words `begin..end` of the payload, each read with one load.
#[inline(always)]
fn words(payload: &[u8], begin: usize, end: usize) -> impl Iterator<Item = u32> + '_ {
    payload[4 * begin..4 * end].chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

#[inline(always)]
fn event_time(high: u32, w: u32) -> i64 {
    ((high as i64) << 6) | ((w >> 22) & 63) as i64
}

/// The sparse index of a payload, from one pass over it.
#[derive(Clone, Debug, PartialEq)]
pub struct Index {
    /// Payload words (the payload's length / 4; a trailing partial word is not one).
    pub words: usize,
    /// The TIME_HIGH in effect at the first word of each block, then at the payload's end.
    pub block_high: Vec<u32>,
    /// CD events in each block.
    pub block_events: Vec<u32>,
    /// CD events in the payload.
    pub events: u64,
    /// Timestamps of the first and the last event in file order.
    pub first_t: Option<i64>,
    pub last_t: Option<i64>,
    /// Whether TIME_HIGH never steps back; range reads skip blocks only then.
    pub monotone: bool,
}

/// What one block holds, for [`Index::build`].
struct BlockScan {
    first_high: Option<u32>,
    last_high: Option<u32>,
    monotone: bool,
    events: u64,
    first_event: Option<usize>,
    last_event: Option<usize>,
}

fn scan_block(payload: &[u8], begin: usize, end: usize) -> BlockScan {
    let (mut first_high, mut last_high, mut monotone, mut events) = (None, None::<u32>, true, 0u64);
    let (mut first_event, mut last_event) = (None, None);
    for (i, w) in (begin..end).zip(words(payload, begin, end)) {
        match w >> 28 {
            0 | 1 => {
                events += 1;
                first_event.get_or_insert(i);
                last_event = Some(i);
            }
            TIME_HIGH => {
                let high = w & 0x0FFF_FFFF;
                monotone &= last_high.is_none_or(|last| high >= last);
                first_high.get_or_insert(high);
                last_high = Some(high);
            }
            _ => {}
        }
    }
    BlockScan { first_high, last_high, monotone, events, first_event, last_event }
}

impl Index {
    /// Indexes `payload` (the bytes after the header), in parallel over blocks.
    pub fn build(payload: &[u8]) -> Index {
        let words = payload.len() / 4;
        let blocks = words.div_ceil(BLOCK_WORDS);
        let scans: Vec<BlockScan> =
            (0..blocks).into_par_iter().map(|b| scan_block(payload, b * BLOCK_WORDS, ((b + 1) * BLOCK_WORDS).min(words))).collect();
        let (mut high, mut monotone, mut events) = (0u32, true, 0u64);
        let mut block_high = Vec::with_capacity(blocks + 1);
        for s in &scans {
            block_high.push(high);
            monotone &= s.monotone && s.first_high.is_none_or(|first| first >= high);
            high = s.last_high.unwrap_or(high);
            events += s.events;
        }
        block_high.push(high);
        // A block holds at most 2^16 words, so its count fits a u32.
        let block_events = scans.iter().map(|s| s.events as u32).collect();
        let mut index = Index { words, block_high, block_events, events, first_t: None, last_t: None, monotone };
        index.first_t = scans.iter().find_map(|s| s.first_event).map(|i| index.time_at(payload, i));
        index.last_t = scans.iter().rev().find_map(|s| s.last_event).map(|i| index.time_at(payload, i));
        index
    }

    /// The timestamp of the event at word `i`, decoding from its block's start.
    fn time_at(&self, payload: &[u8], i: usize) -> i64 {
        let b = i / BLOCK_WORDS;
        let mut high = self.block_high[b];
        for w in words(payload, b * BLOCK_WORDS, i) {
            if w >> 28 == TIME_HIGH {
                high = w & 0x0FFF_FFFF;
            }
        }
        event_time(high, word(payload, i))
    }

    /// The blocks that can hold events with `t0 <= t < t1`. Events from block `b` on are at
    /// or after `block_high[b] << 6` and those before it before `(block_high[b] + 1) << 6`,
    /// when TIME_HIGH never steps back.
    fn blocks(&self, t0: i64, t1: i64) -> std::ops::Range<usize> {
        let starts = &self.block_high[..self.block_events.len()];
        if !self.monotone || t1 <= t0 {
            return if t1 <= t0 { 0..0 } else { 0..starts.len() };
        }
        let first = starts.partition_point(|&h| ((h as i64 + 1) << 6) <= t0).saturating_sub(1);
        let end = starts.partition_point(|&h| ((h as i64) << 6) < t1);
        first..end.max(first)
    }

    /// Whether every event of block `b` lies in `[t0, t1)`: when TIME_HIGH never steps back,
    /// they lie in `[block_high[b] << 6, (block_high[b + 1] + 1) << 6)`.
    fn inside(&self, b: usize, t0: i64, t1: i64) -> bool {
        self.monotone && ((self.block_high[b] as i64) << 6) >= t0 && ((self.block_high[b + 1] as i64 + 1) << 6) <= t1
    }

    fn check(&self, payload: &[u8]) -> Result<()> {
        if payload.len() / 4 != self.words {
            return Err(Error::Length(format!("an index of {} words for a payload of {} bytes", self.words, payload.len())));
        }
        Ok(())
    }
}

/// Calls `f(t, word)` for each event of block `b` in `[t0, t1)`, in file order.
#[inline(always)]
fn for_each_event(payload: &[u8], index: &Index, b: usize, t0: i64, t1: i64, mut f: impl FnMut(i64, u32)) {
    let mut high = index.block_high[b];
    for w in words(payload, b * BLOCK_WORDS, ((b + 1) * BLOCK_WORDS).min(index.words)) {
        match w >> 28 {
            0 | 1 => {
                let t = event_time(high, w);
                if t >= t0 && t < t1 {
                    f(t, w);
                }
            }
            TIME_HIGH => high = w & 0x0FFF_FFFF,
            _ => {}
        }
    }
}

/// A range read planned by [`plan`]: the blocks it decodes and where each block's events go.
#[derive(Clone, Debug)]
pub struct Plan {
    t0: i64,
    t1: i64,
    first_block: usize,
    /// Events before each planned block, then the total.
    offsets: Vec<usize>,
}

impl Plan {
    /// Events the read gives.
    pub fn len(&self) -> usize {
        *self.offsets.last().expect("a plan has a total")
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Counts the events with `t0 <= t < t1` block by block (pass 1 of a range read).
pub fn plan(payload: &[u8], index: &Index, t0: i64, t1: i64) -> Result<Plan> {
    index.check(payload)?;
    let blocks = index.blocks(t0, t1);
    let counts: Vec<usize> = blocks
        .clone()
        .into_par_iter()
        .map(|b| {
            if index.inside(b, t0, t1) {
                return index.block_events[b] as usize;
            }
            let mut n = 0;
            for_each_event(payload, index, b, t0, t1, |_, _| n += 1);
            n
        })
        .collect();
    let mut offsets = Vec::with_capacity(counts.len() + 1);
    let mut total = 0usize;
    offsets.push(0);
    for c in counts {
        total += c;
        offsets.push(total);
    }
    Ok(Plan { t0, t1, first_block: blocks.start, offsets })
}

/// Writes the events of `plan` as [`RECORD_BYTES`]-byte records (p 1 for ON, 0 for OFF) into
/// `out`, which holds exactly `plan.len()` of them (pass 2 of a range read).
pub fn write(payload: &[u8], index: &Index, plan: &Plan, out: &mut [u8]) -> Result<()> {
    index.check(payload)?;
    if out.len() != plan.len() * RECORD_BYTES {
        return Err(Error::Length(format!("{} bytes for {} events", out.len(), plan.len())));
    }
    let mut parts = Vec::with_capacity(plan.offsets.len() - 1);
    let mut rest = out;
    for w in plan.offsets.windows(2) {
        let (part, tail) = rest.split_at_mut((w[1] - w[0]) * RECORD_BYTES);
        parts.push(part);
        rest = tail;
    }
    parts.into_par_iter().enumerate().for_each(|(k, part)| {
        let mut at = 0;
        for_each_event(payload, index, plan.first_block + k, plan.t0, plan.t1, |t, w| {
            // The record in one 16-byte store where room allows; its 3 spare bytes are
            // overwritten by the next record's.
            let (x, y, p) = ((w >> 11) & 0x7FF, w & 0x7FF, w >> 28);
            let rec = (x as u128) | (y as u128) << 16 | (t as u64 as u128) << 32 | (p as u128) << 96;
            match part.get_mut(at..at + 16) {
                Some(wide) => wide.copy_from_slice(&rec.to_le_bytes()),
                None => part[at..at + RECORD_BYTES].copy_from_slice(&rec.to_le_bytes()[..RECORD_BYTES]),
            }
            at += RECORD_BYTES;
        });
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cd(on: bool, t_low: u32, x: u32, y: u32) -> u32 {
        ((on as u32) << 28) | (t_low << 22) | (x << 11) | y
    }

    fn high(h: u32) -> u32 {
        (TIME_HIGH << 28) | h
    }

    fn bytes(words: &[u32]) -> Vec<u8> {
        words.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    /// (x, y, t, p) of one record.
    type Record = (u16, u16, i64, u8);

    /// Every record written for `[t0, t1)`.
    fn read(payload: &[u8], index: &Index, t0: i64, t1: i64) -> Vec<Record> {
        let plan = plan(payload, index, t0, t1).unwrap();
        let mut out = vec![0u8; plan.len() * RECORD_BYTES];
        write(payload, index, &plan, &mut out).unwrap();
        out.chunks_exact(RECORD_BYTES)
            .map(|r| {
                let x = u16::from_le_bytes([r[0], r[1]]);
                let y = u16::from_le_bytes([r[2], r[3]]);
                (x, y, i64::from_le_bytes(r[4..12].try_into().unwrap()), r[12])
            })
            .collect()
    }

    /// A stream of several blocks: a TIME_HIGH every 40 words, events and other words between.
    fn long_stream() -> (Vec<u32>, Vec<Record>) {
        let (mut words, mut want) = (Vec::new(), Vec::new());
        let mut h = 7u32;
        for i in 0..(3 * BLOCK_WORDS as u32 + 123) {
            if i % 40 == 0 {
                h += 1 + i % 3;
                words.push(high(h));
            } else if i % 17 == 0 {
                words.push(0xA000_0001); // an external trigger: no CD event
            } else {
                let (on, low, x, y) = (i % 3 == 0, (i * 7) % 64, i % 2048, (i / 5) % 2048);
                words.push(cd(on, low, x, y));
                want.push((x as u16, y as u16, ((h as i64) << 6) | low as i64, on as u8));
            }
        }
        (words, want)
    }

    #[test]
    fn events_before_any_time_high_take_zero_and_other_words_are_skipped() {
        let payload = bytes(&[cd(true, 5, 3, 4), 0xE000_0000, high(2), cd(false, 1, 2047, 2047), 0xF000_1234]);
        let index = Index::build(&payload);
        assert_eq!((index.events, index.first_t, index.last_t, index.monotone), (2, Some(5), Some(129), true));
        assert_eq!(read(&payload, &index, i64::MIN, i64::MAX), vec![(3, 4, 5, 1), (2047, 2047, 129, 0)]);
    }

    #[test]
    fn range_reads_equal_filtering_the_whole_stream() {
        let (words, all) = long_stream();
        let payload = bytes(&words);
        let index = Index::build(&payload);
        assert_eq!((index.events as usize, index.block_events.len(), index.monotone), (all.len(), 4, true));
        assert_eq!(read(&payload, &index, i64::MIN, i64::MAX), all);
        let (first, last) = (index.block_high[1] as i64 * 64, index.block_high[3] as i64 * 64 + 64);
        assert!(index.inside(1, first, last) && index.inside(2, first, last) && !index.inside(3, first, last));
        let (lo, hi) = (all[0].2, all[all.len() - 1].2);
        for (k, t0) in (lo - 70..hi + 70).step_by(997).enumerate() {
            // Up to 1 s: reads that hold whole blocks, counted from the index, not decoded.
            let t1 = t0 + [1, 63, 64, 65, 5_000, 100_000, 300_000, 1_000_000][k % 8];
            let want: Vec<_> = all.iter().copied().filter(|e| e.2 >= t0 && e.2 < t1).collect();
            assert_eq!(read(&payload, &index, t0, t1), want, "[{t0}, {t1})");
        }
        assert!(read(&payload, &index, hi, lo).is_empty());
    }

    #[test]
    fn a_time_high_that_steps_back_reads_every_block() {
        let (mut words, _) = long_stream();
        words[2 * BLOCK_WORDS + 1] = high(3); // back before the first events
        words[2 * BLOCK_WORDS + 2] = cd(true, 9, 1, 1);
        let payload = bytes(&words);
        let index = Index::build(&payload);
        assert!(!index.monotone);
        assert_eq!(read(&payload, &index, 3 << 6, (3 << 6) + 10), vec![(1, 1, (3 << 6) | 9, 1)]);
    }

    #[test]
    fn a_trailing_partial_word_is_not_a_word_and_a_wrong_index_is_refused() {
        let mut payload = bytes(&[high(1), cd(true, 0, 1, 1)]);
        payload.push(0x10);
        let index = Index::build(&payload);
        assert_eq!((index.words, index.events), (2, 1));
        assert!(plan(&payload[..4], &index, 0, 100).is_err());
        let p = plan(&payload, &index, 0, 100).unwrap();
        assert!(write(&payload, &index, &p, &mut [0u8; 5]).is_err());
    }
}
