//! Metrics and the run report: per-phase errors from the sampled log, `report.json`, SVG plots
//! (plotters, SVG backend only) and a plain-text summary table.

// Joint loops index several parallel fixed-size arrays at once.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use serde::Serialize;

use mavarm::control::ForceSource;
use mavarm::model::MAX_DOF;

/// One logged instant of a run (what the report is computed from). Positions of the tool and its
/// target are in the active phase's frame (world or base).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReportSample {
    pub t_s: f64,
    /// Index of the active phase.
    pub phase: usize,
    pub n: usize,
    pub q_rad: [f64; MAX_DOF],
    pub q_target_rad: [f64; MAX_DOF],
    pub tool_m: [f64; 3],
    pub tool_target_m: Option<[f64; 3]>,
    pub orientation_error_rad: Option<f64>,
    /// True normal contact force, N.
    pub force_true_n: f64,
    pub force_setpoint_n: f64,
    /// The controller's estimate of the contact force, N (if it has one): along the force
    /// set-point's direction in a force phase, its magnitude elsewhere.
    pub force_estimate_n: Option<f64>,
    /// Where the estimate came from.
    pub force_source: Option<ForceSource>,
    pub base_position_world_m: [f64; 3],
    pub base_rpy_rad: [f64; 3],
    /// Measured controller cycle period, s.
    pub cycle_period_s: Option<f64>,
}

impl ReportSample {
    pub fn position_error_m(&self) -> Option<f64> {
        self.tool_target_m.map(|t| {
            let d = [
                t[0] - self.tool_m[0],
                t[1] - self.tool_m[1],
                t[2] - self.tool_m[2],
            ];
            (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
        })
    }
}

/// A phase of the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseInfo {
    pub name: String,
    pub kind: String,
    pub start_s: f64,
    pub duration_s: f64,
    pub force_setpoint_n: f64,
}

/// Run-level facts for the report's header.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunMeta {
    pub controller: String,
    pub arm: String,
    pub scenario: String,
    pub seed: u64,
    pub cycle_rate_hz: f64,
    pub deadline_misses: u64,
    /// What the controller saw of its links (real-time runs only).
    pub link: Option<LinkSummary>,
}

/// The controller's view of its links over a real-time run: how often the arm's state was
/// stale, the bus failed, a fault put the arm in its safe mode, the port was reopened; how much
/// the autopilot said; and how well the plant kept real time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LinkSummary {
    pub stale_cycles: u64,
    /// Of the stale cycles, those controlled on a late joint's previous sample.
    pub held_cycles: u64,
    pub bus_errors: u64,
    pub faults: u64,
    pub safe_cycles: u64,
    pub reconnects: u64,
    pub attitude_messages: u64,
    pub real_time_factor: f64,
}

/// Metrics of one phase. `None` (JSON null) where the quantity does not exist (no tool target,
/// no orientation target, no force estimate, never settled).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhaseMetrics {
    pub phase: String,
    pub kind: String,
    pub duration_s: f64,
    pub position_rms_error_m: Option<f64>,
    pub position_max_error_m: Option<f64>,
    pub orientation_rms_error_rad: Option<f64>,
    pub force_setpoint_n: f64,
    pub force_rms_error_n: f64,
    pub force_estimate_rms_error_n: Option<f64>,
    /// Phases with a force set-point: the RMS force error over the second half of the phase
    /// (the steady state, without the approach to the surface), N.
    pub force_steady_rms_error_n: Option<f64>,
    /// Phases with a force set-point: the RMS error of the force estimate against the true
    /// force over the second half of the phase, N (`None` without an estimate).
    pub force_estimate_steady_rms_error_n: Option<f64>,
    /// Phases with a force set-point: how far the true force peaked above the set-point, N
    /// (0 if it never exceeded it).
    pub force_overshoot_n: Option<f64>,
    pub peak_force_n: f64,
    pub settling_time_s: Option<f64>,
}

/// The report (`report.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub controller: String,
    pub arm: String,
    pub scenario: String,
    pub seed: u64,
    pub cycle_rate_hz: f64,
    pub deadline_misses: u64,
    /// Where the controller's force estimate came from (`observer`, `residual`, `sensor`);
    /// null for a controller without one.
    pub force_source: Option<ForceSource>,
    /// Absent for offline runs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link: Option<LinkSummary>,
    pub phases: Vec<PhaseMetrics>,
    /// The grasp events of a run with objects: what the library's detector said and the
    /// objects' truth, with their times. Absent without objects or jaw actions.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grasp: Option<GraspReport>,
}

/// `report.json`'s `grasp`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GraspReport {
    pub detected: Vec<crate::scenario::GraspRecord>,
    pub truth: Vec<crate::plant::objects::ObjectEvent>,
}

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("plot {path}: {reason}")]
    Plot { path: String, reason: String },
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

/// Position error band for settling, m.
pub const SETTLE_POSITION_M: f64 = 0.005;
/// Force error band for settling: the larger of this and 10 % of the set-point, N.
pub const SETTLE_FORCE_N: f64 = 1.0;

fn rms(sum_sq: f64, n: usize) -> Option<f64> {
    (n > 0).then(|| (sum_sq / n as f64).sqrt())
}

fn finite(x: Option<f64>) -> Option<f64> {
    x.filter(|v| v.is_finite())
}

/// The source of most of the run's force estimates (a law falls back to its observer for the
/// cycles the sensor has no reading, e.g. the first one).
fn main_force_source(samples: &[ReportSample]) -> Option<ForceSource> {
    let mut counts = [0usize; 3];
    for s in samples {
        match s.force_source {
            Some(ForceSource::Observer) => counts[0] += 1,
            Some(ForceSource::Residual) => counts[1] += 1,
            Some(ForceSource::Sensor) => counts[2] += 1,
            None => {}
        }
    }
    [
        ForceSource::Observer,
        ForceSource::Residual,
        ForceSource::Sensor,
    ]
    .into_iter()
    .zip(counts)
    .filter(|&(_, c)| c > 0)
    .max_by_key(|&(_, c)| c)
    .map(|(f, _)| f)
}

/// Per-phase metrics from the samples.
pub fn compute(meta: &RunMeta, phases: &[PhaseInfo], samples: &[ReportSample]) -> Report {
    let mut out = Vec::with_capacity(phases.len());
    for (k, ph) in phases.iter().enumerate() {
        let s: Vec<&ReportSample> = samples.iter().filter(|x| x.phase == k).collect();
        let (mut pe2, mut pn, mut pmax) = (0.0, 0usize, None::<f64>);
        let (mut oe2, mut on) = (0.0, 0usize);
        let (mut fe2, mut fest2, mut festn, mut peak) = (0.0, 0.0, 0usize, 0.0f64);
        let force_band = SETTLE_FORCE_N.max(0.1 * ph.force_setpoint_n);
        let mut last_out: Option<f64> = None;
        let mut any_metric = false;
        // the steady window: the second half of the phase
        let steady_from = ph.start_s + 0.5 * ph.duration_s;
        let (mut sfe2, mut sfn, mut sest2, mut sestn) = (0.0, 0usize, 0.0, 0usize);
        let mut over = 0.0f64;
        for x in &s {
            if ph.force_setpoint_n > 0.0 {
                over = over.max(x.force_true_n - ph.force_setpoint_n);
                if x.t_s >= steady_from {
                    let e = x.force_true_n - ph.force_setpoint_n;
                    sfe2 += e * e;
                    sfn += 1;
                    if let Some(est) = x.force_estimate_n {
                        let d = est - x.force_true_n;
                        sest2 += d * d;
                        sestn += 1;
                    }
                }
            }
            let mut outside = false;
            if let Some(e) = x.position_error_m() {
                pe2 += e * e;
                pn += 1;
                pmax = Some(pmax.map_or(e, |m| m.max(e)));
                outside |= e > SETTLE_POSITION_M;
                any_metric = true;
            }
            if let Some(o) = x.orientation_error_rad {
                oe2 += o * o;
                on += 1;
            }
            let fe = x.force_true_n - ph.force_setpoint_n;
            fe2 += fe * fe;
            peak = peak.max(x.force_true_n.abs());
            if ph.force_setpoint_n > 0.0 {
                outside |= fe.abs() > force_band;
                any_metric = true;
            }
            if let Some(est) = x.force_estimate_n {
                let d = est - x.force_true_n;
                fest2 += d * d;
                festn += 1;
            }
            if outside {
                last_out = Some(x.t_s);
            }
        }
        let dt = if s.len() >= 2 {
            s[1].t_s - s[0].t_s
        } else {
            0.0
        };
        let settling = if !any_metric || s.is_empty() {
            None
        } else {
            match last_out {
                None => Some(0.0),
                Some(t) if s.last().is_some_and(|l| l.t_s <= t) => None,
                Some(t) => Some(t + dt - ph.start_s),
            }
        };
        out.push(PhaseMetrics {
            phase: ph.name.clone(),
            kind: ph.kind.clone(),
            duration_s: ph.duration_s,
            position_rms_error_m: finite(rms(pe2, pn)),
            position_max_error_m: finite(pmax),
            orientation_rms_error_rad: finite(rms(oe2, on)),
            force_setpoint_n: ph.force_setpoint_n,
            force_rms_error_n: rms(fe2, s.len()).filter(|v| v.is_finite()).unwrap_or(0.0),
            force_estimate_rms_error_n: finite(rms(fest2, festn)),
            force_steady_rms_error_n: finite(rms(sfe2, sfn)),
            force_estimate_steady_rms_error_n: finite(rms(sest2, sestn)),
            force_overshoot_n: (ph.force_setpoint_n > 0.0 && !s.is_empty())
                .then_some(over)
                .filter(|v| v.is_finite()),
            peak_force_n: if peak.is_finite() { peak } else { 0.0 },
            settling_time_s: finite(settling),
        });
    }
    Report {
        controller: meta.controller.clone(),
        arm: meta.arm.clone(),
        scenario: meta.scenario.clone(),
        seed: meta.seed,
        cycle_rate_hz: if meta.cycle_rate_hz.is_finite() {
            meta.cycle_rate_hz
        } else {
            0.0
        },
        deadline_misses: meta.deadline_misses,
        force_source: main_force_source(samples),
        link: meta.link,
        phases: out,
        grasp: None,
    }
}

pub fn to_json(report: &Report) -> Result<String, ReportError> {
    Ok(serde_json::to_string_pretty(report)?)
}

/// Write `dir/report.json` and the plots; returns the files written.
pub fn write(
    dir: &Path,
    report: &Report,
    phases: &[PhaseInfo],
    samples: &[ReportSample],
) -> Result<Vec<PathBuf>, ReportError> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.display().to_string(),
        source,
    })?;
    let mut files = Vec::new();
    let json = dir.join("report.json");
    std::fs::write(&json, to_json(report)? + "\n").map_err(|source| ReportError::Io {
        path: json.display().to_string(),
        source,
    })?;
    files.push(json);
    let csv = dir.join("samples.csv");
    std::fs::write(&csv, samples_csv(phases, samples)).map_err(|source| ReportError::Io {
        path: csv.display().to_string(),
        source,
    })?;
    files.push(csv);
    files.extend(plots(dir, phases, samples)?);
    Ok(files)
}

/// The logged samples as CSV (`samples.csv`), one row per sample: time, phase, the tool point
/// and its target in the phase's frame, the position error, the true, set and estimated contact
/// force, the vehicle's position and attitude, the cycle period. Empty cells are absent values.
pub fn samples_csv(phases: &[PhaseInfo], samples: &[ReportSample]) -> String {
    use std::fmt::Write as _;
    fn cell(v: Option<f64>) -> String {
        v.map_or(String::new(), |x| format!("{x:.6}"))
    }
    let mut s = String::from(
        "t_s,phase,tool_x_m,tool_y_m,tool_z_m,target_x_m,target_y_m,target_z_m,\
         position_error_m,orientation_error_rad,force_true_n,force_setpoint_n,\
         force_estimate_n,base_x_m,base_y_m,base_z_m,base_roll_rad,base_pitch_rad,\
         base_yaw_rad,cycle_period_s\n",
    );
    for x in samples {
        let name = phases.get(x.phase).map_or("", |p| p.name.as_str());
        let t = x.tool_target_m;
        let _ = writeln!(
            s,
            "{:.4},{name},{:.6},{:.6},{:.6},{},{},{},{},{},{:.4},{:.4},{},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{}",
            x.t_s,
            x.tool_m[0],
            x.tool_m[1],
            x.tool_m[2],
            cell(t.map(|t| t[0])),
            cell(t.map(|t| t[1])),
            cell(t.map(|t| t[2])),
            cell(x.position_error_m()),
            cell(x.orientation_error_rad),
            x.force_true_n,
            x.force_setpoint_n,
            cell(x.force_estimate_n),
            x.base_position_world_m[0],
            x.base_position_world_m[1],
            x.base_position_world_m[2],
            x.base_rpy_rad[0],
            x.base_rpy_rad[1],
            x.base_rpy_rad[2],
            cell(x.cycle_period_s),
        );
    }
    s
}

/// A plain-text table of the phase metrics.
pub fn summary_table(report: &Report) -> String {
    fn o(v: Option<f64>, scale: f64, prec: usize) -> String {
        v.map_or("-".into(), |x| format!("{:.*}", prec, x * scale))
    }
    let mut s = format!(
        "{} on {} ({}), seed {}, cycle {:.1} Hz, deadline misses {}, force estimate: {}\n",
        report.controller,
        report.arm,
        report.scenario,
        report.seed,
        report.cycle_rate_hz,
        report.deadline_misses,
        report.force_source.map_or("none", |f| f.as_str()),
    );
    s += &format!(
        "{:<16} {:<9} {:>7} {:>9} {:>9} {:>9} {:>7} {:>8} {:>8} {:>8} {:>8} {:>7} {:>7} {:>8}\n",
        "phase",
        "kind",
        "dur_s",
        "pos_rms_mm",
        "pos_max_mm",
        "ori_rms_deg",
        "F_sp_N",
        "F_rms_N",
        "F_ss_N",
        "Fest_rms",
        "Fest_ss",
        "F_os_N",
        "F_pk_N",
        "settle_s"
    );
    for p in &report.phases {
        s += &format!(
            "{:<16} {:<9} {:>7.2} {:>9} {:>9} {:>9} {:>7.2} {:>8.2} {:>8} {:>8} {:>8} {:>7} {:>7.2} {:>8}\n",
            p.phase,
            p.kind,
            p.duration_s,
            o(p.position_rms_error_m, 1e3, 2),
            o(p.position_max_error_m, 1e3, 2),
            o(p.orientation_rms_error_rad, 180.0 / std::f64::consts::PI, 2),
            p.force_setpoint_n,
            p.force_rms_error_n,
            o(p.force_steady_rms_error_n, 1.0, 2),
            o(p.force_estimate_rms_error_n, 1.0, 2),
            o(p.force_estimate_steady_rms_error_n, 1.0, 2),
            o(p.force_overshoot_n, 1.0, 2),
            p.peak_force_n,
            o(p.settling_time_s, 1.0, 2),
        );
    }
    s
}

/// The figures `--compare` puts side by side for one run: the approach's tool-point RMS error
/// (the first phase of kind `approach`, else the first free-space phase with a tool target), mm;
/// the tool-point RMS error over the other free-space phases with a tool target together (a
/// hold, a circle, the retract), mm; in the first phase with a force set-point, the steady RMS
/// force error, the overshoot and the estimate's steady RMS error, N; the cycle rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompareRow {
    pub approach_rms_mm: Option<f64>,
    pub free_rms_mm: Option<f64>,
    pub force_steady_rms_error_n: Option<f64>,
    pub force_overshoot_n: Option<f64>,
    pub force_estimate_steady_rms_error_n: Option<f64>,
    pub rate_hz: f64,
}

impl CompareRow {
    pub fn of(report: &Report) -> Self {
        // a scenario without an approach: its first free-space phase with a tool target
        let approach = report
            .phases
            .iter()
            .find(|p| p.kind == "approach")
            .or_else(|| {
                report
                    .phases
                    .iter()
                    .find(|p| p.force_setpoint_n <= 0.0 && p.position_rms_error_m.is_some())
            });
        let force = report.phases.iter().find(|p| p.force_setpoint_n > 0.0);
        // the other free-space phases, their mean squares weighted by their durations
        let (mut sq, mut dur) = (0.0, 0.0);
        for p in &report.phases {
            let is_approach = approach.is_some_and(|a| std::ptr::eq(a, p));
            if let (false, true, Some(e)) = (
                is_approach,
                p.force_setpoint_n <= 0.0,
                p.position_rms_error_m,
            ) {
                sq += e * e * p.duration_s;
                dur += p.duration_s;
            }
        }
        Self {
            approach_rms_mm: approach
                .and_then(|p| p.position_rms_error_m)
                .map(|e| e * 1e3),
            free_rms_mm: (dur > 0.0).then(|| 1e3 * (sq / dur).sqrt()),
            force_steady_rms_error_n: force.and_then(|p| p.force_steady_rms_error_n),
            force_overshoot_n: force.and_then(|p| p.force_overshoot_n),
            force_estimate_steady_rms_error_n: force
                .and_then(|p| p.force_estimate_steady_rms_error_n),
            rate_hz: report.cycle_rate_hz,
        }
    }
}

/// The controller's short name: the report's `controller` up to the first space.
pub fn controller_name(report: &Report) -> &str {
    report
        .controller
        .split_whitespace()
        .next()
        .unwrap_or(report.controller.as_str())
}

/// One table, one row per run (controller), of [`CompareRow`]'s figures.
pub fn compare_table(reports: &[Report]) -> String {
    fn o(v: Option<f64>) -> String {
        v.map_or("-".into(), |x| format!("{x:.2}"))
    }
    let mut s = match reports.first() {
        Some(r) => format!("{} on {}, seed {}\n", r.scenario, r.arm, r.seed),
        None => String::new(),
    };
    s += &format!(
        "{:<10} {:<9} {:>15} {:>11} {:>15} {:>13} {:>13} {:>8}\n",
        "controller",
        "estimate",
        "approach_rms_mm",
        "free_rms_mm",
        "F_steady_rms_N",
        "F_overshoot_N",
        "Fest_err_N",
        "rate_Hz"
    );
    for r in reports {
        let c = CompareRow::of(r);
        s += &format!(
            "{:<10} {:<9} {:>15} {:>11} {:>15} {:>13} {:>13} {:>8.1}\n",
            controller_name(r),
            r.force_source.map_or("-", |f| f.as_str()),
            o(c.approach_rms_mm),
            o(c.free_rms_mm),
            o(c.force_steady_rms_error_n),
            o(c.force_overshoot_n),
            o(c.force_estimate_steady_rms_error_n),
            c.rate_hz,
        );
    }
    s
}

type Series = (String, Vec<(f64, f64)>);

fn plot_err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

/// One SVG with stacked panels, each a set of line series.
fn panel_plot(
    path: &Path,
    title: &str,
    panels: &[(String, Vec<Series>)],
) -> Result<(), ReportError> {
    let h = 260 * panels.len().max(1) as u32;
    let root = SVGBackend::new(path, (1000, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let root = root
        .titled(title, ("sans-serif", 20))
        .map_err(|e| plot_err(path, e))?;
    let areas = root.split_evenly((panels.len().max(1), 1));
    let colors = [
        BLUE,
        RED,
        GREEN,
        MAGENTA,
        CYAN,
        BLACK,
        RGBColor(255, 140, 0),
        RGBColor(128, 0, 128),
    ];
    for (area, (label, series)) in areas.iter().zip(panels) {
        let pts = series.iter().flat_map(|(_, v)| v.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for (x, y) in pts {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(*x);
                x1 = x1.max(*x);
                y0 = y0.min(*y);
                y1 = y1.max(*y);
            }
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-9 {
            x1 = x0 + 1.0;
        }
        let pad = ((y1 - y0) * 0.05).max(1e-6);
        let mut chart = ChartBuilder::on(area)
            .caption(label, ("sans-serif", 14))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|e| plot_err(path, e))?;
        chart
            .configure_mesh()
            .x_desc("t [s]")
            .draw()
            .map_err(|e| plot_err(path, e))?;
        for (i, (name, v)) in series.iter().enumerate() {
            let c = colors[i % colors.len()];
            chart
                .draw_series(LineSeries::new(
                    v.iter()
                        .copied()
                        .filter(|(x, y)| x.is_finite() && y.is_finite()),
                    c,
                ))
                .map_err(|e| plot_err(path, e))?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(())
}

/// joints.svg, tool.svg, force.svg, vehicle.svg, timing.svg.
pub fn plots(
    dir: &Path,
    _phases: &[PhaseInfo],
    samples: &[ReportSample],
) -> Result<Vec<PathBuf>, ReportError> {
    let mut files = Vec::new();
    let n = samples.first().map_or(0, |s| s.n);
    let ser = |name: &str, f: &dyn Fn(&ReportSample) -> Option<f64>| -> Series {
        (
            name.to_string(),
            samples
                .iter()
                .filter_map(|s| f(s).map(|y| (s.t_s, y)))
                .collect(),
        )
    };
    // joints
    let mut panels = Vec::new();
    for j in 0..n {
        panels.push((
            format!("joint {j} [rad]"),
            vec![
                ser("measured (true)", &|s| Some(s.q_rad[j])),
                ser("target", &|s| Some(s.q_target_rad[j])),
            ],
        ));
    }
    let p = dir.join("joints.svg");
    panel_plot(&p, "Joint tracking", &panels)?;
    files.push(p);
    // tool
    let axes = ["x", "y", "z"];
    let panels: Vec<(String, Vec<Series>)> = (0..3)
        .map(|a| {
            (
                format!("tool {} [m] (phase frame)", axes[a]),
                vec![
                    ser("true", &|s| Some(s.tool_m[a])),
                    ser("target", &|s| s.tool_target_m.map(|t| t[a])),
                ],
            )
        })
        .collect();
    let p = dir.join("tool.svg");
    panel_plot(&p, "Tool-point tracking", &panels)?;
    files.push(p);
    // force
    let source = main_force_source(samples).map_or("no estimate", |f| f.as_str());
    let panels = vec![
        (
            "normal contact force [N]".to_string(),
            vec![
                ser("set-point", &|s| Some(s.force_setpoint_n)),
                ser(&format!("estimated ({source})"), &|s| s.force_estimate_n),
                ser("true", &|s| Some(s.force_true_n)),
            ],
        ),
        (
            format!("force estimate error [N] ({source})"),
            vec![ser("estimated - true", &|s| {
                s.force_estimate_n.map(|e| e - s.force_true_n)
            })],
        ),
    ];
    let p = dir.join("force.svg");
    panel_plot(&p, "Contact force", &panels)?;
    files.push(p);
    // vehicle
    let panels = vec![
        (
            "base position, world [m]".to_string(),
            vec![
                ser("x", &|s| Some(s.base_position_world_m[0])),
                ser("y", &|s| Some(s.base_position_world_m[1])),
                ser("z (down)", &|s| Some(s.base_position_world_m[2])),
            ],
        ),
        (
            "base attitude [rad]".to_string(),
            vec![
                ser("roll", &|s| Some(s.base_rpy_rad[0])),
                ser("pitch", &|s| Some(s.base_rpy_rad[1])),
                ser("yaw", &|s| Some(s.base_rpy_rad[2])),
            ],
        ),
    ];
    let p = dir.join("vehicle.svg");
    panel_plot(&p, "Vehicle (arm base) motion", &panels)?;
    files.push(p);
    // timing
    let panels = vec![(
        "controller cycle period [ms]".to_string(),
        vec![ser("period", &|s| s.cycle_period_s.map(|x| x * 1e3))],
    )];
    let p = dir.join("timing.svg");
    panel_plot(&p, "Cycle timing", &panels)?;
    files.push(p);
    Ok(files)
}

/// The estimate as the report scores it against the true normal force: the push along the
/// force set-point's direction (the estimate is the force ON the tool, so its opposite), or its
/// magnitude without a set-point.
pub fn normal_force_estimate(
    estimate_on_tool: Option<&nalgebra::Vector3<f64>>,
    force: Option<&mavarm::control::ForceSetpoint>,
) -> Option<f64> {
    let e = estimate_on_tool?;
    let v = match force {
        Some(f) => -e.dot(&f.direction),
        None => e.norm(),
    };
    v.is_finite().then_some(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phase(name: &str, kind: &str, dur: f64, rms_m: Option<f64>, force: f64) -> PhaseMetrics {
        PhaseMetrics {
            phase: name.into(),
            kind: kind.into(),
            duration_s: dur,
            position_rms_error_m: rms_m,
            position_max_error_m: rms_m,
            orientation_rms_error_rad: None,
            force_setpoint_n: force,
            force_rms_error_n: 0.0,
            force_estimate_rms_error_n: None,
            force_steady_rms_error_n: (force > 0.0).then_some(0.5),
            force_estimate_steady_rms_error_n: None,
            force_overshoot_n: (force > 0.0).then_some(2.0),
            peak_force_n: force,
            settling_time_s: None,
        }
    }

    fn report(phases: Vec<PhaseMetrics>) -> Report {
        Report {
            controller: "smc test".into(),
            arm: "bravo7".into(),
            scenario: "s".into(),
            seed: 1,
            cycle_rate_hz: 200.0,
            deadline_misses: 0,
            force_source: None,
            link: None,
            phases,
            grasp: None,
        }
    }

    #[test]
    fn the_compare_row_weighs_the_free_phases_after_the_approach_by_their_durations() {
        let r = report(vec![
            phase("approach", "approach", 5.0, Some(0.009), 0.0),
            phase("contact", "contact", 4.0, Some(0.050), 10.0),
            phase("circle", "free", 3.0, Some(0.002), 0.0),
            phase("retract", "retract", 1.0, Some(0.006), 0.0),
        ]);
        let c = CompareRow::of(&r);
        assert_eq!(c.approach_rms_mm, Some(9.0));
        // sqrt((3·2² + 1·6²) / 4) = sqrt(12) mm; the contact phase does not count
        let free = c.free_rms_mm.expect("two free phases");
        assert!((free - 12f64.sqrt()).abs() < 1e-9, "{free}");
        assert_eq!(c.force_steady_rms_error_n, Some(0.5));
        // no approach: the first free phase takes its place, the others make the free figure
        let hold = report(vec![
            phase("reach", "free", 4.0, Some(0.001), 0.0),
            phase("station_keep", "hold", 20.0, Some(0.0008), 0.0),
        ]);
        let c = CompareRow::of(&hold);
        assert_eq!(c.approach_rms_mm, Some(1.0));
        assert!((c.free_rms_mm.unwrap() - 0.8).abs() < 1e-9);
        let only = report(vec![phase("approach", "approach", 5.0, Some(0.001), 0.0)]);
        assert_eq!(CompareRow::of(&only).free_rms_mm, None);
        assert!(compare_table(&[hold]).contains("free_rms_mm"));
    }
}
