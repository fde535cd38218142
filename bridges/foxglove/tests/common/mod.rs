//! What the read-back tests share.

use std::process::Command;

/// Whether the Python package `pip` (imported as `import`, an independent implementation) is there;
/// when it is not, says the test is skipped — or fails when NAVFUSE_REQUIRE_OPTIONAL is set
/// (`.ci/run` installs it).
pub fn have_python(import: &str, pip: &str) -> bool {
    let have = Command::new("python3")
        .args(["-c", &format!("import {import}")])
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        assert!(
            std::env::var_os("NAVFUSE_REQUIRE_OPTIONAL").is_none(),
            "the Python package {pip} is required here (NAVFUSE_REQUIRE_OPTIONAL is set)"
        );
        eprintln!("SKIPPED: the Python package {pip} is not installed (pip install {pip})");
    }
    have
}
