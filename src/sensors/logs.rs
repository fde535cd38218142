//! Readers and writers of the plain-text logs: `imu.csv`, `gnss.csv`, `solution.csv`/`truth.csv` of
//! FORMATS.md, and the KF-GINS text formats (IMU: 7 columns `t Δθxyz Δvxyz`; GNSS: 7 columns
//! `t lat lon h σN σE σD` or 13 adding `vN vE vD σvN σvE σvD`; reference `.nav`: `week sow lat lon h vN
//! vE vD roll pitch yaw`). Readers are streaming iterators; a malformed row yields a [`RowError`] and
//! reading continues.

use super::table::{Layout, Row, RowError, TableError, TableReader};
use crate::nav::earth::Geodetic;
use crate::nav::gnss::GnssFix;
use crate::nav::mech::ImuIncrement;
use crate::nav::{Mode, Solution};
use nalgebra::Vector3;
use std::io::{BufRead, Write};

/// One row of an IMU log.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum ImuRecord {
    /// Rates at `t_s`, held until the next sample (FORMATS.md).
    Rate {
        t_s: f64,
        omega_ib_b: Vector3<f64>,
        f_b: Vector3<f64>,
    },
    /// Increments over the interval ending at `t_s` (KF-GINS, or the increment CSV variant).
    Increment {
        t_s: f64,
        dtheta_b: Vector3<f64>,
        dvel_b: Vector3<f64>,
    },
}

impl ImuRecord {
    pub fn t_s(&self) -> f64 {
        match self {
            ImuRecord::Rate { t_s, .. } | ImuRecord::Increment { t_s, .. } => *t_s,
        }
    }
    /// The same record at another time.
    pub fn with_time(&self, t: f64) -> ImuRecord {
        let mut r = *self;
        match &mut r {
            ImuRecord::Rate { t_s, .. } | ImuRecord::Increment { t_s, .. } => *t_s = t,
        }
        r
    }

    /// Whether two records carry exactly the same measured values (a second read of one sample).
    pub fn same_values(&self, o: &ImuRecord) -> bool {
        match (self, o) {
            (
                ImuRecord::Rate {
                    omega_ib_b: a,
                    f_b: b,
                    ..
                },
                ImuRecord::Rate {
                    omega_ib_b: c,
                    f_b: d,
                    ..
                },
            ) => a == c && b == d,
            // Increments of two intervals are never the same sample.
            _ => false,
        }
    }

    /// The same record on a shifted time base and rotated into the body frame (`c_bs`: sensor → body).
    pub fn transformed(&self, dt_s: f64, c_bs: &nalgebra::Matrix3<f64>) -> ImuRecord {
        match *self {
            ImuRecord::Rate {
                t_s,
                omega_ib_b,
                f_b,
            } => ImuRecord::Rate {
                t_s: t_s + dt_s,
                omega_ib_b: c_bs * omega_ib_b,
                f_b: c_bs * f_b,
            },
            ImuRecord::Increment {
                t_s,
                dtheta_b,
                dvel_b,
            } => ImuRecord::Increment {
                t_s: t_s + dt_s,
                dtheta_b: c_bs * dtheta_b,
                dvel_b: c_bs * dvel_b,
            },
        }
    }
}

fn vec3(row: &Row, c: [usize; 3], names: [&str; 3]) -> Result<Vector3<f64>, RowError> {
    Ok(Vector3::new(
        row.req(c[0], names[0])?,
        row.req(c[1], names[1])?,
        row.req(c[2], names[2])?,
    ))
}

fn opt_vec3(row: &Row, c: Option<[usize; 3]>) -> Result<Option<Vector3<f64>>, RowError> {
    let Some(c) = c else { return Ok(None) };
    match (row.num(c[0])?, row.num(c[1])?, row.num(c[2])?) {
        (Some(a), Some(b), Some(d)) => Ok(Some(Vector3::new(a, b, d))),
        _ => Ok(None),
    }
}

fn optional_cols<R: BufRead>(r: &TableReader<R>, names: [&str; 3]) -> Option<[usize; 3]> {
    Some([r.col(names[0])?, r.col(names[1])?, r.col(names[2])?])
}

#[derive(Debug, Clone, Copy)]
enum ImuCols {
    Rates {
        t: usize,
        g: [usize; 3],
        a: [usize; 3],
    },
    Incr {
        t: usize,
        th: [usize; 3],
        dv: [usize; 3],
    },
}

/// Streaming IMU log reader (FORMATS.md CSV with rates or increments, or KF-GINS text).
pub struct ImuLogReader<R: BufRead> {
    t: TableReader<R>,
    cols: ImuCols,
}

impl<R: BufRead> ImuLogReader<R> {
    pub fn new(src: R) -> Result<Self, TableError> {
        let t = TableReader::new(src)?;
        let cols = match t.layout() {
            Layout::Positional => ImuCols::Incr {
                t: 0,
                th: [1, 2, 3],
                dv: [4, 5, 6],
            },
            Layout::CsvHeader => {
                if t.col("gyro_x_radps").is_some() || t.col("dtheta_x_rad").is_none() {
                    let [tc, gx, gy, gz, ax, ay, az] = t.cols([
                        "t_s",
                        "gyro_x_radps",
                        "gyro_y_radps",
                        "gyro_z_radps",
                        "acc_x_mps2",
                        "acc_y_mps2",
                        "acc_z_mps2",
                    ])?;
                    ImuCols::Rates {
                        t: tc,
                        g: [gx, gy, gz],
                        a: [ax, ay, az],
                    }
                } else {
                    let [tc, x, y, z, vx, vy, vz] = t.cols([
                        "t_s",
                        "dtheta_x_rad",
                        "dtheta_y_rad",
                        "dtheta_z_rad",
                        "dvel_x_mps",
                        "dvel_y_mps",
                        "dvel_z_mps",
                    ])?;
                    ImuCols::Incr {
                        t: tc,
                        th: [x, y, z],
                        dv: [vx, vy, vz],
                    }
                }
            }
        };
        Ok(ImuLogReader { t, cols })
    }

    /// True when the log holds increments rather than rates.
    pub fn is_increments(&self) -> bool {
        matches!(self.cols, ImuCols::Incr { .. })
    }

    pub fn next_record(&mut self) -> Option<Result<ImuRecord, RowError>> {
        let cols = self.cols;
        let positional = self.t.layout() == Layout::Positional;
        let row = match self.t.next_row() {
            Ok(Some(r)) => r,
            Ok(None) => return None,
            Err(e) => {
                return Some(Err(RowError {
                    line: 0,
                    msg: e.to_string(),
                }));
            }
        };
        Some(match cols {
            ImuCols::Rates { t, g, a } => (|| {
                Ok(ImuRecord::Rate {
                    t_s: row.req(t, "t_s")?,
                    omega_ib_b: vec3(&row, g, ["gyro_x", "gyro_y", "gyro_z"])?,
                    f_b: vec3(&row, a, ["acc_x", "acc_y", "acc_z"])?,
                })
            })(),
            ImuCols::Incr { t, th, dv } => (|| {
                if positional && row.len() < 7 {
                    return Err(RowError {
                        line: row.line,
                        msg: format!("expected 7 columns, found {}", row.len()),
                    });
                }
                Ok(ImuRecord::Increment {
                    t_s: row.req(t, "t_s")?,
                    dtheta_b: vec3(&row, th, ["dtheta_x", "dtheta_y", "dtheta_z"])?,
                    dvel_b: vec3(&row, dv, ["dvel_x", "dvel_y", "dvel_z"])?,
                })
            })(),
        })
    }
}

impl<R: BufRead> Iterator for ImuLogReader<R> {
    type Item = Result<ImuRecord, RowError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record()
    }
}

/// Turns IMU records into increments: a rate row applies from its time until the next row's; an
/// increment row covers the interval since the previous row.
#[derive(Debug, Clone, Default)]
pub struct IncrementBuilder {
    prev: Option<ImuRecord>,
    /// The last regular interval, for increment rows after a gap.
    last_dt: Option<f64>,
}

impl IncrementBuilder {
    /// Feeds one record (already on the body frame and the filter's time base); returns the increment
    /// it completes. Records whose time does not advance are dropped (`None`); a time more than a
    /// second back is a new time line (the IMU restarted): it starts a new interval.
    pub fn push(&mut self, rec: ImuRecord) -> Option<ImuIncrement> {
        let prev = self.prev;
        if let Some(p) = prev {
            if rec.t_s() < p.t_s() - 1.0 {
                self.prev = Some(rec);
                return None;
            }
            if rec.t_s() <= p.t_s() {
                return None;
            }
        }
        self.prev = Some(rec);
        let p = prev?;
        let dt = rec.t_s() - p.t_s();
        // An increment row after a gap holds one sample's worth, not the gap's: it keeps the regular
        // interval, and the engine sees (and coasts over) the gap from the times.
        let regular = match self.last_dt {
            Some(l) if dt > 2.5 * l => l,
            _ => {
                self.last_dt = Some(dt);
                dt
            }
        };
        Some(match (p, rec) {
            (
                ImuRecord::Rate {
                    omega_ib_b, f_b, ..
                },
                _,
            ) => ImuIncrement::from_rates(rec.t_s(), dt, &omega_ib_b, &f_b),
            (
                _,
                ImuRecord::Increment {
                    t_s,
                    dtheta_b,
                    dvel_b,
                },
            ) => ImuIncrement {
                t_s,
                dt_s: regular,
                dtheta_b,
                dvel_b,
            },
            (
                ImuRecord::Increment { .. },
                ImuRecord::Rate {
                    t_s,
                    omega_ib_b,
                    f_b,
                },
            ) => ImuIncrement::from_rates(t_s, dt, &omega_ib_b, &f_b),
        })
    }
}

#[derive(Debug, Clone, Copy)]
enum GnssCols {
    Csv {
        t: usize,
        pos: [usize; 3],
        vel: Option<[usize; 3]>,
        sp: Option<[usize; 3]>,
        sv: Option<[usize; 3]>,
    },
    KfGins,
}

/// Streaming GNSS log reader (FORMATS.md CSV or KF-GINS text).
pub struct GnssLogReader<R: BufRead> {
    t: TableReader<R>,
    cols: GnssCols,
}

impl<R: BufRead> GnssLogReader<R> {
    pub fn new(src: R) -> Result<Self, TableError> {
        let t = TableReader::new(src)?;
        let cols = match t.layout() {
            Layout::Positional => GnssCols::KfGins,
            Layout::CsvHeader => {
                let [tc, la, lo, al] = t.cols(["t_s", "lat_deg", "lon_deg", "alt_m"])?;
                GnssCols::Csv {
                    t: tc,
                    pos: [la, lo, al],
                    vel: optional_cols(&t, ["vn_mps", "ve_mps", "vd_mps"]),
                    sp: optional_cols(&t, ["std_n_m", "std_e_m", "std_d_m"]),
                    sv: optional_cols(&t, ["std_vn_mps", "std_ve_mps", "std_vd_mps"]),
                }
            }
        };
        Ok(GnssLogReader { t, cols })
    }

    pub fn next_fix(&mut self) -> Option<Result<GnssFix, RowError>> {
        let cols = self.cols;
        let row = match self.t.next_row() {
            Ok(Some(r)) => r,
            Ok(None) => return None,
            Err(e) => {
                return Some(Err(RowError {
                    line: 0,
                    msg: e.to_string(),
                }));
            }
        };
        let parse = || -> Result<GnssFix, RowError> {
            match cols {
                GnssCols::Csv {
                    t,
                    pos,
                    vel,
                    sp,
                    sv,
                } => {
                    let p = match (row.num(pos[0])?, row.num(pos[1])?, row.num(pos[2])?) {
                        (Some(a), Some(b), Some(c)) => Some(Geodetic::from_deg(a, b, c)),
                        _ => None,
                    };
                    Ok(GnssFix {
                        t_s: row.req(t, "t_s")?,
                        pos: p,
                        std_pos_ned_m: opt_vec3(&row, sp)?,
                        v_n: opt_vec3(&row, vel)?,
                        std_v_n_mps: opt_vec3(&row, sv)?,
                    })
                }
                GnssCols::KfGins => {
                    if row.len() != 7 && row.len() != 13 {
                        return Err(RowError {
                            line: row.line,
                            msg: format!(
                                "a KF-GINS GNSS row has 7 or 13 columns, this one {}",
                                row.len()
                            ),
                        });
                    }
                    let n = |i| row.req(i, "value");
                    let mut f = GnssFix {
                        t_s: n(0)?,
                        pos: Some(Geodetic::from_deg(n(1)?, n(2)?, n(3)?)),
                        std_pos_ned_m: Some(Vector3::new(n(4)?, n(5)?, n(6)?)),
                        v_n: None,
                        std_v_n_mps: None,
                    };
                    if row.len() == 13 {
                        f.v_n = Some(Vector3::new(n(7)?, n(8)?, n(9)?));
                        f.std_v_n_mps = Some(Vector3::new(n(10)?, n(11)?, n(12)?));
                    }
                    Ok(f)
                }
            }
        };
        Some(parse())
    }
}

impl<R: BufRead> Iterator for GnssLogReader<R> {
    type Item = Result<GnssFix, RowError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_fix()
    }
}

/// One row of a solution, truth or reference file.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NavRecord {
    pub t_s: f64,
    pub pos: Option<Geodetic>,
    pub v_n: Option<Vector3<f64>>,
    /// (roll, pitch, yaw) [deg]
    pub euler_deg: Option<Vector3<f64>>,
    /// Yaw alone when roll/pitch are missing (e.g. a heading reference).
    pub yaw_deg: Option<f64>,
    pub std_pos_ned_m: Option<Vector3<f64>>,
    pub std_euler_deg: Option<Vector3<f64>>,
    pub mode: Option<Mode>,
}

#[derive(Debug, Clone, Copy)]
struct NavCols {
    t: usize,
    pos: Option<[usize; 3]>,
    vel: Option<[usize; 3]>,
    att: [Option<usize>; 3],
    sp: Option<[usize; 3]>,
    sa: Option<[usize; 3]>,
    mode: Option<usize>,
    kfgins: bool,
}

/// Streaming reader of solution/truth/reference files (FORMATS.md CSV, or KF-GINS `.nav`).
pub struct NavLogReader<R: BufRead> {
    t: TableReader<R>,
    cols: NavCols,
}

impl<R: BufRead> NavLogReader<R> {
    pub fn new(src: R) -> Result<Self, TableError> {
        let t = TableReader::new(src)?;
        let cols = match t.layout() {
            Layout::Positional => NavCols {
                t: 1,
                pos: Some([2, 3, 4]),
                vel: Some([5, 6, 7]),
                att: [Some(8), Some(9), Some(10)],
                sp: None,
                sa: None,
                mode: None,
                kfgins: true,
            },
            Layout::CsvHeader => {
                let [tc] = t.cols(["t_s"])?;
                NavCols {
                    t: tc,
                    pos: optional_cols(&t, ["lat_deg", "lon_deg", "alt_m"]),
                    vel: optional_cols(&t, ["vn_mps", "ve_mps", "vd_mps"]),
                    att: [t.col("roll_deg"), t.col("pitch_deg"), t.col("yaw_deg")],
                    sp: optional_cols(&t, ["std_n_m", "std_e_m", "std_d_m"]),
                    sa: optional_cols(&t, ["std_roll_deg", "std_pitch_deg", "std_yaw_deg"]),
                    mode: t.col("mode"),
                    kfgins: false,
                }
            }
        };
        Ok(NavLogReader { t, cols })
    }

    pub fn next_record(&mut self) -> Option<Result<NavRecord, RowError>> {
        let c = self.cols;
        let row = match self.t.next_row() {
            Ok(Some(r)) => r,
            Ok(None) => return None,
            Err(e) => {
                return Some(Err(RowError {
                    line: 0,
                    msg: e.to_string(),
                }));
            }
        };
        let parse = || -> Result<NavRecord, RowError> {
            if c.kfgins && row.len() < 11 {
                return Err(RowError {
                    line: row.line,
                    msg: format!("a KF-GINS .nav row has 11 columns, this one {}", row.len()),
                });
            }
            let pos = opt_vec3(&row, c.pos)?.map(|p| Geodetic::from_deg(p.x, p.y, p.z));
            let att = [
                c.att[0].map(|i| row.num(i)).transpose()?.flatten(),
                c.att[1].map(|i| row.num(i)).transpose()?.flatten(),
                c.att[2].map(|i| row.num(i)).transpose()?.flatten(),
            ];
            let euler = match att {
                [Some(r), Some(p), Some(y)] => Some(Vector3::new(r, p, y)),
                _ => None,
            };
            let mode = match c.mode.and_then(|i| row.str(i)) {
                None => None,
                Some("align") => Some(Mode::Align),
                Some("nav") => Some(Mode::Nav),
                Some("coast") => Some(Mode::Coast),
                Some("degraded") => Some(Mode::Degraded),
                Some(other) => {
                    return Err(RowError {
                        line: row.line,
                        msg: format!("unknown mode '{other}'"),
                    });
                }
            };
            Ok(NavRecord {
                t_s: row.req(c.t, "t_s")?,
                pos,
                v_n: opt_vec3(&row, c.vel)?,
                euler_deg: euler,
                yaw_deg: att[2],
                std_pos_ned_m: opt_vec3(&row, c.sp)?,
                std_euler_deg: opt_vec3(&row, c.sa)?,
                mode,
            })
        };
        Some(parse())
    }
}

impl<R: BufRead> Iterator for NavLogReader<R> {
    type Item = Result<NavRecord, RowError>;
    fn next(&mut self) -> Option<Self::Item> {
        self.next_record()
    }
}

/// Writes `imu.csv` with rates (each row's rate is the mean over the interval to the next row, so that a
/// reader that holds the rate reproduces the increments exactly).
pub fn write_imu_rates<W: Write>(
    w: &mut W,
    t0_s: f64,
    incs: &[ImuIncrement],
) -> std::io::Result<()> {
    writeln!(
        w,
        "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,acc_x_mps2,acc_y_mps2,acc_z_mps2"
    )?;
    let mut t_start = t0_s;
    for inc in incs {
        let g = inc.dtheta_b / inc.dt_s;
        let a = inc.dvel_b / inc.dt_s;
        writeln!(
            w,
            "{},{},{},{},{},{},{}",
            t_start, g.x, g.y, g.z, a.x, a.y, a.z
        )?;
        t_start = inc.t_s;
    }
    // The closing row carries the end time of the last interval.
    if let Some(last) = incs.last() {
        let g = last.dtheta_b / last.dt_s;
        let a = last.dvel_b / last.dt_s;
        writeln!(
            w,
            "{},{},{},{},{},{},{}",
            last.t_s, g.x, g.y, g.z, a.x, a.y, a.z
        )?;
    }
    Ok(())
}

pub const GNSS_HEADER: &str = "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,std_n_m,std_e_m,std_d_m,std_vn_mps,std_ve_mps,std_vd_mps";

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

pub fn write_gnss_row<W: Write>(w: &mut W, f: &GnssFix) -> std::io::Result<()> {
    let (la, lo, al) = f
        .pos
        .map(|p| {
            (
                Some(p.lat_rad.to_degrees()),
                Some(p.lon_rad.to_degrees()),
                Some(p.alt_m),
            )
        })
        .unwrap_or((None, None, None));
    let v3 = |v: Option<Vector3<f64>>, i: usize| v.map(|v| v[i]);
    writeln!(
        w,
        "{},{},{},{},{},{},{},{},{},{},{},{},{}",
        f.t_s,
        opt(la),
        opt(lo),
        opt(al),
        opt(v3(f.v_n, 0)),
        opt(v3(f.v_n, 1)),
        opt(v3(f.v_n, 2)),
        opt(v3(f.std_pos_ned_m, 0)),
        opt(v3(f.std_pos_ned_m, 1)),
        opt(v3(f.std_pos_ned_m, 2)),
        opt(v3(f.std_v_n_mps, 0)),
        opt(v3(f.std_v_n_mps, 1)),
        opt(v3(f.std_v_n_mps, 2)),
    )
}

pub const NAV_HEADER: &str =
    "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg";

/// Writes one truth row (full precision).
pub fn write_truth_row<W: Write>(
    w: &mut W,
    t_s: f64,
    pos: &Geodetic,
    v_n: &Vector3<f64>,
    euler_rad: &Vector3<f64>,
) -> std::io::Result<()> {
    writeln!(
        w,
        "{},{},{},{},{},{},{},{},{},{}",
        t_s,
        pos.lat_rad.to_degrees(),
        pos.lon_rad.to_degrees(),
        pos.alt_m,
        v_n.x,
        v_n.y,
        v_n.z,
        euler_rad.x.to_degrees(),
        euler_rad.y.to_degrees(),
        euler_rad.z.to_degrees()
    )
}

pub const SOLUTION_HEADER: &str = "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,std_n_m,std_e_m,std_d_m,std_vn_mps,std_ve_mps,std_vd_mps,std_roll_deg,std_pitch_deg,std_yaw_deg,mode,gyro_bias_x_dph,gyro_bias_y_dph,gyro_bias_z_dph,acc_bias_x_mg,acc_bias_y_mg,acc_bias_z_mg";

/// Columns appended when the filter estimates its calibration states (`filter.time_offset_state`,
/// `filter.lever_arm_state`): the time offset and the total lever arm with their 1-σ; empty until
/// the filter runs.
pub const SOLUTION_CALIB_COLUMNS: &str = "time_offset_s,std_time_offset_s,lever_x_m,lever_y_m,lever_z_m,std_lever_x_m,std_lever_y_m,std_lever_z_m";

/// The solution CSV's header, with the calibration columns or not.
pub fn solution_header(calib: bool) -> String {
    if calib {
        format!("{SOLUTION_HEADER},{SOLUTION_CALIB_COLUMNS}")
    } else {
        SOLUTION_HEADER.to_string()
    }
}

/// Writes one solution row (fixed decimals per column, see `super::fastfmt`), with the columns of
/// [`solution_header`]`(calib)`.
pub fn write_solution_row<W: Write>(w: &mut W, s: &Solution, calib: bool) -> std::io::Result<()> {
    use super::fastfmt::push_fixed;
    let (r, p, y) = s.euler();
    let dph = 180.0 / std::f64::consts::PI * 3600.0;
    let mg = 1000.0 / crate::nav::imu_spec::G0;
    let head: [(f64, usize); 19] = [
        (s.t_s, 6),
        (s.pos.lat_rad.to_degrees(), 10),
        (s.pos.lon_rad.to_degrees(), 10),
        (s.pos.alt_m, 4),
        (s.v_n.x, 4),
        (s.v_n.y, 4),
        (s.v_n.z, 4),
        (r.to_degrees(), 5),
        (p.to_degrees(), 5),
        (y.to_degrees(), 5),
        (s.std_pos_ned_m.x, 4),
        (s.std_pos_ned_m.y, 4),
        (s.std_pos_ned_m.z, 4),
        (s.std_v_n_mps.x, 4),
        (s.std_v_n_mps.y, 4),
        (s.std_v_n_mps.z, 4),
        (s.std_euler_rad.x.to_degrees(), 5),
        (s.std_euler_rad.y.to_degrees(), 5),
        (s.std_euler_rad.z.to_degrees(), 5),
    ];
    let tail: [(f64, usize); 6] = [
        (s.sensor.bg_b.x * dph, 3),
        (s.sensor.bg_b.y * dph, 3),
        (s.sensor.bg_b.z * dph, 3),
        (s.sensor.ba_b.x * mg, 4),
        (s.sensor.ba_b.y * mg, 4),
        (s.sensor.ba_b.z * mg, 4),
    ];
    let mut b = Vec::with_capacity(320);
    for (i, (v, d)) in head.iter().enumerate() {
        if i > 0 {
            b.push(b',');
        }
        push_fixed(&mut b, *v, *d);
    }
    b.push(b',');
    b.extend_from_slice(s.mode.as_str().as_bytes());
    for (v, d) in tail {
        b.push(b',');
        push_fixed(&mut b, v, d);
    }
    if calib {
        match &s.calib {
            Some(c) => {
                let l = &c.lever_arm_b;
                let sl = &c.std_lever_arm_m;
                for (v, d) in [
                    (c.time_offset_s, 5),
                    (c.std_time_offset_s, 5),
                    (l.x, 4),
                    (l.y, 4),
                    (l.z, 4),
                    (sl.x, 4),
                    (sl.y, 4),
                    (sl.z, 4),
                ] {
                    b.push(b',');
                    push_fixed(&mut b, v, d);
                }
            }
            None => b.extend_from_slice(b",,,,,,,,"),
        }
    }
    b.push(b'\n');
    w.write_all(&b)
}

pub const REPORT_HEADER: &str = "t_s,kind,accepted,reason,nis,test_ratio,innov_0,innov_1,innov_2,innov_std_0,innov_std_1,innov_std_2,fading,r_scale_pos,r_scale_vel,q_scale_gyro";

/// Writes one measurement update report.
pub fn write_report_row<W: Write>(
    w: &mut W,
    r: &crate::nav::eskf::UpdateReport,
    noise: &crate::nav::adapt::NoiseScales,
) -> std::io::Result<()> {
    let kind = match r.kind {
        crate::nav::eskf::MeasKind::GnssPosition => "gnss_position",
        crate::nav::eskf::MeasKind::GnssVelocity => "gnss_velocity",
        crate::nav::eskf::MeasKind::ZeroVelocity => "zero_velocity",
        crate::nav::eskf::MeasKind::Heading => "heading",
        crate::nav::eskf::MeasKind::NonHolonomic => "nonholonomic",
    };
    let reason = r
        .reason
        .map(|x| format!("{x:?}").to_lowercase())
        .unwrap_or_default();
    writeln!(
        w,
        "{:.6},{kind},{},{reason},{:.4},{:.4},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.3},{:.3},{:.3},{:.3}",
        r.t_s,
        r.accepted as u8,
        r.nis,
        r.test_ratio,
        r.innovation[0],
        r.innovation[1],
        r.innovation[2],
        r.innovation_std[0],
        r.innovation_std[1],
        r.innovation_std[2],
        noise.fading,
        noise.gnss_position,
        noise.gnss_velocity,
        noise.heading
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_written_are_read_back_as_the_same_increments() {
        let incs: Vec<ImuIncrement> = (1..=5)
            .map(|k| ImuIncrement {
                t_s: 100.0 + k as f64 * 0.01,
                dt_s: 0.01,
                dtheta_b: Vector3::new(1e-4 * k as f64, -2e-5, 3.3e-6),
                dvel_b: Vector3::new(0.001, 0.0, -0.0980665 + k as f64 * 1e-5),
            })
            .collect();
        let mut buf = Vec::new();
        write_imu_rates(&mut buf, 100.0, &incs).unwrap();
        let mut b = IncrementBuilder::default();
        let back: Vec<ImuIncrement> = ImuLogReader::new(&buf[..])
            .unwrap()
            .filter_map(|r| b.push(r.unwrap()))
            .collect();
        assert_eq!(back.len(), incs.len());
        // Exact but for the time base: Δt recomputed from stamps near 100 s carries their rounding
        // (ulp 1.4e−14 s, so ~1e−12 relative).
        for (a, b) in incs.iter().zip(&back) {
            assert!((a.t_s - b.t_s).abs() < 1e-12);
            assert!((a.dtheta_b - b.dtheta_b).norm() < 1e-11 * a.dtheta_b.norm());
            assert!((a.dvel_b - b.dvel_b).norm() < 1e-11 * a.dvel_b.norm());
        }
    }

    #[test]
    fn kfgins_formats() {
        let imu = "456300.005 1e-5 -2e-5 3e-5 0.001 0.002 -0.098\n456300.010 1e-5 -2e-5 3e-5 0.001 0.002 -0.098\n";
        let mut r = ImuLogReader::new(imu.as_bytes()).unwrap();
        assert!(r.is_increments());
        let mut b = IncrementBuilder::default();
        assert!(b.push(r.next().unwrap().unwrap()).is_none());
        let inc = b.push(r.next().unwrap().unwrap()).unwrap();
        assert!((inc.dt_s - 0.005).abs() < 1e-9);
        assert_eq!(inc.dtheta_b.y, -2e-5);
        let gnss = "456300.0 30.4 114.2 20.5 0.01 0.01 0.02\n456301.0 30.4 114.2 20.5 0.01 0.01 0.02 1 2 3 0.1 0.1 0.1\n456302 1 2\n";
        let fixes: Vec<_> = GnssLogReader::new(gnss.as_bytes()).unwrap().collect();
        assert!(fixes[0].as_ref().unwrap().v_n.is_none());
        assert_eq!(fixes[1].as_ref().unwrap().v_n.unwrap().z, 3.0);
        assert_eq!(fixes[2].as_ref().unwrap_err().line, 3);
        let nav = "2017 456300.0 30.4 114.2 20.5 1 2 3 0.5 -0.5 270.0\n";
        let n = NavLogReader::new(nav.as_bytes())
            .unwrap()
            .next()
            .unwrap()
            .unwrap();
        assert_eq!(n.t_s, 456300.0);
        assert_eq!(n.euler_deg.unwrap().z, 270.0);
    }

    #[test]
    fn bad_rows_are_reported_with_their_line_and_reading_continues() {
        let text = "t_s,gyro_x_radps,gyro_y_radps,gyro_z_radps,acc_x_mps2,acc_y_mps2,acc_z_mps2\n1,0,0,0,0,0,-9.8\n2,0,abc,0,0,0,-9.8\n3,0,0,0,0,0\n4,0,0,0,0,0,-9.8\n";
        let recs: Vec<_> = ImuLogReader::new(text.as_bytes()).unwrap().collect();
        assert_eq!(recs.len(), 4);
        assert!(recs[0].is_ok() && recs[3].is_ok());
        assert_eq!(recs[1].as_ref().unwrap_err().line, 3);
        assert_eq!(recs[2].as_ref().unwrap_err().line, 4);
        assert!(ImuLogReader::new("t_s,foo\n".as_bytes()).is_err());
    }
}
