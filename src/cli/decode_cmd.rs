//! `navfuse decode`: a raw receiver or IMU log → the CSV of ../shared/FORMATS.md.

use super::files::create;
use anyhow::{Context, bail};
use navfuse::sensors::gnss_decode::{GnssDecoder, GnssEvent};
use navfuse::sensors::imu_frames::{ImuData, ImuDecoder, ImuProtocol, StdAngleUnit};
use navfuse::sensors::logs::{GNSS_HEADER, write_gnss_row};
use navfuse::sensors::nmea::Date;
use navfuse::sensors::stream::Protocols;
use std::io::{Read, Write};
use std::path::PathBuf;

pub struct DecodeArgs {
    pub file: PathBuf,
    pub protocol: String,
    pub out: Option<PathBuf>,
    pub date: Option<String>,
    pub std_angle_unit: String,
    pub include_blended: bool,
    pub default_vel_std_mps: f64,
}

fn parse_date(s: &str) -> anyhow::Result<Date> {
    let p: Vec<&str> = s.split('-').collect();
    let bad = || anyhow::anyhow!("--date {s:?}: expected YYYY-MM-DD");
    if p.len() != 3 {
        return Err(bad());
    }
    let (y, m, d): (u16, u8, u8) = (
        p[0].parse().map_err(|_| bad())?,
        p[1].parse().map_err(|_| bad())?,
        p[2].parse().map_err(|_| bad())?,
    );
    if !(1980..=2200).contains(&y) || !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return Err(bad());
    }
    Ok(Date {
        year: y,
        month: m,
        day: d,
    })
}

/// Leading `#` comment lines (gpsd's logs, hand-made captures) are not receiver bytes.
fn strip_header(raw: &[u8]) -> &[u8] {
    let mut i = 0;
    while raw.get(i) == Some(&b'#') {
        i += raw[i..]
            .iter()
            .position(|b| *b == b'\n')
            .map_or(raw.len() - i, |k| k + 1);
    }
    &raw[i..]
}

pub fn decode(a: DecodeArgs) -> anyhow::Result<()> {
    let mut raw = Vec::new();
    std::fs::File::open(&a.file)
        .with_context(|| format!("cannot open {}", a.file.display()))?
        .read_to_end(&mut raw)
        .with_context(|| format!("reading {}", a.file.display()))?;
    let data = strip_header(&raw);
    let gnss = match a.protocol.as_str() {
        "auto" => Some(Protocols::ALL),
        "nmea" => Some(Protocols::NMEA),
        "ubx" => Some(Protocols::UBX),
        "greis" => Some(Protocols::GREIS),
        "std" | "xsens" | "navfuse" => None,
        p => bail!(
            "--protocol must be auto, nmea, ubx, greis (GNSS) or std, xsens, navfuse (IMU), not {p:?}"
        ),
    };
    let mut out: Box<dyn Write> = match &a.out {
        Some(p) => Box::new(create(p)?),
        None => Box::new(std::io::BufWriter::new(std::io::stdout().lock())),
    };
    let target = a
        .out
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| "stdout".into());
    if let Some(p) = gnss {
        let mut d = GnssDecoder::new(p);
        if let Some(s) = &a.date {
            d.set_date_hint(parse_date(s)?);
        }
        writeln!(out, "{GNSS_HEADER}")?;
        let (mut rows, mut untimed, mut blended, mut headings) = (0u64, 0u64, 0u64, 0u64);
        let mut err: Option<std::io::Error> = None;
        let mut on = |e: GnssEvent| match e {
            GnssEvent::Fix(f) => {
                if f.receiver_blended && !a.include_blended {
                    blended += 1;
                    return;
                }
                match f.to_gnss_fix(a.default_vel_std_mps) {
                    Some(g) => {
                        if let Err(e) = write_gnss_row(&mut out, &g) {
                            err.get_or_insert(e);
                        }
                        rows += 1;
                    }
                    None => untimed += 1,
                }
            }
            GnssEvent::Heading(_) => headings += 1,
        };
        for c in data.chunks(4096) {
            d.push(c, &mut on);
        }
        d.finish(&mut on);
        if let Some(e) = err {
            return Err(e).context("writing the CSV");
        }
        out.flush()?;
        let st = d.stats();
        let s = &st.scan;
        eprintln!(
            "{}: {} bytes → frames NMEA {} UBX {} GREIS {} ({} used, {} of kinds not used, {} malformed); bad checksums NMEA {} UBX {} GREIS {}; {} bytes skipped, {} truncated at the end",
            a.file.display(),
            s.bytes,
            s.nmea_frames,
            s.ubx_frames,
            s.greis_frames,
            st.used_frames,
            st.other_frames,
            st.malformed_frames,
            s.nmea_bad_checksum,
            s.ubx_bad_checksum,
            s.greis_bad_checksum,
            s.skipped_bytes,
            s.truncated_bytes
        );
        eprintln!(
            "  {rows} fixes written to {target}; {untimed} epochs without a usable fix or time (NMEA needs a date: --date); {blended} receiver-blended (HNR) solutions left out{}; {headings} dual-antenna headings",
            if a.include_blended {
                ""
            } else {
                " (--include-blended)"
            }
        );
        return Ok(());
    }
    let proto = match a.protocol.as_str() {
        "std" => ImuProtocol::Std,
        "xsens" => ImuProtocol::Xsens,
        _ => ImuProtocol::Navfuse,
    };
    let mut d = ImuDecoder::new(proto);
    d.std_unit = match a.std_angle_unit.as_str() {
        "arcsec" => StdAngleUnit::ArcSec,
        "urad" => StdAngleUnit::MicroRad,
        "mdeg" => StdAngleUnit::MilliDeg,
        u => bail!("--std-angle-unit must be arcsec, urad or mdeg, not {u:?}"),
    };
    let mut header_done = false;
    let (mut rows, mut untimed) = (0u64, 0u64);
    let mut err: Option<std::io::Error> = None;
    for c in data.chunks(4096) {
        d.push(c, |s| {
            let Some(t) = s.sensor_time_s else {
                untimed += 1;
                return;
            };
            let r = match s.data {
                ImuData::Rates {
                    gyro_radps: g,
                    accel_mps2: f,
                } => {
                    let h = if header_done {
                        Ok(())
                    } else {
                        header_done = true;
                        writeln!(out, "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,acc_x_mps2,acc_y_mps2,acc_z_mps2")
                    };
                    h.and_then(|_| {
                        writeln!(out, "{t},{},{},{},{},{},{}", g[0], g[1], g[2], f[0], f[1], f[2])
                    })
                }
                ImuData::Increments {
                    dtheta_rad: g,
                    dvel_mps: f,
                    ..
                } => {
                    let h = if header_done {
                        Ok(())
                    } else {
                        header_done = true;
                        writeln!(out, "t_s,dtheta_x_rad,dtheta_y_rad,dtheta_z_rad,dvel_x_mps,dvel_y_mps,dvel_z_mps")
                    };
                    h.and_then(|_| {
                        writeln!(out, "{t},{},{},{},{},{},{}", g[0], g[1], g[2], f[0], f[1], f[2])
                    })
                }
            };
            if let Err(e) = r {
                err.get_or_insert(e);
            }
            rows += 1;
        });
    }
    if let Some(e) = err {
        return Err(e).context("writing the CSV");
    }
    out.flush()?;
    let st = d.stats();
    eprintln!(
        "{}: {} bytes → {} frames ({} bad checksum, {} malformed, {} bytes skipped); {rows} samples written to {target}, {untimed} without a sensor time",
        a.file.display(),
        st.bytes,
        st.frames,
        st.bad_checksum,
        st.malformed,
        st.skipped_bytes
    );
    Ok(())
}
