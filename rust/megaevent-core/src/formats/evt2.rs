//! Prophesee EVT 2.0 payloads: 32-bit little-endian words decoded to events, with a sparse
//! index for reading a time range without decoding the whole file.
//!
//! A word's top 4 bits are its type. CD_OFF (0) and CD_ON (1) are events: bits 27..22 the low
//! 6 bits of the timestamp (µs), 21..11 x, 10..0 y. EVT_TIME_HIGH (8) sets the timestamp's upper
//! 28 bits (bits 27..0); events before the first one have no time and are dropped, as eventcv
//! drops them. Every other type (triggers, OTHERS, CONTINUED) carries no CD event and is skipped.
//!
//! The only decoder state is the TIME_HIGH in effect, so the payload splits into blocks of
//! [`BLOCK_WORDS`] decoded in parallel, each from the TIME_HIGH in effect at its first word.
//! The index is built chunk by chunk ([`Index::extend`]) and a read is handed only the bytes of
//! its blocks ([`Index::span`]), so callers read the file rather than map it: a file cut while
//! mapped kills the process when its lost pages are touched.

use crate::error::{Error, Result};
pub use crate::formats::ranged::Plan;
use crate::formats::ranged::{changed, partition};
use rayon::prelude::*;

/// Words per block of the index: 256 KiB of payload, decoded by one task.
pub const BLOCK_WORDS: usize = 1 << 16;

pub use crate::events::column::RECORD_BYTES;

const TIME_HIGH: u32 = 8;

/// The TIME_HIGH "in effect" before the first one (no TIME_HIGH value reaches 2^28).
const NO_HIGH: u32 = u32::MAX;

/// Words `begin..end` of `bytes`, each read with one load.
#[inline(always)]
fn words(bytes: &[u8], begin: usize, end: usize) -> impl Iterator<Item = u32> + '_ {
    bytes[4 * begin..4 * end].chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

#[inline(always)]
fn event_time(high: u32, w: u32) -> i64 {
    ((high as i64) << 6) | ((w >> 22) & 63) as i64
}

/// Consecutive whole blocks of a payload, from block `first_block` on (the payload's last
/// block may be partial).
#[derive(Clone, Copy)]
pub struct Chunk<'a> {
    pub bytes: &'a [u8],
    pub first_block: usize,
}

impl Chunk<'_> {
    /// Words of block `b` (one of this chunk's).
    fn block(&self, b: usize) -> impl Iterator<Item = u32> + '_ {
        let local = b - self.first_block;
        words(self.bytes, local * BLOCK_WORDS, ((local + 1) * BLOCK_WORDS).min(self.bytes.len() / 4))
    }
}

/// The sparse index of a payload.
#[derive(Clone, Debug, PartialEq)]
pub struct Index {
    /// Payload words indexed (a trailing partial word is not one).
    pub words: usize,
    /// The TIME_HIGH in effect at the first word of each block, then at the end ([`NO_HIGH`]
    /// before the first TIME_HIGH).
    block_high: Vec<u32>,
    /// Events (after the first TIME_HIGH) in each block.
    pub block_events: Vec<u32>,
    /// Events in the payload.
    pub events: u64,
    /// Timestamps of the first and the last event in file order.
    pub first_t: Option<i64>,
    pub last_t: Option<i64>,
    /// Whether TIME_HIGH never steps back; range reads skip blocks only then.
    pub monotone: bool,
}

/// What one block holds, for [`Index::extend`].
struct BlockScan {
    first_high: Option<u32>,
    last_high: Option<u32>,
    monotone: bool,
    events: u64,
    /// CD words before the block's first TIME_HIGH (all of them in a block without one).
    events_before_high: u64,
}

fn scan_block(words: impl Iterator<Item = u32>) -> BlockScan {
    let (mut first_high, mut last_high, mut monotone) = (None, None::<u32>, true);
    let (mut events, mut events_before_high) = (0u64, 0u64);
    for w in words {
        match w >> 28 {
            0 | 1 => {
                events += 1;
                events_before_high += first_high.is_none() as u64;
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
    BlockScan { first_high, last_high, monotone, events, events_before_high }
}

impl Default for Index {
    fn default() -> Self {
        Index { words: 0, block_high: vec![NO_HIGH], block_events: Vec::new(), events: 0, first_t: None, last_t: None, monotone: true }
    }
}

impl Index {
    /// Indexes a whole payload (the bytes after the header).
    pub fn build(payload: &[u8]) -> Index {
        let mut index = Index::default();
        index.extend(payload).expect("an empty index takes any payload");
        index
    }

    /// Indexes the payload's next bytes, in parallel over blocks. Every chunk but the last must
    /// hold whole blocks.
    pub fn extend(&mut self, chunk: &[u8]) -> Result<()> {
        if !self.words.is_multiple_of(BLOCK_WORDS) {
            return Err(Error::invalid("an EVT 2.0 index extended after a chunk of partial blocks"));
        }
        let view = Chunk { bytes: chunk, first_block: self.block_events.len() };
        let blocks = view.first_block..view.first_block + (chunk.len() / 4).div_ceil(BLOCK_WORDS);
        let scans: Vec<BlockScan> = blocks.clone().into_par_iter().map(|b| scan_block(view.block(b))).collect();
        let mut high = self.block_high.pop().expect("the index ends with the TIME_HIGH in effect");
        for s in scans {
            self.block_high.push(high);
            self.monotone &= s.monotone && s.first_high.is_none_or(|first| high == NO_HIGH || first >= high);
            let kept = if high == NO_HIGH { s.events - s.events_before_high } else { s.events };
            // A block holds at most 2^16 words, so its count fits a u32.
            self.block_events.push(kept as u32);
            self.events += kept;
            high = s.last_high.unwrap_or(high);
        }
        self.block_high.push(high);
        self.words += chunk.len() / 4;
        let mut with_events = blocks.filter(|&b| self.block_events[b] > 0);
        if let Some(b) = with_events.next() {
            let (mut first, mut last) = (None, None);
            for_each_event(view, self, b, i64::MIN, i64::MAX, |t, _| {
                first.get_or_insert(t);
                last = Some(t);
            });
            self.first_t = self.first_t.or(first);
            if let Some(b) = with_events.next_back() {
                for_each_event(view, self, b, i64::MIN, i64::MAX, |t, _| last = Some(t));
            }
            self.last_t = last;
        }
        Ok(())
    }

    /// The TIME_HIGH of block `b`'s start as a lower bound of its events' times (0 before the
    /// first TIME_HIGH, whose events are dropped).
    fn start_high(&self, b: usize) -> i64 {
        match self.block_high[b] {
            NO_HIGH => 0,
            h => h as i64,
        }
    }

    /// The blocks that can hold events with `t0 <= t < t1`. Events from block `b` on are at
    /// or after `start_high(b) << 6` and those before it before `(start_high(b) + 1) << 6`,
    /// when TIME_HIGH never steps back.
    fn blocks(&self, t0: i64, t1: i64) -> std::ops::Range<usize> {
        let n = self.block_events.len();
        if t1 <= t0 {
            return 0..0;
        }
        if !self.monotone {
            return 0..n;
        }
        let first = partition(n, |b| ((self.start_high(b) + 1) << 6) <= t0).saturating_sub(1);
        let end = partition(n, |b| (self.start_high(b) << 6) < t1);
        first..end.max(first)
    }

    /// The blocks a read of `[t0, t1)` decodes, as (first block, payload byte range): the bytes
    /// to hand to [`plan`].
    pub fn span(&self, t0: i64, t1: i64) -> (usize, std::ops::Range<usize>) {
        let blocks = self.blocks(t0, t1);
        let word = |b: usize| (b * BLOCK_WORDS).min(self.words);
        (blocks.start, 4 * word(blocks.start)..4 * word(blocks.end))
    }

    /// Whether every event of block `b` lies in `[t0, t1)`: when TIME_HIGH never steps back,
    /// they lie in `[start_high(b) << 6, (start_high(b + 1) + 1) << 6)`.
    fn inside(&self, b: usize, t0: i64, t1: i64) -> bool {
        self.monotone && (self.start_high(b) << 6) >= t0 && ((self.start_high(b + 1) + 1) << 6) <= t1
    }
}

/// Calls `f(t, word)` for each event of block `b` of `chunk` in `[t0, t1)`, in file order.
/// Gives the block's events (in any range) and the TIME_HIGH in effect at its end, which
/// [`unchanged`] compares with the index.
#[inline(always)]
fn for_each_event(chunk: Chunk, index: &Index, b: usize, t0: i64, t1: i64, mut f: impl FnMut(i64, u32)) -> (u32, u32) {
    let (mut high, mut events) = (index.block_high[b], 0u32);
    for w in chunk.block(b) {
        match w >> 28 {
            0 | 1 if high != NO_HIGH => {
                events += 1;
                let t = event_time(high, w);
                if t >= t0 && t < t1 {
                    f(t, w);
                }
            }
            TIME_HIGH => high = w & 0x0FFF_FFFF,
            _ => {}
        }
    }
    (events, high)
}

/// Whether block `b`, decoded to `(events, end TIME_HIGH)`, still holds what the index saw.
fn unchanged(index: &Index, b: usize, (events, high): (u32, u32)) -> Result<()> {
    if events == index.block_events[b] && high == index.block_high[b + 1] {
        return Ok(());
    }
    Err(changed(format!(
        "block {b} now holds {events} events and ends at TIME_HIGH {high}, where it held {} ending at {}",
        index.block_events[b],
        index.block_high[b + 1]
    )))
}

/// Counts the events with `t0 <= t < t1` block by block (pass 1 of a range read); `chunk` holds
/// the bytes of [`Index::span`] of the same range.
pub fn plan(chunk: Chunk, index: &Index, t0: i64, t1: i64) -> Result<Plan> {
    let (first, bytes) = index.span(t0, t1);
    if chunk.first_block != first || chunk.bytes.len() != bytes.len() {
        return Err(Error::Length(format!(
            "{} bytes from block {} for a read of {} bytes from block {first}",
            chunk.bytes.len(),
            chunk.first_block,
            bytes.len()
        )));
    }
    let blocks = index.blocks(t0, t1);
    let counts: Vec<usize> = blocks
        .clone()
        .into_par_iter()
        .map(|b| {
            if index.inside(b, t0, t1) {
                return Ok(index.block_events[b] as usize);
            }
            let mut n = 0;
            unchanged(index, b, for_each_event(chunk, index, b, t0, t1, |_, _| n += 1))?;
            Ok(n)
        })
        .collect::<Result<_>>()?;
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
/// `out`, which holds exactly `plan.len()` of them (pass 2 of a range read). A block whose
/// events no longer number what the index counted (the file was rewritten) is an error, and
/// `out` is then not all written.
pub fn write(chunk: Chunk, index: &Index, plan: &Plan, out: &mut [u8]) -> Result<()> {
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
    parts.into_par_iter().enumerate().try_for_each(|(k, part)| {
        let b = plan.first_block + k;
        let mut at = 0;
        let seen = for_each_event(chunk, index, b, plan.t0, plan.t1, |t, w| {
            // The record in one 16-byte store where room allows; its 3 spare bytes are
            // overwritten by the next record's.
            let (x, y, p) = ((w >> 11) & 0x7FF, w & 0x7FF, w >> 28);
            let rec = (x as u128) | (y as u128) << 16 | (t as u64 as u128) << 32 | (p as u128) << 96;
            if let Some(wide) = part.get_mut(at..at + 16) {
                wide.copy_from_slice(&rec.to_le_bytes());
            } else if let Some(last) = part.get_mut(at..at + RECORD_BYTES) {
                last.copy_from_slice(&rec.to_le_bytes()[..RECORD_BYTES]);
            }
            at += RECORD_BYTES;
        });
        match at == part.len() {
            true => unchanged(index, b, seen),
            false => Err(changed(format!(
                "block {b} holds {} events of the range, its count said {}",
                at / RECORD_BYTES,
                part.len() / RECORD_BYTES
            ))),
        }
    })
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

    /// Every record written for `[t0, t1)`, handed only the bytes of its span.
    fn read(payload: &[u8], index: &Index, t0: i64, t1: i64) -> Vec<Record> {
        let (first_block, bytes) = index.span(t0, t1);
        let chunk = Chunk { bytes: &payload[bytes], first_block };
        let plan = plan(chunk, index, t0, t1).unwrap();
        let mut out = vec![0u8; plan.len() * RECORD_BYTES];
        write(chunk, index, &plan, &mut out).unwrap();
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
    fn events_before_the_first_time_high_are_dropped_and_other_words_skipped() {
        let payload = bytes(&[cd(true, 5, 3, 4), 0xE000_0000, high(2), cd(false, 1, 2047, 2047), 0xF000_1234, cd(true, 3, 1, 1)]);
        let index = Index::build(&payload);
        assert_eq!((index.events, index.first_t, index.last_t, index.monotone), (2, Some(129), Some(131), true));
        assert_eq!(read(&payload, &index, i64::MIN, i64::MAX), vec![(2047, 2047, 129, 0), (1, 1, 131, 1)]);
        let none = bytes(&[cd(true, 5, 3, 4), cd(false, 1, 2, 2)]);
        let index = Index::build(&none);
        assert_eq!((index.events, index.first_t), (0, None));
        assert!(read(&none, &index, i64::MIN, i64::MAX).is_empty());
    }

    #[test]
    fn an_index_built_chunk_by_chunk_equals_one_built_whole() {
        let (mut words, _) = long_stream();
        words[..100].iter_mut().filter(|w| **w >> 28 == TIME_HIGH).for_each(|w| *w = 0xA000_0000); // a late first TIME_HIGH
        let payload = bytes(&words);
        let mut index = Index::default();
        for chunk in payload.chunks(4 * BLOCK_WORDS) {
            index.extend(chunk).unwrap();
        }
        assert_eq!(index, Index::build(&payload));
        assert!(index.extend(&payload[..4]).is_err(), "extended after a partial block");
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
    fn a_trailing_partial_word_is_not_a_word_and_bytes_that_changed_are_refused() {
        let mut payload = bytes(&[high(1), cd(true, 0, 1, 1)]);
        payload.push(0x10);
        let index = Index::build(&payload);
        assert_eq!((index.words, index.events), (2, 1));
        let short = Chunk { bytes: &payload[..4], first_block: 0 };
        assert!(plan(short, &index, 0, 100).is_err());
        let whole = Chunk { bytes: &payload[..8], first_block: 0 };
        let p = plan(whole, &index, 0, 100).unwrap();
        assert!(write(whole, &index, &p, &mut [0u8; 5]).is_err());
        // The same bytes rewritten with one event more (a trigger made an event) or one fewer.
        let (words, _) = long_stream();
        let indexed = bytes(&words);
        let index = Index::build(&indexed);
        let (first_block, span) = index.span(i64::MIN, i64::MAX);
        let p = plan(Chunk { bytes: &indexed[span.clone()], first_block }, &index, i64::MIN, i64::MAX).unwrap();
        assert!(words[17] >> 28 == 0xA && words[1] >> 28 <= 1);
        for (at, word) in [(17, cd(true, 0, 1, 1)), (1, 0xA000_0000)] {
            let mut edited = words.clone();
            edited[at] = word;
            let edited = bytes(&edited);
            let mut out = vec![0u8; p.len() * RECORD_BYTES];
            let err = write(Chunk { bytes: &edited[span.clone()], first_block }, &index, &p, &mut out).unwrap_err();
            assert!(err.to_string().contains("block 0 holds"), "{err}");
        }
        // A read that covers a block in part decodes it whole, so a rewrite shows there too.
        let (t0, t1) = ((index.block_high[1] as i64) << 6, ((index.block_high[1] as i64) << 6) + 64);
        let (first_block, span) = index.span(t0, t1);
        let mut edited = words.clone();
        edited[first_block * BLOCK_WORDS + 41] = 0xA000_0000;
        let edited = bytes(&edited);
        let err = plan(Chunk { bytes: &edited[span], first_block }, &index, t0, t1).unwrap_err();
        assert!(err.to_string().contains("changed since it was indexed"), "{err}");
    }
}
