//! The instruction-set level every SIMD kernel runs at, chosen once at run time.
//!
//! Builds target the plain x86-64 baseline (no `target-cpu` or `target-feature` flags), so one
//! wheel runs on any x86-64 machine; each kernel asks [`level`] which of its variants to take.
//! `MEGAEVENT_SIMD=scalar|avx2|avx512` caps the level below what the CPU has, so a test can run
//! the same input at every level in subprocesses and compare the bytes. Of the dependencies that
//! pick SIMD paths of their own, zune-jpeg and fast_image_resize are capped through their options
//! in [`crate::imaging`]; jpeg-decoder (draft decoding only) takes SSSE3 where present and has no
//! switch, and the checksums (crc32fast, simd-adler32) give one value on every path.

use std::sync::OnceLock;

/// The environment variable that caps the level.
pub const ENV: &str = "MEGAEVENT_SIMD";

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Level {
    /// The architecture's baseline (SSE2 on x86_64), and every non-x86 target.
    Scalar,
    Avx2,
    /// AVX2 plus AVX-512 F, BW and VBMI: the subset the AVX-512 kernels use.
    Avx512,
}

impl Level {
    pub const ALL: [Level; 3] = [Level::Scalar, Level::Avx2, Level::Avx512];

    pub fn name(self) -> &'static str {
        match self {
            Level::Scalar => "scalar",
            Level::Avx2 => "avx2",
            Level::Avx512 => "avx512",
        }
    }

    pub fn parse(s: &str) -> Option<Level> {
        Level::ALL.into_iter().find(|l| l.name() == s.trim().to_ascii_lowercase())
    }
}

struct Choice {
    level: Level,
    warning: Option<String>,
}

fn choice() -> &'static Choice {
    static CHOICE: OnceLock<Choice> = OnceLock::new();
    CHOICE.get_or_init(|| {
        let best = detected();
        let raw = std::env::var_os(ENV);
        let value = raw.as_ref().map(|v| v.to_string_lossy());
        match value.as_deref().map(str::trim) {
            None | Some("") => Choice { level: best, warning: None },
            Some(v) => match Level::parse(v) {
                Some(cap) => Choice { level: best.min(cap), warning: None },
                None => Choice {
                    level: best,
                    warning: Some(format!("{ENV}={v:?} is not one of scalar, avx2, avx512: ignored, running at {}", best.name())),
                },
            },
        }
    })
}

/// The level kernels run at: the best this CPU has, capped by `MEGAEVENT_SIMD`.
#[inline]
pub fn level() -> Level {
    choice().level
}

/// Why `MEGAEVENT_SIMD` was ignored, when its value is not a level (the bindings show it once
/// as a Python warning; the core has no logger and does not print).
pub fn warning() -> Option<&'static str> {
    choice().warning.as_deref()
}

/// The best level this CPU has, uncapped; detected once. A kernel may run a level's code only
/// when it is at most this, whatever a caller asks for.
pub fn detected() -> Level {
    static DETECTED: OnceLock<Level> = OnceLock::new();
    *DETECTED.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx2") {
                return if has!("avx512f") && has!("avx512bw") && has!("avx512vbmi") { Level::Avx512 } else { Level::Avx2 };
            }
        }
        Level::Scalar
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_names_are_refused() {
        for l in Level::ALL {
            assert_eq!(Level::parse(l.name()), Some(l));
        }
        assert_eq!(Level::parse(" AVX2 "), Some(Level::Avx2));
        assert_eq!(Level::parse("sse9"), None);
        assert!(level() <= detected());
    }
}
