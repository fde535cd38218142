//! The non-holonomic constraint of a wheeled vehicle (`[nhc]`): a vehicle that moves along its body
//! x axis (the simulator's, without wind) crosses a GNSS outage with less drift when the filter is
//! told so, and the constraint is never refused when it holds.

use navfuse::eval::compare::{Estimate, epoch_error};
use navfuse::eval::flight::{engine_config_for_sim, run_flight, truth_records};
use navfuse::nav::Solution;
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::sim::Scenario;
use navfuse::sim::errors::ImuErrorModel;
use navfuse::sim::scenario::simulate;

/// The s-turns flight with a consumer-grade IMU and no GNSS from 120 to 150 s (a 90° turn inside):
/// (largest horizontal error inside the outage, its horizontal σ then, the engine's NHC counts).
fn outage(seed: u64, nhc: bool) -> (f64, f64, u64, u64) {
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.gnss.outages_s = vec![[120.0, 150.0]];
    let traj = sc.trajectory().unwrap();
    let spec = ImuSpec::mems_consumer_grade();
    let (imu, gnss) = simulate(&traj, &ImuErrorModel::Physical(spec), &sc.gnss, seed);
    let mut cfg = engine_config_for_sim(&traj, &spec, &sc.gnss, sc.still_s, 5.0, seed);
    assert!(!cfg.nhc.enabled, "off by default");
    cfg.nhc.enabled = nhc;
    let truth = truth_records(&traj);
    let t0 = traj.truth[0].t_s;
    let mut worst = (0.0f64, 0.0f64);
    let sum = run_flight(&cfg, t0, &imu, &gnss, |s: &Solution| {
        if s.t_s < t0 + 120.0 || s.t_s >= t0 + 150.0 {
            return;
        }
        let tr = truth.at(s.t_s, 1.0).unwrap();
        let d = epoch_error(&Estimate::from(s), &tr).pos_ned_m.unwrap();
        let e = d.x.hypot(d.y);
        if e > worst.0 {
            worst = (e, s.std_pos_ned_m.x.hypot(s.std_pos_ned_m.y));
        }
    });
    (
        worst.0,
        worst.1,
        sum.engine.nhc_accepted,
        sum.engine.nhc_rejected,
    )
}

#[test]
fn a_car_crosses_an_outage_with_less_drift_when_the_filter_knows_it_cannot_slip() {
    // Measured (seeds 1–8, largest error inside the 30 s outage): without the constraint 0.62–11.78 m (mean 5.43),
    // with it 1.25–2.85 m (mean 1.87, ratio 0.344); every update accepted,
    // the error inside 3σ. The along-track error (accelerometer bias along the track) is not the
    // constraint's to remove, and it ties the velocity to a drifting heading on straight legs, so a
    // single seed may lose (seed 7: 0.62 → 1.40 m); the mean gains.
    let (mut sum_off, mut sum_on) = (0.0, 0.0);
    for seed in 1..=8 {
        let (off, _, n_off, _) = outage(seed, false);
        let (on, std_on, accepted, rejected) = outage(seed, true);
        println!(
            "seed {seed}: largest error in the outage {off:.2} m without the constraint, {on:.2} m with it (σ {std_on:.2} m); {accepted} updates accepted, {rejected} refused"
        );
        // Switched off: nothing applied.
        assert_eq!(n_off, 0);
        assert!(accepted > 1000, "{accepted}");
        assert_eq!(rejected, 0);
        assert!(
            on < 3.0 * std_on,
            "seed {seed}: {on} m against σ {std_on} m"
        );
        sum_off += off;
        sum_on += on;
    }
    println!(
        "mean largest error: {:.2} m without, {:.2} m with (ratio {:.3})",
        sum_off / 8.0,
        sum_on / 8.0,
        sum_on / sum_off
    );
    assert!(sum_on / sum_off < 0.42, "{}", sum_on / sum_off);
}
