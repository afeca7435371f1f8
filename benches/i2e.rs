//! Criterion benches of the I2E kernels: `cargo bench -p megaevent-core --bench i2e`.
//! Throughput is in images; `benches/bench_i2e.py` gives the same figures from Python against
//! a PyTorch implementation of the published I2E.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use megaevent_core::i2e::{events_batch, frames_batch, published_batch, ImageBatch, Published, Saccade, Variant};
use megaevent_core::{FrameBuf, Representation};

/// A batch of photograph-like images: gradients, blobs and fine texture (deterministic).
fn images(n: usize, side: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(n * side * side * 3);
    for i in 0..n {
        for y in 0..side {
            for x in 0..side {
                let (fy, fx) = (y as f64 / side as f64, x as f64 / side as f64);
                let noise = (megaevent_core::rng::splitmix64((i * side * side + y * side + x) as u64) % 24) as f64;
                let v = 60.0 + 120.0 * fy + 50.0 * (fx * 40.0 + i as f64).sin() * (fy * 17.0).cos() + noise;
                let v = v.clamp(0.0, 255.0);
                out.extend_from_slice(&[v as u8, (v * 0.8) as u8, (255.0 - v) as u8]);
            }
        }
    }
    out
}

fn bench(c: &mut Criterion) {
    let n = 64;
    for side in [224usize, 322] {
        let pixels = images(n, side);
        let imgs = ImageBatch::new(&pixels, n, side, side).unwrap();
        let mut g = c.benchmark_group(format!("i2e_{side}x{side}_batch{n}"));
        g.throughput(Throughput::Elements(n as u64));
        g.sample_size(10);
        let p = Published::default();
        let mut out = vec![0u8; 8 * n * 2 * side * side];
        g.bench_function("published_bool_array", |b| b.iter(|| published_batch(imgs, &p, 0, 0, &mut out).unwrap()));
        let rep = Representation::Accumulate { percentile: 99.0 };
        let mut frames = FrameBuf::zeros(rep.dtype(), n * side * side * 3).unwrap();
        for (name, v) in [("published", Variant::Published(p)), ("saccade", Variant::Saccade(Saccade::default()))] {
            g.bench_function(format!("{name}_event_list"), |b| b.iter(|| events_batch(imgs, &v, 0, 0).unwrap()));
            g.bench_function(format!("{name}_fused_accumulate"), |b| {
                b.iter(|| frames_batch(imgs, &v, 0, 0, rep, frames.as_mut()).unwrap())
            });
        }
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
