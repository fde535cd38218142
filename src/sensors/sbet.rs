//! SBET ("smoothed best estimate of trajectory"), the trajectory format airborne laser scanning and
//! photogrammetry software reads, and its companion accuracy file (smrmsg). Both are headerless
//! streams of little-endian f64 records.
//!
//! **SBET**, 17 doubles per record (SI units, angles in radians):
//! time [s, the solution's time base: GPS seconds of week for GNSS-timed logs], latitude, longitude,
//! altitude [m, ellipsoidal], x / y / z velocity [m/s; with a wander angle of 0 these are north,
//! east, down], roll, pitch, platform heading (true heading, from north, clockwise), wander angle
//! (always 0 here: the x axis points north), x / y / z body acceleration [m/s², body FRD: the
//! kinematic acceleration from consecutive velocities, rotated into the body], x / y / z body angular
//! rate [rad/s, body FRD, w.r.t. inertial space, bias-corrected].
//!
//! **smrmsg**, 10 doubles per record: time [s], north / east / down position σ [m], north / east /
//! down velocity σ [m/s], roll / pitch / heading σ [arc minutes] (the units POSPac writes).

use crate::nav::Solution;
use std::io::{self, Read, Write};

/// One SBET record.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Record {
    pub t_s: f64,
    pub lat_rad: f64,
    pub lon_rad: f64,
    pub alt_m: f64,
    pub v_xyz_mps: [f64; 3],
    pub roll_rad: f64,
    pub pitch_rad: f64,
    pub heading_rad: f64,
    pub wander_rad: f64,
    pub accel_b_mps2: [f64; 3],
    pub rate_b_radps: [f64; 3],
}

impl Record {
    /// From a solution; the body acceleration from the velocity change since `prev` (0 without one).
    pub fn from_solution(s: &Solution, prev: Option<&Solution>) -> Record {
        let (roll, pitch, yaw) = s.euler();
        let a_n = match prev {
            Some(p) if s.t_s > p.t_s => (s.v_n - p.v_n) / (s.t_s - p.t_s),
            _ => nalgebra::Vector3::zeros(),
        };
        let a_b = s.q_nb.inverse() * a_n;
        Record {
            t_s: s.t_s,
            lat_rad: s.pos.lat_rad,
            lon_rad: s.pos.lon_rad,
            alt_m: s.pos.alt_m,
            v_xyz_mps: [s.v_n.x, s.v_n.y, s.v_n.z],
            roll_rad: roll,
            pitch_rad: pitch,
            heading_rad: yaw,
            wander_rad: 0.0,
            accel_b_mps2: [a_b.x, a_b.y, a_b.z],
            rate_b_radps: [s.omega_ib_b.x, s.omega_ib_b.y, s.omega_ib_b.z],
        }
    }

    pub fn to_array(&self) -> [f64; 17] {
        let v = self.v_xyz_mps;
        let a = self.accel_b_mps2;
        let w = self.rate_b_radps;
        [
            self.t_s,
            self.lat_rad,
            self.lon_rad,
            self.alt_m,
            v[0],
            v[1],
            v[2],
            self.roll_rad,
            self.pitch_rad,
            self.heading_rad,
            self.wander_rad,
            a[0],
            a[1],
            a[2],
            w[0],
            w[1],
            w[2],
        ]
    }

    pub fn from_array(x: &[f64; 17]) -> Record {
        Record {
            t_s: x[0],
            lat_rad: x[1],
            lon_rad: x[2],
            alt_m: x[3],
            v_xyz_mps: [x[4], x[5], x[6]],
            roll_rad: x[7],
            pitch_rad: x[8],
            heading_rad: x[9],
            wander_rad: x[10],
            accel_b_mps2: [x[11], x[12], x[13]],
            rate_b_radps: [x[14], x[15], x[16]],
        }
    }
}

fn write_f64s<W: Write>(w: &mut W, v: &[f64]) -> io::Result<()> {
    let mut buf = [0u8; 17 * 8];
    for (i, x) in v.iter().enumerate() {
        buf[8 * i..8 * i + 8].copy_from_slice(&x.to_le_bytes());
    }
    w.write_all(&buf[..8 * v.len()])
}

pub fn write_record<W: Write>(w: &mut W, r: &Record) -> io::Result<()> {
    write_f64s(w, &r.to_array())
}

/// The smrmsg record of a solution (σ of position, velocity, attitude).
pub fn write_accuracy<W: Write>(w: &mut W, s: &Solution) -> io::Result<()> {
    let arcmin = 180.0 / std::f64::consts::PI * 60.0;
    let p = s.std_pos_ned_m;
    let v = s.std_v_n_mps;
    let e = s.std_euler_rad * arcmin;
    write_f64s(w, &[s.t_s, p.x, p.y, p.z, v.x, v.y, v.z, e.x, e.y, e.z])
}

/// Reads a whole SBET stream; a trailing partial record is an error (a truncated file).
pub fn read_records<R: Read>(mut r: R) -> io::Result<Vec<Record>> {
    let mut bytes = Vec::new();
    r.read_to_end(&mut bytes)?;
    if bytes.len() % (17 * 8) != 0 {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!(
                "SBET: {} bytes is not a whole number of 136-byte records",
                bytes.len()
            ),
        ));
    }
    Ok(bytes
        .chunks_exact(17 * 8)
        .map(|c| {
            let x: [f64; 17] = std::array::from_fn(|i| {
                f64::from_le_bytes(c[8 * i..8 * i + 8].try_into().unwrap_or([0; 8]))
            });
            Record::from_array(&x)
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_are_136_little_endian_bytes_in_the_documented_order() {
        let r = Record {
            t_s: 1.0,
            lat_rad: 2.0,
            lon_rad: 3.0,
            alt_m: 4.0,
            v_xyz_mps: [5.0, 6.0, 7.0],
            roll_rad: 8.0,
            pitch_rad: 9.0,
            heading_rad: 10.0,
            wander_rad: 11.0,
            accel_b_mps2: [12.0, 13.0, 14.0],
            rate_b_radps: [15.0, 16.0, 17.0],
        };
        let mut b = Vec::new();
        write_record(&mut b, &r).unwrap();
        assert_eq!(b.len(), 136);
        for k in 0..17 {
            let x = f64::from_le_bytes(b[8 * k..8 * k + 8].try_into().unwrap());
            assert_eq!(x, (k + 1) as f64);
        }
        assert_eq!(read_records(&b[..]).unwrap(), vec![r]);
        assert!(read_records(&b[..100]).is_err());
    }
}
