//! `navfuse sim` and `navfuse demo`.

use super::files::create;
use anyhow::{Context, bail};
use navfuse::config::{Config, YawSetting};
use navfuse::eval::flight::{initial_yaw_guess, level_time_for};
use navfuse::nav::imu_spec::{ImuSpec, ImuSpecConfig};
use navfuse::sensors::logs::{
    GNSS_HEADER, NAV_HEADER, write_gnss_row, write_imu_rates, write_truth_row,
};
use navfuse::sim::Scenario;
use navfuse::sim::errors::ImuErrorModel;
use navfuse::sim::scenario::simulate;
use std::io::Write;
use std::path::{Path, PathBuf};

/// The heading uncertainty a simulated flight's config starts with [deg].
const SIM_YAW_SIGMA_DEG: f64 = 5.0;

fn imu_override(sc: &mut Scenario, imu: Option<&str>) -> anyhow::Result<()> {
    let Some(name) = imu else { return Ok(()) };
    let spec = match name {
        "mems-mid" => ImuSpecConfig::from_spec(&ImuSpec::mems_mid_grade()),
        "mems-consumer" => ImuSpecConfig::from_spec(&ImuSpec::mems_consumer_grade()),
        "perfect" => ImuSpecConfig::from_spec(&ImuSpec::perfect()),
        path => {
            let c = Config::load(Path::new(path))?;
            c.imu
                .with_context(|| format!("{path} has no [imu] table"))?
        }
    };
    sc.imu = Some(spec);
    sc.validate()?;
    Ok(())
}

/// The replay configuration that matches a simulated flight.
pub(super) fn config_for(sc: &Scenario, yaw_deg: Option<f64>) -> anyhow::Result<Config> {
    let mut c = Config {
        imu: Some(match sc.imu_error_model()? {
            ImuErrorModel::Physical(spec) => ImuSpecConfig::from_spec(&spec),
            ImuErrorModel::StateSpace(_) => {
                sc.imu.clone().expect("state-space comes from the file")
            }
        }),
        ..Default::default()
    };
    c.gnss.lever_arm_b_m = sc.gnss.lever_arm_b_m;
    c.gnss.default_std_pos_m = sc.gnss.std_pos_ned_m;
    c.gnss.default_std_vel_mps = sc.gnss.std_vel_ned_mps;
    c.init.method = "level".into();
    c.init.level_time_s = level_time_for(sc.still_s);
    if let Some(yaw_deg) = yaw_deg {
        c.init.initial_yaw = YawSetting::Deg(yaw_deg);
        c.init.yaw_sigma_deg = SIM_YAW_SIGMA_DEG;
    } else {
        c.init.initial_yaw = YawSetting::Word("unknown".into());
    }
    c.to_engine()?;
    Ok(c)
}

pub fn sim(
    scenario: &str,
    seed: u64,
    out: &Path,
    imu: Option<&str>,
    truth_rate: f64,
    heading: &str,
) -> anyhow::Result<String> {
    let given = match heading {
        "unknown" => false,
        "given" => true,
        other => bail!("--heading must be \"unknown\" or \"given\", not {other:?}"),
    };
    let mut sc = Scenario::load(scenario)?;
    imu_override(&mut sc, imu)?;
    if !(truth_rate >= 0.0 && truth_rate.is_finite()) {
        bail!("--truth-rate must be ≥ 0");
    }
    let traj = sc.trajectory()?;
    let (imu_data, gnss) = simulate(&traj, &sc.imu_error_model()?, &sc.gnss, seed);
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let t0 = traj.truth.first().map(|t| t.t_s).unwrap_or(0.0);

    let mut w = create(&out.join("imu.csv"))?;
    write_imu_rates(&mut w, t0, &imu_data)?;
    w.flush()?;

    let mut w = create(&out.join("gnss.csv"))?;
    writeln!(w, "{GNSS_HEADER}")?;
    for f in &gnss {
        write_gnss_row(&mut w, f)?;
    }
    w.flush()?;

    let mut w = create(&out.join("truth.csv"))?;
    writeln!(w, "{NAV_HEADER}")?;
    let every = if truth_rate > 0.0 {
        ((traj.imu_rate_hz / truth_rate).round() as usize).max(1)
    } else {
        1
    };
    for t in traj.truth.iter().step_by(every) {
        write_truth_row(&mut w, t.t_s, &t.pos, &t.v_n, &t.euler)?;
    }
    w.flush()?;

    let yaw = given.then(|| initial_yaw_guess(&traj, SIM_YAW_SIGMA_DEG, seed).to_degrees());
    let cfg = config_for(&sc, yaw)?;
    let heading_note = if given {
        format!("The initial heading is the truth plus an error drawn with σ {SIM_YAW_SIGMA_DEG}°.")
    } else {
        "The heading is unknown at start: the filter aligns it in flight.".to_string()
    };
    let text = format!(
        "# Replay configuration for the simulated flight '{}' (seed {seed}), written by `navfuse sim`.\n# {heading_note}\n{}",
        sc.name,
        toml::to_string_pretty(&cfg)?
    );
    std::fs::write(out.join("config.toml"), text)?;
    Ok(format!(
        "simulated '{}' seed {seed}: {:.2} s, {:.0} m, mean {:.2} m/s; {} IMU samples at {} Hz, {} GNSS fixes → {}",
        sc.name,
        traj.duration_s(),
        traj.distance_m(),
        traj.distance_m() / traj.duration_s().max(1e-9),
        imu_data.len(),
        traj.imu_rate_hz,
        gnss.len(),
        out.display()
    ))
}

pub fn demo(scenario: &str, seed: u64, out: Option<PathBuf>) -> anyhow::Result<()> {
    let (dir, temp) = match out {
        Some(d) => (d, false),
        None => (
            std::env::temp_dir().join(format!("navfuse-demo-{}", std::process::id())),
            true,
        ),
    };
    println!("{}", sim(scenario, seed, &dir, None, 0.0, "unknown")?);
    let r = super::replay_cmd::replay(super::replay_cmd::ReplayArgs {
        imu: dir.join("imu.csv"),
        gnss: dir.join("gnss.csv"),
        config: Some(dir.join("config.toml")),
        out: Some(dir.join("solution.csv")),
        gnss_outages: None,
        reference: Some(dir.join("truth.csv")),
        reference_point: super::ReferencePoint::Imu,
        json: false,
        reports: None,
        single_thread: false,
    });
    if temp {
        let _ = std::fs::remove_dir_all(&dir);
    } else {
        println!("files kept in {}", dir.display());
    }
    r
}
