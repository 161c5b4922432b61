//! The operator's page in a real headless Chromium (issue 31): `sitl/tests/py/web_page.py`
//! starts `mavarm-sitl serve` + `mavarm run` (the Bravo 7 over UDP, the page on a free
//! loopback port), drives the page with selenium and judges it on the simulator's truth and
//! the API: the page shows the state, a refused command shows its reason, Enable holds, a stow
//! moves the arm (the page's joints follow the truth), the protective stop stops it.
//! Screenshots go to `target/tmp/web_page/` (CARGO_TARGET_TMPDIR). Chromium and its driver
//! come from `scripts/setup-browser`, selenium from `scripts/setup-python`.

use crate::peers::{python, root};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin_dir() -> PathBuf {
    let sitl = PathBuf::from(env!("CARGO_BIN_EXE_mavarm-sitl"));
    let dir = sitl.parent().expect("a folder").to_path_buf();
    assert!(
        dir.join("mavarm").exists(),
        "{} not built: `cargo build --bin mavarm`",
        dir.join("mavarm").display()
    );
    dir
}

#[test]
fn the_page_in_a_real_browser_shows_and_drives_the_arm() {
    let _rt = crate::realtime::lock();
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("web_page");
    let mut child = Command::new(python())
        .arg(root().join("sitl/tests/py/web_page.py"))
        .arg("--bin-dir")
        .arg(bin_dir())
        .arg("--out")
        .arg(&out)
        .current_dir(root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run sitl/tests/py/web_page.py");
    let mut stdout = child.stdout.take().expect("piped stdout");
    let mut stderr = child.stderr.take().expect("piped stderr");
    let out_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    let err_reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let end = Instant::now() + Duration::from_secs(240);
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait for web_page.py") {
            break s;
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "web_page.py did not finish within 240 s\n{}",
                err_reader.join().unwrap_or_default()
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let text = out_reader.join().unwrap_or_default();
    let err = err_reader.join().unwrap_or_default();
    let v: serde_json::Value = serde_json::from_str(text.trim())
        .unwrap_or_else(|e| panic!("web_page.py's summary ({e}), exit {status}:\n{text}\n{err}"));
    assert!(
        v.get("error").is_none(),
        "the rig did not run: {v:#}\n{err}"
    );
    let failed: Vec<&serde_json::Value> = v["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .filter(|c| c["ok"] != true)
        .collect();
    assert!(failed.is_empty(), "failed: {failed:#?}\n{v:#}\n{err}");
    let names: Vec<&str> = v["checks"]
        .as_array()
        .expect("checks")
        .iter()
        .filter_map(|c| c["check"].as_str())
        .collect();
    assert_eq!(
        names,
        ["load", "view3d", "refused", "enable", "stow", "stop"]
    );
    assert!(
        status.success(),
        "exit {status} with a passing summary\n{err}"
    );
    for s in v["screenshots"].as_array().expect("screenshots") {
        let p = PathBuf::from(s.as_str().expect("a path"));
        assert!(
            std::fs::metadata(&p)
                .map(|m| m.len() > 1000)
                .unwrap_or(false),
            "{}",
            p.display()
        );
    }
    eprintln!(
        "web page: {} states/s over the WebSocket, {} bytes, screenshots in {}",
        v["ws_states_per_s"],
        v["page_bytes"],
        out.display()
    );
}
