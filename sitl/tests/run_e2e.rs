//! `mavarm run`, the real controller binary, against `mavarm-sitl serve`: it finds the arm on
//! the pty and the vehicle on MAVLink, enables and holds the arm, and on SIGTERM leaves the
//! arm in its safe mode and exits 0.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The `mavarm` binary next to this package's own (one workspace, one target directory).
fn mavarm_bin() -> PathBuf {
    let sitl = PathBuf::from(env!("CARGO_BIN_EXE_mavarm-sitl"));
    let p = sitl.with_file_name("mavarm");
    assert!(
        p.exists(),
        "{} not built: `cargo build --bin mavarm` (cargo test --workspace builds it)",
        p.display()
    );
    p
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

struct Kill(Child);
impl Drop for Kill {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Lines of `child`'s stderr as they come.
fn lines(child: &mut Child) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    let err = child.stderr.take().expect("piped stderr");
    std::thread::spawn(move || {
        for l in BufReader::new(err).lines().map_while(Result::ok) {
            if tx.send(l).is_err() {
                break;
            }
        }
    });
    rx
}

fn wait_for(rx: &mpsc::Receiver<String>, what: &str, within: Duration, seen: &mut Vec<String>) {
    let end = Instant::now() + within;
    while Instant::now() < end {
        if let Ok(l) = rx.recv_timeout(Duration::from_millis(100)) {
            let hit = l.contains(what);
            seen.push(l);
            if hit {
                return;
            }
        }
    }
    panic!("{what:?} not seen within {within:?}:\n{}", seen.join("\n"));
}

#[test]
fn mavarm_run_holds_the_simulated_arm_and_stops_on_sigterm() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("mavarm-run-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("arm");
    let (tcp, udp) = (free_port(), free_port());
    let serve = Command::new(env!("CARGO_BIN_EXE_mavarm-sitl"))
        .current_dir(&root)
        .args(["serve", "--link"])
        .arg(&link)
        .args(["--tcp", &format!("127.0.0.1:{tcp}")])
        .args(["--udp", &format!("127.0.0.1:{udp}")])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start mavarm-sitl serve");
    let _serve = Kill(serve);
    let end = Instant::now() + Duration::from_secs(20);
    while !link.exists() && Instant::now() < end {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        link.exists(),
        "the sim's arm link {} never appeared",
        link.display()
    );
    // config/sitl.toml, pointed at this sim
    let text = std::fs::read_to_string(root.join("config/sitl.toml")).unwrap();
    let arm = root.join("config/arms/bravo7.toml");
    let text = text
        .replace(
            "\"/tmp/mavarm-sitl/arm\"",
            &format!("{:?}", link.display().to_string()),
        )
        .replace(
            "\"arms/bravo7.toml\"",
            &format!("{:?}", arm.display().to_string()),
        );
    let text = format!("{text}\n[mavlink]\nconnections = [\"tcpout:127.0.0.1:{tcp}\"]\n");
    let cfg = dir.join("mavarm.toml");
    std::fs::write(&cfg, text).unwrap();

    let mut run = Command::new(mavarm_bin())
        .args(["run", "--hold-on-start", "--config"])
        .arg(&cfg)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start mavarm run");
    let rx = lines(&mut run);
    let mut seen = Vec::new();
    wait_for(
        &rx,
        "MAVLink: connected",
        Duration::from_secs(30),
        &mut seen,
    );
    wait_for(&rx, "arm: 7 devices", Duration::from_secs(30), &mut seen);
    wait_for(
        &rx,
        "cycle: arm enabled",
        Duration::from_secs(30),
        &mut seen,
    );
    std::thread::sleep(Duration::from_secs(2));
    let pid = run.id().to_string();
    let killed = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(killed.success());
    let end = Instant::now() + Duration::from_secs(15);
    let status = loop {
        if let Some(s) = run.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < end,
            "mavarm run did not stop within 15 s of SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    while let Ok(l) = rx.recv_timeout(Duration::from_millis(500)) {
        seen.push(l);
    }
    let log = seen.join("\n");
    assert_eq!(status.code(), Some(0), "{log}");
    assert!(log.contains("SIGTERM: stopping"), "{log}");
    let stopped = seen
        .iter()
        .find(|l| l.contains("stopped after"))
        .unwrap_or_else(|| panic!("no summary in {log}"));
    assert!(stopped.contains("the arm is in Hold"), "{stopped}");
    let cycles: u64 = stopped
        .split("stopped after ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    assert!(cycles >= 20, "{stopped}");
    let _ = std::fs::remove_dir_all(&dir);
}
