//! `navfuse-gimbal`: follows a navfuse node's poses over Zenoh and prints the pan/tilt that keeps a
//! camera on a ground target (10 lines per second), or why it holds.
//!
//!   navfuse-gimbal --connect tcp/127.0.0.1:7447 --node navfuse --target 39.89,32.79,1000
//!
//! Without --connect it is a Zenoh peer that finds the node by multicast scouting. A node secured
//! with config/zenoh-secure.json5 is reached with `--zenoh-config zenoh-subscriber-secure.json5`.

use navfuse_gimbal_example::{Hold, Target, follow};
use std::time::{Duration, Instant};

struct Args {
    connect: Vec<String>,
    zenoh_config: Option<String>,
    node: String,
    target: Target,
    max_std_yaw_deg: f32,
    count: u64,
}

const USAGE: &str = "usage: navfuse-gimbal --target LAT,LON,ALT [--connect ENDPOINT]… [--zenoh-config FILE.json5] [--node NAME] [--max-std-yaw-deg 2] [--count N]";

fn parse() -> Result<Args, String> {
    let mut a = Args {
        connect: Vec::new(),
        zenoh_config: None,
        node: "navfuse".into(),
        target: Target {
            lat_deg: f64::NAN,
            lon_deg: f64::NAN,
            alt_m: f64::NAN,
        },
        max_std_yaw_deg: 2.0,
        count: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || {
            it.next()
                .ok_or_else(|| format!("{k} needs a value\n{USAGE}"))
        };
        match k.as_str() {
            "--connect" => a.connect.push(v()?),
            "--zenoh-config" => a.zenoh_config = Some(v()?),
            "--node" => a.node = v()?,
            "--target" => {
                let s = v()?;
                let f: Vec<f64> = s
                    .split(',')
                    .map(|x| x.trim().parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|e| format!("--target {s}: {e}"))?;
                let [lat, lon, alt] = f[..] else {
                    return Err(format!("--target {s}: LAT,LON,ALT (degrees, metres)"));
                };
                if !(lat.abs() <= 90.0 && lon.abs() <= 180.0 && alt.is_finite()) {
                    return Err(format!("--target {s}: out of range"));
                }
                a.target = Target {
                    lat_deg: lat,
                    lon_deg: lon,
                    alt_m: alt,
                };
            }
            "--max-std-yaw-deg" => {
                a.max_std_yaw_deg = v()?
                    .parse()
                    .map_err(|e| format!("--max-std-yaw-deg: {e}"))?
            }
            "--count" => a.count = v()?.parse().map_err(|e| format!("--count: {e}"))?,
            "-h" | "--help" => return Err(USAGE.into()),
            _ => return Err(format!("unknown argument {k}\n{USAGE}")),
        }
    }
    if a.target.lat_deg.is_nan() {
        return Err(format!("--target is required\n{USAGE}"));
    }
    Ok(a)
}

fn zenoh_config(file: Option<&str>, connect: &[String]) -> Result<zenoh::Config, String> {
    if let Some(f) = file {
        return zenoh::Config::from_file(f).map_err(|e| format!("{f}: {e}"));
    }
    let mut c = zenoh::Config::default();
    if !connect.is_empty() {
        let list = format!(
            "[{}]",
            connect
                .iter()
                .map(|e| format!("{e:?}"))
                .collect::<Vec<_>>()
                .join(",")
        );
        c.insert_json5("connect/endpoints", &list)
            .map_err(|e| e.to_string())?;
        c.insert_json5("scouting/multicast/enabled", "false")
            .map_err(|e| e.to_string())?;
    }
    Ok(c)
}

#[tokio::main]
async fn main() -> std::process::ExitCode {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("{e}");
            return std::process::ExitCode::from(2);
        }
    };
    let session = match zenoh_config(args.zenoh_config.as_deref(), &args.connect) {
        Ok(c) => match zenoh::open(c).await {
            Ok(s) => s,
            Err(e) => {
                eprintln!("zenoh: {e}");
                return std::process::ExitCode::FAILURE;
            }
        },
        Err(e) => {
            eprintln!("zenoh config: {e}");
            return std::process::ExitCode::from(2);
        }
    };
    let mut last_print: Option<Instant> = None;
    let mut n = 0u64;
    let max_std = args.max_std_yaw_deg.to_radians();
    let run = follow(&session, &args.node, args.target, max_std, |p, cmd| {
        n += 1;
        if last_print.is_none_or(|t| t.elapsed() >= Duration::from_millis(100)) {
            last_print = Some(Instant::now());
            match cmd {
                Ok(c) => println!(
                    "pose #{:<7} pan {:8.3}° tilt {:7.3}° range {:8.1} m{}",
                    p.seq,
                    c.pan_rad.to_degrees(),
                    c.tilt_rad.to_degrees(),
                    c.range_m,
                    if c.degraded { "  (degraded)" } else { "" }
                ),
                Err(Hold::HeadingUnknown { std_yaw_rad }) => println!(
                    "pose #{:<7} hold: heading not known (σ {:.1}°, {})",
                    p.seq,
                    std_yaw_rad.to_degrees(),
                    p.mode.as_str()
                ),
                Err(Hold::BadAttitude) => println!("pose #{:<7} hold: bad attitude", p.seq),
            }
        }
        args.count == 0 || n < args.count
    });
    tokio::select! {
        r = run => if let Err(e) = r {
            eprintln!("zenoh: {e}");
            return std::process::ExitCode::FAILURE;
        },
        _ = tokio::signal::ctrl_c() => {}
    }
    std::process::ExitCode::SUCCESS
}
