//! Helpers shared by the tests that run the `mavarm` binary.

use std::process::Command;

/// Run the built `mavarm` with `args` from the package directory; returns the exit code (-1 if a
/// signal ended it), stdout and stderr.
pub fn mavarm(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_mavarm"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run mavarm");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Each line of `stdout` as one JSON value; a line that is not JSON fails the test.
// Not every test crate that includes this module reads JSON lines.
#[allow(dead_code)]
pub fn json_lines(stdout: &str) -> Vec<serde_json::Value> {
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON: {l:?}: {e}")))
        .collect()
}
