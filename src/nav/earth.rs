//! WGS84 earth model: ellipsoid radii, normal gravity, Earth and transport rates, and the conversions between
//! geodetic coordinates, ECEF and a local NED frame.
//!
//! Conventions: latitude/longitude in radians, height above the ellipsoid in metres. ECEF is the WGS84
//! Earth-centred Earth-fixed frame. NED is the local-level frame (x north, y east, z down) at a point.
//! Rates are expressed in NED (`_n` suffix).

use nalgebra::{Matrix3, Vector3};

/// Semi-major axis [m].
pub const WGS84_A: f64 = 6_378_137.0;
/// Flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared.
pub const WGS84_E2: f64 = WGS84_F * (2.0 - WGS84_F);
/// Semi-minor axis [m].
pub const WGS84_B: f64 = WGS84_A * (1.0 - WGS84_F);
/// Earth rotation rate [rad/s].
pub const OMEGA_IE: f64 = 7.292_115e-5;
/// Earth's gravitational constant GM [m³/s²].
pub const WGS84_GM: f64 = 3.986_004_418e14;
/// Normal gravity at the equator [m/s²] (Somigliana).
pub const GAMMA_E: f64 = 9.780_325_335_9;
/// Normal gravity at the poles [m/s²].
pub const GAMMA_P: f64 = 9.832_184_937_8;
/// Somigliana constant k = (b·γp)/(a·γe) − 1.
const SOMIGLIANA_K: f64 = 0.001_931_852_652_41;
/// m = ω²a²b/GM, used in the free-air height correction.
const GRAV_M: f64 = OMEGA_IE * OMEGA_IE * WGS84_A * WGS84_A * WGS84_B / WGS84_GM;

/// A geodetic position on the WGS84 ellipsoid.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Geodetic {
    pub lat_rad: f64,
    pub lon_rad: f64,
    /// Height above the ellipsoid [m].
    pub alt_m: f64,
}

impl Geodetic {
    pub fn new(lat_rad: f64, lon_rad: f64, alt_m: f64) -> Self {
        Self {
            lat_rad,
            lon_rad,
            alt_m,
        }
    }
    pub fn from_deg(lat_deg: f64, lon_deg: f64, alt_m: f64) -> Self {
        Self::new(lat_deg.to_radians(), lon_deg.to_radians(), alt_m)
    }
    pub fn is_finite(&self) -> bool {
        self.lat_rad.is_finite() && self.lon_rad.is_finite() && self.alt_m.is_finite()
    }

    /// Moves the point by a small NED displacement [m] (first order; exact enough below ~1 km).
    pub fn offset_ned(&self, d_n: &Vector3<f64>) -> Geodetic {
        let r = Radii::at(self.lat_rad);
        Geodetic {
            lat_rad: self.lat_rad + d_n.x / (r.meridian_m + self.alt_m),
            lon_rad: self.lon_rad + d_n.y / ((r.normal_m + self.alt_m) * self.lat_rad.cos()),
            alt_m: self.alt_m - d_n.z,
        }
    }

    /// NED displacement [m] from `other` to `self` (first order, for small separations).
    pub fn ned_from(&self, other: &Geodetic) -> Vector3<f64> {
        let r = Radii::at(other.lat_rad);
        let dlon = lon_diff_rad(self.lon_rad, other.lon_rad);
        Vector3::new(
            (self.lat_rad - other.lat_rad) * (r.meridian_m + other.alt_m),
            dlon * (r.normal_m + other.alt_m) * other.lat_rad.cos(),
            -(self.alt_m - other.alt_m),
        )
    }
}

/// `lon_a − lon_b` [rad] within ±π: longitudes may be given in different branches.
pub fn lon_diff_rad(lon_a: f64, lon_b: f64) -> f64 {
    let d = lon_a - lon_b;
    if d > std::f64::consts::PI {
        d - 2.0 * std::f64::consts::PI
    } else if d < -std::f64::consts::PI {
        d + 2.0 * std::f64::consts::PI
    } else {
        d
    }
}

/// Principal radii of curvature of the ellipsoid at a latitude.
#[derive(Debug, Clone, Copy)]
pub struct Radii {
    /// Meridian (north–south) radius R_M [m].
    pub meridian_m: f64,
    /// Prime-vertical (east–west) radius R_N [m].
    pub normal_m: f64,
}

impl Radii {
    pub fn at(lat_rad: f64) -> Self {
        let s = lat_rad.sin();
        let w2 = 1.0 - WGS84_E2 * s * s;
        let w = w2.sqrt();
        Radii {
            meridian_m: WGS84_A * (1.0 - WGS84_E2) / (w2 * w),
            normal_m: WGS84_A / w,
        }
    }
}

/// Normal gravity magnitude [m/s²] at a latitude and ellipsoidal height (Somigliana with the WGS84
/// second-order free-air correction, NIMA TR8350.2 eq. 4-3).
pub fn normal_gravity(lat_rad: f64, alt_m: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    let g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    g0 * (1.0 - 2.0 / WGS84_A * (1.0 + WGS84_F + GRAV_M - 2.0 * WGS84_F * s2) * alt_m
        + 3.0 / (WGS84_A * WGS84_A) * alt_m * alt_m)
}

/// [`normal_gravity`] from sin²(lat) and √(1 − e²·sin²(lat)), for callers that already have them.
#[inline]
pub fn normal_gravity_s2(s2: f64, w: f64, alt_m: f64) -> f64 {
    let g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / w;
    g0 * (1.0 - 2.0 / WGS84_A * (1.0 + WGS84_F + GRAV_M - 2.0 * WGS84_F * s2) * alt_m
        + 3.0 / (WGS84_A * WGS84_A) * alt_m * alt_m)
}

/// ∂g/∂h of [`normal_gravity`] [1/s²] (negative: gravity weakens with height).
pub fn normal_gravity_dh(lat_rad: f64, alt_m: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    let g0 = GAMMA_E * (1.0 + SOMIGLIANA_K * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    g0 * (-2.0 / WGS84_A * (1.0 + WGS84_F + GRAV_M - 2.0 * WGS84_F * s2)
        + 6.0 / (WGS84_A * WGS84_A) * alt_m)
}

/// ∂g/∂lat of [`normal_gravity`] [m/s²/rad], by a central difference (exact to ~1e−10 relative; g is
/// smooth in latitude).
pub fn normal_gravity_dlat(lat_rad: f64, alt_m: f64) -> f64 {
    let h = 1e-5;
    (normal_gravity(lat_rad + h, alt_m) - normal_gravity(lat_rad - h, alt_m)) / (2.0 * h)
}

/// Gravity vector in NED [m/s²]: the normal gravity along +down (the deflection of the vertical is ignored).
pub fn gravity_n(pos: &Geodetic) -> Vector3<f64> {
    Vector3::new(0.0, 0.0, normal_gravity(pos.lat_rad, pos.alt_m))
}

/// Earth rotation rate expressed in NED at a latitude [rad/s].
pub fn omega_ie_n(lat_rad: f64) -> Vector3<f64> {
    Vector3::new(OMEGA_IE * lat_rad.cos(), 0.0, -OMEGA_IE * lat_rad.sin())
}

/// Transport rate (rotation of NED w.r.t. ECEF) caused by moving over the curved Earth [rad/s].
pub fn omega_en_n(pos: &Geodetic, v_n: &Vector3<f64>) -> Vector3<f64> {
    let r = Radii::at(pos.lat_rad);
    let rn = r.normal_m + pos.alt_m;
    let rm = r.meridian_m + pos.alt_m;
    Vector3::new(v_n.y / rn, -v_n.x / rm, -v_n.y * pos.lat_rad.tan() / rn)
}

/// Geodetic → ECEF [m].
pub fn geodetic_to_ecef(p: &Geodetic) -> Vector3<f64> {
    let (sl, cl) = p.lat_rad.sin_cos();
    let (so, co) = p.lon_rad.sin_cos();
    let rn = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
    Vector3::new(
        (rn + p.alt_m) * cl * co,
        (rn + p.alt_m) * cl * so,
        (rn * (1.0 - WGS84_E2) + p.alt_m) * sl,
    )
}

/// ECEF → geodetic, by Bowring's initial value and Newton refinement (converges to < 1e-12 rad in a few
/// iterations anywhere above the Earth's centre region).
pub fn ecef_to_geodetic(r: &Vector3<f64>) -> Geodetic {
    let p = (r.x * r.x + r.y * r.y).sqrt();
    let lon = r.y.atan2(r.x);
    if p < 1e-9 {
        // On the polar axis.
        let lat = if r.z >= 0.0 {
            std::f64::consts::FRAC_PI_2
        } else {
            -std::f64::consts::FRAC_PI_2
        };
        return Geodetic::new(lat, 0.0, r.z.abs() - WGS84_B);
    }
    let ep2 = (WGS84_A * WGS84_A - WGS84_B * WGS84_B) / (WGS84_B * WGS84_B);
    let theta = (r.z * WGS84_A).atan2(p * WGS84_B);
    let (st, ct) = theta.sin_cos();
    let mut lat = (r.z + ep2 * WGS84_B * st.powi(3)).atan2(p - WGS84_E2 * WGS84_A * ct.powi(3));
    let mut h = 0.0;
    for _ in 0..5 {
        let sl = lat.sin();
        let rn = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
        h = if lat.cos().abs() > 1e-6 {
            p / lat.cos() - rn
        } else {
            r.z.abs() / sl.abs() - rn * (1.0 - WGS84_E2)
        };
        let new_lat = r.z.atan2(p * (1.0 - WGS84_E2 * rn / (rn + h)));
        if (new_lat - lat).abs() < 1e-14 {
            lat = new_lat;
            break;
        }
        lat = new_lat;
    }
    let sl = lat.sin();
    let rn = WGS84_A / (1.0 - WGS84_E2 * sl * sl).sqrt();
    if lat.cos().abs() > 1e-6 {
        h = p / lat.cos() - rn;
    }
    Geodetic::new(lat, lon, h)
}

/// Rotation matrix from NED at `p` to ECEF (`r_e = c_en · r_n`).
pub fn c_en(p: &Geodetic) -> Matrix3<f64> {
    let (sl, cl) = p.lat_rad.sin_cos();
    let (so, co) = p.lon_rad.sin_cos();
    Matrix3::new(
        -sl * co,
        -so,
        -cl * co,
        -sl * so,
        co,
        -cl * so,
        cl,
        0.0,
        -sl,
    )
}

/// Exact NED vector from `origin` to `p` through ECEF [m].
pub fn geodetic_to_ned(p: &Geodetic, origin: &Geodetic) -> Vector3<f64> {
    c_en(origin).transpose() * (geodetic_to_ecef(p) - geodetic_to_ecef(origin))
}

/// Exact inverse of [`geodetic_to_ned`].
pub fn ned_to_geodetic(r_n: &Vector3<f64>, origin: &Geodetic) -> Geodetic {
    ecef_to_geodetic(&(geodetic_to_ecef(origin) + c_en(origin) * r_n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_matches_published_normal_gravity() {
        // NIMA TR8350.2: γe = 9.7803253359, γp = 9.8321849378 m/s².
        assert!((normal_gravity(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-9);
        assert!((normal_gravity(std::f64::consts::FRAC_PI_2, 0.0) - 9.832_184_937_8).abs() < 1e-8);
        // 45°: the International Gravity Formula 1980 series, an independent expansion of the same
        // ellipsoid, 9.780327·(1 + 0.0053024·sin²φ − 0.0000058·sin²2φ) = 9.806199 m/s².
        assert!((normal_gravity(45f64.to_radians(), 0.0) - 9.806_199).abs() < 2e-6);
        // Free-air gradient about −3.086e−6 /s² at the surface.
        let dg = normal_gravity_dh(45f64.to_radians(), 0.0);
        assert!((dg + 3.086e-6).abs() < 0.01e-6, "{dg}");
        let fd = (normal_gravity(0.7, 1001.0) - normal_gravity(0.7, 999.0)) / 2.0;
        assert!((fd - normal_gravity_dh(0.7, 1000.0)).abs() < 1e-12);
    }

    #[test]
    fn radii_match_published_values() {
        // Equator: R_N = a, R_M = a(1−e²); pole: both a²/b.
        let r0 = Radii::at(0.0);
        assert!((r0.normal_m - WGS84_A).abs() < 1e-6);
        assert!((r0.meridian_m - 6_335_439.327).abs() < 1e-3);
        let rp = Radii::at(std::f64::consts::FRAC_PI_2);
        assert!((rp.normal_m - 6_399_593.626).abs() < 1e-3);
        assert!((rp.meridian_m - 6_399_593.626).abs() < 1e-3);
        let r45 = Radii::at(45f64.to_radians());
        assert!((r45.normal_m - 6_388_838.290).abs() < 1e-3);
        assert!((r45.meridian_m - 6_367_381.816).abs() < 1e-3);
    }

    #[test]
    fn ecef_roundtrip_and_known_point() {
        // A known point: lat 0, lon 0, h 0 → (a, 0, 0).
        let e = geodetic_to_ecef(&Geodetic::new(0.0, 0.0, 0.0));
        assert!((e - Vector3::new(WGS84_A, 0.0, 0.0)).norm() < 1e-9);
        for &(lat, lon, h) in &[
            (40.0966, -105.1474, 1580.0),
            (-33.9, 151.2, -20.0),
            (89.9, 10.0, 5000.0),
            (-89.99, -170.0, 100.0),
            (0.0, 179.9, 35_786_000.0),
        ] {
            let g = Geodetic::from_deg(lat, lon, h);
            let back = ecef_to_geodetic(&geodetic_to_ecef(&g));
            assert!((back.lat_rad - g.lat_rad).abs() < 1e-12, "lat {lat}");
            assert!((back.lon_rad - g.lon_rad).abs() < 1e-12, "lon {lon}");
            assert!((back.alt_m - g.alt_m).abs() < 1e-6, "h {h}: {}", back.alt_m);
        }
    }

    #[test]
    fn ned_exact_and_first_order_agree_locally() {
        let o = Geodetic::from_deg(40.0966, -105.1474, 1580.0);
        let d = Vector3::new(120.0, -75.0, 3.0);
        let p = ned_to_geodetic(&d, &o);
        assert!((geodetic_to_ned(&p, &o) - d).norm() < 1e-6);
        // The first-order offset agrees to millimetres over ~100 m.
        let q = o.offset_ned(&d);
        assert!((geodetic_to_ned(&q, &o) - d).norm() < 5e-3);
        assert!((q.ned_from(&o) - d).norm() < 1e-9);
    }

    #[test]
    fn gravity_shortcut_agrees() {
        for lat in [-1.2f64, 0.0, 0.3, 0.7, 1.5] {
            let s2 = lat.sin().powi(2);
            let w = (1.0 - WGS84_E2 * s2).sqrt();
            assert!((normal_gravity_s2(s2, w, 1234.0) - normal_gravity(lat, 1234.0)).abs() < 1e-14);
        }
    }

    #[test]
    fn transport_rate_of_an_eastward_vehicle() {
        // Moving east at the equator, NED rotates about north at v/(R+h).
        let w = omega_en_n(
            &Geodetic::new(0.0, 0.0, 0.0),
            &Vector3::new(0.0, 100.0, 0.0),
        );
        assert!((w.x - 100.0 / WGS84_A).abs() < 1e-15);
        assert!(w.y.abs() < 1e-18 && w.z.abs() < 1e-18);
        let wie = omega_ie_n(0.0);
        assert!((wie.norm() - OMEGA_IE).abs() < 1e-18);
    }
}
