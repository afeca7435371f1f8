//! JPEG and PNG to RGB8.
//!
//! The colour handling is Pillow's `Image.open(f).convert("RGB")`, which is how the authors'
//! pipelines read images: grey is replicated to three channels, alpha is dropped (not composited),
//! palettes are expanded, 16-bit samples keep their high byte (libpng's `strip_16`; Pillow does
//! the same for colour PNGs), CMYK/YCCK JPEGs are converted to RGB. EXIF orientation is not
//! applied (Pillow and torchvision do not apply it either). JPEG decoding is strict: a truncated
//! or corrupt entropy stream is an error, never an image padded with grey. The one exception: a
//! stream cut short but closed by an end-of-image marker decodes with its missing blocks from
//! zero bits, since zune-jpeg takes the marker as the end and reports nothing (libjpeg, and so
//! Pillow, only warn).

use super::RgbImage;
use crate::error::{Error, Result};
use std::io::Cursor;
use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;

/// Largest image accepted (pixels): 2^27 is 134 M pixels, 400 MB as RGB8, above any street-view
/// panorama, and keeps a hostile header from asking for gigabytes.
pub const MAX_PIXELS: usize = 1 << 27;

/// Container formats recognised by their first bytes (never by the file name).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    Jpeg,
    Png,
}

/// The format of `bytes`, or a message saying why it is not an image this module reads.
pub fn sniff(bytes: &[u8]) -> Result<Format> {
    if bytes.is_empty() {
        return Err(Error::invalid("empty file (0 bytes)"));
    }
    if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
        return Ok(Format::Jpeg);
    }
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        return Ok(Format::Png);
    }
    let head: Vec<String> = bytes.iter().take(8).map(|b| format!("{b:02x}")).collect();
    Err(Error::invalid(format!("not a JPEG or PNG image (first bytes {})", head.join(" "))))
}

fn check_size(width: usize, height: usize) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::invalid(format!("image has an empty side ({width} x {height})")));
    }
    if width.saturating_mul(height) > MAX_PIXELS {
        return Err(Error::invalid(format!("image of {width} x {height} pixels exceeds the limit of {MAX_PIXELS} pixels")));
    }
    Ok(())
}

/// Decodes a JPEG or PNG into `out` (its buffer is reused).
pub fn decode_rgb(bytes: &[u8], out: &mut RgbImage) -> Result<()> {
    match sniff(bytes)? {
        Format::Jpeg => decode_jpeg(bytes, out),
        Format::Png => decode_png(bytes, out),
    }
}

/// Like [`decode_rgb`], but a JPEG may be decoded at `1/d` scale in the DCT domain (Pillow's
/// `Image.draft`): `choose(width, height)` gets the coded size and returns `d` (1, 2, 4 or 8).
/// Much cheaper than decoding everything and resizing it away, but the pixels are not those of a
/// full decode followed by the resize filter. Returns the coded (full) size; `out` holds the
/// decoded, possibly reduced, image. PNGs and JPEGs the reduced decoder cannot take (CMYK,
/// 12-bit) are decoded in full.
pub fn decode_rgb_draft(bytes: &[u8], choose: impl FnOnce(usize, usize) -> usize, out: &mut RgbImage) -> Result<(usize, usize)> {
    if sniff(bytes)? == Format::Jpeg {
        let mut dec = jpeg_decoder::Decoder::new(bytes);
        let bad = |e: jpeg_decoder::Error| Error::invalid(format!("corrupt or truncated JPEG: {e}"));
        dec.read_info().map_err(bad)?;
        let info = dec.info().ok_or_else(|| Error::invalid("JPEG without a frame header"))?;
        let (width, height) = (info.width as usize, info.height as usize);
        check_size(width, height)?;
        let d = choose(width, height);
        if matches!(d, 2 | 4 | 8) && matches!(info.pixel_format, jpeg_decoder::PixelFormat::RGB24 | jpeg_decoder::PixelFormat::L8) {
            // The decoder takes the largest reduction that meets either side of the request, so
            // only the longer side asks (ceil(side / d) picks d): a short side of a few pixels
            // is met by a larger factor too, which gave a 2 x 17 JPEG at d = 4 a 1 x 3 image.
            let (want_w, want_h) = match width >= height {
                true => (width.div_ceil(d) as u16, u16::MAX),
                false => (u16::MAX, height.div_ceil(d) as u16),
            };
            let (sw, sh) = dec.scale(want_w, want_h).map_err(bad)?;
            if (sw as usize, sh as usize) != (width.div_ceil(d), height.div_ceil(d)) {
                return Err(Error::invalid(format!("JPEG decoder reduced {width} x {height} to {sw} x {sh}, not by {d}")));
            }
            let pixels = dec.decode().map_err(bad)?;
            let (sw, sh) = (sw as usize, sh as usize);
            match info.pixel_format {
                jpeg_decoder::PixelFormat::L8 if pixels.len() == sw * sh => {
                    out.data.clear();
                    out.data.extend(pixels.iter().flat_map(|&v| [v, v, v]));
                }
                jpeg_decoder::PixelFormat::RGB24 if pixels.len() == sw * sh * 3 => out.data = pixels,
                _ => return Err(Error::invalid(format!("JPEG decoder produced {} bytes for {sw} x {sh}", pixels.len()))),
            }
            out.width = sw;
            out.height = sh;
            return Ok((width, height));
        }
    }
    decode_rgb(bytes, out)?;
    Ok((out.width, out.height))
}

fn decode_jpeg(bytes: &[u8], out: &mut RgbImage) -> Result<()> {
    let options = DecoderOptions::default()
        .jpeg_set_out_colorspace(ColorSpace::RGB)
        .set_strict_mode(true)
        .set_max_width(u16::MAX as usize)
        .set_max_height(u16::MAX as usize)
        // zune-jpeg's intrinsics (AVX2 IDCT and colour conversion) follow the crate's level.
        .set_use_unsafe(crate::sys::cpu::level() >= crate::sys::cpu::Level::Avx2);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(ZCursor::new(bytes), options);
    let bad = |e: zune_jpeg::errors::DecodeErrors| Error::invalid(format!("corrupt or truncated JPEG: {e}"));
    dec.decode_headers().map_err(bad)?;
    let (width, height) = dec.dimensions().ok_or_else(|| Error::invalid("JPEG without a frame header"))?;
    check_size(width, height)?;
    if dec.output_colorspace() != Some(ColorSpace::RGB) {
        return Err(Error::invalid(format!("JPEG colour space {:?} cannot be converted to RGB", dec.input_colorspace())));
    }
    let len = dec.output_buffer_size().ok_or_else(|| Error::invalid("JPEG output size unknown"))?;
    if len != width * height * 3 {
        return Err(Error::invalid(format!("JPEG decoder produced {len} bytes for {width} x {height} RGB")));
    }
    out.data.resize(len, 0);
    dec.decode_into(&mut out.data).map_err(bad)?;
    out.width = width;
    out.height = height;
    Ok(())
}

fn decode_png(bytes: &[u8], out: &mut RgbImage) -> Result<()> {
    let bad = |e: png::DecodingError| Error::invalid(format!("corrupt or truncated PNG: {e}"));
    // The allocation limit is ours (MAX_PIXELS, checked on the header), not the crate's 64 MiB.
    let limits = png::Limits { bytes: MAX_PIXELS * 8 + (1 << 20) };
    let mut dec = png::Decoder::new_with_limits(Cursor::new(bytes), limits);
    dec.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let header = dec.read_header_info().map_err(bad)?;
    let (width, height) = (header.width as usize, header.height as usize);
    check_size(width, height)?;
    let mut reader = dec.read_info().map_err(bad)?;
    let (colour, depth) = reader.output_color_type();
    if depth != png::BitDepth::Eight {
        return Err(Error::invalid(format!("PNG bit depth {depth:?} after expansion; expected 8")));
    }
    let channels = colour.samples();
    let len = reader.output_buffer_size().ok_or_else(|| Error::invalid("PNG too large to decode"))?;
    if len != width * height * channels {
        return Err(Error::invalid(format!("PNG decoder needs {len} bytes for {width} x {height} x {channels}")));
    }
    let rgb_len = width * height * 3;
    if channels == 3 {
        out.data.resize(rgb_len, 0);
        reader.next_frame(&mut out.data).map_err(bad)?;
    } else {
        let mut raw = vec![0u8; len];
        reader.next_frame(&mut raw).map_err(bad)?;
        out.data.resize(rgb_len, 0);
        let dst = out.data.chunks_exact_mut(3);
        match channels {
            1 => dst.zip(raw.iter()).for_each(|(d, &v)| d.copy_from_slice(&[v, v, v])),
            2 => dst.zip(raw.chunks_exact(2)).for_each(|(d, s)| d.copy_from_slice(&[s[0], s[0], s[0]])),
            4 => dst.zip(raw.chunks_exact(4)).for_each(|(d, s)| d.copy_from_slice(&s[..3])),
            n => return Err(Error::invalid(format!("PNG with {n} channels"))),
        }
    }
    out.width = width;
    out.height = height;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imaging::png::{encode_png, Level, Pixels};

    fn png_of(pixels: Pixels, w: usize, h: usize, channels: usize) -> Vec<u8> {
        let mut out = Vec::new();
        encode_png(pixels, w, h, channels, Level::Fast, &mut out).unwrap();
        out
    }

    #[test]
    fn grey_rgba_and_16_bit_pngs_become_rgb8() {
        let mut img = RgbImage::default();
        decode_rgb(&png_of(Pixels::U8(&[10, 200]), 2, 1, 1), &mut img).unwrap();
        assert_eq!((img.width, img.height, img.data.as_slice()), (2, 1, &[10, 10, 10, 200, 200, 200][..]));
        decode_rgb(&png_of(Pixels::U8(&[1, 2, 3, 0, 4, 5, 6, 255]), 2, 1, 4), &mut img).unwrap();
        assert_eq!(img.data, vec![1, 2, 3, 4, 5, 6]);
        decode_rgb(&png_of(Pixels::U8(&[7, 9]), 1, 1, 2), &mut img).unwrap();
        assert_eq!(img.data, vec![7, 7, 7]);
        decode_rgb(&png_of(Pixels::U16(&[0x1234, 0xFF01, 0x00FF]), 1, 1, 3), &mut img).unwrap();
        assert_eq!(img.data, vec![0x12, 0xFF, 0x00]);
        decode_rgb(&png_of(Pixels::U16(&[0xABCD]), 1, 1, 1), &mut img).unwrap();
        assert_eq!(img.data, vec![0xAB, 0xAB, 0xAB]);
    }

    #[test]
    fn non_images_and_truncated_files_are_errors_with_reasons() {
        let mut img = RgbImage::default();
        let msg = |b: &[u8]| decode_rgb(b, &mut RgbImage::default()).unwrap_err().to_string();
        assert!(msg(b"").contains("empty file"));
        assert!(msg(b"hello world").contains("not a JPEG or PNG"));
        let good = png_of(Pixels::U8(&[9; 64 * 64 * 3]), 64, 64, 3);
        decode_rgb(&good, &mut img).unwrap();
        assert!(msg(&good[..good.len() / 2]).contains("PNG"));
        let jpeg = crate::imaging::jpeg::encode_jpeg(&[128; 32 * 32 * 3], 32, 32, 3, 90).unwrap();
        decode_rgb(&jpeg, &mut img).unwrap();
        assert!(msg(&jpeg[..jpeg.len() - 40]).contains("JPEG"));
        assert!(msg(&[0xFF, 0xD8, 0xFF, 0xE0, 0, 0]).contains("JPEG"));
    }

    #[test]
    fn draft_decoding_halves_a_jpeg_and_leaves_pngs_whole() {
        let rgb: Vec<u8> = (0..64 * 48).flat_map(|i| [(i % 64 * 4) as u8, (i / 64 * 5) as u8, 90]).collect();
        let jpeg = crate::imaging::jpeg::encode_jpeg(&rgb, 64, 48, 3, 95).unwrap();
        let mut img = RgbImage::default();
        assert_eq!(decode_rgb_draft(&jpeg, |w, h| if (w, h) == (64, 48) { 2 } else { 1 }, &mut img).unwrap(), (64, 48));
        assert_eq!((img.width, img.height, img.data.len()), (32, 24, 32 * 24 * 3));
        // The reduced image is close to the full one averaged over 2 x 2 blocks.
        let err: f64 = (0..32 * 24)
            .map(|i| {
                let (x, y) = (i % 32, i / 32);
                let full = |dx: usize, dy: usize| rgb[((2 * y + dy) * 64 + 2 * x + dx) * 3] as f64;
                ((full(0, 0) + full(1, 0) + full(0, 1) + full(1, 1)) / 4.0 - img.data[i * 3] as f64).abs()
            })
            .sum::<f64>()
            / (32.0 * 24.0);
        assert!(err < 4.0, "mean abs error {err}");
        let png = png_of(Pixels::U8(&rgb), 64, 48, 3);
        assert_eq!(decode_rgb_draft(&png, |_, _| 2, &mut img).unwrap(), (64, 48));
        assert_eq!((img.width, img.height), (64, 48));
        assert!(decode_rgb_draft(&jpeg[..jpeg.len() / 2], |_, _| 2, &mut img).is_err());
    }

    #[test]
    fn fuzz_draft_decoding_of_a_thin_jpeg_reduces_by_the_chosen_factor() {
        // cargo fuzz (target codec_roundtrip): 2 x 17 at d = 4 came out 1 x 3 (reduced by 8),
        // since ceil(2 / 4) = ceil(2 / 8) met the request's width.
        let mut img = RgbImage::default();
        for (w, h) in [(2, 17), (17, 2), (1, 1), (3, 64), (64, 3)] {
            let jpeg = crate::imaging::jpeg::encode_jpeg(&vec![77; w * h * 3], w, h, 3, 80).unwrap();
            for d in [2, 4, 8] {
                assert_eq!(decode_rgb_draft(&jpeg, |_, _| d, &mut img).unwrap(), (w, h));
                assert_eq!((img.width, img.height), (w.div_ceil(d), h.div_ceil(d)), "{w} x {h} at 1/{d}");
            }
        }
    }

    #[test]
    fn grey_jpeg_becomes_three_equal_channels() {
        let grey: Vec<u8> = (0..16 * 16).map(|i| (i % 256) as u8).collect();
        let jpeg = crate::imaging::jpeg::encode_jpeg(&grey, 16, 16, 1, 95).unwrap();
        let mut img = RgbImage::default();
        decode_rgb(&jpeg, &mut img).unwrap();
        assert_eq!((img.width, img.height), (16, 16));
        assert!(img.data.chunks_exact(3).all(|p| p[0] == p[1] && p[1] == p[2]));
    }
}
