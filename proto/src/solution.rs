//! The solution CSV of ../shared/FORMATS.md (`navfuse replay --out`, `post`), read by the bridges
//! that re-send a flight from a file (`--from-solution`), and a wire [`Pose`] as the same row.
//!
//! Columns are found by their header names; the first ten (`t_s`, position, NED velocity, ZYX
//! Euler angles in degrees) are required, the σ columns and `mode` are optional (NaN and
//! [`Mode::Nav`] when absent; a bridge that needs them asks for them by name). A row that does not
//! parse, has a non-finite required value or is not newer than the row before is counted and skipped.

use crate::{Mode, Pose, Versioned};
use std::io::{BufRead, BufReader};

/// One solution row: frames and units of FORMATS.md (NED, FRD, degrees for angles).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolutionRow {
    /// Time of validity [s] on the solution's time base (live: the node host's CLOCK_MONOTONIC).
    pub t_s: f64,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Height above the WGS84 ellipsoid [m].
    pub alt_m: f64,
    pub v_ned_mps: [f64; 3],
    pub rpy_deg: [f64; 3],
    pub std_ned_m: [f64; 3],
    pub std_v_ned_mps: [f64; 3],
    pub std_rpy_deg: [f64; 3],
    pub mode: Mode,
    /// Body angular rate [rad/s, FRD] when the source has it (a live pose); NaN from a file.
    pub omega_b_radps: [f64; 3],
}

const REQUIRED: [&str; 10] = [
    "t_s",
    "lat_deg",
    "lon_deg",
    "alt_m",
    "vn_mps",
    "ve_mps",
    "vd_mps",
    "roll_deg",
    "pitch_deg",
    "yaw_deg",
];
const OPTIONAL: [&str; 9] = [
    "std_n_m",
    "std_e_m",
    "std_d_m",
    "std_vn_mps",
    "std_ve_mps",
    "std_vd_mps",
    "std_roll_deg",
    "std_pitch_deg",
    "std_yaw_deg",
];

fn mode_of(s: &str) -> Option<Mode> {
    Some(match s {
        "align" => Mode::Align,
        "nav" => Mode::Nav,
        "coast" => Mode::Coast,
        "degraded" => Mode::Degraded,
        _ => return None,
    })
}

/// Reads a solution CSV; `also_required` names optional columns the caller cannot do without.
/// Returns the rows and the number of rows skipped.
pub fn read_solution_csv(
    path: &str,
    also_required: &[&str],
) -> Result<(Vec<SolutionRow>, u64), String> {
    let f = std::fs::File::open(path).map_err(|e| format!("cannot open {path}: {e}"))?;
    let mut lines = BufReader::new(f).lines();
    let header = loop {
        let l = lines
            .next()
            .ok_or_else(|| format!("{path}: empty"))?
            .map_err(|e| format!("{path}: {e}"))?;
        if !l.starts_with('#') {
            break l;
        }
    };
    let cols: Vec<&str> = header.trim().split(',').map(str::trim).collect();
    let find = |n: &str| cols.iter().position(|c| *c == n);
    for n in REQUIRED.iter().chain(also_required) {
        if find(n).is_none() {
            return Err(format!(
                "{path}: no column {n} (is it a navfuse solution CSV?)"
            ));
        }
    }
    let req: Vec<usize> = REQUIRED.iter().filter_map(|n| find(n)).collect();
    let opt: Vec<Option<usize>> = OPTIONAL.iter().map(|n| find(n)).collect();
    let mode_col = find("mode");
    let (mut rows, mut bad) = (Vec::<SolutionRow>::new(), 0u64);
    for line in lines {
        let Ok(line) = line else {
            bad += 1;
            continue;
        };
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.trim().split(',').collect();
        let num = |k: usize| f.get(k).and_then(|s| s.trim().parse::<f64>().ok());
        let v: Option<Vec<f64>> = req.iter().map(|&k| num(k)).collect();
        let Some(v) = v.filter(|v| v.iter().all(|x| x.is_finite())) else {
            bad += 1;
            continue;
        };
        let o: Vec<f64> = opt
            .iter()
            .map(|k| k.and_then(num).unwrap_or(f64::NAN))
            .collect();
        let mode = match mode_col {
            None => Mode::Nav,
            Some(k) => match f.get(k).and_then(|s| mode_of(s.trim())) {
                Some(m) => m,
                None => {
                    bad += 1;
                    continue;
                }
            },
        };
        if rows.last().is_some_and(|r| v[0] <= r.t_s) {
            bad += 1;
            continue;
        }
        rows.push(SolutionRow {
            t_s: v[0],
            lat_deg: v[1],
            lon_deg: v[2],
            alt_m: v[3],
            v_ned_mps: [v[4], v[5], v[6]],
            rpy_deg: [v[7], v[8], v[9]],
            std_ned_m: [o[0], o[1], o[2]],
            std_v_ned_mps: [o[3], o[4], o[5]],
            std_rpy_deg: [o[6], o[7], o[8]],
            mode,
            omega_b_radps: [f64::NAN; 3],
        });
    }
    Ok((rows, bad))
}

impl SolutionRow {
    /// A wire pose as a row: the time line is the node host's CLOCK_MONOTONIC (continuous before
    /// GPS time is known and across week rollovers).
    pub fn of_pose(p: &Pose) -> SolutionRow {
        let f = |x: [f32; 3]| x.map(f64::from);
        SolutionRow {
            t_s: p.t_host_ns as f64 * 1e-9,
            lat_deg: p.lat_deg,
            lon_deg: p.lon_deg,
            alt_m: p.alt_m,
            v_ned_mps: f(p.vel_ned_mps),
            rpy_deg: f(p.euler_rad).map(f64::to_degrees),
            std_ned_m: f(p.std_pos_ned_m),
            std_v_ned_mps: f(p.std_vel_ned_mps),
            std_rpy_deg: f(p.std_euler_rad).map(f64::to_degrees),
            mode: p.mode,
            omega_b_radps: f(p.omega_b_radps),
        }
    }

    /// Whether position, velocity and attitude are all finite (a corrupt pose may still decode).
    pub fn is_finite(&self) -> bool {
        [self.t_s, self.lat_deg, self.lon_deg, self.alt_m]
            .iter()
            .chain(&self.v_ned_mps)
            .chain(&self.rpy_deg)
            .all(|x| x.is_finite())
    }
}

/// What a live subscriber keeps of a stream of encoded poses: each one that decodes, is finite and
/// is newer than the last kept, as a row; the rest are counted.
#[derive(Debug)]
pub struct PoseFilter {
    last_t: f64,
    last_err: String,
    /// Poses skipped so far.
    pub skipped: u64,
}

impl Default for PoseFilter {
    fn default() -> Self {
        PoseFilter {
            last_t: f64::NEG_INFINITY,
            last_err: String::new(),
            skipped: 0,
        }
    }
}

impl PoseFilter {
    /// The pose and its row, or `Err(Some(reason))` the first time in a row a kind of decoding
    /// error occurs (to be reported once, not per sample), `Err(None)` for any other skip.
    pub fn accept(&mut self, payload: &[u8]) -> Result<(Pose, SolutionRow), Option<String>> {
        let pose = match Pose::decode(payload) {
            Ok(p) => p,
            Err(e) => {
                self.skipped += 1;
                let msg = e.to_string();
                if msg == self.last_err {
                    return Err(None);
                }
                self.last_err = msg.clone();
                return Err(Some(msg));
            }
        };
        let r = SolutionRow::of_pose(&pose);
        // Also refuses a NaN time: t_host_ns is an integer, but a corrupt pose may still decode.
        if !r.is_finite() || r.t_s.partial_cmp(&self.last_t) != Some(std::cmp::Ordering::Greater) {
            self.skipped += 1;
            return Err(None);
        }
        self.last_t = r.t_s;
        Ok((pose, r))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_by_header_name_and_skips_what_it_cannot_use() {
        let dir = std::env::temp_dir().join(format!("navfuse-proto-sol-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("s.csv");
        std::fs::write(
            &p,
            "# comment\nmode,t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,std_yaw_deg\n\
             align,1.0,47,8,500,1,2,3,4,5,6,30\n\
             nav,1.0,47,8,500,1,2,3,4,5,6,1\n\
             nav,2.0,47,8,NaN,1,2,3,4,5,6,1\n\
             bogus,3.0,47,8,500,1,2,3,4,5,6,1\n\
             nav,4.0,47,8,500,1,2,3,4,5,6,\n",
        )
        .unwrap();
        let path = p.to_str().unwrap();
        let (rows, bad) = read_solution_csv(path, &[]).unwrap();
        assert_eq!(bad, 3, "a repeated time, a NaN altitude, an unknown mode");
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].mode, Mode::Align);
        assert_eq!(rows[0].std_rpy_deg[2], 30.0);
        assert!(rows[1].std_rpy_deg[2].is_nan() && rows[1].std_ned_m[0].is_nan());
        assert_eq!(rows[1].v_ned_mps, [1.0, 2.0, 3.0]);
        let e = read_solution_csv(path, &["std_d_m"]).unwrap_err();
        assert!(e.contains("no column std_d_m"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_live_stream_keeps_newer_finite_poses_and_reports_each_kind_of_error_once() {
        let mut p = Pose {
            schema: crate::SCHEMA_VERSION,
            minor: crate::SCHEMA_MINOR,
            seq: 0,
            gps_week: 0,
            t_gps_s: f64::NAN,
            t_tai_ns: 0,
            t_host_ns: 2_000_000_000,
            t_host_unix_ns: 0,
            lat_deg: 47.0,
            lon_deg: 8.0,
            alt_m: 500.0,
            vel_ned_mps: [0.0; 3],
            q_nb: [1.0, 0.0, 0.0, 0.0],
            euler_rad: [0.0; 3],
            omega_b_radps: [0.0; 3],
            std_pos_ned_m: [0.1; 3],
            std_vel_ned_mps: [0.1; 3],
            std_euler_rad: [0.01; 3],
            mode: Mode::Nav,
        };
        let mut f = PoseFilter::default();
        assert!(f.accept(&p.encode()).is_ok());
        assert_eq!(f.accept(&p.encode()).unwrap_err(), None, "not newer");
        p.t_host_ns += 1;
        p.alt_m = f64::NAN;
        assert_eq!(f.accept(&p.encode()).unwrap_err(), None, "not finite");
        assert!(f.accept(b"\x09").unwrap_err().is_some(), "reported");
        assert_eq!(f.accept(b"\x09").unwrap_err(), None, "once");
        p.alt_m = 500.0;
        let (_, r) = f.accept(&p.encode()).unwrap();
        assert_eq!(r.t_s, 2.000000001);
        assert_eq!(f.skipped, 4);
    }
}
