//! Faults of the sensors as the pure engine sees them: an IMU gap, an IMU whose time restarts, a GNSS
//! fix stamped in the future. Each test asserts what the engine publishes during and after the fault
//! and how long it takes to recover (the s-turns flight, 100 Hz IMU, 10 Hz GNSS).

use navfuse::eval::compare::{Estimate, epoch_error};
use navfuse::eval::flight::{engine_config_for_sim, run_flight, truth_records};
use navfuse::nav::engine::Mode;
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::nav::{GnssFix, ImuIncrement, Solution};
use navfuse::sim::Scenario;
use navfuse::sim::scenario::simulate;

struct Flight {
    t0: f64,
    truth: navfuse::eval::compare::Truth,
    imu: Vec<ImuIncrement>,
    gnss: Vec<GnssFix>,
    cfg: navfuse::nav::EngineConfig,
}

fn s_turns() -> Flight {
    let sc = Scenario::builtin("s-turns").unwrap();
    let traj = sc.trajectory().unwrap();
    let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, 4);
    let cfg = engine_config_for_sim(
        &traj,
        &ImuSpec::mems_mid_grade(),
        &sc.gnss,
        sc.still_s,
        5.0,
        4,
    );
    Flight {
        t0: traj.truth[0].t_s,
        truth: truth_records(&traj),
        imu,
        gnss,
        cfg,
    }
}

fn horiz_err(f: &Flight, s: &Solution) -> f64 {
    let tr = f.truth.at(s.t_s, 1.0).unwrap();
    let d = epoch_error(&Estimate::from(s), &tr).pos_ned_m.unwrap();
    (d.x * d.x + d.y * d.y).sqrt()
}

#[test]
fn a_1_5_s_imu_gap_is_coasted_published_degraded_and_recovered_within_30_s() {
    // GIVEN the flight with 1.5 s of IMU samples removed at 150 s (in a straight leg after a turn),
    let mut f = s_turns();
    let (a, b) = (f.t0 + 150.0, f.t0 + 151.5);
    let n_before = f.imu.len();
    f.imu.retain(|i| i.t_s <= a || i.t_s > b);
    assert_eq!(n_before - f.imu.len(), 150);
    let mut sols = Vec::new();
    let sum = run_flight(&f.cfg, f.t0, &f.imu, &f.gnss, |s| sols.push(*s));
    // THEN every later sample is used (the old engine refused all 16 241 of them),
    assert_eq!(sum.engine.imu_rejected, 0, "{:?}", sum.engine);
    assert_eq!(sum.engine.imu_long_gaps, 1);
    assert_eq!(sum.engine.reinits, 0);
    let last = sols.last().unwrap();
    assert!(last.t_s > f.t0 + 313.0, "the solution runs to the end");
    // AND nothing is published during the gap (the node's tick republishes the last pose as degraded
    // while the IMU is silent, tests/node_e2e.rs), and the first solution after it is either
    // degraded or already corrected by the fixes of the gap (applied at their times on the coasted
    // path) — never a stale nav,
    assert!(!sols.iter().any(|s| s.t_s > a + 0.011 && s.t_s <= b));
    let first_after = sols.iter().find(|s| s.t_s > b).unwrap();
    println!(
        "first solution after the gap: {:?}, {:.3} m",
        first_after.mode,
        horiz_err(&f, first_after)
    );
    assert!(
        first_after.mode == Mode::Degraded
            || (first_after.mode == Mode::Nav && horiz_err(&f, first_after) < 1.0)
    );
    // AND it is back in nav at once (the gap's fixes are applied on the coasted path), below 1 m
    // horizontal within 30 s (measured: nav 0.01 s after the gap, 0.22 m then, 0.23 m at its worst
    // afterwards).
    let back_nav = sols
        .iter()
        .find(|s| s.t_s > b && s.mode == Mode::Nav)
        .unwrap()
        .t_s;
    println!("nav again {:.2} s after the gap", back_nav - b);
    assert!(back_nav - b < 0.5);
    let recovered = sols
        .iter()
        .filter(|s| s.t_s > b)
        .find(|s| horiz_err(&f, s) < 1.0)
        .unwrap()
        .t_s;
    let worst_after = sols
        .iter()
        .filter(|s| s.t_s > recovered)
        .map(|s| horiz_err(&f, s))
        .fold(0.0, f64::max);
    println!(
        "below 1 m {:.2} s after the gap; worst afterwards {worst_after:.3} m",
        recovered - b
    );
    assert!(recovered - b < 1.0);
    assert!(worst_after < 0.5, "{worst_after}");
}

#[test]
fn an_imu_gap_longer_than_the_reinit_limit_realigns_from_scratch() {
    // GIVEN 12 s without IMU in flight (beyond reinit_after_gap_s = 10 s), the heading unknown,
    let mut f = s_turns();
    f.cfg.init.method = navfuse::nav::engine::InitMethod::Level(
        navfuse::nav::engine::YawInit::Unknown(navfuse::nav::align::aligner::AlignConfig::default()),
    );
    let (a, b) = (f.t0 + 100.0, f.t0 + 112.0);
    f.imu.retain(|i| i.t_s <= a || i.t_s > b);
    let mut sols = Vec::new();
    let sum = run_flight(&f.cfg, f.t0, &f.imu, &f.gnss, |s| sols.push(*s));
    // THEN the engine starts again (levelling in the straight, unaccelerated leg: indistinguishable
    // from rest for an IMU, and as good for the tilt),
    assert_eq!(sum.engine.reinits, 1, "{:?}", sum.engine);
    // AND publishes nothing labelled nav until it has a heading again,
    let after: Vec<&Solution> = sols.iter().filter(|s| s.t_s > b).collect();
    let first_nav = after.iter().find(|s| s.mode == Mode::Nav).map(|s| s.t_s);
    assert!(
        after
            .iter()
            .take_while(|s| s.mode != Mode::Nav)
            .all(|s| s.mode == Mode::Align),
        "only align before the new hand-over"
    );
    // AND navigates again before the end of the flight, within 5 m by then.
    let first_nav = first_nav.expect("navigates again");
    println!("nav again {:.1} s after the gap", first_nav - b);
    let end_err = horiz_err(&f, sols.last().unwrap());
    println!("horizontal error at the end: {end_err:.2} m");
    // (measured: nav 24.8 s after the gap, 0.01 m at the end)
    assert!(first_nav - b < 40.0);
    assert!(end_err < 0.3, "{end_err}");
}

#[test]
fn an_imu_whose_time_restarts_reinitializes_instead_of_refusing_every_sample() {
    // GIVEN an IMU that reboots at 120 s: its stamps start again from 0 (GNSS follows on the new base,
    // as the fuser's clock maps put both on one line; here shifted by hand),
    let mut f = s_turns();
    let t_boot = f.t0 + 120.0;
    let shift = t_boot - 1.0;
    for i in f.imu.iter_mut().filter(|i| i.t_s > t_boot) {
        i.t_s -= shift;
    }
    for g in f.gnss.iter_mut().filter(|g| g.t_s > t_boot) {
        g.t_s -= shift;
    }
    let mut sols = Vec::new();
    let sum = run_flight(&f.cfg, f.t0, &f.imu, &f.gnss, |s| sols.push(*s));
    // THEN the engine re-initializes once and refuses nothing,
    assert_eq!(sum.engine.reinits, 1, "{:?}", sum.engine);
    assert_eq!(sum.engine.imu_rejected, 0);
    // AND it navigates again on the new time line.
    let last = sols.last().unwrap();
    assert!(last.t_s > 190.0 && last.t_s < 200.0, "{}", last.t_s);
    assert_ne!(last.mode, Mode::Align);
}

#[test]
fn a_fix_stamped_in_the_future_is_refused_and_aiding_resumes_at_the_next_good_fix() {
    // GIVEN one extra fix stamped 5000 s ahead at 150 s,
    let mut f = s_turns();
    let i = f.gnss.iter().position(|g| g.t_s > f.t0 + 150.0).unwrap();
    let mut bad = f.gnss[i];
    bad.t_s += 5000.0;
    f.gnss.insert(i + 1, bad);
    let t_bad = f.gnss[i].t_s;
    let mut sols = Vec::new();
    let sum = run_flight(&f.cfg, f.t0, &f.imu, &f.gnss, |s| sols.push(*s));
    // THEN it alone is refused as future (the old engine took it, then found the 2 139 fixes after it
    // stale and coasted 210 s, 118 m off),
    assert_eq!(sum.engine.gnss_future, 1, "{:?}", sum.engine);
    assert_eq!(sum.engine.gnss_stale, 0);
    // AND aiding never stops: nav within 1 s after it, and the error stays as without the fault.
    assert!(
        sols.iter()
            .filter(|s| s.t_s > t_bad + 1.0)
            .all(|s| s.mode == Mode::Nav)
    );
    let worst = sols
        .iter()
        .filter(|s| s.t_s > t_bad)
        .map(|s| horiz_err(&f, s))
        .fold(0.0, f64::max);
    println!("largest error after the bad fix: {worst:.3} m");
    // (measured 0.16 m, as without the fault)
    assert!(worst < 0.4, "{worst}");
}
