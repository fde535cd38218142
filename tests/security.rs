//! The node's security, on loopback with real sessions: the node runs the shipped
//! `config/zenoh-secure.json5` (mutual TLS, user/password, access control) with certificates made
//! here; the legitimate subscriber runs the shipped `config/zenoh-subscriber-secure.json5`; strangers
//! try to connect without credentials, with a certificate of another CA, to trust another CA, to
//! forge poses with a reader's credentials, and to read as an authenticated user the ACL does not
//! name. And a crafted recording cannot write outside its replay directory.

mod common;

use common::*;
use navfuse_proto::{self as proto, Versioned};
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const SHIPPED_NODE: &str = "config/zenoh-secure.json5";
const SHIPPED_SUBSCRIBER: &str = "config/zenoh-subscriber-secure.json5";

fn repo(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p)
}

/// A CA and certificates signed by it, written as PEM files `<name>-cert.pem` / `<name>-key.pem`
/// (and `<ca>.pem`) in `dir`.
fn make_ca(dir: &Path, ca_name: &str, leaves: &[&str]) {
    let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
    p.distinguished_name
        .push(DnType::CommonName, format!("{ca_name} test CA"));
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca = CertifiedIssuer::self_signed(p, KeyPair::generate().unwrap()).unwrap();
    std::fs::write(dir.join(format!("{ca_name}.pem")), ca.pem()).unwrap();
    for leaf in leaves {
        let mut p =
            CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
        p.distinguished_name.push(DnType::CommonName, *leaf);
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &ca).unwrap();
        std::fs::write(dir.join(format!("{leaf}-cert.pem")), cert.pem()).unwrap();
        std::fs::write(dir.join(format!("{leaf}-key.pem")), key.serialize_pem()).unwrap();
    }
}

/// A shipped config with its paths, port and node name made this test's.
fn shipped(path: &str, etc: &Path, port: u16) -> String {
    let text = std::fs::read_to_string(repo(path)).unwrap();
    assert!(text.contains("/etc/navfuse/") && text.contains("tls/127.0.0.1:7447"));
    text.replace("/etc/navfuse/", &format!("{}/", etc.display()))
        .replace("tls/127.0.0.1:7447", &format!("tls/127.0.0.1:{port}"))
        .replace("navfuse/heli1/", "navfuse/e2e/")
}

/// A client of the node over TLS: `ca` to trust, `cert` its own (`None`: no certificate), `user`
/// and password (`None`: no credentials).
fn client(
    etc: &Path,
    port: u16,
    ca: &str,
    cert: Option<&str>,
    user: Option<(&str, &str)>,
) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).unwrap();
    set(&mut c, "mode", "\"client\"".into());
    set(
        &mut c,
        "connect/endpoints",
        format!("[\"tls/127.0.0.1:{port}\"]"),
    );
    set(&mut c, "scouting/multicast/enabled", "false".into());
    let f = |n: String| format!("{:?}", etc.join("tls").join(n).display().to_string());
    set(
        &mut c,
        "transport/link/tls/root_ca_certificate",
        f(format!("{ca}.pem")),
    );
    if let Some(name) = cert {
        set(&mut c, "transport/link/tls/enable_mtls", "true".into());
        set(
            &mut c,
            "transport/link/tls/connect_certificate",
            f(format!("{name}-cert.pem")),
        );
        set(
            &mut c,
            "transport/link/tls/connect_private_key",
            f(format!("{name}-key.pem")),
        );
    }
    if let Some((u, p)) = user {
        set(&mut c, "transport/auth/usrpwd/user", format!("{u:?}"));
        set(&mut c, "transport/auth/usrpwd/password", format!("{p:?}"));
    }
    c
}

/// What one subscriber received on `navfuse/e2e/**`.
#[derive(Default)]
struct Got {
    poses: Vec<proto::Pose>,
    samples: usize,
}

fn subscribe(rt: &tokio::runtime::Runtime, session: zenoh::Session) -> Arc<Mutex<Got>> {
    let got = Arc::new(Mutex::new(Got::default()));
    let g = got.clone();
    rt.spawn(async move {
        let sub = session.declare_subscriber("navfuse/e2e/**").await.unwrap();
        while let Ok(s) = sub.recv_async().await {
            let mut r = g.lock().unwrap();
            r.samples += 1;
            if s.key_expr().as_str().ends_with("/pose") {
                if let Ok(p) = proto::Pose::decode(&s.payload().to_bytes()) {
                    r.poses.push(p);
                }
            }
        }
    });
    got
}

/// Opens a client session; `Err` when the node refuses it.
fn open(rt: &tokio::runtime::Runtime, c: zenoh::Config) -> Result<zenoh::Session, String> {
    rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(10), zenoh::open(c))
            .await
            .map_err(|_| "timed out".to_string())?
            .map_err(|e| e.to_string())
    })
}

#[test]
fn the_secured_node_serves_its_readers_and_refuses_strangers() {
    // GIVEN a node on the shipped secure config, certificates from our CA for the node and two
    // users, and another CA with a certificate of its own,
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let etc = dir.join("etc");
    std::fs::create_dir_all(etc.join("tls")).unwrap();
    make_ca(&etc.join("tls"), "ca", &["node", "gimbal", "guest"]);
    make_ca(&etc.join("tls"), "rogue-ca", &["rogue"]);
    std::fs::write(
        etc.join("zenoh-users.txt"),
        "gimbal:gimbal-secret\nguest:guest-secret\n",
    )
    .unwrap();
    let zport = free_port();
    std::fs::write(
        dir.join("zenoh-secure.json5"),
        shipped(SHIPPED_NODE, &etc, zport),
    )
    .unwrap();
    let ev = flight(dir, 12.0);
    let mut ports = fake_ports(dir);
    let cfg = node_config(dir, zport);
    let text = std::fs::read_to_string(&cfg).unwrap().replace(
        &format!("scouting = false\nlisten = [\"tcp/127.0.0.1:{zport}\"]"),
        "config = \"zenoh-secure.json5\"",
    );
    assert!(text.contains("zenoh-secure.json5"));
    std::fs::write(&cfg, text).unwrap();
    let child = spawn_node(dir, &cfg, &[]);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();

    // The legitimate reader: the shipped subscriber config with its user's password.
    let sub_text = shipped(SHIPPED_SUBSCRIBER, &etc, zport).replace("change-me", "gimbal-secret");
    let sub_cfg = zenoh::Config::from_json5(&sub_text).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let gimbal = loop {
        // The node may not listen yet.
        match open(&rt, sub_cfg.clone()) {
            Ok(s) => break s,
            Err(e) => {
                assert!(
                    Instant::now() < deadline,
                    "the reader could not connect: {e}"
                );
                std::thread::sleep(Duration::from_millis(300));
            }
        }
    };
    let from_gimbal = subscribe(&rt, gimbal);
    // An authenticated user the ACL does not name as a reader.
    let guest = open(
        &rt,
        client(
            &etc,
            zport,
            "ca",
            Some("guest"),
            Some(("guest", "guest-secret")),
        ),
    )
    .expect("guest authenticates");
    let from_guest = subscribe(&rt, guest);
    // A forger with a reader's valid credentials.
    let forger = open(
        &rt,
        client(
            &etc,
            zport,
            "ca",
            Some("gimbal"),
            Some(("gimbal", "gimbal-secret")),
        ),
    )
    .expect("forger authenticates as the gimbal");

    // WHEN the flight runs and strangers try their luck,
    let refused: Vec<(&str, Result<zenoh::Session, String>)> = vec![
        (
            "no user and password",
            open(&rt, client(&etc, zport, "ca", Some("gimbal"), None)),
        ),
        (
            "a wrong password",
            open(
                &rt,
                client(&etc, zport, "ca", Some("gimbal"), Some(("gimbal", "guess"))),
            ),
        ),
        (
            "no client certificate",
            open(
                &rt,
                client(&etc, zport, "ca", None, Some(("gimbal", "gimbal-secret"))),
            ),
        ),
        (
            "a certificate of another CA",
            open(
                &rt,
                client(
                    &etc,
                    zport,
                    "ca",
                    Some("rogue"),
                    Some(("gimbal", "gimbal-secret")),
                ),
            ),
        ),
        (
            "trusting another CA (the node's certificate is not accepted)",
            open(
                &rt,
                client(
                    &etc,
                    zport,
                    "rogue-ca",
                    Some("gimbal"),
                    Some(("gimbal", "gimbal-secret")),
                ),
            ),
        ),
    ];
    let t0 = Instant::now();
    let mut forged = 0u64;
    let mut fake = navfuse_gimbal_pose();
    for (t, p, b) in &ev {
        sleep_until(t0, *t);
        ports[*p].write_all(b).unwrap();
        if *t > 4.0 && (*t * 10.0).fract() < 0.01 {
            // Ten forged poses a second on the node's own key.
            fake.seq = u64::MAX - forged;
            rt.block_on(async { forger.put("navfuse/e2e/pose", fake.encode()).await })
                .unwrap();
            let h = proto_heading(&fake).encode();
            rt.block_on(async { forger.put("navfuse/e2e/heading", h).await })
                .unwrap();
            forged += 1;
        }
    }
    std::thread::sleep(Duration::from_millis(1000));
    // A plain TCP session to the TLS-only port.
    let mut plain = zenoh::Config::default();
    plain.insert_json5("mode", "\"client\"").unwrap();
    plain
        .insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{zport}\"]"))
        .unwrap();
    let plain = open(&rt, plain);
    stop(child);

    // THEN the reader got the node's poses and none of the forged ones,
    let g = from_gimbal.lock().unwrap();
    let forged_seen = g.poses.iter().filter(|p| p.seq > u64::MAX - 1000).count();
    println!(
        "reader: {} poses ({} forged of {forged} sent); guest: {} samples",
        g.poses.len(),
        forged_seen,
        from_guest.lock().unwrap().samples
    );
    assert!(forged > 50, "{forged}");
    assert!(
        g.poses.len() > 300,
        "the reader receives the poses: {}",
        g.poses.len()
    );
    assert_eq!(forged_seen, 0, "a forged pose reached the reader");
    // the authenticated non-reader got nothing at all,
    assert_eq!(
        from_guest.lock().unwrap().samples,
        0,
        "the ACL let a non-reader read"
    );
    // and every stranger was refused at the door.
    for (what, r) in &refused {
        println!(
            "{what}: {}",
            r.as_ref()
                .map(|_| "OPENED".to_string())
                .unwrap_or_else(|e| e.clone())
        );
        assert!(r.is_err(), "a session with {what} was accepted");
    }
    assert!(plain.is_err(), "plain TCP was accepted");
}

/// A plausible pose a forger would send: the gimbal would point by it.
fn navfuse_gimbal_pose() -> proto::Pose {
    proto::Pose {
        schema: proto::SCHEMA_VERSION,
        minor: proto::SCHEMA_MINOR,
        seq: u64::MAX,
        gps_week: 2381,
        t_gps_s: 1.0,
        t_tai_ns: 0,
        t_host_ns: 0,
        t_host_unix_ns: 0,
        lat_deg: 0.0,
        lon_deg: 0.0,
        alt_m: 0.0,
        vel_ned_mps: [0.0; 3],
        q_nb: [1.0, 0.0, 0.0, 0.0],
        euler_rad: [0.0; 3],
        omega_b_radps: [0.0; 3],
        std_pos_ned_m: [0.1; 3],
        std_vel_ned_mps: [0.1; 3],
        std_euler_rad: [0.001; 3],
        mode: proto::Mode::Nav,
    }
}

fn proto_heading(p: &proto::Pose) -> proto::Heading {
    navfuse::fuse::fuser::heading_of(p)
}

#[test]
fn a_crafted_recording_cannot_write_outside_its_replay_directory() {
    // GIVEN a recording whose header names a port `../escaped`,
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let header = navfuse::fuse::record::RecordingHeader {
        node: "x".into(),
        navfuse_version: "0.1.0".into(),
        started_utc: "2026-12-17T00:00:00Z".into(),
        ports: vec![navfuse::fuse::record::PortInfo {
            name: "../escaped".into(),
            kind: "imu".into(),
            protocol: "navfuse".into(),
            path: "/dev/null".into(),
        }],
        config_toml: String::new(),
        navigation_toml: String::new(),
        part: 0,
        host_monotonic_origin_ns: 0,
        host_realtime_origin_ns: 0,
    };
    std::fs::write(
        rec.join("x-000.nfrec"),
        navfuse::fuse::record::encode_header(&header),
    )
    .unwrap();
    let out = tmp.path().join("out");
    // WHEN it is replayed onto pseudo-terminals,
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_navfuse"))
        .args(["replay", "--recording"])
        .arg(&rec)
        .arg("--to-pty")
        .arg(&out)
        .output()
        .unwrap();
    // THEN the replay refuses it with a clear message and nothing appears beside the directory.
    let err = String::from_utf8_lossy(&o.stderr);
    println!("{err}");
    assert!(!o.status.success());
    assert!(
        err.contains("port name \"../escaped\" is not a plain name"),
        "{err}"
    );
    assert!(!tmp.path().join("escaped").exists());
}
