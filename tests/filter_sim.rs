//! The filter on simulated flights, compared with their truth (issue: navigation core).
//!
//! GIVEN the three seed flights, a mid-grade MEMS (gyro ARW 0.15 °/√h, bias instability 3 °/h; accel
//! VRW 0.05 m/s/√h, bias σ 0.5 mg), GNSS at 10 Hz with σ 0.5 m horizontal, 1.5 m vertical, 0.05 m/s,
//! and the initial heading known to 5° (31 seeds each),
//! WHEN the filter runs,
//! THEN after 60 s the horizontal position RMS is below 0.5 m and the yaw RMS below 0.5° in every run,
//! and at least 95 % of all epochs lie within 3σ of the filter's own σ for position and yaw.

use navfuse::eval::compare::ErrorReport;
use navfuse::eval::flight::{engine_config_for_sim, score_flight};
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::sim::Scenario;
use navfuse::sim::scenario::simulate;
use rayon::prelude::*;

const SEEDS: u64 = 31;

fn run_scenario(name: &str) -> Vec<ErrorReport> {
    let sc = Scenario::builtin(name).unwrap();
    let traj = sc.trajectory().unwrap();
    let spec = ImuSpec::mems_mid_grade();
    let model = sc.imu_error_model().unwrap();
    (1..=SEEDS)
        .into_par_iter()
        .map(|seed| {
            let (imu, gnss) = simulate(&traj, &model, &sc.gnss, seed);
            let cfg = engine_config_for_sim(&traj, &spec, &sc.gnss, sc.still_s, 5.0, seed);
            let (sum, rep) = score_flight(&cfg, &traj, &imu, &gnss, 60.0);
            assert_eq!(sum.non_finite_solutions, 0);
            rep
        })
        .collect()
}

fn check(name: &str) {
    let reps = run_scenario(name);
    let worst_h = reps.iter().map(|r| r.horizontal_m.rms).fold(0.0, f64::max);
    let worst_y = reps.iter().map(|r| r.yaw_deg.rms).fold(0.0, f64::max);
    let frac = |f: &dyn Fn(&ErrorReport) -> (u64, u64)| {
        let (w, n) = reps
            .iter()
            .map(f)
            .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        w as f64 / n as f64
    };
    let north = frac(&|r| (r.within_3sigma_north.within, r.within_3sigma_north.n));
    let east = frac(&|r| (r.within_3sigma_east.within, r.within_3sigma_east.n));
    let down = frac(&|r| (r.within_3sigma_down.within, r.within_3sigma_down.n));
    let yaw = frac(&|r| (r.within_3sigma_yaw.within, r.within_3sigma_yaw.n));
    let mean_yaw: f64 = reps.iter().map(|r| r.yaw_deg.mean).sum::<f64>() / reps.len() as f64;
    println!(
        "{name}: worst horizontal RMS {worst_h:.3} m, worst yaw RMS {worst_y:.3}°, mean yaw error {mean_yaw:+.3}°; within 3σ: N {:.1} % E {:.1} % D {:.1} % yaw {:.1} %",
        100.0 * north,
        100.0 * east,
        100.0 * down,
        100.0 * yaw
    );
    assert!(reps.iter().all(|r| r.epochs > 20_000 && r.non_finite == 0));
    assert!(worst_h < 0.5, "{name}: horizontal RMS {worst_h} m");
    assert!(worst_y < 0.5, "{name}: yaw RMS {worst_y}°");
    for (what, f) in [
        ("north", north),
        ("east", east),
        ("down", down),
        ("yaw", yaw),
    ] {
        assert!(
            f >= 0.95,
            "{name}: only {:.1} % of {what} errors within 3σ",
            100.0 * f
        );
    }
}

#[test]
fn s_turns_31_seeds() {
    check("s-turns");
}

#[test]
fn semicircle_31_seeds() {
    check("semicircle");
}

#[test]
fn straight_steps_31_seeds() {
    check("straight-steps");
}
