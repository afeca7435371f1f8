//! PNG encoding of frames and test images (grey, grey + alpha, RGB, RGBA; 8 or 16 bit).

use crate::error::{Error, Result};

/// Samples to encode, row-major, channels interleaved.
#[derive(Clone, Copy, Debug)]
pub enum Pixels<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
}

/// Compression effort.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    /// fdeflate's PNG-tuned fast mode with the `Up` filter: several times zlib's speed, files a
    /// little larger.
    Fast,
    /// zlib level 6, rows unfiltered.
    Default,
    /// zlib level 9, rows unfiltered.
    Best,
}

impl Level {
    pub fn parse(name: &str) -> Result<Level> {
        Ok(match name {
            "fast" => Level::Fast,
            "default" => Level::Default,
            "best" => Level::Best,
            other => return Err(Error::invalid(format!("unknown PNG compression '{other}' (fast, default, best)"))),
        })
    }
}

/// Encodes `pixels` (`width * height * channels` samples, 1 to 4 channels) as PNG into `out`
/// (cleared first).
pub fn encode_png(pixels: Pixels, width: usize, height: usize, channels: usize, level: Level, out: &mut Vec<u8>) -> Result<()> {
    let colour = match channels {
        1 => png::ColorType::Grayscale,
        2 => png::ColorType::GrayscaleAlpha,
        3 => png::ColorType::Rgb,
        4 => png::ColorType::Rgba,
        n => return Err(Error::invalid(format!("PNG needs 1 to 4 channels, got {n}"))),
    };
    let (w, h) = match (u32::try_from(width), u32::try_from(height)) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => (w, h),
        _ => return Err(Error::invalid(format!("PNG size {width} x {height} out of range"))),
    };
    let samples = width * height * channels;
    let (len, depth) = match pixels {
        Pixels::U8(p) => (p.len(), png::BitDepth::Eight),
        Pixels::U16(p) => (p.len(), png::BitDepth::Sixteen),
    };
    if len != samples {
        return Err(Error::Length(format!("{len} samples for a {width} x {height} x {channels} PNG")));
    }
    out.clear();
    let fail = |e: png::EncodingError| Error::invalid(format!("PNG encoding failed: {e}"));
    let mut enc = png::Encoder::new(&mut *out, w, h);
    enc.set_color(colour);
    enc.set_depth(depth);
    match level {
        Level::Fast => {
            enc.set_compression(png::Compression::Fast);
            // Event frames are flat white with sparse colour: `Up` compresses them as well as
            // adaptive filtering at a fraction of the cost.
            enc.set_filter(png::Filter::Up);
        }
        // Unfiltered rows: on event frames the adaptive filters give files half as large again,
        // and no faster (`benches/NOTES.md`).
        Level::Default => {
            enc.set_compression(png::Compression::Balanced);
            enc.set_filter(png::Filter::NoFilter);
        }
        Level::Best => {
            enc.set_compression(png::Compression::High);
            enc.set_filter(png::Filter::NoFilter);
        }
    }
    let mut writer = enc.write_header().map_err(fail)?;
    match pixels {
        Pixels::U8(p) => writer.write_image_data(p).map_err(fail)?,
        Pixels::U16(p) => {
            let be: Vec<u8> = p.iter().flat_map(|v| v.to_be_bytes()).collect();
            writer.write_image_data(&be).map_err(fail)?
        }
    }
    writer.finish().map_err(fail)
}
