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

/// The solution CSV writer: the fixed-precision formatter (`navfuse::sensors::fastfmt`) against the
/// same row through `std`'s `{:.N}`, per row, into memory.
fn solution_rows(c: &mut Criterion) {
    let sc = survey_pattern(20.0, 100.0).expect("survey scenario");
    let f = sc.fly(1).expect("simulated flight");
    let t0 = f.traj.truth[0].t_s;
    let cfg = engine_config_for_sim(&f.traj, &ImuSpec::mems_mid_grade(), &sc.gnss, 5.0, 5.0, 1);
    let mut sols = Vec::new();
    run_flight(&cfg, t0, &f.imu, &f.gnss, |s| sols.push(*s));
    let mut g = c.benchmark_group("solution_csv_row");
    g.throughput(Throughput::Elements(sols.len() as u64));
    g.bench_function("fixed_precision", |b| {
        let mut out = Vec::with_capacity(1 << 20);
        b.iter(|| {
            out.clear();
            for s in &sols {
                navfuse::sensors::logs::write_solution_row(&mut out, s, false).unwrap();
            }
            black_box(out.len())
        })
    });
    g.bench_function("std_format", |b| {
        use std::io::Write;
        // The same unit conversions as the writer's.
        const DPH: f64 = 180.0 / std::f64::consts::PI * 3600.0;
        const MG: f64 = 1000.0 / navfuse::nav::imu_spec::G0;
        let mut out = Vec::with_capacity(1 << 20);
        b.iter(|| {
            out.clear();
            for s in &sols {
                let (r, p, y) = s.euler();
                writeln!(
                    out,
                    "{:.6},{:.10},{:.10},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{},{:.3},{:.3},{:.3},{:.4},{:.4},{:.4}",
                    s.t_s, s.pos.lat_rad.to_degrees(), s.pos.lon_rad.to_degrees(), s.pos.alt_m,
                    s.v_n.x, s.v_n.y, s.v_n.z, r.to_degrees(), p.to_degrees(), y.to_degrees(),
                    s.std_pos_ned_m.x, s.std_pos_ned_m.y, s.std_pos_ned_m.z, s.std_v_n_mps.x,
                    s.std_v_n_mps.y, s.std_v_n_mps.z, s.std_euler_rad.x.to_degrees(),
                    s.std_euler_rad.y.to_degrees(), s.std_euler_rad.z.to_degrees(), s.mode.as_str(),
                    s.sensor.bg_b.x * DPH, s.sensor.bg_b.y * DPH, s.sensor.bg_b.z * DPH,
                    s.sensor.ba_b.x * MG, s.sensor.ba_b.y * MG, s.sensor.ba_b.z * MG,
                )
                .unwrap();
            }
            black_box(out.len())
        })
    });
    g.finish();
}

criterion_group!(benches, replay, solution_rows);
criterion_main!(benches);
