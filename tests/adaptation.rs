//! The mechanisms that keep the filter honest when its IMU model is wrong (src/nav/adapt.rs,
//! src/nav/timing.rs, the engine's start in motion), each on a simulated flight with a known truth.
//! Thresholds sit near the measured values (in the comments) so that a regression fails.

use nalgebra::Vector3;
use navfuse::eval::compare::{Estimate, epoch_error};
use navfuse::eval::flight::{engine_config_for_sim, run_flight, truth_records};
use navfuse::nav::align::aligner::AlignConfig;
use navfuse::nav::engine::{Engine, InitMethod, Mode, YawInit};
use navfuse::nav::imu_spec::{ImuSpec, ImuSpecConfig, PerAxis};
use navfuse::nav::rotation::wrap_pi;
use navfuse::nav::{ImuIncrement, Solution};
use navfuse::replay::ReplaySummary;
use navfuse::sim::Scenario;
use navfuse::sim::motion::Trajectory;
use navfuse::sim::scenario::simulate;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// A MEMS as it flies: turn-on gyro bias σ 0.1 °/s, accel bias σ 20 mg, ARW 0.5 °/√h.
fn real_mems() -> ImuSpecConfig {
    ImuSpecConfig {
        gyro_arw_deg_per_sqrt_h: Some(PerAxis::All(0.5)),
        gyro_bias_initial_deg_per_h: Some(360.0),
        gyro_bias_instability_deg_per_h: Some(20.0),
        gyro_bias_corr_time_s: Some(300.0),
        accel_vrw_mps_per_sqrt_h: Some(PerAxis::All(0.1)),
        accel_bias_initial_mg: Some(20.0),
        accel_bias_instability_mg: Some(0.5),
        accel_bias_corr_time_s: Some(300.0),
        ..Default::default()
    }
}

/// Epochs with σ_yaw < 2° while the yaw is more than 5° wrong, and the yaw error at the end [deg].
fn heading_honesty(sols: &[Solution], truth: &navfuse::eval::compare::Truth) -> (usize, f64) {
    let mut wrong = 0;
    let mut last = f64::NAN;
    for s in sols.iter().filter(|s| s.mode != Mode::Align) {
        let Some(tr) = truth.at(s.t_s, 1.0) else {
            continue;
        };
        let e = epoch_error(&Estimate::from(s), &tr);
        let Some(eu) = e.euler else { continue };
        let yaw_err = wrap_pi(eu.z).abs().to_degrees();
        if s.std_euler_rad.z.to_degrees() < 2.0 && yaw_err > 5.0 {
            wrong += 1;
        }
        last = yaw_err;
    }
    (wrong, last)
}

/// One simulated flight of `sc` (seed `seed`), the filter given `spec` and the heading unknown: its
/// solutions and the replay summary.
fn fly_heading_unknown(
    sc: &Scenario,
    traj: &Trajectory,
    spec: &ImuSpec,
    seed: u64,
) -> (Vec<Solution>, ReplaySummary) {
    fly_heading_unknown_with(sc, traj, spec, seed, |_| {})
}

/// [`fly_heading_unknown`] with the engine's configuration changed by `edit`.
fn fly_heading_unknown_with(
    sc: &Scenario,
    traj: &Trajectory,
    spec: &ImuSpec,
    seed: u64,
    edit: impl FnOnce(&mut navfuse::nav::EngineConfig),
) -> (Vec<Solution>, ReplaySummary) {
    fly_sensor_heading_unknown(sc, traj, &sc.imu_error_model().unwrap(), spec, seed, edit)
}

/// [`fly_heading_unknown_with`] with the sensor simulated from `sensor` instead of the scenario's.
fn fly_sensor_heading_unknown(
    sc: &Scenario,
    traj: &Trajectory,
    sensor: &navfuse::sim::errors::ImuErrorModel,
    spec: &ImuSpec,
    seed: u64,
    edit: impl FnOnce(&mut navfuse::nav::EngineConfig),
) -> (Vec<Solution>, ReplaySummary) {
    let (imu, gnss) = simulate(traj, sensor, &sc.gnss, seed);
    let mut cfg = engine_config_for_sim(traj, spec, &sc.gnss, sc.still_s, 5.0, seed);
    cfg.init.method = InitMethod::Level(YawInit::Unknown(AlignConfig::default()));
    edit(&mut cfg);
    let mut sols = Vec::new();
    let sum = run_flight(&cfg, traj.truth[0].t_s, &imu, &gnss, |s| sols.push(*s));
    (sols, sum)
}

/// The s-turns flight and its truth, built once for tests that fly it many times.
struct STurns {
    sc: Scenario,
    traj: Trajectory,
    truth: navfuse::eval::compare::Truth,
}

impl STurns {
    fn new() -> Self {
        let sc = Scenario::builtin("s-turns").unwrap();
        let traj = sc.trajectory().unwrap();
        let truth = truth_records(&traj);
        STurns { sc, traj, truth }
    }

    /// One flight of `sensor` (seed `seed`), the filter told the mid-grade spec and the heading
    /// unknown, `edit` applied to its configuration: the confidently wrong epochs, the yaw error at
    /// the end [deg] and the engine's counters.
    fn fly_mid_grade(
        &self,
        sensor: &navfuse::sim::errors::ImuErrorModel,
        seed: u64,
        edit: impl FnOnce(&mut navfuse::nav::EngineConfig),
    ) -> (usize, f64, navfuse::nav::engine::EngineStats) {
        let spec = ImuSpec::mems_mid_grade();
        let (sols, sum) =
            fly_sensor_heading_unknown(&self.sc, &self.traj, sensor, &spec, seed, edit);
        let (wrong, end) = heading_honesty(&sols, &self.truth);
        (wrong, end, sum.engine)
    }
}

#[test]
fn an_overconfident_spec_on_a_real_mems_recovers_without_resets_or_false_confidence() {
    // GIVEN a MEMS with a 0.1 °/s turn-on gyro bias and a filter told it is tactical grade (1 °/h),
    // started with the heading unknown,
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.imu = Some(real_mems());
    let traj = sc.trajectory().unwrap();
    let truth = truth_records(&traj);
    let mut worst_wrong = 0;
    let mut worst_resets = 0;
    let mut worst_end: f64 = 0.0;
    for seed in 1..=4 {
        let (sols, sum) = fly_heading_unknown(&sc, &traj, &ImuSpec::tactical_grade(), seed);
        let (wrong, end) = heading_honesty(&sols, &truth);
        println!(
            "seed {seed}: {wrong} confidently wrong epochs, yaw error at the end {end:.2}°, resets {}, divergences {}, fadings {} (largest {:.1})",
            sum.engine.resets, sum.engine.divergences, sum.engine.fadings, sum.engine.max_fading
        );
        worst_wrong = worst_wrong.max(wrong);
        worst_resets = worst_resets.max(sum.engine.resets);
        worst_end = worst_end.max(end);
    }
    // THEN no reset, no epoch with σ_yaw < 2° and a yaw error > 5°, and the heading right at the end
    // (measured: ≤ 0.33°).
    assert_eq!(worst_resets, 0);
    assert_eq!(worst_wrong, 0);
    assert!(worst_end < 0.5, "{worst_end}°");
}

#[test]
fn vibration_raises_the_process_noise_to_what_the_imu_shows() {
    // GIVEN a flight whose IMU carries vibration (2 °/s and 1 m/s² rms per sample, white at 100 Hz) that
    // the spec (mid-grade, 0.15 °/√h) knows nothing of,
    let sc = Scenario::builtin("s-turns").unwrap();
    let traj = sc.trajectory().unwrap();
    let (mut imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, 3);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let (sg, sa) = (2f64.to_radians(), 1.0);
    let ng = Normal::new(0.0, sg).unwrap();
    let na = Normal::new(0.0, sa).unwrap();
    for i in imu.iter_mut() {
        let w = Vector3::from_fn(|_, _| ng.sample(&mut rng));
        let f = Vector3::from_fn(|_, _| na.sample(&mut rng));
        i.dtheta_b += w * i.dt_s;
        i.dvel_b += f * i.dt_s;
    }
    let cfg = engine_config_for_sim(
        &traj,
        &ImuSpec::mems_mid_grade(),
        &sc.gnss,
        sc.still_s,
        5.0,
        3,
    );
    let mut e = Engine::new(cfg);
    let mut gi = gnss.iter().peekable();
    let mut sols = Vec::new();
    for inc in &imu {
        while let Some(f) = gi.next_if(|f| f.t_s <= inc.t_s) {
            e.push_gnss(f);
        }
        if let Some(s) = e.push_imu(inc) {
            sols.push(s);
        }
    }
    // THEN the filter's white noise is the vibration's (density² = σ²·dt), not the spec's,
    let m = e.process_model();
    let want_g = sg * sg * 0.01;
    let want_a = sa * sa * 0.01;
    let spec = navfuse::nav::eskf::ProcessModel::from_spec(&ImuSpec::mems_mid_grade());
    println!(
        "gyro q {:?} (vibration {want_g:.3e}, spec {:.3e}); accel q {:?} (vibration {want_a:.3e})",
        m.q_gyro, spec.q_gyro.x, m.q_accel
    );
    // (the largest 1 s block of the last 10 s: measured 1.17–1.55× the injected density², on the
    // safe side by design)
    for i in 0..3 {
        assert!(m.q_gyro[i] > 0.95 * want_g && m.q_gyro[i] < 1.7 * want_g);
        assert!(m.q_accel[i] > 0.95 * want_a && m.q_accel[i] < 1.7 * want_a);
    }
    // AND the solution stays consistent: no reset, GNSS accepted.
    let st = e.stats();
    assert_eq!(st.resets, 0);
    assert!(st.pos_rejected * 100 <= st.pos_accepted, "{st:?}");
}

#[test]
fn one_hz_gnss_aligns_an_unknown_heading() {
    // GIVEN GNSS at exactly 1 Hz (1.0 s intervals, the old bank's "gap"), the heading unknown,
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.gnss.rate_hz = 1.0;
    let traj = sc.trajectory().unwrap();
    let truth = truth_records(&traj);
    let (sols, _) = fly_heading_unknown(&sc, &traj, &ImuSpec::mems_mid_grade(), 5);
    // THEN it hands over to nav after the first turn and is right and honest from then on.
    let t_nav = sols
        .iter()
        .find(|s| s.mode == Mode::Nav)
        .map(|s| s.t_s - traj.truth[0].t_s)
        .expect("reaches nav");
    let (wrong, end) = heading_honesty(&sols, &truth);
    println!(
        "1 Hz: nav at {t_nav:.1} s, {wrong} confidently wrong epochs, yaw error at the end {end:.2}°"
    );
    // (measured: 86 s, 11.4 s into the first turn — 152 s, after the second turn, while the bank's
    // accelerometer low-pass was faster than the 1 Hz GNSS acceleration it is compared with)
    assert!(t_nav < 95.0, "{t_nav}");
    assert_eq!(wrong, 0);
    // (measured 0.04°; 0.12° before)
    assert!(end < 0.1, "{end}");
}

#[test]
fn one_hz_gnss_stamped_late_aligns_once_the_offset_is_found() {
    // GIVEN GNSS at 1 Hz whose stamps are 0.1 or 0.2 s late (not told), the heading unknown: in the
    // first turn the late velocities turn 3.3 or 6.6° behind the IMU, more than the bank's hand-over σ,
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.gnss.rate_hz = 1.0;
    for (latency_s, nav_limit_s, end_limit_deg) in [(0.1, 97.0, 0.16), (0.2, 150.0, 0.19)] {
        sc.gnss.latency_s = latency_s;
        let traj = sc.trajectory().unwrap();
        let truth = truth_records(&traj);
        let t0 = traj.truth[0].t_s;
        let (mut worst_nav, mut worst_end, mut wrong_total) = (0.0f64, 0.0f64, 0);
        for seed in 1..=6 {
            let (sols, sum) = fly_heading_unknown(&sc, &traj, &ImuSpec::mems_mid_grade(), seed);
            let t_nav = sols
                .iter()
                .find(|s| s.mode == Mode::Nav)
                .map_or(f64::INFINITY, |s| s.t_s - t0);
            let (wrong, end) = heading_honesty(&sols, &truth);
            println!(
                "{latency_s} s late, seed {seed}: nav at {t_nav:.1} s, bank replays {}, {wrong} confidently wrong epochs, yaw error at the end {end:.2}°",
                sum.engine.bank_replays
            );
            // AND the bank is run again over its record once the offset is known, once.
            assert_eq!(sum.engine.bank_replays, 1, "{latency_s} s, seed {seed}");
            worst_nav = worst_nav.max(t_nav);
            worst_end = worst_end.max(end);
            wrong_total += wrong;
        }
        // THEN the bank, run again over its record with its fixes placed by the offset the timing
        // estimator finds in that turn, hands over after it at 0.1 s and after the second turn at
        // 0.2 s, and the filter's time-offset state takes the offset over (measured: nav at
        // 86.9–93.9 s, yaw error at the end ≤ 0.13° at 0.1 s; 144.8–145.8 s, ≤ 0.16° at 0.2 s (0.12°
        // before the heading audit took the scale in force into its estimate: seed 1's gyro noise
        // is scaled, its heading less stiff at the end); no
        // confidently wrong epoch; before the replay nav at 145.0–146.9 s for five of the six 0.1 s
        // seeds, 92.9 s for the sixth, and 145.8–147.8 s at 0.2 s),
        assert!(worst_nav < nav_limit_s, "{latency_s} s: {worst_nav}");
        assert_eq!(wrong_total, 0, "{latency_s} s");
        assert!(worst_end < end_limit_deg, "{latency_s} s: {worst_end}");
    }
}

#[test]
fn a_hard_turn_that_every_yaw_hypothesis_finds_inconsistent_keeps_the_bank_s_heading() {
    use navfuse::nav::align::gsf::{GsfBank, GsfConfig};
    // GIVEN 1 Hz GNSS stamped 0.1 s late (not told) and the s-turns flight's first turn, 17 m/s²
    // flat: 1.7 m/s of velocity the IMU-predicted hypotheses cannot explain at its onset,
    let sc = s_turns_with_gnss(1.0, 0.1);
    let traj = sc.trajectory().unwrap();
    let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, 1);
    let t0 = traj.truth[0];
    let mut bank = GsfBank::new(
        GsfConfig::default(),
        &t0.q_nb,
        &Vector3::zeros(),
        0.0,
        t0.pos.lat_rad,
    );
    let (mut worst_deg, mut before_deg) = (0.0f64, 0.0f64);
    let mut fixes = gnss.iter().filter(|f| f.v_n.is_some()).peekable();
    for inc in &imu {
        bank.predict(inc);
        while let Some(f) = fixes.next_if(|f| f.t_s <= inc.t_s) {
            bank.update(f.t_s, &f.v_n.unwrap(), 0.05, t0.pos.lat_rad);
            let rel = f.t_s - t0.t_s;
            let err = wrap_pi(bank.yaw().yaw_rad - traj.truth_at(inc.t_s).unwrap().euler.z)
                .to_degrees()
                .abs();
            if (60.0..74.6).contains(&rel) {
                before_deg = before_deg.max(err);
            } else if (74.6..130.0).contains(&rel) {
                worst_deg = worst_deg.max(err);
            }
        }
    }
    println!(
        "1 Hz, 0.1 s late: {} velocities inconsistent with every hypothesis; yaw error before the turn ≤ {before_deg:.2}°, from its start to 130 s ≤ {worst_deg:.2}°",
        bank.inconsistent_updates()
    );
    // THEN that epoch is undone, not taken as evidence (measured: 1 such velocity),
    assert!(bank.inconsistent_updates() >= 1);
    // AND the heading the bank had is kept through the turn (measured 4.26° before, 4.26° after;
    // spreading the hypotheses again there made it 10.3°, then 7.7° for a minute).
    assert!(before_deg < 4.6, "{before_deg}");
    assert!(worst_deg < 4.6, "{worst_deg}");
}

#[test]
fn starting_in_motion_before_a_turn_takes_the_tilt_from_the_alignment() {
    // GIVEN the node coming up at 60 s in flight (30 m/s, a 90° turn at 74.6 s) with the rotors
    // shaking the IMU (1 m/s² and 0.5 °/s rms per sample): it never looks still,
    let sc = Scenario::builtin("s-turns").unwrap();
    let traj = sc.trajectory().unwrap();
    let truth = truth_records(&traj);
    let (imu, gnss) = simulate(&traj, &sc.imu_error_model().unwrap(), &sc.gnss, 6);
    let t_start = traj.truth[0].t_s + 60.0;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let ng = Normal::new(0.0, 0.5f64.to_radians()).unwrap();
    let na = Normal::new(0.0, 1.0).unwrap();
    let imu: Vec<ImuIncrement> = imu
        .into_iter()
        .filter(|i| i.t_s > t_start)
        .map(|mut i| {
            i.dtheta_b += Vector3::from_fn(|_, _| ng.sample(&mut rng)) * i.dt_s;
            i.dvel_b += Vector3::from_fn(|_, _| na.sample(&mut rng)) * i.dt_s;
            i
        })
        .collect();
    let gnss: Vec<_> = gnss.into_iter().filter(|g| g.t_s > t_start).collect();
    let mut cfg = engine_config_for_sim(
        &traj,
        &ImuSpec::mems_mid_grade(),
        &sc.gnss,
        sc.still_s,
        5.0,
        6,
    );
    cfg.init.method = InitMethod::Level(YawInit::Unknown(AlignConfig::default()));
    let mut sols = Vec::new();
    let sum = run_flight(&cfg, t_start, &imu, &gnss, |s| sols.push(*s));
    // THEN it starts in motion once (after motion_start_after_s = 20 s), aligns, and is right.
    assert_eq!(sum.engine.motion_starts, 1, "{:?}", sum.engine);
    let t_nav = sols
        .iter()
        .find(|s| s.mode == Mode::Nav)
        .map(|s| s.t_s - t_start)
        .expect("reaches nav");
    let (wrong, end) = heading_honesty(&sols, &truth);
    let last = sols.last().unwrap();
    let tr = truth.at(last.t_s, 1.0).unwrap();
    let e = epoch_error(&Estimate::from(last), &tr);
    let tilt = e.euler.unwrap();
    println!(
        "in motion: nav {t_nav:.1} s after power-up, {wrong} confidently wrong epochs, yaw error at the end {end:.2}°, roll/pitch error {:.3}/{:.3}°",
        tilt.x.to_degrees(),
        tilt.y.to_degrees()
    );
    // (measured: started at 20 s, mid-turn; nav 136.7 s after power-up, after the third turn — the
    // bank needs more turning when its AHRS starts from the motion-averaged tilt)
    assert!(t_nav < 150.0, "{t_nav}");
    assert_eq!(wrong, 0);
    // (measured: yaw 0.07°, roll/pitch 0.09° / 0.31°)
    assert!(end < 0.3, "{end}");
    assert!(tilt.x.abs().to_degrees() < 0.3 && tilt.y.abs().to_degrees() < 0.5);
}

/// Each solution's position error against the truth, NED [m], where the truth has that epoch.
fn position_errors<'a>(
    sols: &'a [Solution],
    truth: &'a navfuse::eval::compare::Truth,
) -> impl Iterator<Item = (&'a Solution, Vector3<f64>)> + 'a {
    sols.iter().filter_map(|s| {
        let tr = truth.at(s.t_s, 1.0)?;
        Some((s, epoch_error(&Estimate::from(s), &tr).pos_ned_m?))
    })
}

/// The mean position NEES over a flight's solutions, against the truth (as the study scores it).
fn position_nees(sols: &[Solution], truth: &navfuse::eval::compare::Truth) -> f64 {
    mean(position_errors(sols, truth).map(|(s, d)| {
        (0..3)
            .map(|i| (d[i] / s.std_pos_ned_m[i]).powi(2))
            .sum::<f64>()
    }))
}

/// The horizontal RMS error over a flight's solutions, against the truth.
fn horizontal_rms(sols: &[Solution], truth: &navfuse::eval::compare::Truth) -> f64 {
    mean(position_errors(sols, truth).map(|(_, d)| d[0] * d[0] + d[1] * d[1])).sqrt()
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    sum / n.max(1) as f64
}

/// The s-turns flight with GNSS at `rate_hz`, its stamps `latency_s` late.
fn s_turns_with_gnss(rate_hz: f64, latency_s: f64) -> Scenario {
    let mut sc = Scenario::builtin("s-turns").unwrap();
    sc.gnss.rate_hz = rate_hz;
    sc.gnss.latency_s = latency_s;
    sc
}

/// `v` rounded to `decimals` places, for printing.
fn rounded(v: &[f64], decimals: i32) -> Vec<f64> {
    let k = 10f64.powi(decimals);
    v.iter().map(|x| (x * k).round() / k).collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn a_gnss_position_error_correlated_over_a_minute_enters_the_published_sigma() {
    // GIVEN a receiver whose position carries a Gauss–Markov error (σ 1 m, τ 60 s) its σ leaves out,
    // on the s-turns with the heading unknown (the mismatch study's correlated-error cell),
    let mut sc = Scenario::builtin("s-turns").unwrap();
    let mut runs = Vec::new();
    for gm_sigma_m in [1.0, 0.0] {
        sc.gnss.gm_sigma_m = gm_sigma_m;
        sc.gnss.gm_tau_s = 60.0;
        let traj = sc.trajectory().unwrap();
        let truth = truth_records(&traj);
        let (mut on, mut off) = (Vec::new(), Vec::new());
        for seed in 1..=7 {
            for (consider, out) in [(true, &mut on), (false, &mut off)] {
                let (sols, _) =
                    fly_heading_unknown_with(&sc, &traj, &ImuSpec::mems_mid_grade(), seed, |c| {
                        c.gnss.consider_correlated = consider
                    });
                out.push(position_nees(&sols, &truth));
            }
        }
        println!(
            "GM σ {gm_sigma_m} m: position NEES per seed with the correlated error considered {:?}, without {:?}",
            rounded(&on, 1),
            rounded(&off, 1)
        );
        runs.push((median(on.clone()), median(off.clone()), on, off));
    }
    // THEN the receiver's own velocity shows the error and its variance enters the published σ: the
    // median NEES (expectation 3) falls from hundreds to about ten — the first minute, before any lag
    // can show the error, stays overconfident (measured: medians 11.3 against 505.4; per seed 3.2 …
    // 17.8 against 174 … 771),
    let (gm_on, gm_off, _, _) = &runs[0];
    assert!(*gm_on < 15.0, "{gm_on}");
    assert!(*gm_off > 300.0, "{gm_off}");
    // AND with a white error it (nearly) never adds anything: the NEES stays at its expectation
    // (measured: 2.3 … 4.8, six of seven seeds unchanged, one 2.7 → 2.5).
    let (_, _, w_on, w_off) = &runs[1];
    for (a, b) in w_on.iter().zip(w_off) {
        assert!(a / b > 0.85 && *a > 2.0, "{a} vs {b}");
    }
}

#[test]
fn an_untold_gnss_latency_enters_the_aligning_position_sigma() {
    // GIVEN GNSS at 1 Hz stamped 0, 0.1 or 0.2 s late (not told), the heading unknown: the bank
    // aligns for about 80–140 s with every fix v·δt along the track (3 m at 30 m/s and 0.1 s),
    let (mut medians, mut lowest) = (Vec::new(), f64::INFINITY);
    for latency_s in [0.0, 0.1, 0.2] {
        let sc = s_turns_with_gnss(1.0, latency_s);
        let traj = sc.trajectory().unwrap();
        let truth = truth_records(&traj);
        let nees: Vec<f64> = (1..=5)
            .map(|seed| {
                let (sols, _) = fly_heading_unknown(&sc, &traj, &ImuSpec::mems_mid_grade(), seed);
                position_nees(&sols, &truth)
            })
            .collect();
        println!(
            "1 Hz, {latency_s} s late: position NEES per seed {:?}",
            rounded(&nees, 2)
        );
        lowest = nees.iter().copied().fold(lowest, f64::min);
        medians.push(median(nees));
    }
    // THEN the aligning solution's position σ carries the time offset's prior σ (0.1 s) times the
    // speed until the timing estimator has found the offset, and the flight's position NEES
    // (expectation 3) stays near it whether or not the stamps are late (measured: medians 2.50 /
    // 3.87 / 4.33, per seed 2.33 … 6.33; without the term on the same seeds 3.14 / 11.92 / 31.70),
    assert!(medians[0] < 3.0, "{medians:?}");
    assert!(medians[1] < 4.5, "{medians:?}");
    assert!(medians[2] < 5.0, "{medians:?}");
    // AND it does not make the solution under-confident (NEES well below 3) on any seed.
    assert!(lowest > 2.0, "{lowest}");
}

#[test]
fn at_5_hz_a_late_gnss_is_modelled_from_the_start_of_the_time_offset_state() {
    // GIVEN GNSS at 5 Hz stamped 0.2 s late (not told), the heading unknown: the bank aligns in
    // about 10 s, its position 6 m behind along the track; the time-offset state starts at the
    // hand-over (0.1 s prior σ) and nothing on the straight leg before the first turn (75 s)
    // tells the offset from a position error,
    let sc = s_turns_with_gnss(5.0, 0.2);
    let traj = sc.trajectory().unwrap();
    let truth = truth_records(&traj);
    let (mut nees, mut rms) = (Vec::new(), Vec::new());
    for seed in 1..=5 {
        let (sols, _) = fly_heading_unknown(&sc, &traj, &ImuSpec::mems_mid_grade(), seed);
        nees.push(position_nees(&sols, &truth));
        rms.push(horizontal_rms(&sols, &truth));
    }
    println!(
        "5 Hz, 0.2 s late: position NEES per seed {:?}, horizontal RMS {:?} m",
        rounded(&nees, 2),
        rounded(&rms, 3)
    );
    // THEN the state starts correlated with the position those fixes set (P_pδ = v·σ²): the
    // position σ covers the offset until the turn and the first turn corrects position and offset
    // together (measured: NEES median 3.77, per seed 2.84 … 6.81; horizontal RMS median 1.035 m,
    // 0.969 … 2.487; with the state started uncorrelated 28.45 (8.59 … 52.28) and 1.907 m).
    assert!(median(nees.clone()) < 4.5, "{nees:?}");
    assert!(nees.iter().all(|v| *v > 2.3 && *v < 8.0), "{nees:?}");
    assert!(median(rms.clone()) < 1.2, "{rms:?}");
}

#[test]
fn a_heading_drift_over_a_straight_widens_the_vertical_gyro_bias_so_the_next_turn_learns_it() {
    // GIVEN a sensor 100 times worse than the mid-grade spec the filter is given (every term: a
    // turn-on gyro bias of about 0.08 °/s that the spec's 3 °/h bias σ cannot learn), the s-turns,
    // the heading unknown — where a straight's heading drift that the next turn corrects, too
    // large for its σ, is read as a vertical gyro bias —
    let flights = STurns::new();
    let model = mid_grade_times(100.0);
    let run = |seed: u64, floor: bool| {
        let (wrong, _, st) =
            flights.fly_mid_grade(&model, seed, |cfg| cfg.adapt.heading_bias_floor = floor);
        (wrong, st.heading_bias_floors)
    };
    let (mut wrong_on, mut wrong_off, mut floored, mut best) = (0, 0, 0, (0, 0));
    for seed in 1..=60 {
        let (on, floors) = run(seed, true);
        let (off, _) = run(seed, false);
        if on != off {
            println!(
                "seed {seed}: confidently wrong epochs {off} without the bias floor, {on} with it"
            );
        }
        wrong_on += on;
        wrong_off += off;
        floored += usize::from(floors > 0);
        if off.saturating_sub(on) > best.0 - best.1.min(best.0) {
            best = (off, on);
        }
    }
    println!("in all: {wrong_off} without, {wrong_on} with; {floored} of 60 runs floored");
    // THEN the floor acts in about a quarter of the runs and removes some of the confidently wrong
    // epochs (measured: 14 of 60 runs; 17 377 → 16 042 epochs; seed 44 1 310 → 0, whose drift
    // showed in the turn before the straight that would have gone wrong; where the first
    // significant drift comes only at the end of the straight it already went wrong on, it is too
    // late, which is why the gain is modest). The scenario still shows the problem without it.
    assert!(floored >= 10, "{floored}");
    assert!(
        wrong_off > 16_500,
        "the scenario no longer shows the problem: {wrong_off}"
    );
    assert!(
        wrong_on < 16_500,
        "{wrong_on} (without the floor {wrong_off})"
    );
    assert!(best.0 > 1000 && best.1 == 0, "{best:?}");
}

#[test]
fn a_levelling_that_contradicts_the_accelerometer_spec_widens_its_bias_sigma() {
    // GIVEN a MEMS whose turn-on biases are 100 times the mid-grade spec the filter is given (the
    // accelerometer's 50 mg σ against 0.5 mg: the mismatch study's "turn-on bias ×100" cell, where
    // the velocity innovations of the first accelerations exceeded an overconfident covariance and
    // the fading and divergence inflations compounded until the heading spun), the s-turns, which
    // start with a stationary levelling, the heading unknown —
    let flights = STurns::new();
    let mut m = ImuSpec::mems_mid_grade();
    for b in [&mut m.gyro_bias, &mut m.accel_bias] {
        b.initial_sigma *= 100.0;
    }
    let model = navfuse::sim::errors::ImuErrorModel::Physical(m);
    let run = |seed: u64, check: bool| {
        let (wrong, end, st) =
            flights.fly_mid_grade(&model, seed, |cfg| cfg.init.level_accel_check = check);
        (wrong, end, st.divergences)
    };
    let (mut lost_on, mut lost_off, mut div_on, mut div_off, mut worst_end_on) =
        (0, 0, 0, 0, 0.0f64);
    for seed in 1..=24 {
        let (w_on, end_on, d_on) = run(seed, true);
        let (w_off, end_off, d_off) = run(seed, false);
        println!(
            "seed {seed}: without the check {w_off} confidently wrong epochs, yaw error at the end {end_off:.2}°, {d_off} divergence inflations; with it {w_on}, {end_on:.2}°, {d_on}"
        );
        lost_on += usize::from(end_on.is_nan() || end_on >= 10.0);
        lost_off += usize::from(end_off.is_nan() || end_off >= 10.0);
        div_on += d_on;
        div_off += d_off;
        worst_end_on = worst_end_on.max(end_on);
    }
    println!(
        "heading lost at the end (> 10°): {lost_off} of 24 without the check, {lost_on} with it; divergence inflations {div_off} → {div_on}; worst end error with it {worst_end_on:.2}°"
    );
    // THEN the accelerometer's bias σ starts at what the levelling showed, the first turns separate
    // bias from tilt, and the inflations are gone (measured: 33 divergence inflations → 2, the one
    // run that lost its heading (35° at the end, 14 inflations) → 0.02°; worst end error 0.08°).
    assert!(
        lost_off >= 1 && div_off >= 25,
        "the scenario no longer shows the problem: {lost_off} lost, {div_off} inflations"
    );
    assert_eq!(lost_on, 0);
    assert!(
        div_on <= 5,
        "{div_on} divergence inflations (without {div_off})"
    );
    assert!(worst_end_on < 0.2, "{worst_end_on}");
}

/// The mid-grade MEMS with every error term (white noise, bias instability, turn-on bias) ×`k`: the
/// mismatch study's "all together" cell.
fn mid_grade_times(k: f64) -> navfuse::sim::errors::ImuErrorModel {
    let mut m = ImuSpec::mems_mid_grade();
    for v in m.gyro_arw.iter_mut().chain(m.accel_vrw.iter_mut()) {
        *v *= k;
    }
    for b in [&mut m.gyro_bias, &mut m.accel_bias] {
        b.gm_sigma *= k;
        b.rw_density *= k;
        b.initial_sigma *= k;
    }
    navfuse::sim::errors::ImuErrorModel::Physical(m)
}

#[test]
fn the_heading_audit_raises_the_gyro_noise_when_turns_show_the_heading_worse_than_its_sigma() {
    // GIVEN a sensor 100 times worse than the mid-grade spec the filter is given (every term), on
    // the s-turn flight with the heading unknown — where the straights hide a heading drifting by
    // degrees and only the next turn corrects it —
    let flights = STurns::new();
    let model = mid_grade_times(100.0);
    let run = |seed: u64, audit: bool| {
        let (wrong, _, st) =
            flights.fly_mid_grade(&model, seed, |cfg| cfg.adapt.heading_audit = audit);
        (wrong, st.max_heading_scale)
    };
    let (mut wrong_on, mut wrong_off, mut scaled) = (0, 0, 0);
    for seed in 1..=12 {
        let (on, scale) = run(seed, true);
        let (off, floors_off) = run(seed, false);
        println!("off floors {floors_off}");
        println!(
            "seed {seed}: confidently wrong epochs {off} without the audit, {on} with it (largest gyro noise scale {scale:.2})"
        );
        wrong_on += on;
        wrong_off += off;
        scaled += usize::from(scale > 1.0);
    }
    println!("in all: {wrong_off} without, {wrong_on} with; {scaled} of 12 runs scaled");
    // THEN the audit scales the gyro's noise in nearly every run (measured: 11 of 12, largest scales
    // 2.8–17.1) and leaves a seventh of the epochs confidently wrong (measured: 7 892 → 1 091; the
    // rest come before the first turn that shows the drift, or while the scale catches up; 3 613
    // while the audit averaged z without the scale in force, settling at the square root of the
    // factor — largest scales 2.2–7.0).
    assert!(scaled >= 10, "{scaled}");
    assert!(
        wrong_off > 6500,
        "the scenario no longer shows the problem: {wrong_off}"
    );
    assert!(
        wrong_on < 1300,
        "{wrong_on} (without the audit {wrong_off})"
    );
}
