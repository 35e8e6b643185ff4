//! Record checksum speed: xxHash3-64 (what `radiate_io::prepared::record_checksum` uses) against
//! FNV-1a 64 (the byte-at-a-time hash the prepared format uses for its short config text), on
//! one prepared record of the CPU demo size (4 x 576 x 576 bytes) and of the paper's size
//! (4 x 1152 x 1152 bytes).

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use radiate_io::prepared::{fnv1a64, record_checksum};

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("record_checksum");
    for (name, side) in [("record_576", 576usize), ("record_1152", 1152)] {
        // Radar-like bytes: a deterministic pseudo-random pattern (no all-zero shortcut).
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let record: Vec<u8> = (0..4 * side * side)
            .map(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 24) as u8
            })
            .collect();
        group.throughput(Throughput::Bytes(record.len() as u64));
        group.bench_function(format!("{name}/xxh3"), |b| b.iter(|| record_checksum(black_box(&record))));
        group.bench_function(format!("{name}/fnv1a64"), |b| b.iter(|| fnv1a64(black_box(&record))));
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
