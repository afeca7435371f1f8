//! Criterion benches of the core kernels: `cargo bench -p megaevent-core`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use megaevent_core::frames::{batch, render};
use megaevent_core::{Column, Dtype, Events, Representation, Sensor, WindowSpec};

/// Deterministic pseudo-random events, uniform over the sensor: every window touches pixels
/// all over it (the Python benchmark has a clustered stream closer to a real scene).
fn synthetic(n: usize, w: u16, h: u16, span_us: i64) -> (Vec<u8>, Vec<u8>, Vec<u8>, Vec<u8>) {
    let mut state = 0x1234_5678u64;
    let mut next = || {
        state = megaevent_core::rng::splitmix64(state);
        state
    };
    let (mut x, mut y, mut t, mut p) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let r = next();
        x.extend_from_slice(&((r % w as u64) as u16).to_ne_bytes());
        y.extend_from_slice(&(((r >> 20) % h as u64) as u16).to_ne_bytes());
        t.extend_from_slice(&(i as i64 * span_us / n as i64).to_ne_bytes());
        p.push((r >> 40) as u8 & 1);
    }
    (x, y, t, p)
}

fn events<'a>(c: &'a (Vec<u8>, Vec<u8>, Vec<u8>, Vec<u8>)) -> Events<'a> {
    Events::new(
        Column::dense(&c.0, Dtype::U16).unwrap(),
        Column::dense(&c.1, Dtype::U16).unwrap(),
        Some(Column::dense(&c.2, Dtype::I64).unwrap()),
        Column::dense(&c.3, Dtype::U8).unwrap(),
    )
    .unwrap()
}

fn bench(c: &mut Criterion) {
    let hd = synthetic(2_000_000, 1280, 720, 50_000);
    let sensor = Sensor::new(1280, 720).unwrap();
    let frames = [
        ("accumulate_2M_1280x720", 20, "accumulate", Representation::Accumulate { percentile: 99.0 }),
        ("accumulate_2M_1280x720", 20, "countmask", Representation::CountMask { percentile: 99.0 }),
        ("accumulate_2M_1280x720", 20, "histogram", Representation::Histogram),
        ("time_frames_2M_1280x720", 10, "timesurface", Representation::TimeSurface { max_window_ms: 30.0 }),
        ("time_frames_2M_1280x720", 10, "exp_timesurface", Representation::ExpTimeSurface { tau_us: 5_000.0 }),
        ("time_frames_2M_1280x720", 10, "voxel", Representation::Voxel { bins: 5 }),
    ];
    for group in ["accumulate_2M_1280x720", "time_frames_2M_1280x720"] {
        let mut g = c.benchmark_group(group);
        g.throughput(Throughput::Elements(2_000_000));
        for &(_, samples, name, rep) in frames.iter().filter(|f| f.0 == group) {
            g.sample_size(samples);
            g.bench_function(name, |b| b.iter(|| render::render(rep, &events(&hd), sensor, Some(50_000)).unwrap()));
        }
        g.finish();
    }

    let davis = synthetic(10_000_000, 346, 260, 10_000_000);
    let ev = events(&davis);
    let wins = megaevent_core::events::window::windows(&ev.t.unwrap(), WindowSpec::new(50_000)).unwrap();
    let mut g = c.benchmark_group("windows_10s_346x260_1Mevs");
    g.throughput(Throughput::Elements(10_000_000));
    g.sample_size(10);
    g.bench_function("accumulate", |b| {
        b.iter(|| {
            batch::render_windows(Representation::Accumulate { percentile: 99.0 }, &ev, Sensor::new(346, 260).unwrap(), &wins).unwrap()
        })
    });
    g.finish();

    let frames =
        batch::render_windows(Representation::Accumulate { percentile: 99.0 }, &ev, Sensor::new(346, 260).unwrap(), &wins[..64]).unwrap();
    let megaevent_core::FrameBuf::U8(frames) = frames else { unreachable!() };
    let mut out = vec![0f32; frames.len()];
    let mut g = c.benchmark_group("noise_64_frames_346x260");
    g.throughput(Throughput::Elements(64));
    g.bench_function("v8", |b| {
        b.iter(|| {
            megaevent_core::noise::noise_batch(&frames, 346 * 260 * 3, &megaevent_core::noise::NoiseParams::V8, 0, 0, &mut out).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
