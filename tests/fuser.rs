//! The fuser on simulated byte streams: an IMU (navfuse frames) and a receiver (u-blox NAV-PVT) whose
//! bytes arrive with random transport delays, on the host clock. GIVEN the flight and its truth, WHEN the
//! bytes go through the fuser (clock maps, delayed horizon, output predictor), THEN the published poses
//! are for the newest IMU sample and match the truth, late fixes are still fused at their time of
//! validity, and bad samples are refused and counted.

use navfuse::eval::compare::{Estimate, Truth, epoch_error};
use navfuse::eval::flight::{engine_config_for_sim, truth_records};
use navfuse::fuse::{Fuser, FuserConfig, Input, Output, PortKind, PortSpec};
use navfuse::nav::engine::{InitMethod, YawInit};
use navfuse::nav::imu_spec::ImuSpec;
use navfuse::sensors::imu_frames::{ImuProtocol, StdAngleUnit};
use navfuse::sensors::stream::Protocols;
use navfuse::sensors::synth;
use navfuse::sim::Scenario;
use navfuse_proto::{Mode, Pose};

const HOST_OFFSET_S: f64 = 1000.0;
const TOW0: f64 = 400_000.0;

struct Stream {
    events: Vec<(u64, usize, Vec<u8>)>,
    truth: Truth,
}

/// The byte stream of a simulated flight: IMU delays 1–3 ms, GNSS delays `gnss_delay` (min, max) s.
fn stream(gnss_delay: (f64, f64), seed: u64) -> (Stream, navfuse::nav::EngineConfig) {
    stream_with(gnss_delay, seed, synth::imu_frame, |_, f| {
        synth::nav_pvt(f, 2381, 18, 14)
    })
}

/// [`stream`] with the IMU frames (index, increment) and GNSS messages (index, fix on GPS time of
/// week) made by the given functions.
fn stream_with(
    gnss_delay: (f64, f64),
    seed: u64,
    imu_msg: impl Fn(u32, &navfuse::nav::ImuIncrement) -> Vec<u8>,
    gnss_msg: impl Fn(usize, &navfuse::nav::GnssFix) -> Vec<u8>,
) -> (Stream, navfuse::nav::EngineConfig) {
    let sc = Scenario::builtin("s-turns").unwrap();
    let f = sc.fly(seed).unwrap();
    let mut cfg = engine_config_for_sim(
        &f.traj,
        &ImuSpec::mems_mid_grade(),
        &sc.gnss,
        sc.still_s,
        5.0,
        seed,
    );
    if let InitMethod::Level(y) = &mut cfg.init.method {
        *y = YawInit::Unknown(Default::default());
    }
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut rnd = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut ev = Vec::new();
    for (k, inc) in f.imu.iter().enumerate() {
        let arrive = inc.t_s + HOST_OFFSET_S + 0.001 + 0.002 * rnd();
        ev.push(((arrive * 1e9) as u64, 0, imu_msg(k as u32, inc)));
    }
    for (k, g) in f.gnss.iter().enumerate() {
        let mut fx = *g;
        fx.t_s += TOW0;
        let arrive = g.t_s + HOST_OFFSET_S + gnss_delay.0 + (gnss_delay.1 - gnss_delay.0) * rnd();
        ev.push(((arrive * 1e9) as u64, 1, gnss_msg(k, &fx)));
    }
    ev.sort_by_key(|e| e.0);
    (
        Stream {
            events: ev,
            truth: truth_records(&f.traj),
        },
        cfg,
    )
}

fn fuser_cfg(engine: navfuse::nav::EngineConfig, gnss_latency_s: f64) -> FuserConfig {
    let mut c = FuserConfig::new(
        "test",
        engine,
        vec![
            PortSpec {
                name: "imu".into(),
                kind: PortKind::Imu {
                    protocol: ImuProtocol::Navfuse,
                    std_unit: StdAngleUnit::ArcSec,
                    rate_hz: 100.0,
                },
            },
            PortSpec {
                name: "gnss".into(),
                kind: PortKind::Gnss {
                    protocols: Protocols::ALL,
                },
            },
        ],
    );
    c.imu_latency_s = 0.001;
    c.gnss_latency_s = gnss_latency_s;
    c
}

fn run(s: &Stream, cfg: FuserConfig) -> (Vec<Pose>, Fuser) {
    let mut f = Fuser::new(cfg);
    let mut out = Vec::new();
    let mut poses = Vec::new();
    let mut next_tick = s.events[0].0;
    for (t, port, bytes) in &s.events {
        while *t >= next_tick {
            f.push(
                Input::Tick {
                    t_host_ns: next_tick,
                },
                &mut out,
            );
            next_tick += 1_000_000_000;
        }
        f.push(
            Input::Data {
                port: *port,
                t_host_ns: *t,
                bytes,
            },
            &mut out,
        );
        for o in out.drain(..) {
            if let Output::Pose(p) = o {
                poses.push(p);
            }
        }
    }
    (poses, f)
}

/// Horizontal and yaw errors of the navigating poses against the truth at their time.
fn errors(s: &Stream, poses: &[Pose]) -> (f64, f64, usize) {
    let (mut h2, mut y2, mut n) = (0.0, 0.0, 0usize);
    for p in poses.iter().filter(|p| p.mode == Mode::Nav) {
        let t = p.t_host_ns as f64 * 1e-9 - HOST_OFFSET_S;
        let Some(tr) = s.truth.at(t, 0.05) else {
            continue;
        };
        let est = Estimate {
            t_s: t,
            pos: Some(navfuse::nav::earth::Geodetic::from_deg(
                p.lat_deg, p.lon_deg, p.alt_m,
            )),
            v_n: None,
            euler: Some(nalgebra::Vector3::new(
                p.euler_rad[0] as f64,
                p.euler_rad[1] as f64,
                p.euler_rad[2] as f64,
            )),
            std_pos_ned_m: None,
            std_euler: None,
        };
        let e = epoch_error(&est, &tr);
        let d = e.pos_ned_m.unwrap();
        h2 += d.x * d.x + d.y * d.y;
        y2 += e.yaw.unwrap().to_degrees().powi(2);
        n += 1;
    }
    ((h2 / n as f64).sqrt(), (y2 / n as f64).sqrt(), n)
}

#[test]
fn delayed_bytes_give_poses_for_the_newest_imu_sample_that_match_the_truth() {
    let (s, engine) = stream((0.05, 0.15), 1);
    let (poses, f) = run(&s, fuser_cfg(engine, 0.05));
    let (h, y, n) = errors(&s, &poses);
    println!(
        "{} poses, {n} in nav: horizontal RMS {h:.3} m, yaw RMS {y:.3}°",
        poses.len()
    );
    assert!(n > 25_000, "{n}");
    assert!(h < 0.5, "horizontal {h}");
    assert!(y < 0.5, "yaw {y}");
    // The pose is for the newest IMU sample: its time is the last IMU sample's host time.
    let last_imu = s.events.iter().rev().find(|e| e.1 == 0).unwrap().0 as f64 * 1e-9;
    let last = poses.last().unwrap();
    assert!(
        (last.t_host_ns as f64 * 1e-9 - (last_imu - 0.001)).abs() < 0.004,
        "predicted to the newest sample"
    );
    // GPS time comes out on the receiver's week.
    assert!((last.t_gps_s - (last_imu - 0.001 - HOST_OFFSET_S + TOW0)).abs() < 0.01);
    let st = f.engine().stats();
    assert_eq!(
        st.gnss_stale, 0,
        "fixes 50–150 ms late are inside the 0.3 s horizon"
    );
    assert!(st.pos_accepted > 3000);
}

#[test]
fn fixes_later_than_the_horizon_are_counted_not_fused_out_of_time() {
    let (s, engine) = stream((0.45, 0.55), 2);
    let (poses, f) = run(&s, fuser_cfg(engine, 0.45));
    let st = f.engine().stats();
    assert!(st.gnss_stale > 3000, "stale {}", st.gnss_stale);
    assert!(poses.iter().all(|p| p.lat_deg.is_finite()));
}

#[test]
fn the_same_bytes_give_the_same_poses_bit_for_bit() {
    let (s, engine) = stream((0.05, 0.15), 3);
    let (a, _) = run(&s, fuser_cfg(engine, 0.05));
    let (b, _) = run(&s, fuser_cfg(engine, 0.05));
    assert_eq!(a.len(), b.len());
    let bits = |p: &Pose| navfuse_proto::Versioned::encode(p);
    assert!(a.iter().zip(&b).all(|(x, y)| bits(x) == bits(y)));
}

#[test]
fn duplicated_out_of_order_and_corrupt_samples_are_refused_and_counted() {
    let (mut s, engine) = stream((0.05, 0.15), 4);
    // Repeat one IMU frame, swap two, flip a bit in a third, and add garbage.
    let imu_idx: Vec<usize> = (0..s.events.len())
        .filter(|&i| s.events[i].1 == 0)
        .collect();
    let dup = s.events[imu_idx[5000]].clone();
    s.events
        .insert(imu_idx[5000] + 1, (dup.0 + 1, 0, dup.2.clone()));
    let (a, b) = (imu_idx[8000], imu_idx[8001]);
    let tmp = s.events[a].2.clone();
    s.events[a].2 = s.events[b].2.clone();
    s.events[b].2 = tmp;
    s.events[imu_idx[12_000]].2[25] ^= 0x08;
    let g = s.events[imu_idx[15_000]].0;
    s.events
        .insert(imu_idx[15_000], (g, 0, b"\x00\xa5\x5a garbage".to_vec()));
    let (poses, mut f) = run(&s, fuser_cfg(engine, 0.05));
    let h = f.health(s.events.last().unwrap().0);
    let imu = &h.ports[0];
    assert!(
        imu.rejected >= 2,
        "duplicate + out of order: {}",
        imu.rejected
    );
    assert!(imu.parse_errors >= 1, "the flipped frame");
    assert!(imu.skipped_bytes > 0);
    let (hz, y, _) = errors(&s, &poses);
    assert!(hz < 0.5 && y < 0.5, "{hz} {y}");
}

#[test]
fn an_imu_that_reboots_mid_flight_keeps_the_poses_coming() {
    // GIVEN an IMU that reboots at 150 s: its counter and its clock start again from zero,
    let t_boot = 150.0;
    let (s, engine) = stream_with(
        (0.05, 0.15),
        5,
        |k, inc| {
            if inc.t_s > t_boot {
                let mut i = *inc;
                i.t_s -= t_boot - 0.01;
                synth::imu_frame(k - (t_boot * 100.0) as u32, &i)
            } else {
                synth::imu_frame(k, inc)
            }
        },
        |_, f| synth::nav_pvt(f, 2381, 18, 14),
    );
    let (poses, f) = run(&s, fuser_cfg(engine, 0.05));
    // THEN the sensor clock map restarts and the host time line goes on: poses keep coming at the IMU
    // rate after the reboot (the old fuser refused every later sample as out of order),
    let boot_host = t_boot + HOST_OFFSET_S;
    let after = poses
        .iter()
        .filter(|p| p.t_host_ns as f64 * 1e-9 > boot_host + 1.0)
        .count();
    let frames_after = s
        .events
        .iter()
        .filter(|e| e.1 == 0 && e.0 as f64 * 1e-9 > boot_host + 1.0)
        .count();
    println!("{after} poses for {frames_after} IMU frames after the reboot");
    assert!(after as f64 > 0.99 * frames_after as f64);
    // AND they stay in nav and accurate.
    let (h, y, n) = errors(&s, &poses);
    println!("{n} nav poses: horizontal RMS {h:.3} m, yaw RMS {y:.3}°");
    assert!(h < 0.5 && y < 0.5, "{h} {y}");
    assert!(f.engine().stats().imu_rejected < 5);
}

#[test]
fn a_fix_with_a_future_time_does_not_stop_gnss_aiding() {
    // GIVEN one NAV-PVT stamped 5000 s ahead at epoch 1500 (150 s),
    let (s, engine) = stream_with((0.05, 0.15), 6, synth::imu_frame, |k, f| {
        let mut f = *f;
        if k == 1500 {
            f.t_s += 5000.0;
        }
        synth::nav_pvt(&f, 2381, 18, 14)
    });
    let (poses, f) = run(&s, fuser_cfg(engine, 0.05));
    // THEN GNSS aiding goes on (the old fuser's order check refused every fix after it),
    let st = f.engine().stats();
    println!("{st:?}");
    assert!(st.pos_accepted > 3000, "{st:?}");
    let late_nav = poses
        .iter()
        .filter(|p| p.t_host_ns as f64 * 1e-9 > HOST_OFFSET_S + 160.0)
        .all(|p| p.mode == Mode::Nav);
    assert!(late_nav, "nav after the bad fix");
    let (h, y, _) = errors(&s, &poses);
    assert!(h < 0.5 && y < 0.5, "{h} {y}");
}

#[test]
fn a_port_mixing_ubx_and_nmea_uses_both() {
    // GIVEN a receiver whose epochs alternate between NAV-PVT (with the GPS week) and NMEA (without),
    let (s, engine) = stream_with((0.05, 0.15), 7, synth::imu_frame, |k, f| {
        if k % 2 == 0 {
            synth::nav_pvt(f, 2381, 18, 14)
        } else {
            synth::nmea_epoch(f, 2381, 18)
        }
    });
    let (poses, f) = run(&s, fuser_cfg(engine, 0.05));
    // THEN the NMEA fixes are placed on the UBX week, not refused as out of order,
    let st = f.engine().stats();
    let epochs = s.events.iter().filter(|e| e.1 == 1).count() as u64;
    println!("{st:?}, {epochs} epochs");
    // Every epoch but the stream's first NMEA one: an NMEA epoch has no end marker, so the first is
    // closed only when the next one begins — after the NAV-PVT of the epoch between them, which makes
    // it out of order (the UBX fix has carried the GPS week from its UTC date since 0.2).
    assert_eq!(
        st.gnss_fixes,
        epochs - 1,
        "every epoch but the first NMEA one"
    );
    assert!(st.gnss_stale <= 2, "{st:?}");
    assert!(st.pos_accepted > 3000, "{st:?}");
    let (h, y, _) = errors(&s, &poses);
    assert!(h < 0.5 && y < 0.5, "{h} {y}");
}
