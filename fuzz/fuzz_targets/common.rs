//! Parameters drawn from fuzz bytes: mostly in range, sometimes raw bits (NaN, infinities,
//! negatives), so both the kernels and their validation are exercised.
#![allow(dead_code)]
use megaevent_core::Representation;

/// A reader of control bytes that yields zeros once the input runs out.
pub struct Ctl<'a>(pub &'a [u8]);

impl Ctl<'_> {
    pub fn u8(&mut self) -> u8 {
        let (b, rest) = self.0.split_first().map_or((0, &[][..]), |(b, r)| (*b, r));
        self.0 = rest;
        b
    }

    pub fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    pub fn u64(&mut self) -> u64 {
        (0..8).fold(0u64, |v, k| v | (self.u8() as u64) << (8 * k))
    }

    /// `lo + (hi - lo) * fraction`, or one in 16 times any f64 bit pattern.
    pub fn f64_in(&mut self, lo: f64, hi: f64) -> f64 {
        let pick = self.u8();
        if pick & 15 == 0 {
            return f64::from_bits(self.u64());
        }
        lo + (hi - lo) * (self.u16() as f64 / 65535.0)
    }
}

pub fn representation(c: &mut Ctl) -> Representation {
    match c.u8() % 6 {
        0 => Representation::Accumulate { percentile: c.f64_in(0.0, 100.0) },
        1 => Representation::CountMask { percentile: c.f64_in(0.0, 100.0) },
        2 => Representation::Histogram,
        3 => Representation::TimeSurface { max_window_ms: c.f64_in(0.0, 100.0) },
        4 => Representation::Voxel { bins: c.u8() as usize % 33 },
        _ => Representation::ExpTimeSurface { tau_us: c.f64_in(0.0, 100_000.0) },
    }
}
