//! The IMU latency estimated in flight on an aircraft's banked (coordinated) turns: the gyro is
//! projected on the filter's "down", not on the specific force that tilts with the bank, so the
//! estimate is unbiased; it is applied in motion with the state and the queued fixes moved along.
//! Where it cannot be found (0.5 m fixes never time the velocity), the filter's time-offset state,
//! switched on by itself once the aircraft moves, takes the offset.

use navfuse::eval::compare::{Estimate, epoch_error};
use navfuse::eval::flight::{engine_config_for_sim, imu_records, truth_records};
use navfuse::nav::Engine;
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::replay::{self, ReplayOptions};
use navfuse::sim::Scenario;
use navfuse::sim::scenario::simulate;

struct Outcome {
    latency_s: Option<f64>,
    /// The latency applied at the end [s].
    applied_s: f64,
    /// The time-offset state at the end, if the filter has it [s].
    time_offset_s: Option<f64>,
    time_offset_started: u64,
    pos_rejected: u64,
    divergences: u64,
    /// Largest |yaw error| after 100 s (the first turn is at 75–90 s) [deg].
    worst_yaw_deg: f64,
}

/// The s-turns flight with fixes at 5 Hz stamped `latency_s` late (the IMU is early by as much
/// against them), the filter told nothing about it; RTK-grade fixes or the simulator's default
/// (0.5 m), the time-offset state switching itself on (the default) or not.
fn flight(seed: u64, latency_s: f64, rtk: bool, auto_state: bool) -> Outcome {
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.gnss.rate_hz = 5.0;
    if rtk {
        sc.gnss.std_pos_ned_m = [0.02, 0.02, 0.05];
    }
    sc.gnss.latency_s = latency_s;
    let traj = sc.trajectory().unwrap();
    let spec = ImuSpec::mems_mid_grade();
    let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, seed);
    let mut cfg = engine_config_for_sim(&traj, &spec, &sc.gnss, sc.still_s, 5.0, seed);
    if !auto_state {
        cfg.calib.time_offset_from_speed_mps = None;
    }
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
            // The solution is on the fixes' time base moved back by the latency applied: with the
            // latency found (RTK) the vehicle `latency_s` earlier; without (the applied latency is
            // checked to be ~0 then) at the IMU's time.
            let shift = if rtk { latency_s } else { 0.0 };
            if let Some(tr) = truth.at(s.t_s - shift, 1.0) {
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
        applied_s: engine.imu_latency().0,
        time_offset_s: engine
            .solution()
            .and_then(|s| s.calib)
            .map(|c| c.time_offset_s),
        time_offset_started: sum.engine.time_offset_started,
        pos_rejected: sum.engine.pos_rejected,
        divergences: sum.engine.divergences,
        worst_yaw_deg: worst,
    }
}

#[test]
fn a_latency_found_on_banked_turns_is_unbiased() {
    // Measured (seeds 1–3, fixes 0.1 s late; the time-offset state switching itself on, the
    // default): latency −0.1037 / −0.1008 / −0.1017 s; no position fix refused, no divergence;
    // largest yaw error after 100 s 0.18 / 0.07 / 0.13° (0.14 / 0.08 / 0.07° before the latency's
    // cost counted the epochs before τ_v was known and the bank's fixes were placed by the offset
    // while aligning). Until the latency applied in flight (at
    // 77 s, in the first turn) was taken out of the time-offset state, which had found it before the
    // turn (δt ≈ +0.098 s), the fixes were modelled twice as late until the state unlearned it over
    // the next minute: refused 3–6, divergences 0–2, 1.22 / 2.06 / 0.85°, the heading drifting on the
    // leg after the turn. Without the state (two stops back): −0.1049 / −0.1030 / −0.1047 s,
    // refused 4 / 7 / 14, divergences 2 / 2 / 9, and the first turn threw the heading off by up to 53°
    // on the leg after it (seeds 2, 3). Before the gyro was projected on the filter's "down" (the
    // accelerometer's "up", the latency applied without moving the state): seed 1 −0.1546 s, 28
    // refused, 14 divergences, the heading lost (180° off).
    // Per seed: (refused position fixes, divergences, largest yaw error [deg]) allowed, a little above
    // the measured.
    let limits = [(1, 0, 0.22), (1, 0, 0.1), (1, 0, 0.16)];
    for (seed, (max_refused, max_div, max_yaw)) in (1..=3).zip(limits) {
        let o = flight(seed, 0.1, true, true);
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
        assert!(
            o.worst_yaw_deg < max_yaw,
            "seed {seed}: {}",
            o.worst_yaw_deg
        );
    }
}

#[test]
fn the_time_offset_state_switches_itself_on_and_holds_the_heading_through_the_turns() {
    // The mismatch study's latency cells (5 Hz, 0.5 m fixes, stamps 0.2 s late): the velocity's time
    // of validity is never determined against 0.5 m positions, so the estimator never applies a
    // latency, and the first turn, flown with the fixes 0.2 s off, used to throw the heading away
    // (all 31 runs of the cell lost it). The time-offset state, on by itself above 5 m/s, takes it.
    // Measured (seeds 1–3): with the state (on at the first fix above 5 m/s) it ends at +0.1999 /
    // +0.2003 / +0.2003 s, the largest yaw error after 100 s is 0.23 / 0.20 / 0.15°, divergences
    // 1 / 1 / 1 (with the first-order delayed velocity v − a·δt: +0.2007 / +0.2020 / +0.2026 s,
    // 0.31 / 0.76 / 0.23°, 1 / 2 / 2); without it the heading ends 180° off (10 / 15 / 11
    // divergences).
    // Per seed: (divergences, largest yaw error [deg]) allowed with the state, a little above the
    // measured.
    let limits = [(1, 0.3), (1, 0.27), (1, 0.2)];
    for (seed, (max_div, max_yaw)) in (1..=3).zip(limits) {
        let on = flight(seed, 0.2, false, true);
        let off = flight(seed, 0.2, false, false);
        println!(
            "seed {seed}: state on: started {}, time offset {:?} s, applied latency {:+.4} s, largest yaw error after 100 s {:.2}°, divergences {}; off: {:.2}°, divergences {}",
            on.time_offset_started,
            on.time_offset_s,
            on.applied_s,
            on.worst_yaw_deg,
            on.divergences,
            off.worst_yaw_deg,
            off.divergences
        );
        assert_eq!(on.time_offset_started, 1, "seed {seed}");
        assert!(on.applied_s.abs() < 1e-9, "seed {seed}: {}", on.applied_s);
        assert!(off.time_offset_s.is_none(), "seed {seed}");
        let dt = on.time_offset_s.expect("the state is on");
        assert!((dt - 0.2).abs() < 0.005, "seed {seed}: {dt}");
        assert!(on.divergences <= max_div, "seed {seed}: {}", on.divergences);
        assert!(
            on.worst_yaw_deg < max_yaw,
            "seed {seed}: {}",
            on.worst_yaw_deg
        );
        assert!(
            off.worst_yaw_deg > 10.0,
            "seed {seed}: {}",
            off.worst_yaw_deg
        );
    }
}
