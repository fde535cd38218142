//! The filter's optional calibration states (src/nav/eskf.rs, the calibration block): a GNSS time
//! offset the configuration does not know, and a mis-measured lever arm, found in flight on simulated
//! flights with a known truth. Thresholds sit near the measured values (in the comments).

use navfuse::eval::compare::{Estimate, epoch_error};
use navfuse::eval::flight::{engine_config_for_sim, run_flight, truth_records};
use navfuse::nav::align::aligner::AlignConfig;
use navfuse::nav::engine::{InitMethod, Mode, YawInit};
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::nav::rotation::wrap_pi;
use navfuse::nav::{CalibStates, Solution};
use navfuse::sim::Scenario;
use navfuse::sim::scenario::simulate;

/// The s-turns flight with a GNSS receiver of `rate_hz` whose stamps are `latency_s` late and
/// whose antenna sits at `lever_b`; run with the heading unknown, the filter told `told_lever_b` and
/// nothing of the latency, with the calibration states `calib`.
fn run(
    seed: u64,
    rate_hz: f64,
    latency_s: f64,
    lever_b: [f64; 3],
    told_lever_b: [f64; 3],
    calib: CalibStates,
) -> (Vec<Solution>, navfuse::eval::compare::Truth, u64) {
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.gnss.rate_hz = rate_hz;
    sc.gnss.latency_s = latency_s;
    sc.gnss.lever_arm_b_m = lever_b;
    let traj = sc.trajectory().unwrap();
    let truth = truth_records(&traj);
    let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, seed);
    let mut cfg = engine_config_for_sim(
        &traj,
        &ImuSpec::mems_mid_grade(),
        &sc.gnss,
        sc.still_s,
        5.0,
        seed,
    );
    cfg.init.method = InitMethod::Level(YawInit::Unknown(AlignConfig::default()));
    cfg.gnss.lever_arm_b = told_lever_b.into();
    cfg.calib = calib;
    let mut sols = Vec::new();
    let sum = run_flight(&cfg, traj.truth[0].t_s, &imu, &gnss, |s| sols.push(*s));
    (sols, truth, sum.engine.resets)
}

/// (confidently wrong epochs, RMS yaw error over the last 100 s [deg]).
fn heading(sols: &[Solution], truth: &navfuse::eval::compare::Truth) -> (usize, f64) {
    let t_end = sols.last().map(|s| s.t_s).unwrap_or(0.0);
    let (mut wrong, mut ss, mut n) = (0, 0.0, 0);
    for s in sols.iter().filter(|s| s.mode != Mode::Align) {
        let Some(tr) = truth.at(s.t_s, 1.0) else {
            continue;
        };
        let Some(eu) = epoch_error(&Estimate::from(s), &tr).euler else {
            continue;
        };
        let e = wrap_pi(eu.z).abs().to_degrees();
        if s.std_euler_rad.z.to_degrees() < 2.0 && e > 5.0 {
            wrong += 1;
        }
        if s.t_s > t_end - 100.0 {
            ss += e * e;
            n += 1;
        }
    }
    (wrong, (ss / n.max(1) as f64).sqrt())
}

#[test]
fn the_time_offset_state_finds_an_untold_gnss_latency_and_keeps_the_heading() {
    // GIVEN 10 Hz GNSS stamped 0.1 s late, a delay the filter is not told (the mismatch study's cell
    // where every run lost its heading),
    let on = CalibStates {
        time_offset: true,
        ..CalibStates::default()
    };
    let mut worst_dt_err: f64 = 0.0;
    let mut worst_rms: f64 = 0.0;
    let mut worst_ratio: f64 = 0.0;
    let mut best_rms_off = f64::INFINITY;
    for seed in 1..=3 {
        // WHEN the filter estimates the time offset as a state,
        let (sols, truth, resets) = run(seed, 10.0, 0.1, [0.0; 3], [0.0; 3], on);
        let c = sols
            .last()
            .and_then(|s| s.calib)
            .expect("calibration states");
        let (wrong, rms) = heading(&sols, &truth);
        // … and without it, for comparison (the default switches it on in motion: kept off).
        let off = CalibStates {
            time_offset_from_speed_mps: None,
            ..CalibStates::default()
        };
        let (sols_off, _, _) = run(seed, 10.0, 0.1, [0.0; 3], [0.0; 3], off);
        let (wrong_off, rms_off) = heading(&sols_off, &truth);
        best_rms_off = best_rms_off.min(rms_off);
        println!(
            "seed {seed}: time offset {:+.4} ± {:.4} s (true +0.1); yaw RMS last 100 s {rms:.3}°, {wrong} confidently wrong epochs, resets {resets}; without the state {rms_off:.2}°, {wrong_off}",
            c.time_offset_s, c.std_time_offset_s
        );
        // THEN it finds the delay to a few milliseconds, its σ covers the error,
        let err = (c.time_offset_s - 0.1).abs();
        worst_dt_err = worst_dt_err.max(err);
        worst_ratio = worst_ratio.max(err / c.std_time_offset_s);
        // AND the heading stays right and honest.
        assert_eq!(wrong, 0, "seed {seed}: confidently wrong epochs");
        assert_eq!(resets, 0, "seed {seed}");
        worst_rms = worst_rms.max(rms);
    }
    println!(
        "worst: time offset error {worst_dt_err:.4} s ({worst_ratio:.2} σ), yaw RMS {worst_rms:.3}°"
    );
    // Measured: 1.0 ms at most (0.88 σ), yaw RMS 0.017–0.050° (24–47° without the state). With the
    // first-order delayed velocity v − a·δt of the previous stop: 6.1 ms (2.9 σ), 0.041–0.075°.
    assert!(worst_dt_err < 0.002, "time offset error {worst_dt_err}");
    assert!(worst_ratio < 1.5, "time offset error {worst_ratio} σ");
    assert!(worst_rms < 0.07, "yaw RMS {worst_rms}°");
    assert!(
        best_rms_off > 10.0,
        "without the state: yaw RMS {best_rms_off}°"
    );
}

#[test]
fn the_lever_arm_state_corrects_a_mismeasured_lever_arm() {
    // GIVEN an antenna 1.2 m ahead, 0.4 m right and 0.9 m above the IMU, measured by the installer as
    // 0.9 / 0.2 / −0.6 m (30, 20 and 30 cm off),
    let lever = [1.2, 0.4, -0.9];
    let told = [0.9, 0.2, -0.6];
    let on = CalibStates {
        lever_arm: true,
        ..CalibStates::default()
    };
    let mut worst_err: f64 = 0.0;
    let mut worst_ratio: f64 = 0.0;
    for seed in 1..=3 {
        // WHEN the filter estimates the lever-arm correction as states,
        let (sols, truth, resets) = run(seed, 5.0, 0.0, lever, told, on);
        let c = sols
            .last()
            .and_then(|s| s.calib)
            .expect("calibration states");
        let (wrong, rms) = heading(&sols, &truth);
        println!(
            "seed {seed}: lever arm [{:.3}, {:.3}, {:.3}] ± [{:.3}, {:.3}, {:.3}] m (true {lever:?}); yaw RMS {rms:.3}°, {wrong} confidently wrong, resets {resets}",
            c.lever_arm_b.x,
            c.lever_arm_b.y,
            c.lever_arm_b.z,
            c.std_lever_arm_m.x,
            c.std_lever_arm_m.y,
            c.std_lever_arm_m.z
        );
        assert_eq!(wrong, 0, "seed {seed}");
        // THEN the horizontal lever arm in force comes back to the true one, within its σ,
        for (i, l) in lever.iter().enumerate().take(2) {
            let e = (c.lever_arm_b[i] - l).abs();
            worst_err = worst_err.max(e);
            worst_ratio = worst_ratio.max(e / c.std_lever_arm_m[i]);
        }
        // AND the vertical one, which level flight does not show (the antenna above the IMU moves
        // only when the body rolls or pitches), keeps a σ that covers its error.
        let ez = (c.lever_arm_b.z - lever[2]).abs();
        assert!(
            c.std_lever_arm_m.z > 0.2 && ez < 3.0 * c.std_lever_arm_m.z,
            "seed {seed}: vertical {ez} m, σ {}",
            c.std_lever_arm_m.z
        );
    }
    println!("worst horizontal lever-arm error {worst_err:.3} m ({worst_ratio:.2} σ)");
    // Measured: 0.090 m at most (1.15 σ; σ 0.076–0.079 m forward, 0.016 m sideways); vertical σ
    // stays 0.29 m. The forward lever arm trades against the time offset, which switches itself on
    // in motion (in a turn ω·l_x and ω·v·δt are the same sideways velocity: 1 ms is 3 cm at 30 m/s),
    // so its error follows δt's (+0.0001 / +0.0034 / +0.0026 ± 0.0029 s). With the first-order
    // delayed velocity of the previous stop: 0.049 m (0.93 σ), δt +0.0001 / +0.0020 / −0.0001 s; before
    // the time offset switched itself on, 0.041 m (2.4 σ, σ 0.016–0.017 m).
    assert!(worst_err < 0.11, "lever-arm error {worst_err} m");
    assert!(worst_ratio < 3.5, "lever-arm error {worst_ratio} σ");
}

#[test]
fn without_the_states_there_is_no_calibration_and_a_switched_off_half_stays_put() {
    // The calibration block switched off (time offset neither on nor switching itself on, no lever
    // arm) gives no estimate, and with both halves switched off inside an active block (the
    // lever-arm state alone) the time offset stays at 0 (its variance is at the floor, 1e−14 s²).
    let off = CalibStates {
        time_offset_from_speed_mps: None,
        ..CalibStates::default()
    };
    let (sols, _, _) = run(1, 5.0, 0.0, [0.0; 3], [0.0; 3], off);
    assert!(sols.iter().all(|s| s.calib.is_none()));
    let on = CalibStates {
        lever_arm: true,
        ..off
    };
    let (sols, _, _) = run(1, 5.0, 0.0, [0.0; 3], [0.0; 3], on);
    let c = sols.last().and_then(|s| s.calib).unwrap();
    assert!(c.time_offset_s.abs() < 1e-9, "{}", c.time_offset_s);
    assert!(c.std_time_offset_s < 1e-6);
}

#[test]
fn by_default_the_time_offset_switches_itself_on_in_motion_and_finds_nothing_where_there_is_nothing()
 {
    // The default: the block is there from the start with the time offset held at 0 (σ at its
    // floor) until the aircraft moves at 5 m/s; then it estimates, and with correct stamps it ends at
    // 0 within its σ. Measured (seed 1): −0.0002 ± 0.0013 s at the end.
    let (sols, _, _) = run(1, 5.0, 0.0, [0.0; 3], [0.0; 3], CalibStates::default());
    let first = sols.iter().find_map(|s| s.calib).expect("the block exists");
    assert!(
        first.std_time_offset_s < 1e-6,
        "{}",
        first.std_time_offset_s
    );
    let c = sols.last().and_then(|s| s.calib).unwrap();
    println!(
        "default: time offset at the end {:+.4} ± {:.4} s",
        c.time_offset_s, c.std_time_offset_s
    );
    assert!(
        c.std_time_offset_s > 1e-4 && c.std_time_offset_s < 0.002,
        "{c:?}"
    );
    assert!(c.time_offset_s.abs() < 3.0 * c.std_time_offset_s, "{c:?}");
}
