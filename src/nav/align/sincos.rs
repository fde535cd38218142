//! The seed study's large-heading filter (the "LargeHeading" example of the instk.org toolkit), kept as
//! the baseline that the GSF is evaluated against.
//!
//! The INS runs in a local-level frame `g` that is NED turned about the vertical by an unknown azimuth
//! α (`x_n = Rz(α)·x_g`); velocity and attitude live in `g`, the position is geodetic. α is carried as
//! the unit vector (sin α, cos α):
//! - **coarse** (17 states): position, velocity (g), attitude (g), gyro bias, accelerometer bias,
//!   δsin α, δcos α — corrected additively and renormalized, as the seed did;
//! - **fine** (16 states): one heading error δα, once σ_α < `fine_below_deg`;
//! - **small angle**: once σ_α < `small_angle_below_deg` the state is rotated into NED and handed to
//!   the standard 15-state filter with its covariance re-projected through the Jacobian of the change
//!   of variables (φ_n = Rz(α)·φ_g + δα·ẑ, δv_n = Rz(α)·δv_g + δα·(ẑ × v_n)).
//!
//! The seed's public copy had both thresholds at 0°, so it never left coarse mode; here they are real
//! (defaults 15° and 3°). The seed fused GNSS position only; velocity can be added (`use_velocity`).
//! The Earth-rate coupling of α (about 7e−5 rad/s) is neglected, as the error states of a heading
//! offset; errors are true − estimate.

use crate::nav::earth::Geodetic;
use crate::nav::eskf::{
    InitialSigma, Markov, MeasKind, ProcessModel, SensorErrors, UpdateReport, error_dynamics, idx,
    kalman_gain_step, symmetrize,
};
use crate::nav::mech::{EarthAt, ImuIncrement, NavState, mechanize};
use crate::nav::rotation::{heading_of, quat_from_rotvec, rot_z, skew, wrap_pi};
use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SinCosConfig {
    /// Coarse → fine when σ_α falls below this [deg].
    pub fine_below_deg: f64,
    /// Fine → the small-angle filter when σ_α falls below this [deg].
    pub small_angle_below_deg: f64,
    /// Also fuse GNSS velocity (the seed fused position only).
    pub use_velocity: bool,
    /// Initial σ of sin α and cos α (the seed's 2).
    pub initial_sc_sigma: f64,
}

impl Default for SinCosConfig {
    fn default() -> Self {
        SinCosConfig {
            fine_below_deg: 15.0,
            small_angle_below_deg: 3.0,
            use_velocity: false,
            initial_sc_sigma: 2.0,
        }
    }
}

const N17: usize = 17;
const N16: usize = 16;
/// Index of the heading states after the 15 standard ones.
const H0: usize = 15;

#[derive(Debug, Clone)]
enum Cov {
    /// (δsin α, δcos α) at 15, 16.
    Coarse(Box<SMatrix<f64, N17, N17>>),
    /// δα at 15.
    Fine(Box<SMatrix<f64, N16, N16>>),
}

/// What the small-angle filter starts from.
#[derive(Debug, Clone)]
pub struct SmallAngleStart {
    pub nav: NavState,
    pub err: SensorErrors,
    pub p15: SMatrix<f64, 15, 15>,
}

/// The large-heading aligner.
#[derive(Debug, Clone)]
pub struct SinCosAligner {
    cfg: SinCosConfig,
    /// Position, velocity in g, attitude body → g.
    nav_g: NavState,
    s: f64,
    c: f64,
    err: SensorErrors,
    cov: Cov,
    model: ProcessModel,
    prev: ImuIncrement,
    acc_dtheta: Vector3<f64>,
    acc_dvel: Vector3<f64>,
    acc_t: f64,
    cov_interval_s: f64,
    gate: f64,
}

impl SinCosAligner {
    /// Starts from a levelled attitude `q_level` (its heading defines the g frame), a position and
    /// velocity (NED), and a first guess of the heading `alpha0_rad`.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        cfg: SinCosConfig,
        t_s: f64,
        pos: Geodetic,
        v_n: Vector3<f64>,
        q_level: &UnitQuaternion<f64>,
        alpha0_rad: f64,
        err: SensorErrors,
        sigma: &InitialSigma,
        model: ProcessModel,
        cov_interval_s: f64,
        gate: f64,
    ) -> Self {
        // The g frame is the one in which the levelled attitude has heading 0; α is its azimuth.
        let c_nb0 = q_level.to_rotation_matrix().into_inner();
        let psi0 = heading_of(&c_nb0);
        let c_gb = rot_z(-psi0) * c_nb0;
        let alpha = alpha0_rad;
        let c_gn = rot_z(-alpha);
        let mut p = SMatrix::<f64, N17, N17>::zeros();
        for i in 0..3 {
            p[(idx::POS + i, idx::POS + i)] = sigma.pos_ned_m[i].powi(2);
            p[(idx::VEL + i, idx::VEL + i)] = sigma.vel_ned_mps[i].powi(2);
            p[(idx::BG + i, idx::BG + i)] = sigma.gyro_bias[i].powi(2);
            p[(idx::BA + i, idx::BA + i)] = sigma.accel_bias[i].powi(2);
        }
        // Tilt uncertainty only: the heading in g is 0 by definition; α carries the unknown.
        p[(idx::ATT, idx::ATT)] = sigma.att_rad.x.powi(2);
        p[(idx::ATT + 1, idx::ATT + 1)] = sigma.att_rad.y.powi(2);
        p[(idx::ATT + 2, idx::ATT + 2)] = 1e-10;
        p[(H0, H0)] = cfg.initial_sc_sigma.powi(2);
        p[(H0 + 1, H0 + 1)] = cfg.initial_sc_sigma.powi(2);
        SinCosAligner {
            cfg,
            nav_g: NavState {
                t_s,
                pos,
                v_n: c_gn * v_n,
                q_nb: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(c_gb)),
            },
            s: alpha.sin(),
            c: alpha.cos(),
            err,
            cov: Cov::Coarse(Box::new(p)),
            model,
            prev: ImuIncrement::default(),
            acc_dtheta: Vector3::zeros(),
            acc_dvel: Vector3::zeros(),
            acc_t: 0.0,
            cov_interval_s,
            gate,
        }
    }

    fn alpha(&self) -> f64 {
        self.s.atan2(self.c)
    }

    fn c_ng(&self) -> Matrix3<f64> {
        rot_z(self.alpha())
    }

    /// The NED state this aligner stands for.
    pub fn nav_ned(&self) -> NavState {
        let r = self.c_ng();
        NavState {
            t_s: self.nav_g.t_s,
            pos: self.nav_g.pos,
            v_n: r * self.nav_g.v_n,
            q_nb: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
                * self.nav_g.q_nb,
        }
    }

    pub fn sensor(&self) -> &SensorErrors {
        &self.err
    }

    /// σ of α [rad].
    pub fn alpha_std(&self) -> f64 {
        match &self.cov {
            Cov::Coarse(p) => {
                let j = [self.c, -self.s];
                let v = j[0] * j[0] * p[(H0, H0)]
                    + 2.0 * j[0] * j[1] * p[(H0, H0 + 1)]
                    + j[1] * j[1] * p[(H0 + 1, H0 + 1)];
                v.max(0.0).sqrt()
            }
            Cov::Fine(p) => p[(H0, H0)].max(0.0).sqrt(),
        }
    }

    /// σ of the published yaw [rad]: the heading error in g plus α.
    pub fn yaw_std(&self) -> f64 {
        let att = match &self.cov {
            Cov::Coarse(p) => p[(idx::ATT + 2, idx::ATT + 2)],
            Cov::Fine(p) => p[(idx::ATT + 2, idx::ATT + 2)],
        };
        (att.max(0.0) + self.alpha_std().powi(2)).sqrt()
    }

    /// σ of the NED position [m].
    pub fn pos_std(&self) -> Vector3<f64> {
        let d = |i| match &self.cov {
            Cov::Coarse(p) => p[(i, i)],
            Cov::Fine(p) => p[(i, i)],
        };
        Vector3::new(d(0), d(1), d(2)).map(|v: f64| v.max(0.0).sqrt())
    }

    pub fn is_coarse(&self) -> bool {
        matches!(self.cov, Cov::Coarse(_))
    }

    /// Propagates over one raw increment.
    pub fn predict(&mut self, raw: &ImuIncrement) {
        let inc = self.err.correct(raw);
        // Mechanize in NED with the current α and rotate back: for a frame turned by a constant
        // azimuth this is the g-frame mechanization.
        let ned = self.nav_ned();
        let next = mechanize(&ned, &self.prev, &inc);
        let r = self.c_ng().transpose();
        self.nav_g = NavState {
            t_s: next.t_s,
            pos: next.pos,
            v_n: r * next.v_n,
            q_nb: UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
                * next.q_nb,
        };
        self.prev = inc;
        self.acc_dtheta += inc.dtheta_b;
        self.acc_dvel += inc.dvel_b;
        self.acc_t += inc.dt_s;
        if self.acc_t >= self.cov_interval_s {
            self.flush();
        }
    }

    fn flush(&mut self) {
        let t = self.acc_t;
        if t <= 0.0 {
            return;
        }
        let omega = self.acc_dtheta / t;
        let f_b = self.acc_dvel / t;
        self.acc_dtheta = Vector3::zeros();
        self.acc_dvel = Vector3::zeros();
        self.acc_t = 0.0;
        let ned = self.nav_ned();
        let f15 = error_dynamics::<15>(&ned, &self.err, &omega, &f_b);
        // Into g: δv_n = C_ng δv_g, φ_n = C_ng φ_g.
        let c_ng = self.c_ng();
        let mut t15 = SMatrix::<f64, 15, 15>::identity();
        t15.fixed_view_mut::<3, 3>(idx::VEL, idx::VEL)
            .copy_from(&c_ng);
        t15.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT)
            .copy_from(&c_ng);
        let t15_inv = {
            let mut m = t15;
            m.fixed_view_mut::<3, 3>(idx::VEL, idx::VEL)
                .copy_from(&c_ng.transpose());
            m.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT)
                .copy_from(&c_ng.transpose());
            m
        };
        let fg = t15_inv * f15 * t15;
        let v_g = self.nav_g.v_n;
        let c_gb = self.nav_g.q_nb.to_rotation_matrix().into_inner();
        let q_v = c_gb * Matrix3::from_diagonal(&self.model.q_accel) * c_gb.transpose() * t;
        let q_a = c_gb * Matrix3::from_diagonal(&self.model.q_gyro) * c_gb.transpose() * t;
        let model = self.model;
        match &mut self.cov {
            Cov::Coarse(p) => {
                let mut f = SMatrix::<f64, N17, N17>::zeros();
                f.fixed_view_mut::<15, 15>(0, 0).copy_from(&fg);
                // ∂(C_ng v_g)/∂(s, c)
                f[(0, H0)] = -v_g.y;
                f[(1, H0)] = v_g.x;
                f[(0, H0 + 1)] = v_g.x;
                f[(1, H0 + 1)] = v_g.y;
                propagate(p, &f, t, &model, &q_v, &q_a);
            }
            Cov::Fine(p) => {
                let mut f = SMatrix::<f64, N16, N16>::zeros();
                f.fixed_view_mut::<15, 15>(0, 0).copy_from(&fg);
                let v_n = c_ng * v_g;
                f[(0, H0)] = -v_n.y;
                f[(1, H0)] = v_n.x;
                propagate(p, &f, t, &model, &q_v, &q_a);
            }
        }
    }

    /// GNSS antenna position (and velocity when configured) update. Returns the reports.
    pub fn update(
        &mut self,
        pos: Option<&Geodetic>,
        std_pos: &Vector3<f64>,
        vel: Option<(&Vector3<f64>, &Vector3<f64>)>,
        lever_arm_b: &Vector3<f64>,
    ) -> Vec<UpdateReport> {
        self.flush();
        let mut out = Vec::new();
        let t_s = self.nav_g.t_s;
        if let Some(p) = pos {
            let c_ng = self.c_ng();
            let c_gb = self.nav_g.q_nb.to_rotation_matrix().into_inner();
            let l_g = c_gb * lever_arm_b;
            let l_n = c_ng * l_g;
            let y = p.ned_from(&self.nav_g.pos) - l_n;
            let r = Matrix3::from_diagonal(&std_pos.component_mul(std_pos));
            let mut h = SMatrix::<f64, 3, 15>::zeros();
            h.fixed_view_mut::<3, 3>(0, idx::POS)
                .copy_from(&Matrix3::identity());
            h.fixed_view_mut::<3, 3>(0, idx::ATT)
                .copy_from(&(-skew(&l_n) * c_ng));
            // ∂(Rz(α)·l_g)/∂(s, c) and ∂/∂α = ẑ × l_n.
            let h_sc = [[-l_g.y, l_g.x], [l_g.x, l_g.y], [0.0, 0.0]];
            let h_a = [-l_n.y, l_n.x, 0.0];
            out.push(self.apply(MeasKind::GnssPosition, t_s, &y, &h, h_sc, h_a, &r));
        }
        if self.cfg.use_velocity {
            if let Some((v, sv)) = vel {
                let c_ng = self.c_ng();
                let v_g = self.nav_g.v_n;
                let v_n = c_ng * v_g;
                let y = v - v_n;
                let r = Matrix3::from_diagonal(&sv.component_mul(sv));
                let mut h = SMatrix::<f64, 3, 15>::zeros();
                h.fixed_view_mut::<3, 3>(0, idx::VEL).copy_from(&c_ng);
                let h_sc = [[-v_g.y, v_g.x], [v_g.x, v_g.y], [0.0, 0.0]];
                let h_a = [-v_n.y, v_n.x, 0.0];
                out.push(self.apply(MeasKind::GnssVelocity, t_s, &y, &h, h_sc, h_a, &r));
            }
        }
        self.maybe_switch_to_fine();
        out
    }

    #[allow(clippy::too_many_arguments)]
    fn apply(
        &mut self,
        kind: MeasKind,
        t_s: f64,
        y: &Vector3<f64>,
        h15: &SMatrix<f64, 3, 15>,
        h_sc: [[f64; 2]; 3],
        h_alpha: [f64; 3],
        r: &Matrix3<f64>,
    ) -> UpdateReport {
        match &mut self.cov {
            Cov::Coarse(p) => {
                let mut h = SMatrix::<f64, 3, N17>::zeros();
                h.fixed_view_mut::<3, 15>(0, 0).copy_from(h15);
                for i in 0..3 {
                    h[(i, H0)] = h_sc[i][0];
                    h[(i, H0 + 1)] = h_sc[i][1];
                }
                match kalman_gain_step(kind, t_s, p, y, &h, r, self.gate) {
                    Ok((dx, p_new, mut rep)) => {
                        **p = p_new;
                        self.inject15(&dx.fixed_rows::<15>(0).into_owned());
                        // Additive correction of (sin α, cos α), then back onto the unit circle.
                        let (s, c) = (self.s + dx[H0], self.c + dx[H0 + 1]);
                        let n = (s * s + c * c).sqrt();
                        if n > 1e-9 && n.is_finite() {
                            self.s = s / n;
                            self.c = c / n;
                        }
                        rep.accepted = true;
                        rep
                    }
                    Err(rep) => rep,
                }
            }
            Cov::Fine(p) => {
                let mut h = SMatrix::<f64, 3, N16>::zeros();
                h.fixed_view_mut::<3, 15>(0, 0).copy_from(h15);
                for i in 0..3 {
                    h[(i, H0)] = h_alpha[i];
                }
                match kalman_gain_step(kind, t_s, p, y, &h, r, self.gate) {
                    Ok((dx, p_new, mut rep)) => {
                        **p = p_new;
                        let a = wrap_pi(self.alpha() + dx[H0]);
                        self.s = a.sin();
                        self.c = a.cos();
                        self.inject15(&dx.fixed_rows::<15>(0).into_owned());
                        rep.accepted = true;
                        rep
                    }
                    Err(rep) => rep,
                }
            }
        }
    }

    fn inject15(&mut self, dx: &SVector<f64, 15>) {
        let e = EarthAt::new(&self.nav_g.pos);
        let nav = &mut self.nav_g;
        nav.pos.lat_rad += dx[idx::POS] / e.rm_h;
        nav.pos.lon_rad += dx[idx::POS + 1] / (e.rn_h * e.cos_lat);
        nav.pos.alt_m -= dx[idx::POS + 2];
        nav.v_n += dx.fixed_rows::<3>(idx::VEL);
        let phi: Vector3<f64> = dx.fixed_rows::<3>(idx::ATT).into();
        nav.q_nb = quat_from_rotvec(&phi) * nav.q_nb;
        nav.q_nb.renormalize();
        self.err.bg_b += dx.fixed_rows::<3>(idx::BG);
        self.err.ba_b += dx.fixed_rows::<3>(idx::BA);
    }

    fn maybe_switch_to_fine(&mut self) {
        if let Cov::Coarse(p) = &self.cov {
            if self.alpha_std() < self.cfg.fine_below_deg.to_radians() {
                // δα = cos α·δs − sin α·δc
                let mut m = SMatrix::<f64, N16, N17>::zeros();
                for i in 0..15 {
                    m[(i, i)] = 1.0;
                }
                m[(H0, H0)] = self.c;
                m[(H0, H0 + 1)] = -self.s;
                let mut pf = m * **p * m.transpose();
                symmetrize(&mut pf);
                self.cov = Cov::Fine(Box::new(pf));
            }
        }
    }

    /// When σ_α is small enough: the NED state and its 15-state covariance for the small-angle filter.
    pub fn small_angle_start(&self) -> Option<SmallAngleStart> {
        let Cov::Fine(p) = &self.cov else { return None };
        if self.alpha_std() >= self.cfg.small_angle_below_deg.to_radians() {
            return None;
        }
        let nav = self.nav_ned();
        let c_ng = self.c_ng();
        let mut m = SMatrix::<f64, 15, N16>::zeros();
        for i in [0, 1, 2, 9, 10, 11, 12, 13, 14] {
            m[(i, i)] = 1.0;
        }
        m.fixed_view_mut::<3, 3>(idx::VEL, idx::VEL)
            .copy_from(&c_ng);
        m.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT)
            .copy_from(&c_ng);
        // δv_n += δα·(ẑ × v_n), φ_n += δα·ẑ
        m[(idx::VEL, H0)] = -nav.v_n.y;
        m[(idx::VEL + 1, H0)] = nav.v_n.x;
        m[(idx::ATT + 2, H0)] = 1.0;
        let mut p15 = m * **p * m.transpose();
        symmetrize(&mut p15);
        Some(SmallAngleStart {
            nav,
            err: self.err,
            p15,
        })
    }
}

fn propagate<const N: usize>(
    p: &mut SMatrix<f64, N, N>,
    f_cont: &SMatrix<f64, N, N>,
    t: f64,
    model: &ProcessModel,
    q_v: &Matrix3<f64>,
    q_a: &Matrix3<f64>,
) {
    let mut phi = SMatrix::<f64, N, N>::identity() + f_cont * t;
    let mut qd = SVector::<f64, N>::zeros();
    let mut markov = |base: usize, m: &Markov| {
        let (a, q) = m.discrete(t);
        for i in 0..3 {
            phi[(base + i, base + i)] = a;
            qd[base + i] = q;
        }
    };
    markov(idx::BG, &model.gyro_bias);
    markov(idx::BA, &model.accel_bias);
    let mut pn = phi * *p * phi.transpose();
    for i in 0..N {
        pn[(i, i)] += qd[i];
    }
    let mut b = pn.fixed_view_mut::<3, 3>(idx::VEL, idx::VEL);
    b += q_v;
    let mut b = pn.fixed_view_mut::<3, 3>(idx::ATT, idx::ATT);
    b += q_a;
    symmetrize(&mut pn);
    if pn.iter().all(|v| v.is_finite()) {
        *p = pn;
    }
}
