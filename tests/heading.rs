//! Alignment from an unknown heading, on simulated flights (issue: start without a heading).
//!
//! GIVEN a flight, a MEMS IMU and GNSS, and an initial heading error drawn uniformly in ±180° (31 seeds),
//! WHEN the node aligns with the GSF bank (the default),
//! THEN every mid-grade run is below 2° within 10 s of the first turn or acceleration and stays there,
//! no run ever reports σ_yaw < 2° while more than 5° wrong, and nothing is NaN.

use navfuse::eval::heading::{
    HeadingTable, HeadingThresholds, SuccessRule, first_event_s, run_heading,
};
use navfuse::nav::align::aligner::{AlignConfig, AlignMethod};
use navfuse::nav::engine::Mode;
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::sim::Scenario;
use navfuse::sim::errors::ImuErrorModel;
use rayon::prelude::*;

fn table(name: &str, consumer: bool, method: AlignMethod, seeds: u64) -> HeadingTable {
    let sc = Scenario::builtin(name).unwrap();
    let traj = sc.trajectory().unwrap();
    let spec = if consumer {
        ImuSpec::mems_consumer_grade()
    } else {
        ImuSpec::mems_mid_grade()
    };
    let model = ImuErrorModel::Physical(spec);
    let align = AlignConfig {
        method,
        ..Default::default()
    };
    let thr = HeadingThresholds::default();
    let ev = first_event_s(&traj);
    let runs = (1..=seeds)
        .into_par_iter()
        .map(|s| run_heading(&sc, &traj, &model, &spec, &align, s, &thr, ev))
        .collect();
    let (rule, within) = if consumer {
        (SuccessRule::Reached, 120.0)
    } else {
        (SuccessRule::Stayed, 10.0)
    };
    let t = HeadingTable::new(
        name,
        method,
        if consumer { "consumer" } else { "mid" },
        rule,
        within,
        runs,
    );
    print!("{}", t.to_text());
    t
}

fn check_mid(name: &str) {
    let t = table(name, false, AlignMethod::Gsf, 31);
    assert_eq!(
        t.successes, 31,
        "{name}: {} of 31 within 10 s and stayed",
        t.successes
    );
    assert_eq!(
        t.false_confidence_epochs, 0,
        "{name}: confident wrong heading"
    );
    assert_eq!(t.non_finite_runs, 0);
    assert!(
        t.yaw_rms_after_deg.unwrap() < 0.5,
        "{name}: yaw RMS {:?}",
        t.yaw_rms_after_deg
    );
    assert!(t.horizontal_rms_after_m.unwrap() < 0.5);
}

#[test]
fn mid_grade_s_turns() {
    check_mid("s-turns");
}

#[test]
fn mid_grade_semicircle() {
    check_mid("semicircle");
}

#[test]
fn mid_grade_straight_steps() {
    check_mid("straight-steps");
}

#[test]
fn mid_grade_lawnmower() {
    check_mid("lawnmower");
}

#[test]
fn consumer_grade_reaches_2_degrees_within_120_s_in_95_percent() {
    for name in ["s-turns", "semicircle", "straight-steps", "lawnmower"] {
        let t = table(name, true, AlignMethod::Gsf, 31);
        assert!(t.success_rate >= 0.95, "{name}: {}", t.success_rate);
        assert_eq!(t.false_confidence_epochs, 0, "{name}");
        assert_eq!(t.non_finite_runs, 0);
    }
}

#[test]
fn a_flight_without_any_turn_converges_by_its_end() {
    let t = table("no-turn", false, AlignMethod::Gsf, 31);
    assert!(
        t.runs.iter().all(|r| r.final_error_deg.abs() < 2.0),
        "final errors"
    );
    assert_eq!(t.false_confidence_epochs, 0);
}

#[test]
fn in_wind_the_heading_not_the_course_is_found() {
    // The truth's heading and course differ by up to 15° here; the error is against the heading.
    let sc = Scenario::builtin("wind").unwrap();
    let traj = sc.trajectory().unwrap();
    let crab = traj
        .truth
        .iter()
        .map(|t| navfuse::nav::rotation::wrap_pi(t.v_n.y.atan2(t.v_n.x) - t.euler.z).abs())
        .fold(0.0, f64::max)
        .to_degrees();
    assert!(crab > 12.0 && crab < 16.0, "crab angle {crab}");
    let t = table("wind", false, AlignMethod::Gsf, 31);
    assert_eq!(t.successes, 31);
    assert!(t.runs.iter().all(|r| r.final_error_deg.abs() < 1.0));
}

#[test]
fn in_hover_the_heading_sigma_does_not_collapse() {
    // GIVEN 60 s of hover before departure, WHEN aligning, THEN during the hover the node stays in
    // align with a large σ (heading is unobservable), and it aligns after departure.
    let t = table("hover", false, AlignMethod::Gsf, 31);
    for r in &t.runs {
        let hover: Vec<_> = r
            .trace
            .iter()
            .filter(|(tt, ..)| *tt > 6.0 && *tt < 64.0)
            .collect();
        assert!(!hover.is_empty());
        assert!(
            hover
                .iter()
                .all(|(_, _, s, m)| *m == Mode::Align && *s > 20.0),
            "seed {}",
            r.seed
        );
    }
    assert_eq!(t.successes, 31);
}

#[test]
fn on_straight_unaccelerated_legs_the_sigma_grows_honestly() {
    // After convergence, the 120 s survey lines carry no heading information: σ must not shrink there.
    let t = table("lawnmower", false, AlignMethod::Gsf, 5);
    for r in &t.runs {
        // Line 3 of the lawnmower: 335–455 s from the start; skip its first seconds (roll-out).
        let leg: Vec<f64> = r
            .trace
            .iter()
            .filter(|(tt, ..)| *tt > 345.0 && *tt < 450.0)
            .map(|x| x.2)
            .collect();
        let (first, last) = (leg[0], *leg.last().unwrap());
        assert!(last > first * 1.2, "seed {}: σ {first} → {last}", r.seed);
        // Never more than 1 % below its running maximum (GNSS noise moves it by ~1e−4).
        let mut run_max: f64 = 0.0;
        let mut worst: f64 = 1.0;
        for s in &leg {
            run_max = run_max.max(*s);
            worst = worst.min(s / run_max);
        }
        println!(
            "seed {}: σ {first:.3}° → {last:.3}°, lowest σ/running max {worst:.4}",
            r.seed
        );
        assert!(worst > 0.99, "seed {}: σ shrank on a straight leg", r.seed);
    }
}

#[test]
fn the_sincos_baseline_runs_without_nan() {
    // The seed's method, as the comparison baseline: it must be sound, not good.
    let t = table("s-turns", false, AlignMethod::SinCos, 31);
    assert_eq!(t.non_finite_runs, 0);
    assert!(
        t.runs.iter().all(|r| r.t_nav_s.is_some()),
        "every run reaches its small-angle mode"
    );
}
