//! Image files in and out for dataset conversion: decoding JPEG and PNG (grey, grey + alpha, RGB,
//! RGBA, palette, 16-bit) to RGB8, resizing (exact size or short side, optional centre crop,
//! Pillow-compatible filters) and PNG and baseline JPEG encoding.
//!
//! Everything works on caller-owned buffers so a conversion worker reuses its memory from one
//! image to the next.

pub mod decode;
pub mod jpeg;
pub mod png;
pub mod resize;

pub use decode::{decode_rgb, decode_rgb_draft, sniff, Format, MAX_PIXELS};
pub use resize::{Crop, Filter, Geometry, Resizer, Size};

/// An RGB8 image, rows top to bottom, `width * height * 3` bytes.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}
