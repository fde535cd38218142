//! A destination the network refuses (here the broadcast address, which needs SO_BROADCAST) does not
//! stop the bridge: the error is reported once, the refused datagrams are counted, every row is
//! still processed and the serial side would still be fed.

use std::io::Write;
use std::process::Command;

#[test]
fn a_refused_udp_destination_is_reported_once_and_the_bridge_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("solution.csv");
    let mut f = std::fs::File::create(&csv).unwrap();
    writeln!(f, "t_s,lat_deg,lon_deg,alt_m,vn_mps,ve_mps,vd_mps,roll_deg,pitch_deg,yaw_deg,std_n_m,std_e_m,std_d_m,std_vn_mps,std_ve_mps,std_vd_mps,std_yaw_deg,mode").unwrap();
    for k in 0..200 {
        let t = 100.0 + 0.01 * k as f64;
        writeln!(
            f,
            "{t:.2},47.0,8.0,500.0,1.0,0.0,0.0,0.0,0.0,10.0,0.1,0.1,0.2,0.05,0.05,0.05,0.5,nav"
        )
        .unwrap();
    }
    drop(f);
    let o = Command::new(env!("CARGO_BIN_EXE_navfuse-mavlink"))
        .arg("--from-solution")
        .arg(&csv)
        .args(["--udp", "255.255.255.255:14550"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert_eq!(
        err.matches("UDP to 255.255.255.255:14550").count(),
        1,
        "{err}"
    );
    let last = err.lines().last().unwrap_or("");
    assert!(last.contains("200 rows (0 skipped)"), "{last}");
    let sent: u64 = last
        .split(", ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert!(
        sent > 0 && last.contains(&format!("({sent} UDP datagrams refused)")),
        "{last}"
    );
}
