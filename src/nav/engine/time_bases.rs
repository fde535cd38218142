//! The two time bases: the IMU's, on which the engine runs, and the GNSS receiver's. The timing
//! estimator's latency and offset estimates are followed here — the IMU latency applied to the
//! running filter at a bounded rate, the fixes shifted onto the IMU's time line while the heading
//! bank aligns (and the bank run again once the offset is known, [`super::bank_log`]), the shift
//! settled at the hand-over, and the time-offset state switched on in motion. Times in seconds; the
//! down axis for the estimator in body FRD.

use super::*;

impl Engine {
    /// The timing estimator's view of one accepted IMU sample, and what follows from its estimates.
    pub(super) fn follow_time_bases(&mut self, inc: &ImuIncrement, raw: &ImuIncrement) {
        let down_b = match &self.phase {
            Phase::Running(f) => Some(f.nav().q_nb.inverse() * Vector3::z()),
            Phase::Heading { q_nb, .. } => Some(q_nb.inverse() * Vector3::z()),
            Phase::Aligning(a) => Some(a.attitude().inverse() * Vector3::z()),
            Phase::Levelling(_) => None,
        };
        self.timing.push_imu_with_down(
            raw.t_s,
            inc.dt_s,
            &raw.omega_b(),
            &raw.f_b(),
            down_b.as_ref(),
        );
        if let Some(e) = self.timing.imu_latency() {
            // At most a fifth of the sample interval per sample: the solution's times stay increasing.
            let step = (e.value_s - self.latency_s - self.gnss_shift_s)
                .clamp(-0.2 * inc.dt_s, 0.2 * inc.dt_s);
            match &mut self.phase {
                // The fixes from now on land `step` later on the IMU's time base: the time-offset
                // state gives up what of it it had found, the running state moves back by the rest …
                Phase::Running(f) => {
                    let absorbed = f.absorb_latency_step(step);
                    f.retard(step - absorbed);
                    self.latency_s += step;
                    // … and so do the fixes already queued.
                    self.move_queued_fixes(step);
                }
                // The bank's own states are not moved: the latency waits for the hand-over
                // (the bank's fixes are placed by `gnss_shift_s` meanwhile).
                Phase::Aligning(_) => {}
                Phase::Levelling(_) | Phase::Heading { .. } => self.latency_s += step,
            }
        }
        if let (Phase::Aligning(_), Some(e)) = (&self.phase, self.timing.relative_offset()) {
            let target = e.value_s - self.latency_s;
            if (target - self.gnss_shift_s).abs() > BANK_REPLAY_MIN_S
                && e.sigma_s <= BANK_REPLAY_MAX_SIGMA_S
            {
                self.replay_bank(target);
            }
            let step = (target - self.gnss_shift_s).clamp(-0.2 * inc.dt_s, 0.2 * inc.dt_s);
            self.shift_gnss(step);
        } else if self.gnss_shift_s != 0.0 && matches!(self.phase, Phase::Running(_)) {
            // The first sample after the hand-over, between fixes (none is being applied at its
            // shifted time).
            self.maybe_start_time_offset();
            self.settle_gnss_shift();
        }
    }

    /// Moves the fixes `step` [s] later onto the IMU's time line (those queued too) without moving
    /// the solution's time.
    fn shift_gnss(&mut self, step: f64) {
        self.gnss_shift_s += step;
        self.move_queued_fixes(step);
    }

    /// Moves the queued fixes and the last fix's time `step` [s] later on the IMU's time line.
    fn move_queued_fixes(&mut self, step: f64) {
        for p in self.pending.iter_mut() {
            p.t_s += step;
        }
        if let Some(t) = self.last_gnss_t.as_mut() {
            *t += step;
        }
    }

    /// Runs the bank again over its record with the fixes placed by `shift_s` (once: the record is
    /// dropped), and moves the fixes still to come by as much.
    fn replay_bank(&mut self, shift_s: f64) {
        let Some(log) = self.bank_log.take() else {
            return;
        };
        let (a, later) = log.replay(shift_s);
        self.phase = Phase::Aligning(a);
        self.shift_gnss(shift_s - self.gnss_shift_s);
        for f in later.into_iter().rev() {
            self.pending.push_front(f);
        }
        // Fixes placed by different shifts meet here: kept in time order (stable).
        self.pending
            .make_contiguous()
            .sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        self.stats.bank_replays += 1;
    }

    /// After the hand-over the shift the bank's fixes were placed by leaves the fixes' mapping. With the
    /// time-offset state on, that state takes it over (a fix applied `s` later describes, unshifted,
    /// a time `s` earlier than where it is applied: the time base stays the IMU's, as that state's).
    /// Without it the running state moves along its own motion by what the fixes move (as when the
    /// latency changes), and the latency estimate, once determined, applies it on the GNSS's time
    /// base as before.
    fn settle_gnss_shift(&mut self) {
        let s = self.gnss_shift_s;
        let Phase::Running(f) = &mut self.phase else {
            return;
        };
        if self.time_offset_on {
            f.add_time_offset(-s);
        } else {
            f.retard(-s);
        }
        self.shift_gnss(-s);
    }

    /// Switches the time-offset state on once the filter moves at the configured speed on an
    /// accelerometer that does not shake (the state's σ from the config, no correlation yet; its
    /// random walk from now on).
    pub(super) fn maybe_start_time_offset(&mut self) {
        if self.time_offset_on {
            return;
        }
        let (Some(v_min), Phase::Running(f)) =
            (self.cfg.calib.time_offset_from_speed_mps, &mut self.phase)
        else {
            return;
        };
        let v = f.nav().v_n;
        if v.x.hypot(v.y) < v_min {
            return;
        }
        // Not on a shaking accelerometer: in a turn the offset's a·δt and the heading's v·δψ are
        // told apart only by the velocity error a heading error builds up over the turn, which a large
        // velocity random walk hides — with the state on, the mismatch study's 3–5 m/s² vibration
        // left the position 4–6 times overconfident and the heading 3–4 times worse.
        let q_max = effective_model(&self.base_model, &self.vib, self.adapter.scales().heading)
            .q_accel
            .iter()
            .fold(0.0f64, |m, q| m.max(*q));
        if q_max.sqrt() * 60.0 > TIME_OFFSET_MAX_VRW_MPS_PER_SQRT_H {
            return;
        }
        f.set_time_offset_sigma(self.cfg.calib.time_offset_sigma_s);
        self.time_offset_on = true;
        self.base_model = base_model(&self.cfg, true);
        self.model_dirty = true;
        self.stats.time_offset_started += 1;
    }

    /// The velocity's time of validity in use: the estimate once determined, else the configured one.
    pub fn velocity_time_offset_s(&self) -> f64 {
        self.timing
            .velocity_offset()
            .map(|e| e.value_s)
            .unwrap_or(self.cfg.gnss.velocity_time_offset_s)
    }

    /// The IMU latency applied (and the estimate behind it).
    pub fn imu_latency(&self) -> (f64, Option<TimeEstimate>) {
        (self.latency_s, self.timing.imu_latency())
    }

    /// The velocity time-of-validity estimate, once determined.
    pub fn velocity_offset_estimate(&self) -> Option<TimeEstimate> {
        self.timing.velocity_offset()
    }
}
