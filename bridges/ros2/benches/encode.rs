//! The bridge's own work per live pose (criterion): the wire pose decoded, turned into the four ROS 2
//! messages (frame conversions, covariances) and CDR-encoded — what it adds to a pose's age besides
//! Zenoh. `cargo bench -p navfuse-ros2`.

use criterion::{Criterion, criterion_group, criterion_main};
use navfuse_proto::solution::SolutionRow;
use navfuse_proto::{Mode, Pose, SCHEMA_MINOR, SCHEMA_VERSION, Versioned};
use navfuse_ros2::msgs::{Frames, Origin, cdr, messages};
use std::hint::black_box;

fn pose() -> Pose {
    Pose {
        schema: SCHEMA_VERSION,
        minor: SCHEMA_MINOR,
        seq: 7,
        gps_week: 2400,
        t_gps_s: 300_000.0,
        t_tai_ns: 0,
        t_host_ns: 1_000_000_000,
        t_host_unix_ns: 1_700_000_000_000_000_000,
        lat_deg: 47.3977,
        lon_deg: 8.5456,
        alt_m: 900.0,
        vel_ned_mps: [20.0, 5.0, -1.0],
        q_nb: [1.0, 0.0, 0.0, 0.0],
        euler_rad: [0.05, -0.02, 2.9],
        omega_b_radps: [0.01, 0.0, 0.02],
        std_pos_ned_m: [0.05, 0.06, 0.1],
        std_vel_ned_mps: [0.02, 0.03, 0.04],
        std_euler_rad: [0.002, 0.002, 0.01],
        mode: Mode::Nav,
    }
}

fn bench(c: &mut Criterion) {
    let wire = pose().encode();
    let origin = Origin::new(47.39, 8.54, 880.0);
    let frames = Frames {
        world: "map".into(),
        body: "base_link".into(),
    };
    c.bench_function("pose_to_four_cdr_messages", |b| {
        b.iter(|| {
            let p = Pose::decode(black_box(&wire)).unwrap();
            let r = SolutionRow::of_pose(&p);
            let m = messages(&r, None, &origin, p.t_host_unix_ns as i64, &frames);
            black_box((cdr(&m.fix), cdr(&m.odom), cdr(&m.imu), cdr(&m.tf)))
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
