//! The page's files, embedded in the binary (the vehicle has no internet), and the files of
//! `[runtime].log_dir` (the flight recorder's .tlog, the black box) listed and downloaded.

use std::path::{Path, PathBuf};

use serde::Serialize;

/// One embedded file: its path under the page, type and bytes.
pub struct Asset {
    pub path: &'static str,
    pub mime: &'static str,
    pub bytes: &'static [u8],
}

macro_rules! asset {
    ($path:literal, $mime:literal) => {
        Asset {
            path: $path,
            mime: $mime,
            bytes: include_bytes!(concat!("assets/", $path)),
        }
    };
}

/// Every file of the page.
pub const ASSETS: &[Asset] = &[
    asset!("index.html", "text/html; charset=utf-8"),
    asset!("compact.html", "text/html; charset=utf-8"),
    asset!("app.js", "text/javascript; charset=utf-8"),
    asset!("view3d.js", "text/javascript; charset=utf-8"),
    asset!("plots.js", "text/javascript; charset=utf-8"),
    asset!("style.css", "text/css; charset=utf-8"),
    asset!("compact-icon.svg", "image/svg+xml"),
    asset!(
        "vendor/three.module.min.js",
        "text/javascript; charset=utf-8"
    ),
    asset!("vendor/uPlot.iife.min.js", "text/javascript; charset=utf-8"),
    asset!("vendor/uPlot.min.css", "text/css; charset=utf-8"),
    asset!("vendor/LICENSE.three", "text/plain; charset=utf-8"),
    asset!("vendor/LICENSE.uplot", "text/plain; charset=utf-8"),
    asset!("vendor/SOURCES", "text/plain; charset=utf-8"),
];

/// The embedded file at `path` (`""`: the page).
pub fn asset(path: &str) -> Option<&'static Asset> {
    let path = if path.is_empty() { "index.html" } else { path };
    ASSETS.iter().find(|a| a.path == path)
}

/// A file of the log directory.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LogFile {
    pub name: String,
    pub bytes: u64,
    /// Seconds since the Unix epoch.
    pub modified_s: f64,
}

/// The files of `dir` (not its subdirectories), newest first.
pub fn list_logs(dir: &Path) -> std::io::Result<Vec<LogFile>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir)? {
        let e = e?;
        let meta = e.metadata()?;
        if !meta.is_file() {
            continue;
        }
        let Some(name) = e.file_name().to_str().map(str::to_owned) else {
            continue;
        };
        let modified_s = meta
            .modified()
            .ok()
            .and_then(|m| m.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0.0, |d| d.as_secs_f64());
        out.push(LogFile {
            name,
            bytes: meta.len(),
            modified_s,
        });
    }
    out.sort_by(|a, b| {
        b.modified_s
            .total_cmp(&a.modified_s)
            .then(a.name.cmp(&b.name))
    });
    Ok(out)
}

/// The path of log file `name` in `dir`: a plain file name only (no separators, no `..`).
pub fn log_path(dir: &Path, name: &str) -> Option<PathBuf> {
    let plain = !name.is_empty()
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    plain.then(|| dir.join(name)).filter(|p| p.is_file())
}
