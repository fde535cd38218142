//! The heading bank's record, replayed once the offset between the GNSS and IMU time bases is known.
//!
//! Frames and units as the aligner's (IMU increments in body FRD, fixes in NED); pure, no I/O.
//!
//! At 1 Hz GNSS the turn that shows the timing estimator the offset between the time bases is the
//! one the bank would have aligned on: fed while the offset was unknown, its fixes turned behind the
//! IMU (0.2 s late in a 33 °/s turn is 6.6°) and the bank did not converge until the next turn. The
//! engine therefore records what it fed the bank since the bank started — each IMU increment as
//! advanced, each fix with the shift it was placed by — and when the offset first becomes known it
//! runs the record again from the bank's start with every fix placed by the offset, on the same
//! time line (a fix splits the increment it falls in, as in the engine). The replay is as
//! deterministic as the first pass and costs one pass over the record; the record is bounded
//! ([`MAX_EVENTS`]: beyond it the bank simply keeps going without a replay).

use super::{T_EPS, before_fix};
use crate::nav::align::aligner::Aligner;
use crate::nav::gnss::GnssFix;
use crate::nav::mech::ImuIncrement;
use nalgebra::Vector3;

/// Increments and fixes kept at most: 300 s at 400 Hz, under 12 MB (an event is 96 bytes; a fix's
/// record is boxed, one allocation per fix).
pub const MAX_EVENTS: usize = 120_000;

#[derive(Debug, Clone)]
enum Event {
    /// An increment as advanced, with the noise floor the bank had then.
    Imu(ImuIncrement, Option<(f64, f64)>),
    /// A fix as applied (its time already moved by `shift_s`), with its σ.
    Fix(Box<FixEvent>),
}

#[derive(Debug, Clone)]
struct FixEvent {
    fix: GnssFix,
    std_p: Vector3<f64>,
    std_v: Vector3<f64>,
    shift_s: f64,
}

#[derive(Debug, Clone)]
pub struct BankLog {
    start: Box<Aligner>,
    events: Vec<Event>,
}

impl BankLog {
    pub fn new(start: &Aligner) -> Self {
        BankLog {
            start: Box::new(start.clone()),
            events: Vec::new(),
        }
    }

    /// Records an increment; false once the record is full (it should be dropped).
    pub fn push_imu(&mut self, inc: &ImuIncrement, floor: Option<(f64, f64)>) -> bool {
        self.events.push(Event::Imu(*inc, floor));
        self.events.len() < MAX_EVENTS
    }

    pub fn push_fix(
        &mut self,
        fix: &GnssFix,
        std_p: &Vector3<f64>,
        std_v: &Vector3<f64>,
        shift_s: f64,
    ) {
        self.events.push(Event::Fix(Box::new(FixEvent {
            fix: *fix,
            std_p: *std_p,
            std_v: *std_v,
            shift_s,
        })));
    }

    /// The bank run again from its start with every fix placed by `shift_s` instead of the shift it
    /// was applied with, and the fixes that now fall after the last recorded increment (to be applied
    /// later, in order). Update reports and hand-overs of the replay are dropped: they were reported
    /// once, and a bank that converges in the replay hands over at the next live fix.
    pub fn replay(&self, shift_s: f64) -> (Box<Aligner>, Vec<GnssFix>) {
        let mut a = self.start.clone();
        let mut fixes: Vec<(GnssFix, Vector3<f64>, Vector3<f64>)> = self
            .events
            .iter()
            .filter_map(|e| match e {
                Event::Fix(x) => {
                    let mut f = x.fix;
                    f.t_s += shift_s - x.shift_s;
                    Some((f, x.std_p, x.std_v))
                }
                Event::Imu(..) => None,
            })
            .collect();
        // Stable: fixes of one instant keep their order.
        fixes.sort_by(|x, y| x.0.t_s.total_cmp(&y.0.t_s));
        let mut next = fixes.into_iter().peekable();
        for e in &self.events {
            let Event::Imu(inc, floor) = e else {
                continue;
            };
            if let Some((qa, qg)) = floor {
                a.set_noise_floor(*qa, *qg);
            }
            let mut inc = *inc;
            while let Some((fix, _, _)) = next.peek() {
                if fix.t_s > inc.t_s + T_EPS {
                    break;
                }
                let (fix, std_p, std_v) = next.next().expect("peeked");
                if let Some(before) = before_fix(&mut inc, fix.t_s) {
                    a.predict(&before);
                }
                let _ = a.on_fix(&fix, &std_p, &std_v);
            }
            if inc.dt_s > T_EPS {
                a.predict(&inc);
            }
        }
        (a, next.map(|(f, _, _)| f).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nav::align::aligner::{AlignConfig, AlignContext};
    use crate::nav::eskf::ProcessModel;
    use crate::nav::imu_spec::ImuSpec;
    use crate::sim::scenario::{Scenario, simulate};

    /// The s-turns flight's first 100 s at 1 Hz GNSS, fed to a bank and recorded as the engine does
    /// (fixes when the IMU time line reaches them, splitting the increment they fall in).
    fn fed_bank() -> (Aligner, BankLog, f64, f64) {
        let mut sc = Scenario::builtin("s-turns").unwrap();
        sc.gnss.rate_hz = 1.0;
        let traj = sc.trajectory().unwrap();
        let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, 1);
        let t0 = traj.truth[0];
        let spec = ImuSpec::mems_mid_grade();
        let ctx = AlignContext {
            lever_arm_b: Vector3::zeros(),
            model: ProcessModel::from_spec(&spec),
            gyro_bias_sigma: Vector3::repeat(1e-4),
            accel_bias_sigma: Vector3::repeat(0.01),
            gyro_scale_sigma: 0.0,
            accel_scale_sigma: 0.0,
            tilt_sigma_rad: 0.01,
            vel_sigma_min_mps: 0.1,
            pos_sigma_min_m: 0.5,
            cov_interval_s: 0.01,
            gate: 16.0,
        };
        let mut a = Aligner::new(
            AlignConfig::default(),
            ctx,
            &t0.q_nb,
            &Vector3::zeros(),
            t0.pos.lat_rad,
            t0.t_s,
        );
        let mut log = BankLog::new(&a);
        let (sp, sv) = (Vector3::repeat(0.5), Vector3::repeat(0.05));
        let mut fixes = gnss.iter().filter(|f| f.t_s < t0.t_s + 100.0).peekable();
        let mut last_fix_t = f64::NAN;
        for raw in imu.iter().take_while(|i| i.t_s < t0.t_s + 100.0) {
            let mut inc = *raw;
            while let Some(f) = fixes.next_if(|f| f.t_s <= inc.t_s + T_EPS) {
                if let Some(before) = before_fix(&mut inc, f.t_s) {
                    assert!(log.push_imu(&before, None));
                    a.predict(&before);
                }
                log.push_fix(f, &sp, &sv, 0.0);
                let _ = a.on_fix(f, &sp, &sv);
                last_fix_t = f.t_s;
            }
            if inc.dt_s > T_EPS {
                assert!(log.push_imu(&inc, None));
                a.predict(&inc);
            }
        }
        let t_end = imu
            .iter()
            .take_while(|i| i.t_s < t0.t_s + 100.0)
            .last()
            .unwrap()
            .t_s;
        (a, log, t_end, last_fix_t)
    }

    #[test]
    fn the_record_is_bounded_in_memory() {
        // 96 bytes an event: the full record stays under 12 MB.
        assert!(
            std::mem::size_of::<Event>() <= 96,
            "{}",
            std::mem::size_of::<Event>()
        );
        assert!(MAX_EVENTS * std::mem::size_of::<Event>() < 12_000_000);
    }

    #[test]
    fn replayed_with_its_own_shifts_the_record_is_the_bank_again_and_a_later_shift_defers_fixes() {
        // GIVEN a bank fed 100 s of a flight (its first turn included) and the record of it,
        let (live, log, t_end, last_fix_t) = fed_bank();
        // WHEN the record is replayed with the shift every fix was fed with (0),
        let (again, later) = log.replay(0.0);
        // THEN it is the same bank, bit for bit, with no fix left over;
        assert!(later.is_empty());
        let (y0, y1) = (live.gsf_yaw().unwrap(), again.gsf_yaw().unwrap());
        assert_eq!(y0.yaw_rad.to_bits(), y1.yaw_rad.to_bits());
        assert_eq!(y0.var_rad2.to_bits(), y1.var_rad2.to_bits());
        assert_eq!(live.attitude(), again.attitude());
        // AND replayed with the fixes placed 0.2 s after the record's end by the last one (1 Hz:
        // the one before it stays inside), that fix comes back to be applied later, and the bank
        // differs.
        let shift = t_end - last_fix_t + 0.2;
        let (moved, later) = log.replay(shift);
        assert_eq!(later.len(), 1, "{later:?}");
        assert!(
            (later[0].t_s - (t_end + 0.2)).abs() < 1e-9,
            "{}",
            later[0].t_s
        );
        assert_ne!(moved.gsf_yaw().unwrap().yaw_rad, y0.yaw_rad);
    }
}
