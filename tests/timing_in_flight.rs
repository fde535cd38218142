//! The IMU latency estimated in flight on an aircraft's banked (coordinated) turns: the gyro is
//! projected on the filter's "down", not on the specific force that tilts with the bank, so the
//! estimate is unbiased; it is applied in motion with the state and the queued fixes moved along.

use navfuse::eval::compare::{Estimate, epoch_error};
use navfuse::eval::flight::{engine_config_for_sim, imu_records, truth_records};
use navfuse::nav::Engine;
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::replay::{self, ReplayOptions};
use navfuse::sim::Scenario;
use navfuse::sim::scenario::simulate;

struct Outcome {
    latency_s: Option<f64>,
    pos_rejected: u64,
    divergences: u64,
    /// Largest |yaw error| after 100 s (the first turn is at 75–90 s) [deg].
    worst_yaw_deg: f64,
}

/// The s-turns flight with RTK-grade fixes at 5 Hz stamped `latency_s` late (the IMU is early by as
/// much against them), the filter told nothing about it.
fn flight(seed: u64, latency_s: f64) -> Outcome {
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.gnss.rate_hz = 5.0;
    sc.gnss.std_pos_ned_m = [0.02, 0.02, 0.05];
    sc.gnss.latency_s = latency_s;
    let traj = sc.trajectory().unwrap();
    let spec = ImuSpec::mems_mid_grade();
    let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, seed);
    let cfg = engine_config_for_sim(&traj, &spec, &sc.gnss, sc.still_s, 5.0, seed);
    let truth = truth_records(&traj);
    let t0 = traj.truth[0].t_s;
    let mut engine = Engine::new(cfg);
    let opts = ReplayOptions {
        gnss_lead_s: 0.5,
        ..Default::default()
    };
    let mut worst: f64 = 0.0;
    let sum = replay::run(
        &mut engine,
        imu_records(t0, &imu).map(Ok),
        gnss.iter().copied().map(Ok),
        &opts,
        |s, _| {
            if s.t_s < t0 + 100.0 {
                return;
            }
            // The solution is on the fixes' time base: the vehicle `latency_s` earlier.
            if let Some(tr) = truth.at(s.t_s - latency_s, 1.0) {
                let mut e = Estimate::from(s);
                e.t_s = tr.t_s;
                if let Some(y) = epoch_error(&e, &tr).euler {
                    worst = worst.max(y.z.abs().to_degrees());
                }
            }
        },
    )
    .unwrap();
    Outcome {
        latency_s: engine.imu_latency().1.map(|e| e.value_s),
        pos_rejected: sum.engine.pos_rejected,
        divergences: sum.engine.divergences,
        worst_yaw_deg: worst,
    }
}

#[test]
fn a_latency_found_on_banked_turns_is_unbiased() {
    // Measured (seeds 1–3, fixes 0.1 s late): latency −0.1049 / −0.1030 / −0.1047 s; position fixes
    // refused 4 / 7 / 14, divergences 2 / 2 / 9. Before (the accelerometer's "up", the latency applied
    // without moving the state): seed 1 −0.1546 s, 28 refused, 14 divergences, the heading lost
    // (180° off). The first turn, flown before anything is known of the latency, still throws the
    // heading off by up to 53° on the leg after it (seeds 2, 3): not solved here.
    // Per seed: (refused position fixes, divergences) allowed, a little above the measured.
    let limits = [(6, 4), (10, 4), (18, 11)];
    for (seed, (max_refused, max_div)) in (1..=3).zip(limits) {
        let o = flight(seed, 0.1);
        println!(
            "seed {seed}: latency {:?} s, position fixes refused {}, divergences {}, largest yaw error after 100 s {:.2}°",
            o.latency_s, o.pos_rejected, o.divergences, o.worst_yaw_deg
        );
        let l = o.latency_s.expect("the latency is determined");
        assert!((l + 0.1).abs() < 0.0065, "seed {seed}: {l}");
        assert!(
            o.pos_rejected <= max_refused,
            "seed {seed}: {}",
            o.pos_rejected
        );
        assert!(o.divergences <= max_div, "seed {seed}: {}", o.divergences);
    }
}
