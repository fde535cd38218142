//! What the MCAP read-back tests share.

use std::process::Command;

/// Whether the Python `mcap` package (the independent reader) is importable; when it is not, says the
/// test is skipped — or fails when NAVFUSE_REQUIRE_OPTIONAL is set (`.ci/run` installs it).
pub fn have_python_mcap() -> bool {
    let have = Command::new("python3")
        .args(["-c", "import mcap.reader"])
        .status()
        .is_ok_and(|s| s.success());
    if !have {
        assert!(
            std::env::var_os("NAVFUSE_REQUIRE_OPTIONAL").is_none(),
            "the Python mcap package is required here (NAVFUSE_REQUIRE_OPTIONAL is set)"
        );
        eprintln!("SKIPPED: the Python package mcap is not installed (pip install mcap)");
    }
    have
}
