//! Prophesee EVT 3.0 payloads: 16-bit little-endian words decoded to events, with a sparse
//! index for reading a time range without decoding the whole file.
//!
//! A word's top 4 bits are its type, the rest its data. EVT_ADDR_Y (0) sets y (bits 10..0;
//! bit 11, the system type, is not part of it). EVT_ADDR_X (2) is one event at x (bits 10..0),
//! polarity bit 11. VECT_BASE_X (3) sets the base x and polarity of the vectors that follow:
//! VECT_12 (4) and VECT_8 (5) are an event at base + i for each set bit i of their 12 or 8 low
//! bits, then move the base by 12 or 8. EVT_TIME_HIGH (8) sets bits 23..12 of the time and
//! clears its low 12, which EVT_TIME_LOW (6) then sets. CONTINUED_4 (7), EXT_TRIGGER (10),
//! OTHERS (14) and CONTINUED_12 (15) carry no CD event and are skipped; types 1, 9, 11, 12 and 13
//! are not EVT 3.0 and make the payload an error, as does a vector reaching past x 2047.
//!
//! The decoding is eventcv's (checked event for event on the shared samples and on generated
//! streams), which is Metavision's: the 24-bit time wraps once a TIME_HIGH falls back by at
//! least [`WRAP_FALL`] of its 4096 steps, and is then counted 2^24 µs later; a smaller fall is
//! a time that steps back, decoded as it stands (the recording's order check then refuses it).
//! Every word before the first TIME_HIGH is ignored, as eventcv ignores it: its events have no
//! time and are dropped, and its y, vector base and polarity do not carry over.
//!
//! The decoder state (time, y, vector base, polarity) at the start of every block of
//! [`BLOCK_WORDS`] is in the index, so blocks decode in parallel and independently. Building it
//! takes two parallel passes over a chunk: one that sums each block's effect on the state
//! without knowing the state it starts from, then, from the states so chained, one that counts
//! each block's events and bounds their times. Range reads decode only the blocks whose time
//! bounds meet the range, and count the blocks inside it from the index.

use crate::error::{Error, Result};
use crate::formats::evt2::RECORD_BYTES;
pub use crate::formats::ranged::Plan;
use crate::formats::ranged::{changed, partition};
use rayon::prelude::*;

/// Words per block of the index: 64 KiB of payload, decoded by one task. Smaller than EVT 2.0's
/// blocks: a window's read decodes its two end blocks whole (and counts them first), and a dense
/// EVT 3.0 block holds three times the events of an EVT 2.0 block of the same bytes.
pub const BLOCK_WORDS: usize = 1 << 15;

const ADDR_Y: u16 = 0x0;
const ADDR_X: u16 = 0x2;
const VECT_BASE_X: u16 = 0x3;
const VECT_12: u16 = 0x4;
const VECT_8: u16 = 0x5;
const TIME_LOW: u16 = 0x6;
const TIME_HIGH: u16 = 0x8;

/// Whether word type `k` is one EVT 3.0 defines.
#[inline(always)]
fn defined(k: u16) -> bool {
    !matches!(k, 0x1 | 0x9 | 0xB | 0xC | 0xD)
}

/// A fall of TIME_HIGH by this many steps or more (of 4096) is a wrap of the 24-bit time.
pub const WRAP_FALL: u16 = 4085;

/// The vector base and x stay below this; a vector event at or past it is an error.
const X_LIMIT: u32 = 2048;

/// The base (µs) in effect before the first TIME_HIGH: events there are dropped.
const NO_TIME: i64 = -1;

/// The decoder state between two words.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct State {
    /// The last TIME_HIGH's time with its wraps (µs), or [`NO_TIME`].
    base: i64,
    /// The time of the next event: `base` plus the TIME_LOW since it.
    t: i64,
    y: u16,
    p: u8,
    /// The vector base x (it may run past 2047 after the last vector of a row).
    x: u32,
}

impl Default for State {
    fn default() -> Self {
        State { base: NO_TIME, t: NO_TIME, y: 0, p: 0, x: 0 }
    }
}

/// The time of TIME_HIGH `high` after base `base`.
#[inline(always)]
fn next_base(base: i64, high: u16) -> i64 {
    if base == NO_TIME {
        return (high as i64) << 12;
    }
    let prev = ((base >> 12) & 0xFFF) as u16;
    let wraps = (base >> 24) + (prev >= high && prev - high >= WRAP_FALL) as i64;
    (wraps << 24) | ((high as i64) << 12)
}

/// Why a word cannot be decoded.
enum Bad {
    Undefined(u16),
    PastX(u32),
}

/// Steps `s` over word `w`, calling `f(t, x, y, p)` for each event with a time.
#[inline(always)]
fn step(s: &mut State, w: u16, mut f: impl FnMut(i64, u32, u16, u8)) -> std::result::Result<(), Bad> {
    let d = w & 0xFFF;
    // The commonest words first, as tests: a jump table's one indirect branch mispredicts more.
    if w >> 12 == ADDR_X && s.base != NO_TIME {
        f(s.t, (d & 0x7FF) as u32, s.y, (d >> 11) as u8);
        return Ok(());
    }
    if w >> 12 == ADDR_Y && s.base != NO_TIME {
        s.y = d & 0x7FF;
        return Ok(());
    }
    if s.base == NO_TIME && w >> 12 != TIME_HIGH {
        return if defined(w >> 12) { Ok(()) } else { Err(Bad::Undefined(w >> 12)) };
    }
    match w >> 12 {
        VECT_BASE_X => {
            s.x = (d & 0x7FF) as u32;
            s.p = (d >> 11) as u8;
        }
        k @ (VECT_12 | VECT_8) => {
            let (mut mask, width) = if k == VECT_12 { (d as u32, 12) } else { ((d & 0xFF) as u32, 8) };
            if mask != 0 {
                let top = s.x + 31 - mask.leading_zeros();
                if top >= X_LIMIT {
                    return Err(Bad::PastX(top));
                }
                while mask != 0 {
                    f(s.t, s.x + mask.trailing_zeros(), s.y, s.p);
                    mask &= mask - 1;
                }
            }
            s.x = (s.x + width).min(u32::MAX >> 1);
        }
        TIME_LOW => s.t = s.base + d as i64,
        TIME_HIGH => {
            s.base = next_base(s.base, d);
            s.t = s.base;
        }
        k if !defined(k) => return Err(Bad::Undefined(k)),
        _ => {}
    }
    Ok(())
}

/// Words `begin..end` of `bytes`.
#[inline(always)]
fn words(bytes: &[u8], begin: usize, end: usize) -> impl Iterator<Item = u16> + '_ {
    bytes[2 * begin..2 * end].chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]]))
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
    fn block(&self, b: usize) -> impl Iterator<Item = u16> + '_ {
        let local = b - self.first_block;
        words(self.bytes, local * BLOCK_WORDS, ((local + 1) * BLOCK_WORDS).min(self.bytes.len() / 2))
    }
}

/// How a run of words moves y and the vector base, whatever they were.
#[derive(Default)]
struct Moves {
    y: Option<u16>,
    /// The last VECT_BASE_X (x, p), and how far the vectors after it (or after the run's
    /// start) moved the base.
    base_x: Option<(u32, u8)>,
    moved: u32,
}

impl Moves {
    #[inline(always)]
    fn word(&mut self, w: u16) {
        let d = w & 0xFFF;
        match w >> 12 {
            ADDR_Y => self.y = Some(d & 0x7FF),
            VECT_BASE_X => {
                self.base_x = Some(((d & 0x7FF) as u32, (d >> 11) as u8));
                self.moved = 0;
            }
            VECT_12 => self.moved = self.moved.saturating_add(12),
            VECT_8 => self.moved = self.moved.saturating_add(8),
            _ => {}
        }
    }

    fn apply(&self, s: &mut State) {
        s.y = self.y.unwrap_or(s.y);
        if let Some((x, p)) = self.base_x {
            (s.x, s.p) = (x, p);
        }
        s.x = s.x.saturating_add(self.moved).min(u32::MAX >> 1);
    }
}

/// A block's effect on the state, whatever state it starts from (pass 1 of indexing).
#[derive(Default)]
struct Effect {
    /// First and last TIME_HIGH, and the wraps between them.
    first_high: Option<u16>,
    last_high: u16,
    wraps: i64,
    /// The last TIME_LOW after the last TIME_HIGH (after the block's start if it has none).
    low: Option<u16>,
    /// The moves of the whole block (see [`moves_from_high`] for a block that starts before any
    /// TIME_HIGH).
    whole: Moves,
    /// The word index (in the block) of the first word of an undefined type, with the type.
    undefined: Option<(usize, u16)>,
}

fn effect(words: impl Iterator<Item = u16>) -> Effect {
    let mut e = Effect::default();
    for (i, w) in words.enumerate() {
        let d = w & 0xFFF;
        match w >> 12 {
            TIME_LOW => e.low = Some(d),
            TIME_HIGH => {
                match e.first_high {
                    None => e.first_high = Some(d),
                    Some(_) => e.wraps += (e.last_high >= d && e.last_high - d >= WRAP_FALL) as i64,
                }
                e.last_high = d;
                e.low = None;
            }
            k if !defined(k) => {
                e.undefined.get_or_insert((i, k));
            }
            _ => e.whole.word(w),
        }
    }
    e
}

/// The moves of a block's words from its first TIME_HIGH on: those that count when the block
/// starts before any TIME_HIGH (once a file, so not summed in [`effect`]).
fn moves_from_high(words: impl Iterator<Item = u16>) -> Moves {
    let mut m = Moves::default();
    words.skip_while(|w| w >> 12 != TIME_HIGH).for_each(|w| m.word(w));
    m
}

impl Effect {
    /// The state after the block, from state `s` at its start; `from_high` gives the block's
    /// [`moves_from_high`], needed when `s` is before any TIME_HIGH.
    fn apply(&self, mut s: State, from_high: impl FnOnce() -> Moves) -> State {
        let Some(first) = self.first_high else {
            if s.base != NO_TIME {
                self.whole.apply(&mut s);
                s.t = self.low.map_or(s.t, |low| s.base + low as i64);
            }
            return s;
        };
        match s.base {
            NO_TIME => from_high().apply(&mut s),
            _ => self.whole.apply(&mut s),
        }
        let base = next_base(s.base, first);
        s.base = (((base >> 24) + self.wraps) << 24) | ((self.last_high as i64) << 12);
        s.t = s.base + self.low.unwrap_or(0) as i64;
        s
    }
}

/// What one block holds (pass 2 of indexing).
struct Census {
    events: u32,
    /// Least and greatest event time (`i64::MAX`, `i64::MIN` without events), and the first
    /// and last in file order.
    min_t: i64,
    max_t: i64,
    first_t: Option<i64>,
    last_t: Option<i64>,
}

/// The sparse index of a payload.
#[derive(Clone, Debug, PartialEq)]
pub struct Index {
    /// Byte offset of the payload in its file, for error messages.
    pub origin: u64,
    /// Payload words indexed (a trailing odd byte is not one).
    pub words: usize,
    /// The decoder state at the first word of each block, then at the end.
    start: Vec<State>,
    /// Events (after the first TIME_HIGH) in each block.
    pub block_events: Vec<u32>,
    /// Least and greatest event time of each block.
    block_min: Vec<i64>,
    block_max: Vec<i64>,
    /// The greatest event time up to each block, and the least from each block on: both
    /// ordered along the blocks, so the blocks that can meet a range are one run of them.
    prefix_max: Vec<i64>,
    suffix_min: Vec<i64>,
    /// Events in the payload.
    pub events: u64,
    /// Timestamps of the first and the last event in file order.
    pub first_t: Option<i64>,
    pub last_t: Option<i64>,
}

impl Default for Index {
    fn default() -> Self {
        Index::new(0)
    }
}

impl Index {
    /// An empty index of a payload that starts at byte `origin` of its file.
    pub fn new(origin: u64) -> Index {
        Index {
            origin,
            words: 0,
            start: vec![State::default()],
            block_events: Vec::new(),
            block_min: Vec::new(),
            block_max: Vec::new(),
            prefix_max: Vec::new(),
            suffix_min: Vec::new(),
            events: 0,
            first_t: None,
            last_t: None,
        }
    }

    /// Indexes a whole payload (the bytes after the header).
    pub fn build(payload: &[u8]) -> Result<Index> {
        let mut index = Index::default();
        index.extend(payload)?;
        Ok(index)
    }

    /// The error for word `word` of the payload.
    fn bad(&self, word: usize, why: Bad) -> Error {
        let at = self.origin + 2 * word as u64;
        Error::invalid(match why {
            Bad::Undefined(k) => {
                format!("the EVT 3.0 word at byte {at} has type {k:#x}, which EVT 3.0 does not define: the file is damaged or not EVT 3.0")
            }
            Bad::PastX(x) => {
                format!("the EVT 3.0 vector at byte {at} has an event at x = {x}, past the format's 2047: the file is damaged")
            }
        })
    }

    /// Indexes the payload's next bytes, in parallel over blocks. Every chunk but the last must
    /// hold whole blocks. On an error the index is left as it was.
    pub fn extend(&mut self, chunk: &[u8]) -> Result<()> {
        if !self.words.is_multiple_of(BLOCK_WORDS) {
            return Err(Error::invalid("an EVT 3.0 index extended after a chunk of partial blocks"));
        }
        let view = Chunk { bytes: chunk, first_block: self.block_events.len() };
        let blocks = view.first_block..view.first_block + (chunk.len() / 2).div_ceil(BLOCK_WORDS);
        let effects: Vec<Effect> = blocks.clone().into_par_iter().map(|b| effect(view.block(b))).collect();
        let mut states = Vec::with_capacity(effects.len() + 1);
        let mut s = *self.start.last().expect("the index ends with the state at its end");
        states.push(s);
        for (b, e) in blocks.clone().zip(&effects) {
            if let Some((i, k)) = e.undefined {
                return Err(self.bad(b * BLOCK_WORDS + i, Bad::Undefined(k)));
            }
            s = e.apply(s, || moves_from_high(view.block(b)));
            states.push(s);
        }
        let census: Vec<Census> = blocks
            .clone()
            .into_par_iter()
            .map(|b| {
                let mut c = Census { events: 0, min_t: i64::MAX, max_t: i64::MIN, first_t: None, last_t: None };
                let mut s = states[b - view.first_block];
                for (i, w) in view.block(b).enumerate() {
                    step(&mut s, w, |t, _, _, _| {
                        c.events += 1;
                        c.min_t = c.min_t.min(t);
                        c.max_t = c.max_t.max(t);
                        c.first_t.get_or_insert(t);
                        c.last_t = Some(t);
                    })
                    .map_err(|why| self.bad(b * BLOCK_WORDS + i, why))?;
                }
                Ok(c)
            })
            .collect::<Result<_>>()?;
        self.start.extend_from_slice(&states[1..]);
        for c in census {
            self.block_events.push(c.events);
            self.block_min.push(c.min_t);
            self.block_max.push(c.max_t);
            self.prefix_max.push(self.prefix_max.last().map_or(c.max_t, |&m| m.max(c.max_t)));
            self.events += c.events as u64;
            self.first_t = self.first_t.or(c.first_t);
            self.last_t = c.last_t.or(self.last_t);
        }
        self.suffix_min = self.block_min.clone();
        for b in (0..self.suffix_min.len().saturating_sub(1)).rev() {
            self.suffix_min[b] = self.suffix_min[b].min(self.suffix_min[b + 1]);
        }
        self.words += chunk.len() / 2;
        Ok(())
    }

    /// The blocks that can hold events with `t0 <= t < t1`: from the first whose greatest time
    /// so far reaches `t0` to the last whose least time from there on is before `t1`.
    fn blocks(&self, t0: i64, t1: i64) -> std::ops::Range<usize> {
        let n = self.block_events.len();
        if t1 <= t0 {
            return 0..0;
        }
        let first = partition(n, |b| self.prefix_max[b] < t0);
        let end = partition(n, |b| self.suffix_min[b] < t1);
        first..end.max(first)
    }

    /// The blocks a read of `[t0, t1)` decodes, as (first block, payload byte range): the bytes
    /// to hand to [`plan`].
    pub fn span(&self, t0: i64, t1: i64) -> (usize, std::ops::Range<usize>) {
        let blocks = self.blocks(t0, t1);
        let word = |b: usize| (b * BLOCK_WORDS).min(self.words);
        (blocks.start, 2 * word(blocks.start)..2 * word(blocks.end))
    }

    /// Whether every event of block `b` lies in `[t0, t1)`.
    fn inside(&self, b: usize, t0: i64, t1: i64) -> bool {
        self.block_min[b] >= t0 && self.block_max[b] < t1
    }

    /// Whether no event of block `b` lies in `[t0, t1)`.
    fn outside(&self, b: usize, t0: i64, t1: i64) -> bool {
        self.block_max[b] < t0 || self.block_min[b] >= t1
    }
}

/// Calls `f(t, x, y, p)` for each event of block `b` of `chunk` in `[t0, t1)`, in file order,
/// and checks that the block still holds what the index saw (its event count and end state).
#[inline(always)]
fn for_each_event(chunk: Chunk, index: &Index, b: usize, t0: i64, t1: i64, mut f: impl FnMut(i64, u32, u16, u8)) -> Result<()> {
    let (mut s, mut events) = (index.start[b], 0u32);
    for (i, w) in chunk.block(b).enumerate() {
        step(&mut s, w, |t, x, y, p| {
            events += 1;
            if t >= t0 && t < t1 {
                f(t, x, y, p);
            }
        })
        .map_err(|why| index.bad(b * BLOCK_WORDS + i, why))?;
    }
    if events == index.block_events[b] && s == index.start[b + 1] {
        return Ok(());
    }
    Err(changed(format!("block {b} now holds {events} events, where it held {} (or ends in another state)", index.block_events[b])))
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
            if index.outside(b, t0, t1) {
                return Ok(0);
            }
            let mut n = 0;
            for_each_event(chunk, index, b, t0, t1, |_, _, _, _| n += 1)?;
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
/// `out`, which holds exactly `plan.len()` of them (pass 2 of a range read). A block that no
/// longer holds what the index saw (the file was rewritten) is an error, and `out` is then not
/// all written.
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
        if part.is_empty() && index.outside(b, plan.t0, plan.t1) {
            return Ok(());
        }
        let mut at = 0;
        for_each_event(chunk, index, b, plan.t0, plan.t1, |t, x, y, p| {
            // The record in one 16-byte store where room allows; its 3 spare bytes are
            // overwritten by the next record's.
            let rec = (x as u128) | (y as u128) << 16 | (t as u64 as u128) << 32 | (p as u128) << 96;
            if let Some(wide) = part.get_mut(at..at + 16) {
                wide.copy_from_slice(&rec.to_le_bytes());
            } else if let Some(last) = part.get_mut(at..at + RECORD_BYTES) {
                last.copy_from_slice(&rec.to_le_bytes()[..RECORD_BYTES]);
            }
            at += RECORD_BYTES;
        })?;
        match at == part.len() {
            true => Ok(()),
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

    fn y(v: u16) -> u16 {
        v
    }
    fn x(v: u16, on: bool) -> u16 {
        (ADDR_X << 12) | ((on as u16) << 11) | v
    }
    fn base(v: u16, on: bool) -> u16 {
        (VECT_BASE_X << 12) | ((on as u16) << 11) | v
    }
    fn v12(m: u16) -> u16 {
        (VECT_12 << 12) | m
    }
    fn v8(m: u16) -> u16 {
        (VECT_8 << 12) | m
    }
    fn low(v: u16) -> u16 {
        (TIME_LOW << 12) | v
    }
    fn high(v: u16) -> u16 {
        (TIME_HIGH << 12) | v
    }

    fn bytes(words: &[u16]) -> Vec<u8> {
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

    #[test]
    fn words_decode_as_eventcv_decodes_them() {
        // Each case as eventcv 1.0.8 decodes it.
        let cases: Vec<(Vec<u16>, Vec<Record>)> = vec![
            // Events before the first TIME_HIGH are dropped; a TIME_HIGH clears the TIME_LOW.
            (vec![y(5), x(1, true), low(7), x(2, false), high(3), x(3, true)], vec![(3, 0, 12288, 1)]),
            (vec![high(3), y(5), x(1, true), low(7), x(2, true)], vec![(1, 5, 12288, 1), (2, 5, 12295, 1)]),
            // Vectors before any VECT_BASE_X start at x 0, OFF; the base moves by 12 and 8.
            (
                vec![high(3), low(1), y(4), v8(0b101), base(10, true), v12(1 | 1 << 11), v8(1)],
                vec![(0, 4, 12289, 0), (2, 4, 12289, 0), (10, 4, 12289, 1), (21, 4, 12289, 1), (22, 4, 12289, 1)],
            ),
            // A small fall of TIME_HIGH steps back; one of 4085 steps or more wraps.
            (vec![high(100), low(5), y(1), x(1, true), high(99), x(2, true)], vec![(1, 1, 409605, 1), (2, 1, 405504, 1)]),
            (
                vec![high(4095), low(5), y(1), x(1, true), high(10), x(2, true), high(4095), x(3, false), high(11), x(4, true)],
                vec![(1, 1, 16773125, 1), (2, 1, 16777216 + 40960, 1), (3, 1, 33550336, 0), (4, 1, 16777216 + 45056, 1)],
            ),
            (vec![high(4095), y(1), x(1, true), high(11), x(2, true)], vec![(1, 1, 16773120, 1), (2, 1, 45056, 1)]),
            // The system bit of ADDR_Y is not y; triggers, OTHERS and CONTINUED carry no event.
            (vec![high(1), low(1), 5 | 1 << 11, 0x7000, 0xA123, 0xE123, 0xF123, x(1, true)], vec![(1, 5, 4097, 1)]),
        ];
        for (words, want) in cases {
            let payload = bytes(&words);
            let index = Index::build(&payload).unwrap();
            assert_eq!(read(&payload, &index, i64::MIN, i64::MAX), want, "{words:x?}");
            assert_eq!(
                (index.events as usize, index.first_t, index.last_t),
                (want.len(), want.first().map(|e| e.2), want.last().map(|e| e.2))
            );
        }
    }

    #[test]
    fn undefined_types_and_vectors_past_2047_are_errors_naming_the_byte() {
        for (words, at) in [(vec![high(1), 0x9000], 102), (vec![high(1), y(0), base(2040, true), v8(0xFF), v12(1)], 108)] {
            let mut index = Index::new(100);
            let err = index.extend(&bytes(&words)).unwrap_err().to_string();
            assert!(err.contains(&format!("at byte {at}")), "{err}");
            assert_eq!(index, Index::new(100), "an index left as it was");
        }
        // The base may pass 2047 when no event is there.
        let payload = bytes(&[high(1), base(2040, true), v8(0xFF), v12(0), v8(0)]);
        assert_eq!(Index::build(&payload).unwrap().events, 8);
    }

    /// A stream of several blocks: vectors, single events, TIME_LOW and TIME_HIGH steps with
    /// wraps, and other words between.
    fn long_stream() -> (Vec<u16>, Vec<Record>) {
        let (mut words, mut want) = (Vec::new(), Vec::new());
        let (mut h, mut wraps, mut t, mut row) = (4000u16, 0i64, 0i64, 0u16);
        words.push(high(h));
        for i in 0..(3 * BLOCK_WORDS as u32 + 777) {
            let base_t = (wraps << 24) | ((h as i64) << 12);
            match i % 29 {
                0 => {
                    let next = (h + 1 + (i % 5) as u16) % 4096;
                    wraps += (next < h) as i64;
                    h = next;
                    words.push(high(h));
                    t = (wraps << 24) | ((h as i64) << 12);
                }
                7 | 19 => {
                    let l = (i % 4096) as u16;
                    words.push(low(l));
                    t = base_t + l as i64;
                }
                3 | 11 => {
                    row = (i % 700) as u16;
                    words.push(y(row));
                }
                5 => {
                    let (bx, on) = ((i % 1200) as u16, i % 3 == 0);
                    words.extend([base(bx, on), v12((i % 4096) as u16), v8((i % 256) as u16)]);
                    let mask = (i % 4096) as u32 | ((i % 256) as u32) << 12;
                    want.extend((0..20).filter(|j| mask >> j & 1 == 1).map(|j| (bx + j as u16, row, t, on as u8)));
                }
                13 => words.push(0xA000 | (i % 4096) as u16),
                _ => {
                    let (xv, on) = ((i * 7 % 1280) as u16, i % 2 == 0);
                    words.push(x(xv, on));
                    want.push((xv, row, t, on as u8));
                }
            }
        }
        (words, want)
    }

    #[test]
    fn an_index_built_chunk_by_chunk_equals_one_built_whole() {
        let (words, _) = long_stream();
        let payload = bytes(&words);
        let mut index = Index::default();
        for chunk in payload.chunks(2 * BLOCK_WORDS) {
            index.extend(chunk).unwrap();
        }
        assert_eq!(index, Index::build(&payload).unwrap());
        assert!(index.extend(&payload[..2]).is_err(), "extended after a partial block");
    }

    #[test]
    fn range_reads_equal_filtering_the_whole_stream() {
        let (words, all) = long_stream();
        let payload = bytes(&words);
        let index = Index::build(&payload).unwrap();
        assert_eq!((index.events as usize, index.block_events.len()), (all.len(), 4));
        assert_eq!(read(&payload, &index, i64::MIN, i64::MAX), all);
        let (lo, hi) = (all[0].2, all[all.len() - 1].2);
        assert!(hi > 1 << 24, "the stream wraps");
        for (k, t0) in (lo - 70..hi + 70).step_by(1_000_003).enumerate() {
            let t1 = t0 + [1, 63, 4096, 5_000, 100_000, 1_000_000, 5_000_000][k % 7];
            let want: Vec<_> = all.iter().copied().filter(|e| e.2 >= t0 && e.2 < t1).collect();
            assert_eq!(read(&payload, &index, t0, t1), want, "[{t0}, {t1})");
        }
        assert!(read(&payload, &index, hi, lo).is_empty());
    }

    #[test]
    fn a_time_that_steps_back_is_still_read_by_range() {
        let (mut words, _) = long_stream();
        // A TIME_HIGH that falls back less than a wrap, mid-block: times then step back.
        let at = 2 * BLOCK_WORDS + 1;
        let last = words[..at].iter().rev().find(|w| *w >> 12 == TIME_HIGH).unwrap() & 0xFFF;
        assert!(last >= 2);
        words.splice(at..at, [high(last / 2), low(0), y(701), x(1, true)]);
        let payload = bytes(&words);
        let index = Index::build(&payload).unwrap();
        let all = read(&payload, &index, i64::MIN, i64::MAX);
        let i = all.iter().position(|e| e.1 == 701).unwrap();
        assert!(all[i].2 < all[i - 1].2, "the time steps back");
        for t0 in [all[i].2 - 5_000, all[i].2, all[i].2 + 1] {
            let want: Vec<_> = all.iter().copied().filter(|e| e.2 >= t0 && e.2 < t0 + 10_000).collect();
            assert_eq!(read(&payload, &index, t0, t0 + 10_000), want);
        }
    }

    #[test]
    fn a_trailing_odd_byte_is_not_a_word_and_bytes_that_changed_are_refused() {
        let mut payload = bytes(&[high(1), x(1, true)]);
        payload.push(0x10);
        let index = Index::build(&payload).unwrap();
        assert_eq!((index.words, index.events), (2, 1));
        let short = Chunk { bytes: &payload[..2], first_block: 0 };
        assert!(plan(short, &index, 0, 1 << 20).is_err());
        let whole = Chunk { bytes: &payload[..4], first_block: 0 };
        let p = plan(whole, &index, 0, 1 << 20).unwrap();
        assert!(write(whole, &index, &p, &mut [0u8; 5]).is_err());
        let (words, _) = long_stream();
        let indexed = bytes(&words);
        let index = Index::build(&indexed).unwrap();
        let (first_block, span) = index.span(i64::MIN, i64::MAX);
        let p = plan(Chunk { bytes: &indexed[span.clone()], first_block }, &index, i64::MIN, i64::MAX).unwrap();
        let trigger = words.iter().position(|w| w >> 12 == 0xA).unwrap();
        for (at, word) in [(trigger, x(1, true)), (trigger, 0xD000)] {
            let mut edited = words.clone();
            edited[at] = word;
            let edited = bytes(&edited);
            let mut out = vec![0u8; p.len() * RECORD_BYTES];
            let err = write(Chunk { bytes: &edited[span.clone()], first_block }, &index, &p, &mut out).unwrap_err();
            assert!(err.to_string().contains("changed since it was indexed") || err.to_string().contains("does not define"), "{err}");
        }
    }
}
