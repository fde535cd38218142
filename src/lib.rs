//! navfuse: a real-time GNSS/INS navigation node.
//!
//! The crate is split into a **pure core** — no I/O, no clock, no async; data and time come in as
//! values — and thin glue:
//! - [`nav`]: WGS84 earth model, rotations, strapdown mechanization, the error-state Kalman filter,
//!   initialization, and the engine that ties them together;
//! - [`sim`]: motion definition → truth → ideal IMU → error models → noisy IMU and GNSS;
//! - [`sensors`]: text log readers and writers (bytes in, typed records out);
//! - [`eval`]: scoring a solution against truth;
//! - [`io`]: glue that touches files (the study runner) — not part of the pure core;
//! - [`config`]: TOML files (human units) → typed, validated configuration (SI).
//!
//! Frames and units, stated once: body = FRD (x forward, y right, z down); navigation = local NED;
//! `c_nb`/`q_nb` rotate body → NED (`v_n = c_nb · v_b`); Euler angles are ZYX (yaw, pitch, roll),
//! yaw 0 = north, clockwise positive, and are for display only. Positions are WGS84 geodetic
//! (radians inside, degrees in files), heights above the ellipsoid. Times are seconds on the IMU's
//! time base (GPS time of week for real logs). Quantities carry their unit in the name where it is
//! not SI-obvious (`_deg`, `_mps`, `_s`).

pub mod config;
pub mod eval;
pub mod fuse;
pub mod io;
pub mod nav;
pub mod node_config;
pub mod replay;
pub mod sensors;
pub mod sim;
