//! Where the tests find the workspace and the Python that drives the real peers (pymavlink,
//! dynamixel-sdk, MuJoCo, selenium): one place, so a missing venv reads the same everywhere.

use std::path::{Path, PathBuf};

/// The workspace's root (the folder of the top Cargo.toml).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `MAVARM_PYTHON`, else the venv `scripts/setup-python` makes; a clear failure without one.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("MAVARM_PYTHON") {
        return PathBuf::from(p);
    }
    let p = root().join(".venv/bin/python");
    assert!(
        p.exists(),
        "no Python interpreter: set MAVARM_PYTHON or run scripts/setup-python (looked for {})",
        p.display()
    );
    p
}
