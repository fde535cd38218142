//! Mapping a sensor's own clock onto the host's monotonic clock (pure).
//!
//! Every chunk is stamped with the host clock on arrival; the arrival of a sample is its true time plus
//! a transport delay that is never negative and varies (USB frames, serial buffering, a busy host).
//! The delay's *minimum* is what is stable, so the map is a lower envelope: the offset
//! `arrival − sensor time` is tracked by its running minimum, allowed to rise by at most the clock
//! drift (`drift_ppm`) between observations — the offset and drift fit of a PTP-like servo, robust to
//! jitter because late arrivals never pull it. The offset used moves toward that estimate at a bounded
//! slew (so that sample intervals stay the sensor's own), freely during a short warm-up. A jump of the
//! sensor clock (a sensor reboot, a time-of-week jump) restarts the map and is counted.

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockMapConfig {
    /// Largest rate difference of the two clocks [parts per million].
    pub drift_ppm: f64,
    /// Largest change of the used offset per second of sensor time [parts per million].
    pub slew_ppm: f64,
    /// Sensor time during which the used offset follows the estimate at once [s].
    pub warmup_s: f64,
    /// An offset change beyond this restarts the map [s].
    pub jump_s: f64,
}

impl Default for ClockMapConfig {
    fn default() -> Self {
        ClockMapConfig {
            drift_ppm: 100.0,
            // Below 1 µs per 5 ms sample: the engine takes the intervals as the sensor's own.
            slew_ppm: 150.0,
            warmup_s: 2.0,
            jump_s: 1.0,
        }
    }
}

#[derive(Debug, Clone)]
pub struct ClockMap {
    cfg: ClockMapConfig,
    est: f64,
    used: f64,
    last_x: Option<f64>,
    start_x: f64,
    pub restarts: u64,
}

impl ClockMap {
    pub fn new(cfg: ClockMapConfig) -> Self {
        ClockMap {
            cfg,
            est: 0.0,
            used: 0.0,
            last_x: None,
            start_x: 0.0,
            restarts: 0,
        }
    }

    /// True once the map has seen a sample.
    pub fn ready(&self) -> bool {
        self.last_x.is_some()
    }

    /// The offset (host − sensor) in use [s].
    pub fn offset(&self) -> Option<f64> {
        self.ready().then_some(self.used)
    }

    /// Observes a sample of sensor time `x` that arrived at host time `y` [s]; returns its host time.
    /// Sensor times must increase; a non-increasing or jumping one restarts the map.
    pub fn observe(&mut self, x: f64, y: f64) -> f64 {
        let o = y - x;
        match self.last_x {
            None => self.start(x, o),
            Some(lx) => {
                let dx = x - lx;
                let ok = dx > 0.0 && dx <= 10.0 && (o - self.est).abs() <= self.cfg.jump_s;
                if !ok {
                    self.restarts += 1;
                    self.start(x, o);
                } else {
                    self.est = (self.est + self.cfg.drift_ppm * 1e-6 * dx).min(o);
                    if x - self.start_x < self.cfg.warmup_s {
                        self.used = self.est;
                    } else {
                        let step = self.cfg.slew_ppm * 1e-6 * dx;
                        self.used += (self.est - self.used).clamp(-step, step);
                    }
                    self.last_x = Some(x);
                }
            }
        }
        x + self.used
    }

    fn start(&mut self, x: f64, o: f64) {
        self.est = o;
        self.used = o;
        self.last_x = Some(x);
        self.start_x = x;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jittered_arrivals_give_the_true_clock_and_sensor_intervals() {
        // Sensor at 200 Hz, host offset 1000 s, host clock 40 ppm fast, delays 1…9 ms (min 1 ms).
        let mut m = ClockMap::new(ClockMapConfig::default());
        let mut x = 5.0;
        let mut prev: Option<f64> = None;
        let mut worst: f64 = 0.0;
        let mut seed: u64 = 1;
        for k in 0..40_000 {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            let delay = 0.001 + 0.008 * ((seed >> 40) as f64 / (1u64 << 24) as f64);
            let y = 1000.0 + x * (1.0 + 40e-6) + delay;
            let t = m.observe(x, y);
            if k > 2000 {
                // Within 1 ms of true host time + minimum delay, once the envelope has formed.
                worst = worst.max((t - (1000.0 + x * (1.0 + 40e-6) + 0.001)).abs());
                let dt = t - prev.unwrap();
                assert!((dt - 0.005).abs() < 1e-6, "interval {dt}");
            }
            prev = Some(t);
            x += 0.005;
        }
        assert!(worst < 1e-3, "{worst}");
        // A sensor reboot restarts the map.
        m.observe(1.0, 2000.0);
        assert_eq!(m.restarts, 1);
    }
}
