//! A small baseline JPEG encoder (JFIF, 4:2:0 colour or 1-component grey, Huffman tables
//! optimised per image), for the sample images `megaevent convert` generates and for benchmark
//! inputs, so neither needs Pillow. It is not on the conversion path; speed is secondary.

use crate::error::{Error, Result};

/// ITU-T T.81 Annex K.1 example tables (row-major), scaled by quality as libjpeg does.
const LUMA_Q: [u16; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56, 14, 17, 22, 29, 51, 87, 80, 62, 18, 22,
    37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113, 92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
];
const CHROMA_Q: [u16; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99, 47, 66, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
];

/// `ZIGZAG[k]` = row-major index of the k-th coefficient in zigzag order.
fn zigzag() -> [usize; 64] {
    let mut z = [0usize; 64];
    let mut k = 0;
    for s in 0..15usize {
        let (lo, hi) = (s.saturating_sub(7), s.min(7));
        let rows: Vec<usize> = if s % 2 == 0 { (lo..=hi).rev().collect() } else { (lo..=hi).collect() };
        for r in rows {
            z[k] = r * 8 + (s - r);
            k += 1;
        }
    }
    z
}

fn scaled_table(base: &[u16; 64], quality: u8) -> [u16; 64] {
    let q = quality.clamp(1, 100) as u32;
    let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
    base.map(|b| ((b as u32 * scale + 50) / 100).clamp(1, 255) as u16)
}

/// Quantised coefficients of one 8x8 block, zigzag order.
type Block = [i16; 64];

struct Dct {
    cos: [[f32; 8]; 8],
}

impl Dct {
    fn new() -> Self {
        let mut cos = [[0f32; 8]; 8];
        for (u, row) in cos.iter_mut().enumerate() {
            let c = if u == 0 { std::f64::consts::FRAC_1_SQRT_2 } else { 1.0 };
            for (x, v) in row.iter_mut().enumerate() {
                *v = (0.5 * c * ((2 * x + 1) as f64 * u as f64 * std::f64::consts::PI / 16.0).cos()) as f32;
            }
        }
        Dct { cos }
    }

    /// Forward DCT of level-shifted samples, quantised with `q` (row-major), into zigzag order.
    fn block(&self, px: &[f32; 64], q: &[u16; 64], zz: &[usize; 64]) -> Block {
        let mut tmp = [0f32; 64];
        for y in 0..8 {
            for u in 0..8 {
                tmp[y * 8 + u] = (0..8).map(|x| self.cos[u][x] * px[y * 8 + x]).sum();
            }
        }
        let mut out = [0i16; 64];
        for (k, &i) in zz.iter().enumerate() {
            let (v, u) = (i / 8, i % 8);
            let f: f32 = (0..8).map(|y| self.cos[v][y] * tmp[y * 8 + u]).sum();
            out[k] = (f / q[i] as f32).round() as i16;
        }
        out
    }
}

/// Number of bits of a coefficient's magnitude (its JPEG category).
fn category(v: i32) -> u8 {
    (32 - v.unsigned_abs().leading_zeros()) as u8
}

/// A Huffman table: `bits[l]` codes of length `l + 1`, symbols `vals`, and the code per symbol.
struct Huffman {
    bits: [u8; 16],
    vals: Vec<u8>,
    code: [(u16, u8); 256],
}

impl Huffman {
    /// Optimal code lengths limited to 16 bits (T.81 Annex K.2).
    fn optimal(freq_in: &[u32; 256]) -> Huffman {
        let mut freq = [0u64; 257];
        for (f, &v) in freq.iter_mut().zip(freq_in) {
            *f = v as u64;
        }
        freq[256] = 1; // reserves the all-ones code
        let mut size = [0usize; 257];
        let mut others = [usize::MAX; 257];
        loop {
            let smallest = |skip: usize| -> Option<usize> {
                let mut best: Option<usize> = None;
                for i in 0..257 {
                    if i != skip && freq[i] > 0 && best.is_none_or(|b| freq[i] <= freq[b]) {
                        best = Some(i);
                    }
                }
                best
            };
            let Some(c1) = smallest(usize::MAX) else { break };
            let Some(c2) = smallest(c1) else { break };
            freq[c1] += freq[c2];
            freq[c2] = 0;
            let mut c = c1;
            size[c] += 1;
            while others[c] != usize::MAX {
                c = others[c];
                size[c] += 1;
            }
            others[c] = c2;
            let mut c = c2;
            size[c] += 1;
            while others[c] != usize::MAX {
                c = others[c];
                size[c] += 1;
            }
        }
        let mut bits = [0i32; 40];
        for &s in &size {
            if s > 0 {
                bits[s] += 1;
            }
        }
        for i in (17..40).rev() {
            while bits[i] > 0 {
                let mut j = i - 2;
                while bits[j] == 0 {
                    j -= 1;
                }
                bits[i] -= 2;
                bits[i - 1] += 1;
                bits[j + 1] += 2;
                bits[j] -= 1;
            }
        }
        let mut i = 16;
        while bits[i] == 0 {
            i -= 1;
        }
        bits[i] -= 1; // drop the reserved symbol
        let mut vals = Vec::new();
        for len in 1..40 {
            for (sym, &s) in size.iter().enumerate().take(256) {
                if s == len {
                    vals.push(sym as u8);
                }
            }
        }
        let mut out = Huffman { bits: [0; 16], vals, code: [(0, 0); 256] };
        for l in 0..16 {
            out.bits[l] = bits[l + 1] as u8;
        }
        // Canonical codes (Annex C); the lengths after limiting are assigned in `vals` order.
        let (mut code, mut k) = (0u16, 0usize);
        for l in 0..16 {
            for _ in 0..out.bits[l] {
                out.code[out.vals[k] as usize] = (code, l as u8 + 1);
                code += 1;
                k += 1;
            }
            code <<= 1;
        }
        out
    }
}

struct BitWriter {
    out: Vec<u8>,
    acc: u32,
    n: u32,
}

impl BitWriter {
    fn put(&mut self, value: u32, len: u8) {
        for i in (0..len).rev() {
            self.acc = (self.acc << 1) | ((value >> i) & 1);
            self.n += 1;
            if self.n == 8 {
                let b = self.acc as u8;
                self.out.push(b);
                if b == 0xFF {
                    self.out.push(0); // byte stuffing
                }
                self.acc = 0;
                self.n = 0;
            }
        }
    }

    fn flush(&mut self) {
        while self.n != 0 {
            self.put(1, 1);
        }
    }
}

struct Component {
    id: u8,
    sampling: u8,
    table: usize,
    blocks: Vec<Block>,
}

/// A symbol stream element: Huffman symbol plus its extra bits.
fn visit_block(block: &Block, prev_dc: &mut i16, mut emit: impl FnMut(bool, u8, u32, u8)) {
    let diff = block[0] as i32 - *prev_dc as i32;
    *prev_dc = block[0];
    let s = category(diff);
    emit(true, s, (if diff < 0 { diff - 1 } else { diff }) as u32 & ((1u32 << s) - 1), s);
    let mut run = 0u8;
    for &c in &block[1..] {
        if c == 0 {
            run += 1;
            continue;
        }
        while run >= 16 {
            emit(false, 0xF0, 0, 0);
            run -= 16;
        }
        let v = c as i32;
        let s = category(v);
        emit(false, (run << 4) | s, (if v < 0 { v - 1 } else { v }) as u32 & ((1u32 << s) - 1), s);
        run = 0;
    }
    if run > 0 {
        emit(false, 0x00, 0, 0);
    }
}

fn marker(out: &mut Vec<u8>, code: u8, payload: &[u8]) {
    out.extend_from_slice(&[0xFF, code]);
    out.extend_from_slice(&((payload.len() + 2) as u16).to_be_bytes());
    out.extend_from_slice(payload);
}

/// Encodes `data` (`width * height * channels` bytes, `channels` 1 or 3) as a baseline JPEG.
pub fn encode_jpeg(data: &[u8], width: usize, height: usize, channels: usize, quality: u8) -> Result<Vec<u8>> {
    if !(channels == 1 || channels == 3) {
        return Err(Error::invalid(format!("JPEG needs 1 or 3 channels, got {channels}")));
    }
    if width == 0 || height == 0 || width > 65535 || height > 65535 {
        return Err(Error::invalid(format!("JPEG size {width} x {height} out of range")));
    }
    if data.len() != width * height * channels {
        return Err(Error::Length(format!("{} bytes for a {width} x {height} x {channels} image", data.len())));
    }
    let zz = zigzag();
    let tables = [scaled_table(&LUMA_Q, quality), scaled_table(&CHROMA_Q, quality)];
    let dct = Dct::new();
    let colour = channels == 3;
    let mcu = if colour { 16 } else { 8 };
    let (mx, my) = (width.div_ceil(mcu), height.div_ceil(mcu));
    // Level-shifted planes at full resolution, edges replicated by clamping.
    let sample = |x: usize, y: usize, c: usize| -> f32 {
        let (x, y) = (x.min(width - 1), y.min(height - 1));
        let p = &data[(y * width + x) * channels..][..channels];
        if !colour {
            return p[0] as f32 - 128.0;
        }
        let (r, g, b) = (p[0] as f32, p[1] as f32, p[2] as f32);
        match c {
            0 => 0.299 * r + 0.587 * g + 0.114 * b - 128.0,
            1 => -0.168_736 * r - 0.331_264 * g + 0.5 * b,
            _ => 0.5 * r - 0.418_688 * g - 0.081_312 * b,
        }
    };
    let mut comps: Vec<Component> = if colour {
        vec![
            Component { id: 1, sampling: 0x22, table: 0, blocks: Vec::new() },
            Component { id: 2, sampling: 0x11, table: 1, blocks: Vec::new() },
            Component { id: 3, sampling: 0x11, table: 1, blocks: Vec::new() },
        ]
    } else {
        vec![Component { id: 1, sampling: 0x11, table: 0, blocks: Vec::new() }]
    };
    let mut px = [0f32; 64];
    for by in 0..my {
        for bx in 0..mx {
            let (x0, y0) = (bx * mcu, by * mcu);
            let luma_blocks: &[(usize, usize)] = if colour { &[(0, 0), (8, 0), (0, 8), (8, 8)] } else { &[(0, 0)] };
            for &(ox, oy) in luma_blocks {
                for (i, v) in px.iter_mut().enumerate() {
                    *v = sample(x0 + ox + i % 8, y0 + oy + i / 8, 0);
                }
                comps[0].blocks.push(dct.block(&px, &tables[0], &zz));
            }
            if colour {
                for (c, comp) in comps.iter_mut().enumerate().skip(1) {
                    for (i, v) in px.iter_mut().enumerate() {
                        let (sx, sy) = (x0 + 2 * (i % 8), y0 + 2 * (i / 8));
                        *v = 0.25 * (sample(sx, sy, c) + sample(sx + 1, sy, c) + sample(sx, sy + 1, c) + sample(sx + 1, sy + 1, c));
                    }
                    comp.blocks.push(dct.block(&px, &tables[1], &zz));
                }
            }
        }
    }
    // Pass 1: symbol frequencies per table; pass 2: the entropy-coded scan.
    let per_mcu: Vec<usize> = comps.iter().map(|c| if c.sampling == 0x22 { 4 } else { 1 }).collect();
    let for_each_symbol = |f: &mut dyn FnMut(usize, bool, u8, u32, u8)| {
        let mut prev = vec![0i16; comps.len()];
        for m in 0..mx * my {
            for (ci, c) in comps.iter().enumerate() {
                for b in &c.blocks[m * per_mcu[ci]..(m + 1) * per_mcu[ci]] {
                    visit_block(b, &mut prev[ci], |dc, sym, bits, len| f(c.table, dc, sym, bits, len));
                }
            }
        }
    };
    let mut freq = [[[0u32; 256]; 2]; 2]; // [table][dc=0 / ac=1][symbol]
    for_each_symbol(&mut |t, dc, sym, _, _| freq[t][!dc as usize][sym as usize] += 1);
    let ntables = if colour { 2 } else { 1 };
    let huff: Vec<[Huffman; 2]> = (0..ntables).map(|t| [Huffman::optimal(&freq[t][0]), Huffman::optimal(&freq[t][1])]).collect();
    let mut w = BitWriter { out: Vec::with_capacity(width * height / 2), acc: 0, n: 0 };
    for_each_symbol(&mut |t, dc, sym, bits, len| {
        let (code, clen) = huff[t][!dc as usize].code[sym as usize];
        w.put(code as u32, clen);
        w.put(bits, len);
    });
    w.flush();

    let mut out = Vec::with_capacity(w.out.len() + 1024);
    out.extend_from_slice(&[0xFF, 0xD8]);
    marker(&mut out, 0xE0, b"JFIF\0\x01\x01\x00\x00\x01\x00\x01\x00\x00");
    for (t, table) in tables.iter().enumerate().take(ntables) {
        let mut p = vec![t as u8];
        p.extend(zz.iter().map(|&i| table[i] as u8));
        marker(&mut out, 0xDB, &p);
    }
    let mut sof = vec![8];
    sof.extend_from_slice(&(height as u16).to_be_bytes());
    sof.extend_from_slice(&(width as u16).to_be_bytes());
    sof.push(comps.len() as u8);
    for c in &comps {
        sof.extend_from_slice(&[c.id, c.sampling, c.table as u8]);
    }
    marker(&mut out, 0xC0, &sof);
    for (t, pair) in huff.iter().enumerate() {
        for (class, h) in pair.iter().enumerate() {
            let mut p = vec![((class as u8) << 4) | t as u8];
            p.extend_from_slice(&h.bits);
            p.extend_from_slice(&h.vals);
            marker(&mut out, 0xC4, &p);
        }
    }
    let mut sos = vec![comps.len() as u8];
    for c in &comps {
        sos.extend_from_slice(&[c.id, ((c.table as u8) << 4) | c.table as u8]);
    }
    sos.extend_from_slice(&[0, 63, 0]);
    marker(&mut out, 0xDA, &sos);
    out.extend_from_slice(&w.out);
    out.extend_from_slice(&[0xFF, 0xD9]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imaging::{decode_rgb, RgbImage};

    #[test]
    fn zigzag_is_a_permutation_starting_along_the_first_row() {
        let z = zigzag();
        assert_eq!(&z[..6], &[0, 1, 8, 16, 9, 2]);
        let mut sorted = z;
        sorted.sort();
        assert_eq!(sorted, std::array::from_fn(|i| i));
    }

    #[test]
    fn encoded_images_decode_close_to_the_original() {
        let (w, h) = (45, 29); // not a multiple of the MCU
        let rgb: Vec<u8> = (0..w * h)
            .flat_map(|i| {
                let (x, y) = (i % w, i / w);
                [(x * 5) as u8, (y * 8) as u8, 128]
            })
            .collect();
        let jpeg = encode_jpeg(&rgb, w, h, 3, 95).unwrap();
        let mut img = RgbImage::default();
        decode_rgb(&jpeg, &mut img).unwrap();
        assert_eq!((img.width, img.height), (w, h));
        let err: f64 = img.data.iter().zip(&rgb).map(|(&a, &b)| (a as f64 - b as f64).abs()).sum::<f64>() / rgb.len() as f64;
        assert!(err < 3.0, "mean abs error {err}");
    }
}
