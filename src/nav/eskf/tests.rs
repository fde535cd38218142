use super::*;
use crate::nav::earth::Geodetic;
use crate::nav::mech::EarthAt;
use crate::nav::rotation::{quat_from_euler, rotvec_from_quat};
use nalgebra::UnitQuaternion;

/// A state away from any special case: moving, tilted, with sensor errors.
fn state() -> (NavState, SensorErrors) {
    (
        NavState {
            t_s: 0.0,
            pos: Geodetic::from_deg(52.0, 13.0, 1500.0),
            v_n: Vector3::new(35.0, -20.0, 3.0),
            q_nb: quat_from_euler(0.3, -0.2, 2.0),
        },
        SensorErrors {
            bg_b: Vector3::new(1e-4, -2e-4, 5e-5),
            ba_b: Vector3::new(0.02, -0.01, 0.03),
            sg_b: Vector3::new(1e-3, -2e-3, 5e-4),
            sa_b: Vector3::new(-1e-3, 2e-3, 1e-3),
            gnss_dt_s: 0.03,
            dlever_b: Vector3::new(0.05, -0.02, 0.1),
        },
    )
}

fn filter<const N: usize>() -> Eskf<N> {
    let (nav, err) = state();
    let sigma = InitialSigma {
        pos_ned_m: Vector3::repeat(1.0),
        vel_ned_mps: Vector3::repeat(0.1),
        att_rad: Vector3::repeat(0.01),
        gyro_bias: Vector3::repeat(1e-4),
        accel_bias: Vector3::repeat(1e-2),
        gyro_scale: 1e-3,
        accel_scale: 1e-3,
    };
    Eskf::<N>::new(
        nav,
        err,
        &sigma,
        ProcessModel::from_spec(&ImuSpec::mems_mid_grade()),
        0.05,
    )
}

/// true ⊟ estimate for the NED-metre position, velocity, φ and sensor errors.
fn boxminus<const N: usize>(
    t: &NavState,
    te: &SensorErrors,
    e: &NavState,
    ee: &SensorErrors,
) -> SVector<f64, N> {
    let mut d = SVector::<f64, N>::zeros();
    let ea = EarthAt::new(&e.pos);
    d[0] = (t.pos.lat_rad - e.pos.lat_rad) * ea.rm_h;
    d[1] = (t.pos.lon_rad - e.pos.lon_rad) * ea.rn_h * ea.cos_lat;
    d[2] = -(t.pos.alt_m - e.pos.alt_m);
    d.fixed_rows_mut::<3>(idx::VEL).copy_from(&(t.v_n - e.v_n));
    let phi = rotvec_from_quat(&(t.q_nb * e.q_nb.inverse()));
    d.fixed_rows_mut::<3>(idx::ATT).copy_from(&phi);
    d.fixed_rows_mut::<3>(idx::BG)
        .copy_from(&(te.bg_b - ee.bg_b));
    d.fixed_rows_mut::<3>(idx::BA)
        .copy_from(&(te.ba_b - ee.ba_b));
    if idx::has_scale(N) {
        d.fixed_rows_mut::<3>(idx::SG)
            .copy_from(&(te.sg_b - ee.sg_b));
        d.fixed_rows_mut::<3>(idx::SA)
            .copy_from(&(te.sa_b - ee.sa_b));
    }
    if idx::has_cal(N) {
        let c = idx::cal(N);
        d[c] = te.gnss_dt_s - ee.gnss_dt_s;
        if idx::has_lever(N) {
            d.fixed_rows_mut::<3>(c + 1)
                .copy_from(&(te.dlever_b - ee.dlever_b));
        }
    }
    d
}

/// Finite-difference step per state of a filter of size `N`.
fn fd_scales<const N: usize>(nav: &[f64; 15], scale: f64, cal: [f64; 2]) -> [f64; N] {
    let mut s = [0.0; N];
    s[..15].copy_from_slice(nav);
    if idx::has_scale(N) {
        s[15..21].fill(scale);
    }
    if idx::has_cal(N) {
        let c = idx::cal(N);
        s[c] = cal[0];
        if idx::has_lever(N) {
            s[c + 1..].fill(cal[1]);
        }
    }
    s
}

fn check_f<const N: usize>() {
    let f0 = filter::<N>();
    // True kinematics seen by the sensor, and the raw measurement it produces with the true errors.
    let omega_true = Vector3::new(0.05, -0.1, 0.3);
    let f_true = Vector3::new(1.5, -0.8, -9.6);
    // A short horizon: F changes as the body turns (0.3 rad/s here).
    let dt = 1e-4;
    let steps = 10;
    let scales = fd_scales::<N>(
        &[
            1000.0, 1000.0, 1000.0, 0.5, 0.5, 0.5, 2e-3, 2e-3, 2e-3, 1e-4, 1e-4, 1e-4, 0.05, 0.05,
            0.05,
        ],
        2e-3,
        [0.01, 0.1],
    );
    let mut fd = SMatrix::<f64, N, N>::zeros();
    for j in 0..N {
        let mut cols = [SVector::<f64, N>::zeros(); 2];
        for (k, sign) in [1.0, -1.0].iter().enumerate() {
            let mut dx = SVector::<f64, N>::zeros();
            dx[j] = sign * scales[j];
            let mut tru = f0.clone();
            tru.inject(&dx);
            // Raw sensor output from the true state's errors.
            let raw_w = omega_true.component_mul(&tru.err.sg_b.add_scalar(1.0)) + tru.err.bg_b;
            let raw_f = f_true.component_mul(&tru.err.sa_b.add_scalar(1.0)) + tru.err.ba_b;
            let raw = ImuIncrement {
                t_s: 0.0,
                dt_s: dt,
                dtheta_b: raw_w * dt,
                dvel_b: raw_f * dt,
            };
            let mut est = f0.clone();
            let d0 = boxminus::<N>(&tru.nav, &tru.err, &est.nav, &est.err);
            for _ in 0..steps {
                // The truth integrates its true rates (its own errors removed); the estimate its own.
                let inc_t = tru.err.correct(&raw);
                tru.nav = mechanize(&tru.nav, &ImuIncrement::default(), &inc_t);
                let inc_e = est.err.correct(&raw);
                est.nav = mechanize(&est.nav, &ImuIncrement::default(), &inc_e);
            }
            let d1 = boxminus::<N>(&tru.nav, &tru.err, &est.nav, &est.err);
            cols[k] = (d1 - d0) / (dt * steps as f64);
        }
        let col = (cols[0] - cols[1]) / (2.0 * scales[j]);
        fd.set_column(j, &col);
    }
    let est = f0.err.correct(&ImuIncrement {
        t_s: 0.0,
        dt_s: 1.0,
        dtheta_b: omega_true.component_mul(&f0.err.sg_b.add_scalar(1.0)) + f0.err.bg_b,
        dvel_b: f_true.component_mul(&f0.err.sa_b.add_scalar(1.0)) + f0.err.ba_b,
    });
    let f = f0.error_dynamics(&est.dtheta_b, &est.dvel_b);
    // The finite difference sees (e^{FT} − I)/T over its horizon T, not F: compare with that.
    let t = dt * steps as f64;
    let ft = f * t;
    let f = (ft + ft * ft / 2.0 + ft * ft * ft / 6.0) / t;
    for i in 0..N {
        for j in 0..N {
            // 0.1 % of the entry, or an effect below 1e−7 of the row's scale per second for an
            // error of the column's scale (the dropped ∂R/∂lat terms are of that order).
            let tol = 1e-3 * (fd[(i, j)].abs().max(f[(i, j)].abs())) + 1e-7 * scales[i] / scales[j];
            assert!(
                (fd[(i, j)] - f[(i, j)]).abs() <= tol,
                "F[{i},{j}]: analytic {:e}, finite difference {:e}",
                f[(i, j)],
                fd[(i, j)]
            );
        }
    }
}

#[test]
fn repeated_inflation_is_capped_and_keeps_the_covariance_positive_definite() {
    // A hundred fading steps of ×100 (what a run with a wrong time stamp asked for): P stops at
    // the ceilings instead of reaching 1e200 and overflowing the corrections.
    let mut f = filter::<15>();
    for _ in 0..100 {
        f.inflate_covariance(100.0);
    }
    f.flush_covariance();
    let s = f.std();
    assert!(
        s.pos_ned_m.iter().all(|v| (*v - 1e4).abs() < 1e-6),
        "{:?}",
        s.pos_ned_m
    );
    assert!(
        s.vel_ned_mps.iter().all(|v| (*v - 300.0).abs() < 1e-6),
        "{:?}",
        s.vel_ned_mps
    );
    assert!(s.euler_rad.iter().all(|v| v.is_finite()));
    assert!(f.p.cholesky().is_some(), "still positive definite");
}

#[test]
fn error_dynamics_match_finite_differences_15() {
    check_f::<15>();
}

#[test]
fn error_dynamics_match_finite_differences_21() {
    check_f::<21>();
}

#[test]
fn error_dynamics_match_finite_differences_with_the_calibration_states() {
    check_f::<16>();
    check_f::<22>();
    check_f::<19>();
    check_f::<25>();
}

fn check_h<const N: usize>() {
    let f0 = filter::<N>();
    let lever = Vector3::new(0.8, -0.3, -1.2);
    let raw_w = Vector3::new(0.2, -0.4, 0.6);
    let origin = f0.nav.pos;
    let scales = fd_scales::<N>(
        &[
            1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 0.01, 0.01, 0.01,
        ],
        1e-3,
        [1e-3, 1e-2],
    );
    let mut f0 = f0;
    // A turning, accelerating body, so that every column of the time offset's Jacobian is seen.
    f0.acc_n = Vector3::new(1.5, -2.0, 0.3);
    // What a GNSS receiver reports for a state, by the measurement model written out here rather
    // than through the filter's own functions: the antenna (configured lever arm plus the state's
    // correction) in NED metres from a fixed origin, `gnss_dt_s` earlier; and its velocity.
    let meas = |e: &Eskf<N>| {
        let dt = if idx::has_cal(N) {
            e.err.gnss_dt_s
        } else {
            0.0
        };
        let dl = if idx::has_lever(N) {
            e.err.dlever_b
        } else {
            Vector3::zeros()
        };
        let l_b = lever + dl;
        let l_n = e.nav.q_nb * l_b;
        let p = e.nav.pos.ned_from(&origin) + l_n - e.nav.v_n * dt;
        let w = (raw_w - e.err.bg_b).component_div(&e.err.sg_b.add_scalar(1.0));
        let ea = EarthAt::new(&e.nav.pos);
        let w_in = ea.omega_ie_n + ea.omega_en_n(&e.nav.v_n);
        let v = e.nav.v_n + e.nav.q_nb * w.cross(&l_b) - w_in.cross(&l_n) - e.acc_n * dt;
        (p, v)
    };
    let w0 = (raw_w - f0.err.bg_b).component_div(&f0.err.sg_b.add_scalar(1.0));
    let hp = f0.position_jacobian(&lever);
    let hv = f0.velocity_jacobian(&lever, &w0);
    // The non-holonomic constraint's sideways and vertical body velocity at a point behind and
    // below the IMU.
    let axle = Vector3::new(-1.4, 0.2, 0.9);
    let nhc = |e: &Eskf<N>| {
        let w = (raw_w - e.err.bg_b).component_div(&e.err.sg_b.add_scalar(1.0));
        let v = e.nav.q_nb.inverse() * e.nav.v_n + w.cross(&axle);
        nalgebra::Vector2::new(v.y, v.z)
    };
    let (v_nhc, hn) = f0.nonholonomic_model(&axle, &w0);
    assert!((v_nhc - nhc(&f0)).norm() < 1e-12);
    for j in 0..N {
        let mut dx = SVector::<f64, N>::zeros();
        dx[j] = scales[j];
        let (mut a, mut b) = (f0.clone(), f0.clone());
        a.inject(&dx);
        b.inject(&(-dx));
        let (pa, va) = meas(&a);
        let (pb, vb) = meas(&b);
        let cp = (pa - pb) / (2.0 * scales[j]);
        let cv = (va - vb) / (2.0 * scales[j]);
        let cn = (nhc(&a) - nhc(&b)) / (2.0 * scales[j]);
        for i in 0..2 {
            assert!(
                (cn[i] - hn[(i, j)]).abs() < 1e-4 * (1.0 + hn[(i, j)].abs()),
                "Hnhc[{i},{j}] {} vs {}",
                hn[(i, j)],
                cn[i]
            );
        }
        for i in 0..3 {
            assert!(
                (cp[i] - hp[(i, j)]).abs() < 1e-4 * (1.0 + hp[(i, j)].abs()),
                "Hp[{i},{j}] {} vs {}",
                hp[(i, j)],
                cp[i]
            );
            assert!(
                (cv[i] - hv[(i, j)]).abs() < 1e-4 * (1.0 + hv[(i, j)].abs()),
                "Hv[{i},{j}] {} vs {}",
                hv[(i, j)],
                cv[i]
            );
        }
    }
    // And the innovation of a measurement at the predicted antenna is zero, the velocity's too.
    let (p0, v0) = meas(&f0);
    let ant = origin.offset_ned(&p0);
    assert!(f0.position_innovation(&ant, &lever).norm() < 1e-3);
    assert!((f0.antenna_velocity(&lever, &w0) - v0).norm() < 1e-9);
}

#[test]
fn measurement_jacobians_match_finite_differences() {
    check_h::<15>();
    check_h::<21>();
    check_h::<16>();
    check_h::<22>();
    check_h::<19>();
    check_h::<25>();
}

#[test]
fn retard_moves_the_state_back_along_its_own_motion() {
    let mut f = filter::<15>();
    f.acc_n = Vector3::new(1.0, -2.0, 0.5);
    f.prev = ImuIncrement {
        t_s: 0.0,
        dt_s: 0.01,
        dtheta_b: Vector3::new(0.0, 0.0, 0.3) * 0.01,
        dvel_b: Vector3::zeros(),
    };
    let before = f.nav;
    let omega = f.omega_ib_b();
    f.retard(0.1);
    let d = f.nav.pos.ned_from(&before.pos);
    assert!((d - before.v_n * -0.1).norm() < 1e-6, "{d}");
    assert!((f.nav.v_n - (before.v_n - f.acc_n * 0.1)).norm() < 1e-12);
    let back = before.q_nb * quat_from_rotvec(&(-omega * 0.1));
    assert!(f.nav.q_nb.angle_to(&back) < 1e-12);
    // And forward again: where it was, to second order (the velocity moved too: |a|·δ²).
    f.retard(-0.1);
    assert!(f.nav.pos.ned_from(&before.pos).norm() < 0.03);
    assert!(f.nav.q_nb.angle_to(&before.q_nb) < 1e-12);
}

#[test]
fn updates_reject_non_finite_input_and_leave_the_state_untouched() {
    let mut f = filter::<15>();
    let before = (f.nav, f.p);
    let r = f.update_position(
        &Geodetic::new(f64::NAN, 0.2, 10.0),
        &Vector3::repeat(1.0),
        &Vector3::zeros(),
    );
    assert!(!r.accepted && r.reason == Some(RejectReason::NonFinite));
    let r = f.update_velocity(
        &Vector3::zeros(),
        &Vector3::new(0.1, 0.0, 0.1),
        &Vector3::zeros(),
    );
    assert!(!r.accepted && r.reason == Some(RejectReason::NonFinite));
    assert_eq!((f.nav, f.p), before);
    // A 50 m outlier against a 1 m σ is gated out.
    let mut p = f.nav.pos.offset_ned(&Vector3::new(50.0, 0.0, 0.0));
    p.alt_m = f.nav.pos.alt_m;
    let r = f.update_position(&p, &Vector3::repeat(1.0), &Vector3::zeros());
    assert!(!r.accepted && r.reason == Some(RejectReason::Gate), "{r:?}");
    assert!(r.test_ratio > 1.0);
    assert_eq!(f.nav, before.0);
    // A consistent one is accepted and shrinks the variance.
    let p = f.nav.pos.offset_ned(&Vector3::new(0.5, -0.3, 0.2));
    let r = f.update_position(&p, &Vector3::repeat(1.0), &Vector3::zeros());
    assert!(r.accepted && r.test_ratio < 1.0);
    assert!(f.p[(0, 0)] < before.1[(0, 0)]);
}

#[test]
fn heading_reset_keeps_tilt_and_sets_variance() {
    let mut f = filter::<15>();
    let (r0, p0, _) = crate::nav::rotation::euler_from_quat(&f.nav.q_nb);
    f.reset_heading(-1.0, 0.01);
    let (r1, p1, y1) = crate::nav::rotation::euler_from_quat(&f.nav.q_nb);
    assert!((r0 - r1).abs() < 1e-12 && (p0 - p1).abs() < 1e-12 && (y1 + 1.0).abs() < 1e-12);
    assert!((f.p[(idx::ATT + 2, idx::ATT + 2)] - 0.01).abs() < 1e-15);
    assert_eq!(f.p[(idx::ATT + 2, idx::BG)], 0.0);
    let _ = UnitQuaternion::<f64>::identity();
}

#[test]
fn a_variance_floor_along_a_direction_raises_only_that_direction_and_keeps_correlations() {
    let mut f = filter::<15>();
    f.flush_covariance();
    let before = f.p;
    let u = Vector3::new(0.0, 0.6, 0.8);
    let floor = 1e-6;
    f.floor_block_variance_along(idx::BG, &(2.0 * u), floor);
    let b = f.p.fixed_view::<3, 3>(idx::BG, idx::BG).into_owned();
    let along = (u.transpose() * b * u)[(0, 0)];
    assert!((along - floor).abs() < 1e-18, "{along:e}");
    // Perpendicular to u, nothing moved; outside the block, nothing at all.
    let w = Vector3::new(1.0, 0.0, 0.0);
    let b0 = before.fixed_view::<3, 3>(idx::BG, idx::BG).into_owned();
    assert!(((w.transpose() * b * w)[(0, 0)] - (w.transpose() * b0 * w)[(0, 0)]).abs() < 1e-24);
    for i in 0..15 {
        for j in 0..15 {
            let inside = (idx::BG..idx::BG + 3).contains(&i) && (idx::BG..idx::BG + 3).contains(&j);
            if !inside {
                assert_eq!(f.p[(i, j)], before[(i, j)], "({i}, {j})");
            }
        }
    }
    assert!(f.p.cholesky().is_some(), "still positive definite");
    // A floor below what the block already holds changes nothing.
    let p = f.p;
    f.floor_block_variance_along(idx::BG, &u, 0.5 * floor);
    assert_eq!(f.p, p);
}

/// A filter that has flown 3 s of a hard level turn (17 m/s² sideways at 0.576 rad/s, the s-turns
/// flight's hardest), with `gnss_dt_s` = 0.2 s, and the velocity it had at every IMU step.
fn after_a_turn<const N: usize>() -> (Eskf<N>, Vec<(f64, Vector3<f64>)>) {
    let mut f = filter::<N>();
    f.nav.q_nb = quat_from_euler(0.0, 0.0, 0.4);
    f.nav.v_n = f.nav.q_nb * Vector3::new(29.5, 0.0, 0.0);
    f.err.gnss_dt_s = 0.2;
    let g = crate::nav::earth::normal_gravity(f.nav.pos.lat_rad, f.nav.pos.alt_m);
    let (w, a) = (0.576, 17.0);
    let err = f.err;
    let raw = |t: f64| {
        // The raw sensor reads what the corrected one should, through the filter's own errors.
        let omega = Vector3::new(0.0, 0.0, w).component_mul(&err.sg_b.add_scalar(1.0)) + err.bg_b;
        let f_b = Vector3::new(0.0, a, -g).component_mul(&err.sa_b.add_scalar(1.0)) + err.ba_b;
        ImuIncrement::from_rates(t, 0.005, &omega, &f_b)
    };
    let mut seen = vec![(f.nav.t_s, f.nav.v_n)];
    for k in 1..=600 {
        f.predict(&raw(k as f64 * 0.005));
        seen.push((f.nav.t_s, f.nav.v_n));
    }
    (f, seen)
}

#[test]
fn in_a_hard_turn_the_time_offset_model_uses_the_velocity_the_filter_had() {
    let (f, seen) = after_a_turn::<16>();
    let t = f.nav.t_s - 0.2;
    let k = seen.iter().position(|s| s.0 >= t - 1e-9).unwrap();
    let v_then = seen[k].1;
    let v = f.antenna_velocity(&Vector3::zeros(), &f.omega_ib_b());
    assert!((v - v_then).norm() < 0.01, "{}", (v - v_then).norm());
    // The first-order model it replaces is 0.20 m/s off here (the turn's acceleration turned by
    // 6.6° over 0.2 s and its 0.2 s low-pass lags).
    let first_order = f.nav.v_n - f.acc_n * 0.2;
    assert!(
        (first_order - v_then).norm() > 0.15,
        "{}",
        (first_order - v_then).norm()
    );
    // The position: the antenna where the filter was 0.2 s ago.
    let disp: Vector3<f64> = seen[k..]
        .windows(2)
        .map(|p| (p[0].1 + p[1].1) * (0.5 * (p[1].0 - p[0].0)))
        .sum();
    let then = f.nav.pos.offset_ned(&(-disp));
    assert!(f.position_innovation(&then, &Vector3::zeros()).norm() < 0.01);
}

#[test]
fn the_time_offset_jacobians_with_a_velocity_history_match_finite_differences() {
    fn check<const N: usize>() {
        let (f0, _) = after_a_turn::<N>();
        let lever = Vector3::new(0.8, -0.3, -1.2);
        let w = f0.omega_ib_b();
        let meas = f0.nav.pos.offset_ned(&Vector3::new(0.3, -0.2, 0.1));
        let (hp, hv) = (
            f0.position_jacobian(&lever),
            f0.velocity_jacobian(&lever, &w),
        );
        let c = idx::cal(N);
        for (j, s, tol) in [
            (idx::VEL, 1e-3, 1e-6),
            (idx::VEL + 1, 1e-3, 1e-6),
            (c, 1e-4, 0.02),
        ] {
            let mut dx = SVector::<f64, N>::zeros();
            dx[j] = s;
            let (mut a, mut b) = (f0.clone(), f0.clone());
            a.inject(&dx);
            b.inject(&(-dx));
            // The innovation is measured − predicted.
            let cp = (b.position_innovation(&meas, &lever) - a.position_innovation(&meas, &lever))
                / (2.0 * s);
            let cv = (a.antenna_velocity(&lever, &w) - b.antenna_velocity(&lever, &w)) / (2.0 * s);
            for i in 0..3 {
                // The velocity's δt column is the low-passed acceleration, not the one segment's
                // slope: 2 %.
                let scale = 1.0 + hp.column(j).norm().max(hv.column(j).norm());
                assert!(
                    (cp[i] - hp[(i, j)]).abs() < tol * scale,
                    "Hp[{i},{j}] {} vs {}",
                    hp[(i, j)],
                    cp[i]
                );
                assert!(
                    (cv[i] - hv[(i, j)]).abs() < tol * scale,
                    "Hv[{i},{j}] {} vs {}",
                    hv[(i, j)],
                    cv[i]
                );
            }
        }
    }
    check::<16>();
    check::<19>();
    check::<25>();
}

#[test]
fn a_latency_step_moves_out_of_the_time_offset_state_towards_zero_and_never_past_it() {
    let mut f = filter::<16>();
    f.err.gnss_dt_s = 0.098;
    // Fixes mapped 0.002 s earlier: the state had them 0.098 s late, now 0.096.
    assert_eq!(f.absorb_latency_step(-0.002), -0.002);
    assert!((f.err.gnss_dt_s - 0.096).abs() < 1e-15);
    // A step larger than what the state holds: only that moves, the rest is the caller's.
    assert!((f.absorb_latency_step(-0.2) + 0.096).abs() < 1e-15);
    assert_eq!(f.err.gnss_dt_s, 0.0);
    assert_eq!(f.absorb_latency_step(-0.01), 0.0);
    // The other way round: a state that has the fixes early gives that up to a later mapping.
    f.err.gnss_dt_s = -0.05;
    assert_eq!(f.absorb_latency_step(0.02), 0.02);
    assert_eq!(f.absorb_latency_step(-0.02), 0.0);
    // Without the state nothing moves.
    let mut g = filter::<15>();
    assert_eq!(g.absorb_latency_step(-0.1), 0.0);
}

#[test]
fn a_time_offset_state_started_in_motion_carries_what_the_earlier_fixes_put_in_the_state() {
    // GIVEN a filter moving at (35, −20, 3) m/s and accelerating, whose position and velocity
    // came from fixes applied without a time-offset state,
    let mut f = filter::<16>();
    f.acc_n = Vector3::new(1.0, -2.0, 0.5);
    let p0 = f.p;
    // WHEN the state starts with a 0.1 s prior σ,
    f.set_time_offset_sigma(0.1);
    // THEN it is correlated with the position error an offset δt left there, v·δt (P_pδ = v·σ²,
    // the position block grown by v·vᵀσ²), and the rest is as it was (the velocity's a·δt left out),
    let c = idx::cal(16);
    let var = 0.01;
    assert!((f.p[(c, c)] - var).abs() < 1e-15);
    let v = f.nav.v_n;
    for i in 0..3 {
        assert!((f.p[(idx::POS + i, c)] - v[i] * var).abs() < 1e-12);
        for j in 0..3 {
            let dp = f.p[(idx::POS + i, idx::POS + j)] - p0[(idx::POS + i, idx::POS + j)];
            assert!((dp - v[i] * v[j] * var).abs() < 1e-9, "{dp}");
        }
    }
    for k in idx::VEL..c {
        assert_eq!(f.p[(k, c)], 0.0, "row {k}");
        for l in idx::VEL..c {
            assert_eq!(f.p[(k, l)], p0[(k, l)]);
        }
    }
    assert!(f.p.cholesky().is_some(), "positive definite");
    // AND no divergence inflation takes the offset's σ past that prior (×100 twice), while the
    // navigation states' σ grow as before.
    let s_pos = f.std().pos_ned_m;
    f.inflate_covariance(100.0);
    f.inflate_covariance(100.0);
    f.flush_covariance();
    assert!(
        (f.p[(c, c)].sqrt() - 0.1).abs() < 1e-12,
        "{}",
        f.p[(c, c)].sqrt()
    );
    assert!(f.std().pos_ned_m.x > 50.0 * s_pos.x);
    assert!(f.p.cholesky().is_some(), "still positive definite");
}
