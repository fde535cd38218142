//! Replay throughput of the engine (criterion): a 200 Hz IMU with 10 Hz GNSS through the 15-state and
//! the 21-state filter, in memory. `navfuse bench` prints the same figure plus the CSV replay and the
//! memory of long logs.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use navfuse::eval::flight::{engine_config_for_sim, run_flight};
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::sim::scenario::survey_pattern;
use std::hint::black_box;

fn replay(c: &mut Criterion) {
    let sc = survey_pattern(120.0, 200.0).expect("survey scenario");
    let f = sc.fly(1).expect("simulated flight");
    let t0 = f.traj.truth[0].t_s;
    let mut g = c.benchmark_group("replay_200hz_imu_10hz_gnss");
    g.throughput(Throughput::Elements(f.imu.len() as u64));
    g.sample_size(20);
    for states in [15, 21] {
        let mut cfg =
            engine_config_for_sim(&f.traj, &ImuSpec::mems_mid_grade(), &sc.gnss, 5.0, 5.0, 1);
        cfg.scale_factor_states = states == 21;
        g.bench_function(format!("{states}_states"), |b| {
            b.iter(|| {
                let sum = run_flight(&cfg, t0, &f.imu, &f.gnss, |s| {
                    black_box(s);
                });
                black_box(sum.solutions)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, replay);
criterion_main!(benches);
