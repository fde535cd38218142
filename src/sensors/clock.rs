//! IMU time-stamp conditioning: a running fit of the sample clock.
//!
//! An IMU samples at a fixed output data rate on its own oscillator, but the stamps a logger or a host
//! attaches are noisy: receive times, millisecond counters, polling jitter. Integrating rates with the
//! jittered intervals turns vibration into attitude noise (a 6 °/s vibration integrated with ±1 ms
//! interval errors random-walks the tilt by ~0.5° in 15 s). The fix is the one a live node needs anyway:
//! count the samples, and map the sample count to time with a least-squares line fitted over a sliding
//! window of the recent (count, stamp) pairs — offset and drift, robust to jitter. It is causal: the
//! current sample's time comes from the current and past stamps only.
//!
//! A row that repeats the previous one exactly, arriving early, is the same sample read twice; it is
//! dropped (with held rates it carries no information). A stamp gap of about n periods counts n samples
//! (missed samples). A jump the fit cannot explain restarts the fit.

use std::collections::VecDeque;

/// Settings of the sample-clock fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFitConfig {
    /// Window of the fit [s] (0: stamps are used as they are).
    pub window_s: f64,
    /// Nominal sample period [s]; 0: estimated from the first intervals.
    pub nominal_period_s: f64,
    /// A fitted time further than this from the stamp restarts the fit [s].
    pub max_residual_s: f64,
}

impl Default for ClockFitConfig {
    fn default() -> Self {
        ClockFitConfig {
            window_s: 0.0,
            nominal_period_s: 0.0,
            max_residual_s: 0.02,
        }
    }
}

/// The running fit. Feed stamps in arrival order.
#[derive(Debug, Clone)]
pub struct ClockFit {
    cfg: ClockFitConfig,
    period: Option<f64>,
    /// Intervals seen before the period is known.
    learn: Vec<f64>,
    count: i64,
    last_stamp: Option<f64>,
    pts: VecDeque<(i64, f64)>,
    // Sums over the window, relative to an origin so they stay well conditioned.
    origin: Option<(i64, f64)>,
    sx: f64,
    sy: f64,
    sxx: f64,
    sxy: f64,
    pub restarts: u64,
}

impl ClockFit {
    pub fn new(cfg: ClockFitConfig) -> Self {
        ClockFit {
            cfg,
            period: (cfg.nominal_period_s > 0.0).then_some(cfg.nominal_period_s),
            learn: Vec::new(),
            count: 0,
            last_stamp: None,
            pts: VecDeque::new(),
            origin: None,
            sx: 0.0,
            sy: 0.0,
            sxx: 0.0,
            sxy: 0.0,
            restarts: 0,
        }
    }

    pub fn enabled(&self) -> bool {
        self.cfg.window_s > 0.0
    }

    fn reset(&mut self) {
        self.pts.clear();
        self.origin = None;
        self.sx = 0.0;
        self.sy = 0.0;
        self.sxx = 0.0;
        self.sxy = 0.0;
    }

    fn add(&mut self, k: i64, t: f64) {
        let (k0, t0) = *self.origin.get_or_insert((k, t));
        let (x, y) = ((k - k0) as f64, t - t0);
        self.sx += x;
        self.sy += y;
        self.sxx += x * x;
        self.sxy += x * y;
        self.pts.push_back((k, t));
    }

    fn remove_front(&mut self) {
        if let (Some((k, t)), Some((k0, t0))) = (self.pts.pop_front(), self.origin) {
            let (x, y) = ((k - k0) as f64, t - t0);
            self.sx -= x;
            self.sy -= y;
            self.sxx -= x * x;
            self.sxy -= x * y;
        }
    }

    /// The fitted time of sample count `k`, when the window holds enough points.
    fn fitted(&self, k: i64) -> Option<f64> {
        let n = self.pts.len() as f64;
        let (k0, t0) = self.origin?;
        if n < 8.0 {
            return None;
        }
        let den = n * self.sxx - self.sx * self.sx;
        if den.abs() < 1e-12 {
            return None;
        }
        let b = (n * self.sxy - self.sx * self.sy) / den;
        let a = (self.sy - b * self.sx) / n;
        Some(t0 + a + b * (k - k0) as f64)
    }

    /// Maps a raw stamp to the sample's time. `repeat` says the row repeats the previous one exactly;
    /// returns `None` when the row is a second read of the same sample and must be dropped.
    pub fn stamp(&mut self, t: f64, repeat: bool) -> Option<f64> {
        if !self.enabled() {
            return Some(t);
        }
        let Some(last) = self.last_stamp else {
            self.last_stamp = Some(t);
            self.add(0, t);
            return Some(t);
        };
        let dt = t - last;
        let period = match self.period {
            Some(p) => p,
            None => {
                if dt > 0.0 && !repeat {
                    self.learn.push(dt);
                }
                if self.learn.len() >= 32 {
                    let mut v = self.learn.clone();
                    v.sort_by(f64::total_cmp);
                    self.period = Some(v[v.len() / 2]);
                    // Start counting from here, now that a count means something.
                    self.reset();
                    self.count = 0;
                    self.add(0, t);
                }
                self.last_stamp = Some(t);
                return Some(t);
            }
        };
        if repeat && dt < period {
            return None;
        }
        self.last_stamp = Some(t);
        if dt > self.cfg.window_s || dt < -self.cfg.max_residual_s {
            // A gap longer than the window, or time going back: the count across it is ambiguous.
            // (An equal or slightly earlier stamp right after a late read is normal.)
            self.restarts += 1;
            self.reset();
            self.count += 1;
            self.add(self.count, t);
            return Some(t);
        }
        // Below 2.5 periods it is one sample (read late); beyond, that many intervals (missed samples).
        let n = if dt > 2.5 * period {
            (dt / period).round() as i64
        } else {
            1
        };
        self.count += n;
        let k = self.count;
        if let Some(fit) = self.fitted(k) {
            if (fit - t).abs() > self.cfg.max_residual_s {
                // The stamps left the fitted line (clock step): start again from this stamp.
                self.restarts += 1;
                self.reset();
            }
        }
        self.add(k, t);
        while let Some(&(k_old, _)) = self.pts.front() {
            if (k - k_old) as f64 * period > self.cfg.window_s {
                self.remove_front();
            } else {
                break;
            }
        }
        // Keep the origin near the window so the sums stay well conditioned.
        if let (Some(&(kf, tf)), Some((k0, _))) = (self.pts.front(), self.origin) {
            if kf - k0 > 100_000 {
                let pts: Vec<_> = self.pts.drain(..).collect();
                self.reset();
                self.origin = Some((kf, tf));
                for (kk, tt) in pts {
                    self.add(kk, tt);
                }
            }
        }
        Some(self.fitted(k).unwrap_or(t))
    }
}

/// A centred stamp smoother: each sample's time is the value, at its own index, of the least-squares
/// line through the stamps of the `half` samples before and after it. Indices count the samples: a
/// stamp interval below 2.5 median intervals is one sample (a polled sensor's sample read late), a
/// longer one counts as that many intervals (missed samples). The centre of a fitted line has half the variance of
/// its end, which is why this beats a causal fit on quantized stamps; the price is a delay of `half`
/// samples, which a delayed fusion horizon absorbs. Generic over the payload carried with each stamp.
#[derive(Debug, Clone)]
pub struct CentredSmoother<T> {
    half: usize,
    /// (index, raw stamp, payload) of the buffered samples.
    buf: VecDeque<(i64, f64, T)>,
    index: i64,
    /// Median interval, learned from the first intervals.
    period: Option<f64>,
    learn: Vec<f64>,
    /// The next buffer position to emit.
    next_out: usize,
}

impl<T: Copy> CentredSmoother<T> {
    pub fn new(half: usize) -> Self {
        CentredSmoother {
            half,
            buf: VecDeque::new(),
            index: 0,
            period: None,
            learn: Vec::new(),
            next_out: 0,
        }
    }

    fn fit_at(&self, pos: usize) -> f64 {
        let (k, t, _) = self.buf[pos];
        let n = self.buf.len() as f64;
        if n < 3.0 {
            return t;
        }
        let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
        let (k0, t0, _) = self.buf[0];
        for &(kk, tt, _) in &self.buf {
            let (x, y) = ((kk - k0) as f64, tt - t0);
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
        }
        let den = n * sxx - sx * sx;
        if den.abs() < 1e-12 {
            return t;
        }
        let b = (n * sxy - sx * sy) / den;
        let a = (sy - b * sx) / n;
        t0 + a + b * (k - k0) as f64
    }

    /// Adds a sample; returns the samples whose smoothed time is now known.
    pub fn push(&mut self, t: f64, payload: T, out: &mut Vec<(f64, T)>) {
        if self.half == 0 {
            out.push((t, payload));
            return;
        }
        if let Some(&(_, last, _)) = self.buf.back() {
            let dt = t - last;
            let step = match self.period {
                Some(p) if dt > 2.5 * p => (dt / p).round() as i64,
                Some(_) => 1,
                None => {
                    if dt > 0.0 {
                        self.learn.push(dt);
                    }
                    if self.learn.len() >= 32 {
                        let mut v = self.learn.clone();
                        v.sort_by(f64::total_cmp);
                        self.period = Some(v[v.len() / 2]);
                    }
                    1
                }
            };
            // A gap of more than 10 periods, or a clear step back in time, is a break: flush and start
            // a new segment. (Equal stamps right after a late read are normal.)
            if self.period.is_some_and(|p| dt > 10.0 * p || dt < -p) {
                self.flush(out);
            }
            self.index += step;
        }
        self.buf.push_back((self.index, t, payload));
        // Emit the sample that now has `half` successors.
        while self.next_out + self.half < self.buf.len() {
            let tf = self.fit_at(self.next_out);
            out.push((tf, self.buf[self.next_out].2));
            self.next_out += 1;
        }
        while self.buf.len() > 2 * self.half + 1 && self.next_out > self.half {
            self.buf.pop_front();
            self.next_out -= 1;
        }
    }

    /// Emits everything still buffered (end of the stream or a break).
    pub fn flush(&mut self, out: &mut Vec<(f64, T)>) {
        while self.next_out < self.buf.len() {
            let tf = self.fit_at(self.next_out);
            out.push((tf, self.buf[self.next_out].2));
            self.next_out += 1;
        }
        self.buf.clear();
        self.next_out = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> ClockFitConfig {
        ClockFitConfig {
            window_s: 1.0,
            nominal_period_s: 0.0,
            max_residual_s: 0.02,
        }
    }

    #[test]
    fn quantized_stamps_are_smoothed_and_gaps_counted() {
        let mut c = ClockFit::new(cfg());
        let mut worst_raw: f64 = 0.0;
        let mut worst_fit: f64 = 0.0;
        // A 100 Hz IMU with a 1.3e−5 clock drift, stamped by a millisecond counter with polling jitter;
        // every 50th sample is read 9 ms late, and five samples are lost once (a real gap).
        let mut seed = 1u64;
        let mut noise = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 33) as f64 / (1u64 << 31) as f64) - 0.5
        };
        for k in 0..3000 {
            if (1500..1505).contains(&k) {
                continue;
            }
            let truth = 1000.0 + k as f64 * 0.01 * (1.0 + 1.3e-5);
            let late = if k % 50 == 25 { 0.009 } else { 0.0 };
            let stamp = ((truth + late + 0.0015 * noise()) * 1000.0).round() / 1000.0;
            let fit = c.stamp(stamp, false).unwrap();
            if k > 200 {
                worst_raw = worst_raw.max((stamp - truth).abs());
                worst_fit = worst_fit.max((fit - truth).abs());
            }
        }
        assert!(worst_raw > 8e-3, "{worst_raw}");
        assert!(worst_fit < 1.5e-3, "fitted stamps off by {worst_fit}");
        assert_eq!(c.restarts, 0);
    }

    #[test]
    fn centred_smoother_keeps_order_count_and_linear_stamps() {
        let mut s = CentredSmoother::new(5);
        let mut out = Vec::new();
        let mut seed = 7u64;
        for k in 0..500 {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let jitter = (((seed >> 40) % 3) as f64 - 1.0) * 1e-3;
            s.push(10.0 + k as f64 * 0.01 + jitter, k, &mut out);
        }
        s.flush(&mut out);
        assert_eq!(out.len(), 500);
        assert!(out.iter().enumerate().all(|(i, (_, k))| *k == i));
        // ±1 ms stamp noise (σ 0.82 ms) comes out with an RMS near σ/√11.
        let e: Vec<f64> = out[20..480]
            .iter()
            .map(|(t, k)| t - (10.0 + *k as f64 * 0.01))
            .collect();
        let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
        assert!(rms < 0.35e-3, "{rms}");
        // Exact linear stamps pass through unchanged (to rounding).
        let mut s = CentredSmoother::new(5);
        let mut out = Vec::new();
        for k in 0..100 {
            s.push(k as f64 * 0.005, (), &mut out);
        }
        s.flush(&mut out);
        assert!(
            out.iter()
                .enumerate()
                .all(|(k, (t, _))| (t - k as f64 * 0.005).abs() < 1e-12)
        );
    }

    #[test]
    fn repeated_reads_are_dropped_and_jumps_restart() {
        let mut c = ClockFit::new(ClockFitConfig {
            nominal_period_s: 0.01,
            ..cfg()
        });
        for k in 0..200 {
            assert!(c.stamp(k as f64 * 0.01, false).is_some());
        }
        // A second read of sample 199, 8 ms later.
        assert!(c.stamp(1.998, true).is_none());
        // A 10 s jump restarts the fit and passes the stamp through.
        assert_eq!(c.stamp(12.0, false), Some(12.0));
        assert_eq!(c.restarts, 1);
        // Disabled: identity.
        let mut off = ClockFit::new(ClockFitConfig::default());
        assert_eq!(off.stamp(3.0004, false), Some(3.0004));
    }
}
