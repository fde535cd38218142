//! The overlapping Allan deviation's speed (criterion): 10⁷ samples × 6 channels of white noise, the
//! estimator of `navfuse imu allan` (src/eval/allan.rs) alone, data in memory.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use navfuse::eval::allan::AllanStream;
use std::hint::black_box;

fn allan(c: &mut Criterion) {
    const N: u64 = 10_000_000;
    // A cheap deterministic generator (xorshift): the estimator's cost, not the noise's, is measured.
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let samples: Vec<[f32; 6]> = (0..N)
        .map(|_| {
            std::array::from_fn(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            })
        })
        .collect();
    let mut g = c.benchmark_group("allan_1e7_samples_6_axes");
    g.throughput(Throughput::Elements(N));
    g.sample_size(10);
    g.bench_function("overlapping_adev", |b| {
        b.iter(|| {
            let mut a = AllanStream::new(0.005, N);
            for x in &samples {
                a.push(&x.map(f64::from));
            }
            black_box(a.result().len())
        })
    });
    g.finish();
}

criterion_group!(benches, allan);
criterion_main!(benches);
