//! Arbitrary bytes as a JPEG or PNG: an image of consistent size or an error, in full and in
//! draft (reduced) decoding.
#![no_main]
use libfuzzer_sys::fuzz_target;
use megaevent_core::imaging::{decode_rgb, decode_rgb_draft, RgbImage, MAX_PIXELS};

fuzz_target!(|data: &[u8]| {
    let mut img = RgbImage::default();
    if decode_rgb(data, &mut img).is_ok() {
        assert!(img.width > 0 && img.height > 0 && img.width * img.height <= MAX_PIXELS);
        assert_eq!(img.data.len(), img.width * img.height * 3);
    }
    let d = [1, 2, 4, 8, 3][data.last().copied().unwrap_or(0) as usize % 5];
    if let Ok((w, h)) = decode_rgb_draft(data, |_, _| d, &mut img) {
        assert_eq!(img.data.len(), img.width * img.height * 3);
        assert!(img.width <= w && img.height <= h && img.width > 0 && img.height > 0);
    }
});
