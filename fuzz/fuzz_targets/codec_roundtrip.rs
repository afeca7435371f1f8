//! Encoders on arbitrary shapes and pixels: a PNG decodes back to exactly its RGB conversion,
//! a JPEG to an image of its size (fully and in draft).
#![no_main]
use libfuzzer_sys::fuzz_target;
use megaevent_core::imaging::jpeg::encode_jpeg;
use megaevent_core::imaging::png::{encode_png, Level, Pixels};
use megaevent_core::imaging::{decode_rgb, decode_rgb_draft, RgbImage};

fuzz_target!(|data: &[u8]| {
    if data.len() < 5 {
        return;
    }
    let (ctl, body) = data.split_at(5);
    let (w, h) = (1 + ctl[0] as usize % 80, 1 + ctl[1] as usize % 80);
    let channels = 1 + ctl[2] as usize % 4;
    let len = w * h * channels;
    let fill = |i: usize| if body.is_empty() { i as u8 } else { body[i % body.len()] };
    let mut img = RgbImage::default();
    let mut png = Vec::new();
    let level = [Level::Fast, Level::Default, Level::Best][ctl[3] as usize % 3];
    let rgb_of = |s: &dyn Fn(usize) -> u8| -> Vec<u8> {
        (0..w * h)
            .flat_map(|p| match channels {
                1 | 2 => [s(p * channels); 3],
                _ => [s(p * channels), s(p * channels + 1), s(p * channels + 2)],
            })
            .collect()
    };
    if ctl[4] & 1 == 0 {
        let px: Vec<u8> = (0..len).map(fill).collect();
        encode_png(Pixels::U8(&px), w, h, channels, level, &mut png).unwrap();
        decode_rgb(&png, &mut img).unwrap();
        assert_eq!((img.width, img.height), (w, h));
        assert_eq!(img.data, rgb_of(&|i| px[i]));
    } else {
        let px: Vec<u16> = (0..len).map(|i| u16::from_le_bytes([fill(2 * i), fill(2 * i + 1)])).collect();
        encode_png(Pixels::U16(&px), w, h, channels, level, &mut png).unwrap();
        decode_rgb(&png, &mut img).unwrap();
        assert_eq!(img.data, rgb_of(&|i| (px[i] >> 8) as u8));
    }
    let jc = if channels >= 3 { 3 } else { 1 };
    let px: Vec<u8> = (0..w * h * jc).map(fill).collect();
    let jpeg = encode_jpeg(&px, w, h, jc, ctl[3]).unwrap();
    decode_rgb(&jpeg, &mut img).unwrap();
    assert_eq!((img.width, img.height, img.data.len()), (w, h, w * h * 3));
    let d = [1, 2, 4, 8][(ctl[4] >> 1) as usize % 4];
    assert_eq!(decode_rgb_draft(&jpeg, |_, _| d, &mut img).unwrap(), (w, h));
    assert_eq!((img.width, img.height), (w.div_ceil(d), h.div_ceil(d)));
    if ctl[4] & 0x80 != 0 {
        // The encoder refuses what it cannot encode instead of panicking.
        assert!(encode_jpeg(&px, w, h, 2, 50).is_err());
        assert!(encode_jpeg(&px[1..], w, h, jc, 50).is_err());
    }
});
