//! Rauch–Tung–Striebel smoothing of the error-state filter, for post-processing (`navfuse post`).
//!
//! **Why RTS over the error state.** The forward filter already linearizes about its nominal state at
//! every covariance epoch; the backward pass needs only what it stored there (the transition Φ, the
//! covariance before and after each epoch's updates, and the nominal before and after them), not a
//! second filter run backwards in time with reversed mechanization (the forward/backward combination
//! needs its own alignment at the flight's end and a second mechanization). Frames as in the filter:
//! δx = [δp NED [m], δv NED [m/s], φ NED [rad], δb_g, δb_a (body), (scale factors)].
//!
//! **What is stored.** An epoch is a covariance propagation. Epochs at which nothing changed the
//! state or covariance afterwards (no update, no reset) are merged into the next, their transitions
//! multiplied, up to `max_segment_s`, so that the record holds about one epoch per GNSS fix plus one
//! per `max_segment_s` in outages: 3 covariance matrices and 2 nominal states per epoch (≈ 5.6 kB with
//! 15 states; 4 Hz GNSS: 80 MB per hour of flight).
//!
//! **Backward pass.** With the forward covariance P⁺_j after epoch j's updates, Φ_{j+1} and P⁻_{j+1}
//! before epoch j+1's, and Δ_{j+1} the correction epoch j+1's updates applied to the nominal (the
//! nominal after them ⊖ before, so resets and heading resets are carried too):
//!   δx⁻_{j+1} = δx⁺_{j+1} + Δ_{j+1},   C_j = P⁺_j Φᵀ_{j+1} (P⁻_{j+1})⁻¹,
//!   δx⁺_j = C_j δx⁻_{j+1},   P^s_j = P⁺_j + C_j (P^s_{j+1} − P⁻_{j+1}) Cᵀ_j,
//! from δx⁺ = 0, P^s = P⁺ at the last epoch. δx⁺_j is the smoothed error of the nominal after epoch
//! j's updates; between epochs it is interpolated linearly (a solution between two epochs is that
//! nominal mechanized forward; the error of a mechanization drifts smoothly over one segment).

use super::eskf::{SensorErrors, idx};
use super::mech::NavState;
use super::rotation::rotvec_from_quat;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nominal {
    pub nav: NavState,
    pub err: SensorErrors,
}

#[derive(Debug, Clone)]
struct Epoch<const N: usize> {
    /// Filter IMU step at which the epoch was taken.
    step: u64,
    t_s: f64,
    /// Transition from the previous epoch's post state.
    phi: SMatrix<f64, N, N>,
    p_pred: SMatrix<f64, N, N>,
    nom_pred: Nominal,
    p_post: Option<SMatrix<f64, N, N>>,
    nom_post: Option<Nominal>,
}

/// Collects what the backward pass needs while the filter runs forward.
#[derive(Debug, Clone)]
pub struct RtsRecorder<const N: usize> {
    epochs: Chunked<Epoch<N>>,
    steps: u64,
    merge_next: bool,
    max_segment_s: f64,
}

/// The smoothed correction at one epoch, first 15 states (scale factors are not output).
#[derive(Debug, Clone, Copy)]
pub struct SmoothedEpoch {
    pub step: u64,
    pub t_s: f64,
    /// Relative to the nominal before / after this epoch's updates.
    pub dx_minus: [f64; 15],
    pub dx_plus: [f64; 15],
    /// The nominal position after the updates (to tell whether a solution is the pre- or post-update one).
    pub pos_post: [f64; 3],
    /// √diag of the smoothed covariance, and its attitude block.
    pub std: [f64; 15],
    pub p_att: Matrix3<f64>,
}

/// One filter run's smoothed epochs (a re-initialization starts a new run).
#[derive(Debug, Clone, Default)]
pub struct SmoothedRun {
    pub run: u32,
    pub epochs: Vec<SmoothedEpoch>,
}

/// Epochs per chunk of the record (≈ 1.5 MB with 16 states).
const CHUNK: usize = 256;

/// A growing sequence stored in fixed chunks: pushing never moves what is stored (a `Vec` of
/// 6 kB epochs copies the whole record at each doubling and briefly holds it twice).
#[derive(Debug, Clone)]
struct Chunked<T> {
    chunks: Vec<Vec<T>>,
    len: usize,
}

impl<T> Chunked<T> {
    fn with_first(x: T) -> Self {
        let mut c = Vec::with_capacity(CHUNK);
        c.push(x);
        Chunked {
            chunks: vec![c],
            len: 1,
        }
    }
    fn len(&self) -> usize {
        self.len
    }
    fn push(&mut self, x: T) {
        match self.chunks.last_mut() {
            Some(c) if c.len() < CHUNK => c.push(x),
            _ => {
                let mut c = Vec::with_capacity(CHUNK);
                c.push(x);
                self.chunks.push(c);
            }
        }
        self.len += 1;
    }
    fn last(&self) -> Option<&T> {
        self.chunks.last().and_then(|c| c.last())
    }
    fn last_mut(&mut self) -> Option<&mut T> {
        self.chunks.last_mut().and_then(|c| c.last_mut())
    }
}

impl<T> std::ops::Index<usize> for Chunked<T> {
    type Output = T;
    fn index(&self, i: usize) -> &T {
        &self.chunks[i / CHUNK][i % CHUNK]
    }
}

fn boxminus<const N: usize>(a: &Nominal, b: &Nominal) -> SVector<f64, N> {
    let mut d = SVector::<f64, N>::zeros();
    let e = super::mech::EarthAt::new(&b.nav.pos);
    d[0] = (a.nav.pos.lat_rad - b.nav.pos.lat_rad) * e.rm_h;
    d[1] = (a.nav.pos.lon_rad - b.nav.pos.lon_rad) * e.rn_h * e.cos_lat;
    d[2] = -(a.nav.pos.alt_m - b.nav.pos.alt_m);
    let dv = a.nav.v_n - b.nav.v_n;
    let phi = rotvec_from_quat(&(a.nav.q_nb * b.nav.q_nb.inverse()));
    let dbg = a.err.bg_b - b.err.bg_b;
    let dba = a.err.ba_b - b.err.ba_b;
    for i in 0..3 {
        d[3 + i] = dv[i];
        d[6 + i] = phi[i];
        d[9 + i] = dbg[i];
        d[12 + i] = dba[i];
        if idx::has_scale(N) {
            d[15 + i] = a.err.sg_b[i] - b.err.sg_b[i];
            d[18 + i] = a.err.sa_b[i] - b.err.sa_b[i];
        }
        if idx::has_lever(N) {
            d[idx::cal(N) + 1 + i] = a.err.dlever_b[i] - b.err.dlever_b[i];
        }
    }
    if idx::has_cal(N) {
        d[idx::cal(N)] = a.err.gnss_dt_s - b.err.gnss_dt_s;
    }
    d
}

impl<const N: usize> RtsRecorder<N> {
    /// Starts at the filter's initial state.
    pub fn new(nom: Nominal, p: &SMatrix<f64, N, N>, max_segment_s: f64) -> Self {
        RtsRecorder {
            epochs: Chunked::with_first(Epoch {
                step: 0,
                t_s: nom.nav.t_s,
                phi: SMatrix::identity(),
                p_pred: *p,
                nom_pred: nom,
                p_post: Some(*p),
                nom_post: Some(nom),
            }),
            steps: 0,
            merge_next: false,
            max_segment_s,
        }
    }

    /// IMU steps since recording started.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    fn close(&mut self, nom: Nominal, p: &SMatrix<f64, N, N>) -> bool {
        let n = self.epochs.len();
        let Some(last) = self.epochs.last_mut() else {
            return false;
        };
        if last.p_post.is_some() {
            return false;
        }
        last.p_post = Some(*p);
        last.nom_post = Some(nom);
        // Nothing happened at this epoch: the next propagation may extend its segment.
        let clean = nom == last.nom_pred && *p == last.p_pred;
        let start = if n >= 2 {
            self.epochs[n - 2].t_s
        } else {
            f64::NEG_INFINITY
        };
        let last = &self.epochs[n - 1];
        n >= 2 && clean && last.t_s - start < self.max_segment_s
    }

    /// Before an IMU step's mechanization, with the state and covariance as the updates left them.
    pub fn on_step(&mut self, nom: Nominal, p: &SMatrix<f64, N, N>) {
        if self.close(nom, p) {
            self.merge_next = true;
        }
        self.steps += 1;
    }

    /// After a covariance propagation by `phi`.
    pub fn on_propagate(&mut self, phi: &SMatrix<f64, N, N>, p: &SMatrix<f64, N, N>, nom: Nominal) {
        if self.merge_next {
            self.merge_next = false;
            if let Some(last) = self.epochs.last_mut() {
                last.phi = phi * last.phi;
                last.p_pred = *p;
                last.nom_pred = nom;
                last.p_post = None;
                last.nom_post = None;
                last.step = self.steps;
                last.t_s = nom.nav.t_s;
                return;
            }
        }
        // An epoch still open (two propagations without an IMU step between: a flush): close it as is.
        if let Some(last) = self.epochs.last() {
            if last.p_post.is_none() {
                let (n, q) = (last.nom_pred, last.p_pred);
                self.close(n, &q);
            }
        }
        self.epochs.push(Epoch {
            step: self.steps,
            t_s: nom.nav.t_s,
            phi: *phi,
            p_pred: *p,
            nom_pred: nom,
            p_post: None,
            nom_post: None,
        });
    }

    /// The backward pass, with the filter's final state closing the last epoch.
    pub fn smooth(mut self, run: u32, nom: Nominal, p: &SMatrix<f64, N, N>) -> SmoothedRun {
        self.close(nom, p);
        let m = self.epochs.len();
        let mut out = Vec::with_capacity(m);
        if m == 0 {
            return SmoothedRun { run, epochs: out };
        }
        let post = |e: &Epoch<N>| {
            (
                e.p_post.unwrap_or(e.p_pred),
                e.nom_post.unwrap_or(e.nom_pred),
            )
        };
        let mut x_plus = SVector::<f64, N>::zeros();
        let mut p_s = post(&self.epochs[m - 1]).0;
        let first15 = |v: &SVector<f64, N>| -> [f64; 15] { std::array::from_fn(|i| v[i]) };
        let emit = |e: &Epoch<N>,
                    x_minus: &SVector<f64, N>,
                    x_plus: &SVector<f64, N>,
                    p_s: &SMatrix<f64, N, N>| {
            let nom = e.nom_post.unwrap_or(e.nom_pred);
            SmoothedEpoch {
                step: e.step,
                t_s: e.t_s,
                dx_minus: first15(x_minus),
                dx_plus: first15(x_plus),
                pos_post: [nom.nav.pos.lat_rad, nom.nav.pos.lon_rad, nom.nav.pos.alt_m],
                std: std::array::from_fn(|i| p_s[(i, i)].max(0.0).sqrt()),
                p_att: p_s.fixed_view::<3, 3>(6, 6).into_owned(),
            }
        };
        for j in (0..m).rev() {
            let e = &self.epochs[j];
            let (_, nom_post) = post(e);
            let delta = boxminus::<N>(&nom_post, &e.nom_pred);
            let x_minus = x_plus + delta;
            out.push(emit(e, &x_minus, &x_plus, &p_s));
            if j == 0 {
                break;
            }
            let (p_prev, _) = post(&self.epochs[j - 1]);
            // C = P⁺_{j−1} Φᵀ (P⁻_j)⁻¹, through a Cholesky solve: (P⁻_j) Cᵀ = Φ P⁺_{j−1}.
            let rhs = e.phi * p_prev;
            let ct = match e.p_pred.cholesky() {
                Some(ch) => ch.solve(&rhs),
                None => match e.p_pred.try_inverse() {
                    Some(inv) => inv * rhs,
                    None => SMatrix::zeros(),
                },
            };
            let c = ct.transpose();
            let xp = c * x_minus;
            let ps = p_prev + c * (p_s - e.p_pred) * c.transpose();
            if !(xp.iter().all(|v| v.is_finite()) && ps.iter().all(|v| v.is_finite())) {
                // Numerically lost: keep the forward estimate before this point.
                x_plus = SVector::zeros();
                p_s = p_prev;
                continue;
            }
            x_plus = xp;
            p_s = 0.5 * (ps + ps.transpose());
        }
        out.reverse();
        SmoothedRun { run, epochs: out }
    }
}

/// The smoothed correction of a forward solution at filter step `step` with position `pos`:
/// (δx, σ, attitude covariance) interpolated between the epochs around it.
pub fn correction_at(
    run: &SmoothedRun,
    step: u64,
    pos: [f64; 3],
) -> Option<([f64; 15], [f64; 15], Matrix3<f64>)> {
    let e = &run.epochs;
    let k = e.partition_point(|x| x.step < step);
    if k < e.len() && e[k].step == step {
        // At an epoch: the solution is either the state before its updates or after.
        let x = &e[k];
        let dx = if pos == x.pos_post {
            x.dx_plus
        } else {
            x.dx_minus
        };
        return Some((dx, x.std, x.p_att));
    }
    if k == 0 || k >= e.len() {
        return None;
    }
    let (a, b) = (&e[k - 1], &e[k]);
    let w = (step - a.step) as f64 / (b.step - a.step).max(1) as f64;
    let lerp = |x: &[f64; 15], y: &[f64; 15]| -> [f64; 15] {
        std::array::from_fn(|i| x[i] + w * (y[i] - x[i]))
    };
    Some((
        lerp(&a.dx_plus, &b.dx_minus),
        lerp(&a.std, &b.std),
        a.p_att + (b.p_att - a.p_att) * w,
    ))
}

/// Applies a smoothed error δx to a nominal (the filter's injection).
pub fn apply(
    pos: &super::earth::Geodetic,
    v_n: &Vector3<f64>,
    q_nb: &nalgebra::UnitQuaternion<f64>,
    dx: &[f64; 15],
) -> (
    super::earth::Geodetic,
    Vector3<f64>,
    nalgebra::UnitQuaternion<f64>,
) {
    let e = super::mech::EarthAt::new(pos);
    let p = super::earth::Geodetic {
        lat_rad: pos.lat_rad + dx[0] / e.rm_h,
        lon_rad: pos.lon_rad + dx[1] / (e.rn_h * e.cos_lat),
        alt_m: pos.alt_m - dx[2],
    };
    let v = v_n + Vector3::new(dx[3], dx[4], dx[5]);
    let q = super::rotation::quat_from_rotvec(&Vector3::new(dx[6], dx[7], dx[8])) * q_nb;
    (p, v, q)
}
