//! Criterion benchmark of the training crop's exact copy (`trainer::augment::apply` with no
//! scaling, whole-pixel offsets and a quarter turn) against the per-pixel rule it replaced
//! (`augment::exact_per_pixel`), at the demo's size: a 384x384 crop of a 1152x1152 frame with
//! its radar plane and three BEV planes. docs/BENCHMARKS.md, session 35.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use trainer::augment::{Affine, Sample, apply, exact_per_pixel};

fn bench_exact_crop(c: &mut Criterion) {
    let (w, h) = (1152, 1152);
    let radar: Vec<u8> = (0..w * h).map(|i| (i * 37 % 251) as u8).collect();
    let bev: Vec<u8> = (0..3 * w * h).map(|i| (i * 13 % 241) as u8).collect();
    let s = Sample { width: w, height: h, radar: radar.into(), bev: bev.into(), boxes: vec![], classes: vec![] };
    let mut g = c.benchmark_group("augment_exact");
    // A quarter turn (each output row gathers a source column) and a plain crop (slice copies).
    for (name, rotate) in [("turn", 90.0), ("crop", 0.0)] {
        let t = Affine { hflip: false, vflip: true, rotate, scale: 1.0, ox: 401.0, oy: 263.0 };
        g.bench_function(format!("integer_walk_{name}_384"), |b| {
            b.iter(|| black_box(apply(black_box(&s), 384, 384, &t)))
        });
        g.bench_function(format!("per_pixel_{name}_384"), |b| {
            b.iter(|| black_box(exact_per_pixel(black_box(&s), 384, 384, &t)))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_exact_crop);
criterion_main!(benches);
