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
//! 15 states; 4 Hz GNSS: 80 MB per hour of flight). The record grows in chunks of [`CHUNK`] epochs;
//! given an [`EpochStore`] (`navfuse post`: a scratch file) all but the last two chunks go there,
//! postcard-encoded, and come back one at a time, last first, for the backward pass — memory then
//! stays flat over the flight, and the smoothed run is the same to the bit.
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

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Nominal {
    pub nav: NavState,
    pub err: SensorErrors,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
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
#[derive(Debug, Clone, Copy, PartialEq)]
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
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SmoothedRun {
    pub run: u32,
    pub epochs: Vec<SmoothedEpoch>,
}

/// Epochs per chunk of the record (≈ 1.5 MB with 16 states).
const CHUNK: usize = 256;

/// Where a recorder can keep the chunks of its record it no longer changes, instead of in memory
/// (`navfuse post` gives one that writes them to a scratch file, so that memory does not grow with
/// the flight). The core hands it bytes and takes them back; what it does with them is its own.
pub trait EpochStore: Send {
    /// Keeps one chunk (its encoding).
    fn put(&mut self, chunk: &[u8]);
    /// The last chunk kept and not yet taken back, into `buf`; false when none is left.
    fn pop(&mut self, buf: &mut Vec<u8>) -> bool;
    /// A chunk came back unreadable: the smoothed run is incomplete and must not be used.
    fn lost(&mut self, why: &str);
}

/// A store shared by the clones of a recorder (only one of them may go on recording).
#[derive(Clone)]
pub struct SharedStore(pub std::sync::Arc<std::sync::Mutex<Box<dyn EpochStore>>>);

impl std::fmt::Debug for SharedStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SharedStore")
    }
}

impl SharedStore {
    pub fn new(s: Box<dyn EpochStore>) -> Self {
        SharedStore(std::sync::Arc::new(std::sync::Mutex::new(s)))
    }
    fn with<R>(&self, f: impl FnOnce(&mut dyn EpochStore) -> R) -> Option<R> {
        self.0.lock().ok().map(|mut g| f(g.as_mut()))
    }
}

/// A growing sequence stored in fixed chunks: pushing never moves what is stored (a `Vec` of
/// 6 kB epochs copies the whole record at each doubling and briefly holds it twice). With a store,
/// all but the last two chunks live there.
#[derive(Debug, Clone)]
struct Chunked<T> {
    chunks: std::collections::VecDeque<Vec<T>>,
    len: usize,
    store: Option<SharedStore>,
    /// Chunks handed to the store.
    stored: usize,
}

impl<T: serde::Serialize + serde::de::DeserializeOwned> Chunked<T> {
    fn with_first(x: T, store: Option<SharedStore>) -> Self {
        let mut c = Vec::with_capacity(CHUNK);
        c.push(x);
        Chunked {
            chunks: std::collections::VecDeque::from([c]),
            len: 1,
            store,
            stored: 0,
        }
    }
    fn len(&self) -> usize {
        self.len
    }
    fn push(&mut self, x: T) {
        match self.chunks.back_mut() {
            Some(c) if c.len() < CHUNK => c.push(x),
            _ => {
                // The second-last element (the only older one the recorder reads) stays in memory.
                if let Some(store) = &self.store {
                    if self.chunks.len() >= 2 {
                        if let Some(old) = self.chunks.pop_front() {
                            let bytes = postcard::to_allocvec(&old).unwrap_or_default();
                            store.with(|s| s.put(&bytes));
                            self.stored += 1;
                        }
                    }
                }
                let mut c = Vec::with_capacity(CHUNK);
                c.push(x);
                self.chunks.push_back(c);
            }
        }
        self.len += 1;
    }
    fn last(&self) -> Option<&T> {
        self.chunks.back().and_then(|c| c.last())
    }
    fn last_mut(&mut self) -> Option<&mut T> {
        self.chunks.back_mut().and_then(|c| c.last_mut())
    }
    /// The element before the last.
    fn second_last(&self) -> Option<&T> {
        let back = self.chunks.back()?;
        match back.len() {
            0 => None,
            1 => self.chunks.iter().rev().nth(1).and_then(|c| c.last()),
            n => back.get(n - 2),
        }
    }
    /// Every element, last first (the stored chunks read back one at a time).
    fn into_rev(self) -> ChunkedRev<T> {
        ChunkedRev {
            mem: self.chunks,
            cur: Vec::new(),
            store: self.store,
            stored: self.stored,
            buf: Vec::new(),
        }
    }
}

struct ChunkedRev<T> {
    mem: std::collections::VecDeque<Vec<T>>,
    cur: Vec<T>,
    store: Option<SharedStore>,
    stored: usize,
    buf: Vec<u8>,
}

impl<T: serde::de::DeserializeOwned> Iterator for ChunkedRev<T> {
    type Item = T;
    fn next(&mut self) -> Option<T> {
        loop {
            if let Some(x) = self.cur.pop() {
                return Some(x);
            }
            if let Some(c) = self.mem.pop_back() {
                self.cur = c;
                continue;
            }
            if self.stored == 0 {
                return None;
            }
            self.stored -= 1;
            let store = self.store.as_ref()?;
            let buf = &mut self.buf;
            let chunk = store.with(|s| {
                if !s.pop(buf) {
                    s.lost("a chunk of the smoother's record is missing");
                    return None;
                }
                match postcard::from_bytes::<Vec<T>>(buf) {
                    Ok(c) => Some(c),
                    Err(e) => {
                        s.lost(&format!("a chunk of the smoother's record: {e}"));
                        None
                    }
                }
            });
            self.cur = chunk.flatten()?;
        }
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
    /// Starts at the filter's initial state; with a `store`, the record's older chunks go there.
    pub fn new(
        nom: Nominal,
        p: &SMatrix<f64, N, N>,
        max_segment_s: f64,
        store: Option<SharedStore>,
    ) -> Self {
        RtsRecorder {
            epochs: Chunked::with_first(
                Epoch {
                    step: 0,
                    t_s: nom.nav.t_s,
                    phi: SMatrix::identity(),
                    p_pred: *p,
                    nom_pred: nom,
                    p_post: Some(*p),
                    nom_post: Some(nom),
                },
                store,
            ),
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
        let t_last = last.t_s;
        let start = match self.epochs.second_last() {
            Some(e) if n >= 2 => e.t_s,
            _ => f64::NEG_INFINITY,
        };
        n >= 2 && clean && t_last - start < self.max_segment_s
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
        let mut out = Vec::with_capacity(self.epochs.len());
        let post = |e: &Epoch<N>| {
            (
                e.p_post.unwrap_or(e.p_pred),
                e.nom_post.unwrap_or(e.nom_pred),
            )
        };
        let mut rev = self.epochs.into_rev();
        let Some(mut e) = rev.next() else {
            return SmoothedRun { run, epochs: out };
        };
        let mut x_plus = SVector::<f64, N>::zeros();
        let mut p_s = post(&e).0;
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
        loop {
            let (_, nom_post) = post(&e);
            let delta = boxminus::<N>(&nom_post, &e.nom_pred);
            let x_minus = x_plus + delta;
            out.push(emit(&e, &x_minus, &x_plus, &p_s));
            let Some(prev) = rev.next() else {
                break;
            };
            let (p_prev, _) = post(&prev);
            // C = P⁺_{j−1} Φᵀ (P⁻_j)⁻¹, through a Cholesky solve: (P⁻_j) Cᵀ = Φ P⁺_{j−1}.
            let rhs = e.phi * p_prev;
            let c = match e.p_pred.cholesky() {
                Some(ch) => gain_from_cholesky(ch.l_dirty(), &rhs),
                None => match e.p_pred.try_inverse() {
                    Some(inv) => (inv * rhs).transpose(),
                    None => SMatrix::zeros(),
                },
            };
            let xp = c * x_minus;
            let ps = p_prev + c * (p_s - e.p_pred) * c.transpose();
            if !(xp.iter().all(|v| v.is_finite()) && ps.iter().all(|v| v.is_finite())) {
                // Numerically lost: keep the forward estimate before this point.
                x_plus = SVector::zeros();
                p_s = p_prev;
            } else {
                x_plus = xp;
                p_s = 0.5 * (ps + ps.transpose());
            }
            e = prev;
        }
        out.reverse();
        SmoothedRun { run, epochs: out }
    }
}

/// C = Rᵀ (L Lᵀ)⁻¹ from the Cholesky factor L of P⁻ (its lower triangle; the upper is not read) and
/// R = Φ P⁺ (so Rᵀ = P⁺ Φᵀ, P⁺ symmetric): C L = Y with Y Lᵀ = Rᵀ, each solved a column at a time
/// — whole columns of N, contiguous, as one vector operation each — where nalgebra's
/// `Cholesky::solve` runs N triangular solves of one column (5 µs of the backward pass's 14 per
/// epoch at N = 16).
fn gain_from_cholesky<const N: usize>(
    l: &SMatrix<f64, N, N>,
    r: &SMatrix<f64, N, N>,
) -> SMatrix<f64, N, N> {
    let mut y = r.transpose();
    // Y Lᵀ = Rᵀ: column i of Rᵀ is Σ_{k ≤ i} L[i,k] · Y[:,k].
    for i in 0..N {
        for k in 0..i {
            let lik = l[(i, k)];
            let (done, rest) = y.as_mut_slice().split_at_mut(i * N);
            let yk = &done[k * N..(k + 1) * N];
            for (a, b) in rest[..N].iter_mut().zip(yk) {
                *a -= lik * b;
            }
        }
        let d = l[(i, i)];
        y.column_mut(i).iter_mut().for_each(|a| *a /= d);
    }
    // C L = Y: column i of Y is Σ_{k ≥ i} L[k,i] · C[:,k].
    let mut c = y;
    for i in (0..N).rev() {
        for k in i + 1..N {
            let lki = l[(k, i)];
            let (head, tail) = c.as_mut_slice().split_at_mut((i + 1) * N);
            let ck = &tail[(k - i - 1) * N..(k - i) * N];
            for (a, b) in head[i * N..].iter_mut().zip(ck) {
                *a -= lki * b;
            }
        }
        let d = l[(i, i)];
        c.column_mut(i).iter_mut().for_each(|a| *a /= d);
    }
    c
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::flight::{engine_config_for_sim, imu_records};
    use crate::nav::Engine;
    use crate::nav::engine::StoreFactory;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::{Arc, Mutex};

    #[test]
    fn the_gain_from_the_cholesky_factor_is_nalgebra_s_solve() {
        // A symmetric positive definite P⁻ and a full R, as in the backward pass (N = 16).
        let a = SMatrix::<f64, 16, 16>::from_fn(|i, j| ((i * 7 + j * 3) % 11) as f64 * 0.1 - 0.4);
        let p = a * a.transpose() + SMatrix::<f64, 16, 16>::identity() * 0.5;
        let r = SMatrix::<f64, 16, 16>::from_fn(|i, j| ((i * 5 + j) % 13) as f64 * 0.05 - 0.3);
        let ch = p.cholesky().unwrap();
        let ours = gain_from_cholesky(ch.l_dirty(), &r);
        let theirs = ch.solve(&r).transpose();
        let err = (ours - theirs).abs().max() / theirs.abs().max();
        assert!(err < 1e-12, "{err}");
    }

    /// Keeps the chunks in memory; `corrupt` damages each one on the way back.
    struct MemStore {
        chunks: Vec<Vec<u8>>,
        puts: Arc<AtomicUsize>,
        lost: Arc<Mutex<Vec<String>>>,
        corrupt: bool,
    }

    impl EpochStore for MemStore {
        fn put(&mut self, chunk: &[u8]) {
            self.puts.fetch_add(1, Ordering::Relaxed);
            self.chunks.push(chunk.to_vec());
        }
        fn pop(&mut self, buf: &mut Vec<u8>) -> bool {
            let Some(mut c) = self.chunks.pop() else {
                return false;
            };
            if self.corrupt {
                c.truncate(c.len() / 2);
            }
            *buf = c;
            true
        }
        fn lost(&mut self, why: &str) {
            self.lost.lock().unwrap().push(why.to_string());
        }
    }

    /// The s-turns flight through a smoothing engine, with the given store factory.
    fn smoothed(store: Option<StoreFactory>) -> Vec<SmoothedRun> {
        let sc = crate::sim::Scenario::builtin("s-turns").unwrap();
        let f = sc.fly(1).unwrap();
        let spec = crate::nav::imu_spec::ImuSpec::mems_mid_grade();
        let mut cfg = engine_config_for_sim(&f.traj, &spec, &sc.gnss, sc.still_s, 5.0, 1);
        cfg.smoother = true;
        let mut engine = Engine::new(cfg);
        if let Some(s) = store {
            engine.set_smoother_store(s);
        }
        let opts = crate::replay::ReplayOptions {
            gnss_lead_s: 0.5,
            ..Default::default()
        };
        crate::replay::run(
            &mut engine,
            imu_records(f.traj.truth[0].t_s, &f.imu).map(Ok),
            f.gnss.iter().copied().map(Ok),
            &opts,
            |_, _| {},
        )
        .unwrap();
        engine.finish_smoother()
    }

    #[test]
    fn a_record_kept_in_a_store_smooths_exactly_as_one_kept_in_memory() {
        let in_memory = smoothed(None);
        let puts = Arc::new(AtomicUsize::new(0));
        let lost = Arc::new(Mutex::new(Vec::new()));
        let factory = |corrupt: bool| {
            let (puts, lost) = (puts.clone(), lost.clone());
            StoreFactory(Arc::new(move || {
                Box::new(MemStore {
                    chunks: Vec::new(),
                    puts: puts.clone(),
                    lost: lost.clone(),
                    corrupt,
                }) as Box<dyn EpochStore>
            }))
        };
        let stored = smoothed(Some(factory(false)));
        let epochs: usize = in_memory.iter().map(|r| r.epochs.len()).sum();
        let n_puts = puts.load(Ordering::Relaxed);
        println!("{epochs} epochs, {n_puts} chunks through the store");
        // One run: every chunk but the last two went through the store.
        assert_eq!(in_memory.len(), 1);
        assert_eq!(n_puts, epochs.div_ceil(CHUNK) - 2, "of {epochs} epochs");
        assert_eq!(stored, in_memory);
        assert!(lost.lock().unwrap().is_empty());
        // A damaged chunk is reported, and the run comes back short rather than wrong.
        let damaged = smoothed(Some(factory(true)));
        assert!(!lost.lock().unwrap().is_empty());
        let n: usize = damaged.iter().map(|r| r.epochs.len()).sum();
        assert!(n < epochs, "{n} of {epochs}");
    }
}
