//! The GNSS and vehicle-constraint measurement models of [`Eskf`] (antenna position and velocity,
//! zero velocity, non-holonomic), the update that applies them, and the resets that replace part
//! of the state: NED frame for positions and velocities, body FRD for lever arms and rates.

use super::*;

/// The mechanization's motion `δt` (the time offset) before now: what a GNSS fix applied now
/// describes.
struct Delayed {
    /// Velocity at t − δt, NED [m/s].
    v_n: Vector3<f64>,
    /// Displacement from t − δt to t, NED [m], and its derivative w.r.t. δt [m/s].
    disp_n: Vector3<f64>,
    disp_rate_n: Vector3<f64>,
}

impl<const N: usize> Eskf<N> {
    /// The motion δt before now from the velocity history; first order (`v − a·δt`, `v·δt`) where the
    /// history does not reach (δt < 0, a history just cleared) and always without the time offset.
    /// The velocity's Jacobian w.r.t. δt stays `−a^n`, the low-passed acceleration: the history's own
    /// slope over ±0.1 s is noisier, and with it the mismatch study's ×100 noise cells diverged in
    /// 7 runs instead of 4.
    fn delayed(&self) -> Delayed {
        let dt = self.time_offset();
        let first_order = Delayed {
            v_n: self.nav.v_n - self.acc_n * dt,
            disp_n: self.nav.v_n * dt,
            disp_rate_n: self.nav.v_n,
        };
        if dt <= 0.0 {
            return first_order;
        }
        let (now, t) = ((self.nav.t_s, self.nav.v_n), self.nav.t_s - dt);
        match (
            self.hist.velocity_at(t, now),
            self.hist.displacement_since(t, now),
        ) {
            (Some(v_n), Some(disp_n)) => Delayed {
                v_n,
                disp_n,
                disp_rate_n: v_n,
            },
            _ => first_order,
        }
    }

    /// Antenna position predicted from the state, and its Jacobian w.r.t. the error state.
    /// The innovation is expressed as a NED vector [m] by [`Self::position_innovation`].
    pub fn position_jacobian(&self, lever_arm_b: &Vector3<f64>) -> SMatrix<f64, 3, N> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let lever_arm_b = &self.lever(lever_arm_b);
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::POS)
            .copy_from(&Matrix3::identity());
        h.fixed_view_mut::<3, 3>(0, idx::ATT)
            .copy_from(&(-skew(&(c_nb * lever_arm_b))));
        if Self::HAS_CAL {
            let c = idx::cal(N);
            h.fixed_view_mut::<3, 3>(0, idx::VEL)
                .copy_from(&(-Matrix3::identity() * self.time_offset()));
            h.fixed_view_mut::<3, 1>(0, c)
                .copy_from(&(-self.delayed().disp_rate_n));
            if Self::HAS_LEVER {
                h.fixed_view_mut::<3, 3>(0, c + 1).copy_from(&c_nb);
            }
        }
        h
    }

    /// Innovation of a GNSS antenna position: measured − predicted, NED [m].
    pub fn position_innovation(
        &self,
        meas: &crate::nav::earth::Geodetic,
        lever_arm_b: &Vector3<f64>,
    ) -> Vector3<f64> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let e = EarthAt::new(&self.nav.pos);
        let l_n = c_nb * self.lever(lever_arm_b);
        let dlon = crate::nav::earth::lon_diff_rad(meas.lon_rad, self.nav.pos.lon_rad);
        Vector3::new(
            (meas.lat_rad - self.nav.pos.lat_rad) * e.rm_h,
            dlon * e.rn_h * e.cos_lat,
            -(meas.alt_m - self.nav.pos.alt_m),
        ) - l_n
            + self.delayed().disp_n
    }

    /// Antenna velocity predicted from the state, NED [m/s], for the corrected body rate `omega_ib_b`
    /// (the vehicle's velocity `gnss_dt_s` before now, from the history: the velocity measurement's
    /// model; the lever-arm terms at the current attitude and rate).
    pub fn antenna_velocity(
        &self,
        lever_arm_b: &Vector3<f64>,
        omega_ib_b: &Vector3<f64>,
    ) -> Vector3<f64> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let e = EarthAt::new(&self.nav.pos);
        let w_in = e.omega_ie_n + e.omega_en_n(&self.nav.v_n);
        let lever_arm_b = &self.lever(lever_arm_b);
        self.delayed().v_n + c_nb * omega_ib_b.cross(lever_arm_b)
            - w_in.cross(&(c_nb * lever_arm_b))
    }

    /// The kinematic acceleration the time-offset state's velocity model uses, NED [m/s²].
    pub fn kinematic_acceleration(&self) -> &Vector3<f64> {
        &self.acc_n
    }

    /// Jacobian of [`Self::antenna_velocity`] w.r.t. the error state.
    pub fn velocity_jacobian(
        &self,
        lever_arm_b: &Vector3<f64>,
        omega_ib_b: &Vector3<f64>,
    ) -> SMatrix<f64, 3, N> {
        let c_nb = self.nav.q_nb.to_rotation_matrix().into_inner();
        let e = EarthAt::new(&self.nav.pos);
        let w_in = e.omega_ie_n + e.omega_en_n(&self.nav.v_n);
        let lever_arm_b = &self.lever(lever_arm_b);
        let l_n = c_nb * lever_arm_b;
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::VEL)
            .copy_from(&Matrix3::identity());
        let h_att = -skew(&(c_nb * omega_ib_b.cross(lever_arm_b))) + skew(&w_in) * skew(&l_n);
        h.fixed_view_mut::<3, 3>(0, idx::ATT).copy_from(&h_att);
        let inv_sg = self.err.sg_b.map(|s| 1.0 / (1.0 + s));
        let h_bg = c_nb * skew(lever_arm_b) * Matrix3::from_diagonal(&inv_sg);
        h.fixed_view_mut::<3, 3>(0, idx::BG).copy_from(&h_bg);
        if Self::HAS_SCALE {
            h.fixed_view_mut::<3, 3>(0, idx::SG)
                .copy_from(&(h_bg * Matrix3::from_diagonal(omega_ib_b)));
        }
        if Self::HAS_CAL {
            let c = idx::cal(N);
            h.fixed_view_mut::<3, 1>(0, c).copy_from(&(-self.acc_n));
            if Self::HAS_LEVER {
                h.fixed_view_mut::<3, 3>(0, c + 1)
                    .copy_from(&(c_nb * skew(omega_ib_b) - skew(&w_in) * c_nb));
            }
        }
        h
    }

    /// tr(H·P·Hᵀ) of a GNSS position (`velocity` false) or velocity update now: the filter's own share
    /// of the innovation variance, before the update (for the adaptive fading factor).
    pub fn gnss_hph_trace(&mut self, lever_arm_b: &Vector3<f64>, velocity: bool) -> f64 {
        self.flush_covariance();
        let h = if velocity {
            let omega = self.omega_ib_b();
            self.velocity_jacobian(lever_arm_b, &omega)
        } else {
            self.position_jacobian(lever_arm_b)
        };
        (h * self.p * h.transpose()).trace()
    }

    /// A generic linear(ized) update `y = H·δx + v`, `v ~ N(0, R)`, gated at χ² threshold `gate`.
    /// On any failure the state and covariance are left untouched and the report says why.
    pub fn update<const M: usize>(
        &mut self,
        kind: MeasKind,
        y: &SVector<f64, M>,
        h: &SMatrix<f64, M, N>,
        r: &SMatrix<f64, M, M>,
        gate: f64,
    ) -> UpdateReport {
        let t_s = self.nav.t_s;
        self.flush_covariance();
        let (dx, p, mut report) = match kalman_gain_step(kind, t_s, &self.p, y, h, r, gate) {
            Ok(v) => v,
            Err(report) => return report,
        };
        let saved = (self.nav, self.err);
        self.inject(&dx);
        if !self.nav.is_finite() || !self.err.is_finite() {
            (self.nav, self.err) = saved;
            report.reason = Some(RejectReason::Numerical);
            return report;
        }
        self.p = p;
        self.apply_floors();
        report.accepted = true;
        report
    }

    /// Adds an estimated error state to the nominal state.
    pub fn inject(&mut self, dx: &SVector<f64, N>) {
        let e = EarthAt::new(&self.nav.pos);
        let nav = &mut self.nav;
        nav.pos.lat_rad += dx[idx::POS] / e.rm_h;
        nav.pos.lon_rad += dx[idx::POS + 1] / (e.rn_h * e.cos_lat);
        nav.pos.alt_m -= dx[idx::POS + 2];
        let dv = dx.fixed_rows::<3>(idx::VEL);
        nav.v_n += dv;
        // The correction is no acceleration; it holds over the history too.
        self.v_at_flush += dv;
        self.hist.shift(&dv.into());
        let phi: Vector3<f64> = dx.fixed_rows::<3>(idx::ATT).into();
        nav.q_nb = quat_from_rotvec(&phi) * nav.q_nb;
        nav.q_nb.renormalize();
        self.err.bg_b += dx.fixed_rows::<3>(idx::BG);
        self.err.ba_b += dx.fixed_rows::<3>(idx::BA);
        if Self::HAS_SCALE {
            self.err.sg_b += dx.fixed_rows::<3>(idx::SG);
            self.err.sa_b += dx.fixed_rows::<3>(idx::SA);
        }
        if Self::HAS_CAL {
            let c = idx::cal(N);
            self.err.gnss_dt_s += dx[c];
            if Self::HAS_LEVER {
                self.err.dlever_b += dx.fixed_rows::<3>(c + 1);
            }
        }
    }

    /// GNSS antenna position update. `std_ned_m` is the measurement 1-σ (N, E, D).
    pub fn update_position(
        &mut self,
        meas: &crate::nav::earth::Geodetic,
        std_ned_m: &Vector3<f64>,
        lever_arm_b: &Vector3<f64>,
    ) -> UpdateReport {
        let y = self.position_innovation(meas, lever_arm_b);
        let h = self.position_jacobian(lever_arm_b);
        let r = Matrix3::from_diagonal(&std_ned_m.component_mul(std_ned_m));
        self.update(MeasKind::GnssPosition, &y, &h, &r, self.gate.threshold(3))
    }

    /// GNSS antenna velocity update (NED).
    pub fn update_velocity(
        &mut self,
        meas_v_n: &Vector3<f64>,
        std_v_n: &Vector3<f64>,
        lever_arm_b: &Vector3<f64>,
    ) -> UpdateReport {
        let omega = self.omega_ib_b();
        let y = meas_v_n - self.antenna_velocity(lever_arm_b, &omega);
        let h = self.velocity_jacobian(lever_arm_b, &omega);
        let r = Matrix3::from_diagonal(&std_v_n.component_mul(std_v_n));
        self.update(MeasKind::GnssVelocity, &y, &h, &r, self.gate.threshold(3))
    }

    /// Zero-velocity update of the IMU (the vehicle stands still).
    pub fn update_zero_velocity(&mut self, std_mps: f64) -> UpdateReport {
        let y = -self.nav.v_n;
        let mut h = SMatrix::<f64, 3, N>::zeros();
        h.fixed_view_mut::<3, 3>(0, idx::VEL)
            .copy_from(&Matrix3::identity());
        let r = Matrix3::identity() * std_mps * std_mps;
        self.update(MeasKind::ZeroVelocity, &y, &h, &r, self.gate.threshold(3))
    }

    /// Non-holonomic constraint of a wheeled vehicle (Sukkarieh 2000; Shin 2001): at the point
    /// `point_b` [m, body frame from the IMU] — the middle of the rear axle — the vehicle moves
    /// neither sideways nor through its floor: rows y and z of `v^b = C_bn·v^n + ω^b × l` are zero.
    /// With `C_bn,true = C_bn·(I − [φ×])` and `ω_true = ω − δb_g`:
    /// `δv^b = C_bn·δv^n + C_bn·[v^n×]·φ + [l×]·δb_g`.
    pub fn update_nonholonomic(
        &mut self,
        point_b: &Vector3<f64>,
        std_mps: &nalgebra::Vector2<f64>,
    ) -> UpdateReport {
        let (v, h) = self.nonholonomic_model(point_b, &self.omega_ib_b());
        let r = SMatrix::<f64, 2, 2>::from_diagonal(&std_mps.component_mul(std_mps));
        self.update(
            MeasKind::NonHolonomic,
            &(-v),
            &h,
            &r,
            self.gate.threshold(2),
        )
    }

    /// The sideways and vertical velocity at `point_b` for the corrected body rate `omega_ib_b`, and
    /// its Jacobian w.r.t. the error state.
    pub fn nonholonomic_model(
        &self,
        point_b: &Vector3<f64>,
        omega_ib_b: &Vector3<f64>,
    ) -> (nalgebra::Vector2<f64>, SMatrix<f64, 2, N>) {
        let c_bn = self.nav.q_nb.to_rotation_matrix().into_inner().transpose();
        let v_b = c_bn * self.nav.v_n + omega_ib_b.cross(point_b);
        let h_att = c_bn * skew(&self.nav.v_n);
        let inv_sg = self.err.sg_b.map(|s| 1.0 / (1.0 + s));
        let h_bg = skew(point_b) * Matrix3::from_diagonal(&inv_sg);
        let h_sg = h_bg * Matrix3::from_diagonal(omega_ib_b);
        let mut h = SMatrix::<f64, 2, N>::zeros();
        for (row, axis) in [1usize, 2].into_iter().enumerate() {
            for j in 0..3 {
                h[(row, idx::VEL + j)] = c_bn[(axis, j)];
                h[(row, idx::ATT + j)] = h_att[(axis, j)];
                h[(row, idx::BG + j)] = h_bg[(axis, j)];
                if Self::HAS_SCALE {
                    h[(row, idx::SG + j)] = h_sg[(axis, j)];
                }
            }
        }
        (nalgebra::Vector2::new(v_b.y, v_b.z), h)
    }

    /// Replaces position and velocity by a GNSS fix (after a long run of rejections), dropping their
    /// correlations with the rest of the state.
    pub fn reset_position_velocity(
        &mut self,
        antenna: &crate::nav::earth::Geodetic,
        std_pos: &Vector3<f64>,
        v_n: Option<(&Vector3<f64>, &Vector3<f64>)>,
        lever_arm_b: &Vector3<f64>,
    ) {
        if self.rts.is_some() {
            // The reset must fall on a covariance epoch for the backward pass to carry it.
            self.flush_covariance();
        }
        let l_n = self.nav.q_nb * self.lever(lever_arm_b);
        self.nav.pos = antenna.offset_ned(&(-l_n));
        let mut clear = |base: usize, s: &Vector3<f64>| {
            for i in 0..3 {
                for j in 0..N {
                    self.p[(base + i, j)] = 0.0;
                    self.p[(j, base + i)] = 0.0;
                }
                self.p[(base + i, base + i)] = s[i] * s[i];
            }
        };
        clear(idx::POS, std_pos);
        if let Some((v, s)) = v_n {
            self.nav.v_n = *v;
            self.v_at_flush = *v;
            self.hist.clear();
            clear(idx::VEL, s);
        }
        self.apply_floors();
    }

    /// Moves the state `dt_s` back along its own motion (position by v·dt, velocity by a·dt, attitude
    /// by the body rate × dt): what the GNSS updates made the state at one IMU time describe, it
    /// describes `dt_s` later once the fixes are mapped `dt_s` later onto the IMU's time base (a latency
    /// estimate that grows). Without it every latency step in motion is a position jump of v·dt that
    /// the gate refuses.
    pub fn retard(&mut self, dt_s: f64) {
        if !dt_s.is_finite() || dt_s == 0.0 {
            return;
        }
        self.nav.pos = self.nav.pos.offset_ned(&(-self.nav.v_n * dt_s));
        let dv = -self.acc_n * dt_s;
        self.nav.v_n += dv;
        self.v_at_flush += dv;
        // The stored motion moves with the state.
        self.hist.retime(dt_s, self.nav.t_s);
        let omega = self.omega_ib_b();
        self.nav.q_nb *= quat_from_rotvec(&(-omega * dt_s));
        self.nav.q_nb.renormalize();
    }

    /// The fixes from now on land `step_s` later on the IMU's time base: the part of that the time-offset
    /// state had already found (the state's δt is a fix `δt` late; mapped `step_s` later it is
    /// `δt + step_s` late) moves out of that state, towards 0 and never past it; returns that part.
    /// The rest is the caller's to move the state by ([`Self::retard`]). Without it the state would
    /// keep the offset the mapping just removed, the fixes would be modelled twice as late, and the
    /// filter would unlearn it only through its turns (a minute of heading drift on RTK fixes).
    pub fn absorb_latency_step(&mut self, step_s: f64) -> f64 {
        if !(Self::HAS_CAL && step_s.is_finite()) {
            return 0.0;
        }
        let dt = self.err.gnss_dt_s;
        let a = if step_s < 0.0 {
            step_s.max(-dt.max(0.0))
        } else {
            step_s.min((-dt).max(0.0))
        };
        self.err.gnss_dt_s += a;
        a
    }

    /// Multiplies the whole covariance by `s` (≥ 1): the filter admits it was overconfident, keeping the
    /// correlations it learned (used on divergence, so that the next fix passes the gate).
    pub fn inflate_covariance(&mut self, s: f64) {
        if !(s.is_finite() && s >= 1.0) {
            return;
        }
        self.flush_covariance();
        self.p *= s;
        self.apply_floors();
    }

    /// Adds `var` to the diagonal of the 3-state block at `base` (e.g. after an IMU gap: the motion
    /// during the gap is unknown).
    pub fn add_block_variance(&mut self, base: usize, var: f64) {
        if !(var.is_finite() && var > 0.0) || base + 3 > N {
            return;
        }
        self.flush_covariance();
        for i in base..base + 3 {
            self.p[(i, i)] += var;
        }
        self.apply_floors();
    }

    /// Raises the variance of the 3-state block at `base` along the direction `u` to at least
    /// `var`, adding (var − uᵀ·P·u)·u·uᵀ to the block: positive semi-definite, so P stays a
    /// covariance, and the correlations are kept.
    pub fn floor_block_variance_along(&mut self, base: usize, u: &Vector3<f64>, var: f64) {
        let n = u.norm();
        if !(var.is_finite() && var > 0.0 && n > 0.0 && n.is_finite()) || base + 3 > N {
            return;
        }
        self.flush_covariance();
        let u = u / n;
        let block = self.p.fixed_view::<3, 3>(base, base).into_owned();
        let add = var - (u.transpose() * block * u)[(0, 0)];
        if add > 0.0 {
            let mut b = self.p.fixed_view_mut::<3, 3>(base, base);
            b += add * u * u.transpose();
            self.apply_floors();
        }
    }

    /// Replaces the heading by `yaw_rad` with variance `var_yaw`, rotating the rest of the attitude
    /// covariance consistently and removing the heading's correlations (it is new information).
    pub fn reset_heading(&mut self, yaw_rad: f64, var_yaw: f64) {
        if self.rts.is_some() {
            self.flush_covariance();
        }
        let (_, _, yaw_old) = crate::nav::rotation::euler_from_quat(&self.nav.q_nb);
        let dpsi = crate::nav::rotation::wrap_pi(yaw_rad - yaw_old);
        let rz = crate::nav::rotation::rot_z(dpsi);
        self.nav.q_nb = nalgebra::UnitQuaternion::from_rotation_matrix(
            &nalgebra::Rotation3::from_matrix_unchecked(rz),
        ) * self.nav.q_nb;
        // The NED-frame errors of position/velocity do not rotate; the attitude error does:
        // φ_new = Rz·φ_old for the tilt part, and the heading part is replaced.
        let mut t = SMatrix::<f64, N, N>::identity();
        t.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT).copy_from(&rz);
        let mut p = t * self.p * t.transpose();
        let d = idx::ATT + 2;
        for i in 0..N {
            p[(d, i)] = 0.0;
            p[(i, d)] = 0.0;
        }
        p[(d, d)] = var_yaw;
        symmetrize(&mut p);
        self.p = p;
        self.apply_floors();
    }
}
