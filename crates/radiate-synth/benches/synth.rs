//! The synthetic generator's hot kernels against the slow paths they replace: polar ->
//! Cartesian resampling through the lookup table vs per-pixel sqrt/atan2, and `%.5g` Lidar CSV
//! number formatting by hand vs through `format!`, and the range and azimuth convolutions of the
//! radar field in register blocks vs tap by tap (bit-identical outputs).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use radiate_synth::kernels::{
    AZIMUTHS, CartesianLut, RANGE_BINS, convolve_azimuth, convolve_azimuth_taps, convolve_range,
    convolve_range_columns, g5_via_format, push_g5, resample_direct,
};

/// A deterministic pseudo-random polar image, 576 rows x 400 columns.
fn polar() -> Vec<u8> {
    let mut state = 7u32;
    (0..576 * 400)
        .map(|_| {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            (state >> 24) as u8
        })
        .collect()
}

/// 3 x 50 000 coordinates like a Lidar scan's (metres, mixed magnitudes).
fn coords() -> Vec<f64> {
    let mut state = 3u64;
    (0..150_000)
        .map(|k| {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            (u - 0.5) * if k % 3 == 2 { 4.0 } else { 120.0 }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let image = polar();
    let lut = CartesianLut::new();
    let mut group = c.benchmark_group("synth_polar_to_cartesian");
    group.throughput(Throughput::Elements(1152 * 1152));
    group.bench_function("lut", |b| b.iter(|| lut.resample(black_box(&image))));
    group.bench_function("direct_atan2", |b| b.iter(|| resample_direct(black_box(&image))));
    group.finish();

    let values = coords();
    let mut group = c.benchmark_group("synth_csv_g5");
    group.throughput(Throughput::Elements(values.len() as u64));
    group.bench_function("push_g5", |b| {
        b.iter(|| {
            let mut out = Vec::with_capacity(values.len() * 9);
            for &v in &values {
                push_g5(&mut out, black_box(v));
                out.push(b',');
            }
            out
        })
    });
    group.bench_function("format", |b| {
        b.iter(|| {
            let mut out = String::with_capacity(values.len() * 9);
            for &v in &values {
                out.push_str(&g5_via_format(black_box(v)));
                out.push(',');
            }
            out
        })
    });
    group.finish();

    // A complex field of the radar's polar size and kernels of the generator's lengths (25 range
    // taps, 51 azimuth taps); the values do not matter to the speed.
    let re: Vec<f64> = coords().iter().cycle().take(RANGE_BINS * AZIMUTHS).copied().collect();
    let im: Vec<f64> = re.iter().rev().copied().collect();
    let range_h: Vec<f64> = (0..25).map(|k| 1.0 / (1.0 + (k as f64 - 12.0).abs())).collect();
    let azimuth_h: Vec<f64> = (0..51).map(|k| 1.0 / (1.0 + (k as f64 - 25.0).abs())).collect();
    let mut group = c.benchmark_group("synth_convolve");
    group.throughput(Throughput::Elements((RANGE_BINS * AZIMUTHS) as u64));
    type Convolve = fn(&mut [f64], &mut [f64], &[f64]);
    let cases: [(&str, Convolve, &[f64]); 4] = [
        ("range_blocked", convolve_range, &range_h),
        ("range_columns", convolve_range_columns, &range_h),
        ("azimuth_blocked", convolve_azimuth, &azimuth_h),
        ("azimuth_taps", convolve_azimuth_taps, &azimuth_h),
    ];
    for (name, f, h) in cases {
        group.bench_function(name, |b| {
            b.iter_batched(
                || (re.clone(), im.clone()),
                |(mut r, mut i)| {
                    f(&mut r, &mut i, black_box(h));
                    (r, i)
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
