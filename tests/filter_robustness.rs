//! Outliers, outages and bad input: the filter rejects what is wrong and loses nothing that was good.

use nalgebra::Vector3;
use navfuse::eval::compare::Estimate;
use navfuse::eval::flight::{engine_config_for_sim, run_flight, truth_records};
use navfuse::nav::earth::Geodetic;
use navfuse::nav::engine::{Engine, Mode};
use navfuse::nav::eskf::{MeasKind, RejectReason};
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::nav::{GnssFix, ImuIncrement, Solution};
use navfuse::sim::Scenario;
use navfuse::sim::scenario::simulate;

fn flight(
    gnss_edit: impl Fn(&mut navfuse::sim::gnss::GnssSimConfig),
) -> (Scenario, Vec<Solution>, navfuse::replay::ReplaySummary) {
    let mut sc = Scenario::builtin("s-turns").unwrap();
    gnss_edit(&mut sc.gnss);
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
    let mut sols = Vec::new();
    let sum = run_flight(&cfg, traj.truth[0].t_s, &imu, &gnss, |s| sols.push(*s));
    (sc, sols, sum)
}

#[test]
fn outlier_epochs_are_gated_and_do_not_move_the_solution() {
    // GIVEN a flight whose fixes at 100, 150, 200 and 250 s are 50 m off (north),
    let outliers = vec![100.0, 150.0, 200.0, 250.0];
    let (_, clean, _) = flight(|_| {});
    let (_, dirty, sum) = flight(|g| g.outlier_times_s = outliers.clone());
    // THEN exactly those position updates are rejected,
    assert_eq!(
        sum.engine.pos_rejected,
        outliers.len() as u64,
        "{:?}",
        sum.engine
    );
    // AND the solution never moves more than 1 m from the clean run (the noise is the same).
    assert_eq!(clean.len(), dirty.len());
    let worst = clean
        .iter()
        .zip(&dirty)
        .map(|(a, b)| b.pos.ned_from(&a.pos).norm())
        .fold(0.0, f64::max);
    println!("largest shift caused by the outliers: {worst:.4} m");
    assert!(worst < 1.0, "{worst} m");
}

#[test]
fn a_30_s_outage_coasts_and_recovers() {
    // GIVEN no GNSS from 120 s to 150 s (a 90° turn falls inside),
    let (sc, sols, _) = flight(|g| g.outages_s = vec![[120.0, 150.0]]);
    let traj = sc.trajectory().unwrap();
    let truth = truth_records(&traj);
    let t0 = traj.truth[0].t_s;
    let err_at = |t: f64| {
        let s = sols.iter().find(|s| s.t_s >= t0 + t - 1e-9).unwrap();
        let tr = truth.at(s.t_s, 1.0).unwrap();
        let e = navfuse::eval::compare::epoch_error(&Estimate::from(s), &tr);
        let d = e.pos_ned_m.unwrap();
        ((d.x * d.x + d.y * d.y).sqrt(), s.mode, s.std_pos_ned_m)
    };
    // THEN the mode goes to coast during the outage, the error at its end stays small and within 3σ,
    let (e_end, mode_end, std_end) = err_at(149.9);
    println!("end of outage: {e_end:.3} m, σ {:?}", std_end);
    assert!(matches!(mode_end, Mode::Coast | Mode::Degraded));
    assert_eq!(err_at(130.0).1, Mode::Coast);
    assert!(e_end < 5.0, "{e_end} m after 30 s");
    assert!(e_end < 3.0 * (std_end.x.powi(2) + std_end.y.powi(2)).sqrt());
    // AND 5 s after GNSS returns the filter is back in nav at its usual accuracy.
    let (e_after, mode_after, _) = err_at(155.0);
    assert_eq!(mode_after, Mode::Nav);
    assert!(e_after < 0.5, "{e_after} m after recovery");
}

fn running_engine() -> Engine {
    let sc = Scenario::builtin("s-turns").unwrap();
    let traj = sc.trajectory().unwrap();
    let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, 2);
    let cfg = engine_config_for_sim(
        &traj,
        &ImuSpec::mems_mid_grade(),
        &sc.gnss,
        sc.still_s,
        5.0,
        2,
    );
    let mut e = Engine::new(cfg);
    let mut gi = gnss.iter().peekable();
    for inc in imu.iter().take(3000) {
        while let Some(f) = gi.peek() {
            if f.t_s <= inc.t_s {
                e.push_gnss(f);
                gi.next();
            } else {
                break;
            }
        }
        e.push_imu(inc);
    }
    assert_eq!(e.mode(), Mode::Nav);
    e
}

#[test]
fn absurd_and_non_finite_input_is_rejected_and_reported_with_the_state_untouched() {
    let mut e = running_engine();
    let mut twin = e.clone();
    e.take_reports();
    let t = e.solution().unwrap().t_s;
    let dt = 0.01;
    // GNSS: NaN position, latitude 100°, a 10 km/s velocity, an epoch 10 s old.
    let good_pos = e.solution().unwrap().pos;
    let bad = [
        GnssFix {
            t_s: t + 1e-3,
            pos: Some(Geodetic::new(f64::NAN, 0.0, 0.0)),
            ..Default::default()
        },
        GnssFix {
            t_s: t + 2e-3,
            pos: Some(Geodetic::from_deg(100.0, 0.0, 0.0)),
            ..Default::default()
        },
        GnssFix {
            t_s: t + 3e-3,
            v_n: Some(Vector3::new(1e4, 0.0, 0.0)),
            ..Default::default()
        },
        GnssFix {
            t_s: t - 10.0,
            pos: Some(good_pos),
            ..Default::default()
        },
    ];
    for f in &bad {
        e.push_gnss(f);
    }
    // IMU: NaN, a time going backwards, an impossible magnitude.
    for inc in [
        ImuIncrement {
            t_s: t + dt,
            dt_s: dt,
            dtheta_b: Vector3::new(f64::NAN, 0.0, 0.0),
            dvel_b: Vector3::zeros(),
        },
        ImuIncrement {
            t_s: t - 1.0,
            dt_s: dt,
            dtheta_b: Vector3::zeros(),
            dvel_b: Vector3::zeros(),
        },
        ImuIncrement {
            t_s: t + dt,
            dt_s: dt,
            dtheta_b: Vector3::zeros(),
            dvel_b: Vector3::new(0.0, 0.0, 1e6),
        },
    ] {
        assert!(e.push_imu(&inc).is_none());
    }
    assert_eq!(e.stats().imu_rejected, 3);
    // WHEN both engines then get the same good IMU sample (which carries the bad fixes' times),
    let good = ImuIncrement {
        t_s: t + dt,
        dt_s: dt,
        dtheta_b: Vector3::zeros(),
        dvel_b: Vector3::new(0.0, 0.0, -9.8 * dt),
    };
    let a = e.push_imu(&good).unwrap();
    let b = twin.push_imu(&good).unwrap();
    // THEN the engine that saw the bad input is exactly where the other one is,
    assert_eq!(a, b);
    // AND every bad input was reported with its reason.
    let reps = e.take_reports();
    let has = |k: MeasKind, r: RejectReason| {
        reps.iter()
            .any(|x| x.kind == k && x.reason == Some(r) && !x.accepted)
    };
    assert!(
        has(MeasKind::GnssPosition, RejectReason::Absurd),
        "{reps:#?}"
    );
    assert!(
        has(MeasKind::GnssVelocity, RejectReason::Absurd),
        "{reps:#?}"
    );
    assert!(
        has(MeasKind::GnssPosition, RejectReason::Stale),
        "{reps:#?}"
    );
    assert!(reps.iter().all(|r| !r.accepted));
    assert_eq!(e.stats().gnss_invalid, 3);
}
