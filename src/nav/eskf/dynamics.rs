//! The error-state model's linear algebra, free of any filter instance: the continuous-time error
//! dynamics F (NED navigation errors, body-frame sensor errors), the gated Kalman step with its
//! Joseph-form covariance, and the attitude covariance mapped to Euler-angle σ.

use super::*;

/// Maps an NED attitude-error covariance to ZYX Euler angle σ (roll, pitch, yaw).
pub fn euler_std_from_phi_cov(
    q_nb: &nalgebra::UnitQuaternion<f64>,
    p_att: &Matrix3<f64>,
) -> Vector3<f64> {
    let (_, pitch, yaw) = crate::nav::rotation::euler_from_quat(q_nb);
    // φ = e_roll·δroll + e_pitch·δpitch + e_yaw·δyaw with the Euler axes expressed in NED.
    let (sy, cy) = yaw.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let e_roll = Vector3::new(cy * cp, sy * cp, -sp);
    let e_pitch = Vector3::new(-sy, cy, 0.0);
    let e_yaw = Vector3::new(0.0, 0.0, 1.0);
    let m = Matrix3::from_columns(&[e_roll, e_pitch, e_yaw]);
    match m.try_inverse() {
        Some(j) if cp.abs() > 1e-3 => {
            let c = j * p_att * j.transpose();
            Vector3::new(
                c[(0, 0)].max(0.0).sqrt(),
                c[(1, 1)].max(0.0).sqrt(),
                c[(2, 2)].max(0.0).sqrt(),
            )
        }
        // At ±90° pitch roll and yaw are not separable: report the total.
        _ => {
            let s = p_att.trace().max(0.0).sqrt();
            Vector3::new(s, s, s)
        }
    }
}

/// The continuous-time error dynamics F (`δẋ = F·δx`, the blocks of [`idx`]) at a nominal state with
/// sensor errors `err`, for corrected body rate `omega_ib_b` and specific force `f_b`. The sensor-error
/// diagonals (−1/τ) are left to the discretization, which applies them exactly.
pub fn error_dynamics<const N: usize>(
    nav: &NavState,
    err: &SensorErrors,
    omega_ib_b: &Vector3<f64>,
    f_b: &Vector3<f64>,
) -> SMatrix<f64, N, N> {
    let has_scale = idx::has_scale(N);
    let mut f = SMatrix::<f64, N, N>::zeros();
    let e = EarthAt::new(&nav.pos);
    let v = &nav.v_n;
    let (rm, rn) = (e.rm_h, e.rn_h);
    let tan_l = e.sin_lat / e.cos_lat;
    let w_ie = e.omega_ie_n;
    let w_en = e.omega_en_n(v);
    let w_in = w_ie + w_en;
    let c_nb: Matrix3<f64> = nav.q_nb.to_rotation_matrix().into_inner();
    let f_n = c_nb * f_b;
    let om = crate::nav::earth::OMEGA_IE;

    // ∂ω/∂δr and ∂ω_en/∂δv (δlat = δN/(R_M+h), δh = −δD).
    let mut dwie_dr = Matrix3::zeros();
    dwie_dr[(0, 0)] = -om * e.sin_lat / rm;
    dwie_dr[(2, 0)] = -om * e.cos_lat / rm;
    let mut dwen_dr = Matrix3::zeros();
    dwen_dr[(2, 0)] = -v.y / (rn * e.cos_lat * e.cos_lat) / rm;
    dwen_dr[(0, 2)] = v.y / (rn * rn);
    dwen_dr[(1, 2)] = -v.x / (rm * rm);
    dwen_dr[(2, 2)] = -v.y * tan_l / (rn * rn);
    let dwen_dv = Matrix3::new(
        0.0,
        1.0 / rn,
        0.0,
        -1.0 / rm,
        0.0,
        0.0,
        0.0,
        -tan_l / rn,
        0.0,
    );

    // Position.
    let f_pp = Matrix3::new(
        -v.z / rm,
        0.0,
        v.x / rm,
        v.y * tan_l / rm,
        -(v.z / rn + v.x * tan_l / rm),
        v.y / rn,
        0.0,
        0.0,
        0.0,
    );
    f.fixed_view_mut::<3, 3>(idx::POS, idx::POS)
        .copy_from(&f_pp);
    f.fixed_view_mut::<3, 3>(idx::POS, idx::VEL)
        .copy_from(&Matrix3::identity());

    // Velocity.
    let mut f_vp = skew(v) * (2.0 * dwie_dr + dwen_dr);
    // Gravity varies with height (δh = −δD) and, slightly, with latitude.
    f_vp[(2, 2)] -= normal_gravity_dh(nav.pos.lat_rad, nav.pos.alt_m);
    f_vp[(2, 0)] += normal_gravity_dlat(nav.pos.lat_rad, nav.pos.alt_m) / rm;
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::POS)
        .copy_from(&f_vp);
    let f_vv = -skew(&(2.0 * w_ie + w_en)) + skew(v) * dwen_dv;
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::VEL)
        .copy_from(&f_vv);
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::ATT)
        .copy_from(&(-skew(&f_n)));
    // ∂f/∂b_a = −1/(1+s_a), ∂ω/∂b_g = −1/(1+s_g) per axis.
    let inv_sa = err.sa_b.map(|s| 1.0 / (1.0 + s));
    let inv_sg = err.sg_b.map(|s| 1.0 / (1.0 + s));
    f.fixed_view_mut::<3, 3>(idx::VEL, idx::BA)
        .copy_from(&(-c_nb * Matrix3::from_diagonal(&inv_sa)));

    // Attitude.
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::POS)
        .copy_from(&(-(dwie_dr + dwen_dr)));
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::VEL)
        .copy_from(&(-dwen_dv));
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT)
        .copy_from(&(-skew(&w_in)));
    f.fixed_view_mut::<3, 3>(idx::ATT, idx::BG)
        .copy_from(&(-c_nb * Matrix3::from_diagonal(&inv_sg)));

    if has_scale {
        f.fixed_view_mut::<3, 3>(idx::VEL, idx::SA)
            .copy_from(&(-c_nb * Matrix3::from_diagonal(&f_b.component_mul(&inv_sa))));
        f.fixed_view_mut::<3, 3>(idx::ATT, idx::SG)
            .copy_from(&(-c_nb * Matrix3::from_diagonal(&omega_ib_b.component_mul(&inv_sg))));
    }
    // Sensor-error blocks: the −1/τ diagonals are applied exactly in the discretization.
    f
}

/// One gated Kalman measurement step on covariance `p`: returns the state correction, the Joseph-form
/// covariance and the report (not yet marked accepted), or a rejection report. Shared by every filter
/// of the crate so that gating and the Joseph form exist once.
pub fn kalman_gain_step<const N: usize, const M: usize>(
    kind: MeasKind,
    t_s: f64,
    p: &SMatrix<f64, N, N>,
    y: &SVector<f64, M>,
    h: &SMatrix<f64, M, N>,
    r: &SMatrix<f64, M, M>,
    gate: f64,
) -> Result<(SVector<f64, N>, SMatrix<f64, N, N>, UpdateReport), UpdateReport> {
    let finite = y.iter().all(|v| v.is_finite())
        && h.iter().all(|v| v.is_finite())
        && r.iter().all(|v| v.is_finite())
        && (0..M).all(|i| r[(i, i)] > 0.0);
    if !finite {
        return Err(UpdateReport::rejected(
            kind,
            t_s,
            M,
            RejectReason::NonFinite,
        ));
    }
    let pht = p * h.transpose();
    let s = h * pht + r;
    let Some(chol) = s.cholesky() else {
        return Err(UpdateReport::rejected(
            kind,
            t_s,
            M,
            RejectReason::Numerical,
        ));
    };
    let nis = y.dot(&chol.solve(y));
    let mut report = UpdateReport {
        kind,
        t_s,
        dim: M,
        innovation: [0.0; 3],
        innovation_std: [0.0; 3],
        nis,
        test_ratio: nis / gate,
        accepted: false,
        reason: None,
    };
    for i in 0..M.min(3) {
        report.innovation[i] = y[i];
        report.innovation_std[i] = s[(i, i)].sqrt();
    }
    if !nis.is_finite() {
        report.reason = Some(RejectReason::Numerical);
        return Err(report);
    }
    if nis > gate {
        report.reason = Some(RejectReason::Gate);
        return Err(report);
    }
    // K = P Hᵀ S⁻¹ (solve instead of inverting S).
    let k: SMatrix<f64, N, M> = chol.solve(&pht.transpose()).transpose();
    let dx = k * y;
    // Joseph form (I − KH)·P·(I − KH)ᵀ + K·R·Kᵀ, evaluated as B = (I − KH)·P = P − K·(P Hᵀ)ᵀ and
    // B·(I − KH)ᵀ = B − (B Hᵀ)·Kᵀ: the same product, in O(N²M) instead of O(N³).
    let b = p - k * pht.transpose();
    let mut p_new = b - (b * h.transpose()) * k.transpose() + k * r * k.transpose();
    symmetrize(&mut p_new);
    let p_ok = p_new.iter().all(|v| v.is_finite()) && (0..N).all(|i| p_new[(i, i)] >= 0.0);
    if !p_ok || !dx.iter().all(|v| v.is_finite()) {
        report.reason = Some(RejectReason::Numerical);
        return Err(report);
    }
    Ok((dx, p_new, report))
}

#[inline]
pub fn symmetrize<const N: usize>(p: &mut SMatrix<f64, N, N>) {
    for i in 0..N {
        for j in (i + 1)..N {
            let m = 0.5 * (p[(i, j)] + p[(j, i)]);
            p[(i, j)] = m;
            p[(j, i)] = m;
        }
    }
}
