//! The simulator's truth: the built-in flights have the seed study's figures, and an error-free IMU
//! integrated with no aiding reproduces the truth.

use navfuse::nav::mech::{ImuIncrement, NavState, mechanize};
use navfuse::sim::Scenario;
use navfuse::sim::scenario::BUILTIN;

#[test]
fn builtin_flights_match_their_published_figures() {
    let mut bad = Vec::new();
    for (name, _) in BUILTIN {
        let sc = Scenario::builtin(name).unwrap();
        let traj = sc.trajectory().unwrap();
        let d = traj.duration_s();
        let dist = traj.distance_m();
        println!("{name}: {d:.2} s, {dist:.0} m, {:.2} m/s", dist / d);
        let Some(e) = sc.expect else {
            continue;
        };
        // Within 0.5 % of the seed's figures.
        if (d - e.duration_s).abs() > 0.005 * e.duration_s
            || (dist - e.distance_m).abs() > 0.005 * e.distance_m
            || (dist / d - e.mean_speed_mps).abs() > 0.005 * e.mean_speed_mps
        {
            bad.push(format!(
                "{name}: {d:.2} s, {dist:.0} m, {:.2} m/s vs {e:?}",
                dist / d
            ));
        }
    }
    assert!(bad.is_empty(), "{bad:#?}");
}

#[test]
fn error_free_imu_reproduces_the_truth() {
    for (name, _) in BUILTIN {
        let sc = Scenario::builtin(name).unwrap();
        let traj = sc.trajectory().unwrap();
        let t0 = &traj.truth[0];
        let mut s = NavState {
            t_s: t0.t_s,
            pos: t0.pos,
            v_n: t0.v_n,
            q_nb: t0.q_nb,
        };
        let mut prev = ImuIncrement::default();
        let mut max_pos: f64 = 0.0;
        let mut max_att: f64 = 0.0;
        for (k, inc) in traj.imu.iter().enumerate() {
            s = mechanize(&s, &prev, inc);
            prev = *inc;
            let tr = &traj.truth[k + 1];
            let t_rel = tr.t_s - t0.t_s;
            if t_rel <= 300.0 {
                max_pos = max_pos.max(s.pos.ned_from(&tr.pos).norm());
                max_att = max_att.max((tr.q_nb.inverse() * s.q_nb).angle());
            }
        }
        println!(
            "{name}: max position error over 300 s {max_pos:.4} m, attitude {:.2e} rad",
            max_att
        );
        assert!(max_pos < 1.0, "{name}: {max_pos} m");
        assert!(max_att < 1e-4, "{name}: {max_att} rad");
    }
}
