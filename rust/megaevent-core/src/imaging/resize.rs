//! Resizing RGB8 images: output geometry (exact size, short side, centre crop) and the
//! convolution filters of Pillow's `Image.resize` (the authors resize with bicubic, i.e. Pillow's
//! `BICUBIC`, Catmull-Rom a = -0.5 with the support widened by the scale factor when reducing).
//! The convolution itself is `fast_image_resize`, which follows Pillow's fixed-point algorithm
//! with SIMD; a crop is a fractional box in source pixels, so cropping and resizing are one pass.

use super::RgbImage;
use crate::error::{Error, Result};
use fast_image_resize as fr;

/// Resampling filter, named as in Pillow.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Filter {
    Nearest,
    Box,
    Bilinear,
    Hamming,
    Bicubic,
    Lanczos,
}

impl Filter {
    pub fn parse(name: &str) -> Result<Filter> {
        Ok(match name {
            "nearest" => Filter::Nearest,
            "box" | "area" => Filter::Box,
            "bilinear" => Filter::Bilinear,
            "hamming" => Filter::Hamming,
            "bicubic" => Filter::Bicubic,
            "lanczos" => Filter::Lanczos,
            other => {
                return Err(Error::invalid(format!("unknown resize filter '{other}' (nearest, box, bilinear, hamming, bicubic, lanczos)")))
            }
        })
    }

    fn algorithm(self) -> fr::ResizeAlg {
        use fr::{FilterType as F, ResizeAlg as A};
        match self {
            Filter::Nearest => A::Nearest,
            Filter::Box => A::Convolution(F::Box),
            Filter::Bilinear => A::Convolution(F::Bilinear),
            Filter::Hamming => A::Convolution(F::Hamming),
            Filter::Bicubic => A::Convolution(F::CatmullRom),
            Filter::Lanczos => A::Convolution(F::Lanczos3),
        }
    }
}

/// Output size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Size {
    /// Keep the decoded size.
    Original,
    /// Exactly `width` x `height` (aspect ratio not kept unless [`Crop::Center`]).
    Exact { width: usize, height: usize },
    /// Short side `n`, aspect kept; the long side is `floor(n * long / short)` as in torchvision.
    ShortSide(usize),
}

/// What happens to the part of the image outside the output's aspect ratio.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Crop {
    /// Nothing is cut: `Exact` stretches, `ShortSide` keeps the whole image.
    None,
    /// The centred box of the output's aspect ratio is kept: `Exact` scales to cover then crops
    /// (torchvision `Resize(short) + CenterCrop`), `ShortSide(n)` gives `n x n`.
    Center,
}

impl Crop {
    pub fn parse(name: &str) -> Result<Crop> {
        Ok(match name {
            "none" => Crop::None,
            "center" => Crop::Center,
            other => return Err(Error::invalid(format!("unknown crop '{other}' (none, center)"))),
        })
    }
}

/// Where a source image maps to: the source box `(left, top, width, height)` in pixels and the
/// output size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Geometry {
    pub left: f64,
    pub top: f64,
    pub box_width: f64,
    pub box_height: f64,
    pub width: usize,
    pub height: usize,
}

impl Geometry {
    /// The output of `size` and `crop` for a `src_width` x `src_height` image.
    pub fn plan(src_width: usize, src_height: usize, size: Size, crop: Crop) -> Result<Geometry> {
        if src_width == 0 || src_height == 0 {
            return Err(Error::invalid("cannot resize an empty image"));
        }
        let (sw, sh) = (src_width as f64, src_height as f64);
        let (width, height) = match size {
            Size::Original => match crop {
                Crop::None => (src_width, src_height),
                Crop::Center => (src_width.min(src_height), src_width.min(src_height)),
            },
            Size::Exact { width, height } => (width, height),
            Size::ShortSide(n) => match crop {
                Crop::Center => (n, n),
                Crop::None if src_width <= src_height => (n, (n as f64 * sh / sw) as usize),
                Crop::None => ((n as f64 * sw / sh) as usize, n),
            },
        };
        if width == 0 || height == 0 {
            return Err(Error::invalid(format!("output size {width} x {height} has an empty side")));
        }
        let (mut bw, mut bh) = (sw, sh);
        if crop == Crop::Center {
            // Scale to cover the output, then keep the centred box of its aspect ratio.
            let scale = (width as f64 / sw).max(height as f64 / sh);
            bw = (width as f64 / scale).min(sw);
            bh = (height as f64 / scale).min(sh);
        }
        Ok(Geometry { left: (sw - bw) / 2.0, top: (sh - bh) / 2.0, box_width: bw, box_height: bh, width, height })
    }

    /// True when the source already is the output: no resampling needed.
    pub fn is_identity(&self, src_width: usize, src_height: usize) -> bool {
        self.width == src_width
            && self.height == src_height
            && self.left == 0.0
            && self.top == 0.0
            && self.box_width == src_width as f64
            && self.box_height == src_height as f64
    }
}

/// A resizer with reusable internal buffers (one per worker thread).
pub struct Resizer {
    inner: fr::Resizer,
}

impl Default for Resizer {
    fn default() -> Self {
        let mut inner = fr::Resizer::new();
        // fast_image_resize picks its own SIMD path; it follows the crate's level instead, so
        // `MEGAEVENT_SIMD` covers resizing too (a pre-AVX2 CPU gives up its SSE4.1 path).
        #[cfg(target_arch = "x86_64")]
        {
            let ext =
                if crate::sys::cpu::level() >= crate::sys::cpu::Level::Avx2 { fr::CpuExtensions::Avx2 } else { fr::CpuExtensions::None };
            // SAFETY: the level is at most what the CPU has.
            unsafe { inner.set_cpu_extensions(ext) };
        }
        Resizer { inner }
    }
}

impl Resizer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Resamples `src` into `out` (resized to `geo.width * geo.height * 3` bytes).
    pub fn resize(&mut self, src: &RgbImage, geo: &Geometry, filter: Filter, out: &mut Vec<u8>) -> Result<()> {
        let fail = |e: &dyn std::fmt::Display| Error::invalid(format!("resize failed: {e}"));
        let (sw, sh) = (u32::try_from(src.width).map_err(|e| fail(&e))?, u32::try_from(src.height).map_err(|e| fail(&e))?);
        let (dw, dh) = (u32::try_from(geo.width).map_err(|e| fail(&e))?, u32::try_from(geo.height).map_err(|e| fail(&e))?);
        if geo.width.saturating_mul(geo.height) > super::MAX_PIXELS {
            return Err(Error::invalid(format!("output of {} x {} pixels exceeds the limit", geo.width, geo.height)));
        }
        let src_view = fr::images::ImageRef::new(sw, sh, &src.data, fr::PixelType::U8x3).map_err(|e| fail(&e))?;
        out.resize(geo.width * geo.height * 3, 0);
        if filter == Filter::Nearest {
            nearest(src, geo, out);
            return Ok(());
        }
        let mut dst = fr::images::Image::from_slice_u8(dw, dh, out.as_mut_slice(), fr::PixelType::U8x3).map_err(|e| fail(&e))?;
        let options = fr::ResizeOptions::new().resize_alg(filter.algorithm()).crop(geo.left, geo.top, geo.box_width, geo.box_height);
        self.inner.resize(&src_view, &mut dst, &options).map_err(|e| fail(&e))
    }
}

/// Pillow's nearest-neighbour resize (`ImagingScaleAffine`): source positions accumulate the
/// step in f64 from the first pixel centre, so ties fall exactly where Pillow's do.
fn nearest(src: &RgbImage, geo: &Geometry, out: &mut [u8]) {
    let positions = |start: f64, span: f64, n: usize, limit: usize| -> Vec<usize> {
        let step = span / n as f64;
        let mut at = start + step * 0.5;
        (0..n)
            .map(|_| {
                let i = if at < 0.0 { 0 } else { (at as usize).min(limit - 1) };
                at += step;
                i
            })
            .collect()
    };
    let xs = positions(geo.left, geo.box_width, geo.width, src.width);
    let ys = positions(geo.top, geo.box_height, geo.height, src.height);
    for (row, &y) in out.chunks_exact_mut(geo.width * 3).zip(&ys) {
        let line = &src.data[y * src.width * 3..(y + 1) * src.width * 3];
        for (px, &x) in row.chunks_exact_mut(3).zip(&xs) {
            px.copy_from_slice(&line[x * 3..x * 3 + 3]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_of_each_size_and_crop() {
        let g = Geometry::plan(640, 480, Size::Exact { width: 224, height: 224 }, Crop::None).unwrap();
        assert_eq!((g.width, g.height, g.box_width, g.box_height, g.left), (224, 224, 640.0, 480.0, 0.0));
        let g = Geometry::plan(640, 480, Size::Exact { width: 224, height: 224 }, Crop::Center).unwrap();
        assert_eq!((g.width, g.height, g.box_width, g.box_height, g.left, g.top), (224, 224, 480.0, 480.0, 80.0, 0.0));
        let g = Geometry::plan(640, 480, Size::ShortSide(240), Crop::None).unwrap();
        assert_eq!((g.width, g.height), (320, 240));
        let g = Geometry::plan(480, 641, Size::ShortSide(224), Crop::None).unwrap();
        assert_eq!((g.width, g.height), (224, 299)); // floor(224 * 641 / 480) = 299
        let g = Geometry::plan(640, 480, Size::ShortSide(100), Crop::Center).unwrap();
        assert_eq!((g.width, g.height, g.box_width, g.left), (100, 100, 480.0, 80.0));
        assert!(Geometry::plan(640, 480, Size::Original, Crop::None).unwrap().is_identity(640, 480));
        assert!(Geometry::plan(640, 480, Size::Exact { width: 0, height: 5 }, Crop::None).is_err());
    }

    #[test]
    fn constant_image_stays_constant_under_every_filter() {
        let src = RgbImage { width: 37, height: 23, data: [10u8, 120, 250].repeat(37 * 23) };
        let mut r = Resizer::new();
        for f in ["nearest", "box", "bilinear", "hamming", "bicubic", "lanczos"] {
            let geo = Geometry::plan(37, 23, Size::Exact { width: 11, height: 17 }, Crop::Center).unwrap();
            let mut out = Vec::new();
            r.resize(&src, &geo, Filter::parse(f).unwrap(), &mut out).unwrap();
            assert_eq!(out, [10u8, 120, 250].repeat(11 * 17), "{f}");
        }
        assert!(Filter::parse("cubic").is_err());
    }
}
