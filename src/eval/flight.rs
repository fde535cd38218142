//! Running simulated flights through the engine in memory (the same replay code path as the CSV logs),
//! and the filter configuration that matches a simulated sensor set.

use super::compare::{Comparer, ErrorReport, Estimate, Truth};
use crate::nav::engine::{Engine, EngineConfig, YawInit};
use crate::nav::imu_spec::ImuSpec;
use crate::nav::{GnssFix, ImuIncrement, Solution};
use crate::replay::{self, ReplayOptions, ReplaySummary};
use crate::sensors::logs::{ImuRecord, NavRecord};
use crate::sim::errors::{Stream, gauss, rng_for};
use crate::sim::gnss::GnssSimConfig;
use crate::sim::motion::Trajectory;
use nalgebra::Vector3;

/// The filter configuration for a simulated flight: the simulated IMU spec as process model, the
/// simulated GNSS σ, levelling over the still time, and the initial heading known to `yaw_sigma_deg`
/// (the error drawn from the flight's seed).
pub fn engine_config_for_sim(
    traj: &Trajectory,
    spec: &ImuSpec,
    gnss: &GnssSimConfig,
    still_s: f64,
    yaw_sigma_deg: f64,
    seed: u64,
) -> EngineConfig {
    let sigma = yaw_sigma_deg.to_radians();
    let yaw = initial_yaw_guess(traj, yaw_sigma_deg, seed);
    let mut cfg = EngineConfig::new(
        *spec,
        YawInit::Given {
            yaw_rad: yaw,
            sigma_rad: sigma,
        },
    );
    cfg.gnss.lever_arm_b = Vector3::from(gnss.lever_arm_b_m);
    cfg.gnss.default_std_pos_ned_m = Vector3::from(gnss.std_pos_ned_m).map(|v| v.max(1e-3));
    cfg.gnss.default_std_v_n_mps = Vector3::from(gnss.std_vel_ned_mps).map(|v| v.max(1e-3));
    cfg.init.level_time_s = level_time_for(still_s);
    cfg
}

/// The initial heading a simulated flight is started with: the true heading plus an error of σ
/// `yaw_sigma_deg` drawn from the flight's seed [rad].
pub fn initial_yaw_guess(traj: &Trajectory, yaw_sigma_deg: f64, seed: u64) -> f64 {
    let mut r = rng_for(seed, Stream::Init);
    let yaw_true = traj.truth.first().map(|t| t.euler.z).unwrap_or(0.0);
    yaw_true + gauss(&mut r) * yaw_sigma_deg.to_radians()
}

/// Levelling time for a flight that stands still for `still_s` at the start [s].
pub fn level_time_for(still_s: f64) -> f64 {
    (still_s - 0.5).clamp(0.5, 10.0)
}

/// IMU records of simulated increments, with a leading record that marks the start time.
pub fn imu_records(t0_s: f64, imu: &[ImuIncrement]) -> impl Iterator<Item = ImuRecord> + '_ {
    std::iter::once(ImuRecord::Increment {
        t_s: t0_s,
        dtheta_b: Vector3::zeros(),
        dvel_b: Vector3::zeros(),
    })
    .chain(imu.iter().map(|i| ImuRecord::Increment {
        t_s: i.t_s,
        dtheta_b: i.dtheta_b,
        dvel_b: i.dvel_b,
    }))
}

/// Runs a simulated flight through a fresh engine; `on_solution` sees every solution.
pub fn run_flight<F: FnMut(&Solution)>(
    cfg: &EngineConfig,
    t0_s: f64,
    imu: &[ImuIncrement],
    gnss: &[GnssFix],
    mut on_solution: F,
) -> ReplaySummary {
    let mut engine = Engine::new(*cfg);
    // Fixes reach the engine early enough for any latency it may estimate (it queues them).
    let opts = ReplayOptions {
        gnss_lead_s: if cfg.timing.imu_latency || cfg.timing.velocity_offset {
            0.5
        } else {
            0.0
        },
        ..Default::default()
    };
    replay::run(
        &mut engine,
        imu_records(t0_s, imu).map(Ok),
        gnss.iter().copied().map(Ok),
        &opts,
        |s, _| on_solution(s),
    )
    .expect("simulated data has no malformed rows")
}

/// The truth of a trajectory as records for [`Truth`].
pub fn truth_records(traj: &Trajectory) -> Truth {
    Truth::new(
        traj.truth
            .iter()
            .map(|t| NavRecord {
                t_s: t.t_s,
                pos: Some(t.pos),
                v_n: Some(t.v_n),
                euler_deg: Some(t.euler.map(f64::to_degrees)),
                yaw_deg: Some(t.euler.z.to_degrees()),
                ..Default::default()
            })
            .collect(),
    )
}

/// Runs a flight and scores it against its truth, skipping the first `skip_s` of solutions.
pub fn score_flight(
    cfg: &EngineConfig,
    traj: &Trajectory,
    imu: &[ImuIncrement],
    gnss: &[GnssFix],
    skip_s: f64,
) -> (ReplaySummary, ErrorReport) {
    let truth = truth_records(traj);
    let mut cmp = Comparer::new(&truth, skip_s);
    let t0 = traj.truth.first().map(|t| t.t_s).unwrap_or(0.0);
    let sum = run_flight(cfg, t0, imu, gnss, |s| {
        cmp.push(&Estimate::from(s));
    });
    (sum, cmp.finish())
}
