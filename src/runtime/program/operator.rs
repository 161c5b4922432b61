//! The cycle's commander on the vehicle ([`Operator`]): the MAVLink component's requests
//! through the [`Executive`] into each cycle's command, and each cycle back out as telemetry,
//! reports, the black box and the service manager's watchdog.

use std::path::{Path, PathBuf};

use tokio::sync::watch;

use crate::control::observer::BLIND_VISIBILITY;
use crate::control::{AnyController, ForceSource, Setpoint};
use crate::joints::{JointCommand, JointVec, MAX_JOINTS};
use crate::link::vehicle::VehicleMotion;
use crate::link::RuntimeSide;
use crate::task::{Progress, Report};

use super::super::blackbox::{write_csv, BlackBox, CycleRecord};
use super::super::cycle::{Command, Commander, CycleReport};
use super::super::executive::{fault_bits, Executive, GripLossAction, Observed, Order};
use super::super::notify::Notifier;
use super::super::supervisor::Fault;
use super::super::timing::Histogram;
use super::bringup::{autopilot_news, tell, AUTOPILOT_WAIT_S};
use super::tuning::{law_summary, limiter_force_n, LawInputs};

/// How often `mavarm run` logs its timing at debug level, s.
const TIMING_LOG_EVERY_S: f64 = 10.0;

/// The warning that the sensorless estimate went blind in contact, at most this often, s.
const BLIND_WARN_EVERY_S: f64 = 10.0;

/// A blind spell ends once the estimate has seen again for this long, s (as the law's
/// bound is let go).
const BLIND_SEEN_AGAIN_S: f64 = 0.2;

/// The cycle's commander on the vehicle: the MAVLink component's requests through the
/// [`Executive`], the telemetry back, the black box and the service manager's watchdog.
pub(super) struct Operator {
    exec: Executive,
    rt: RuntimeSide,
    stop: watch::Receiver<bool>,
    law: LawInputs,
    order: Order,
    // the last cycle, as observed
    fresh: bool,
    q: JointVec,
    qd: JointVec,
    current_a: JointVec,
    torque_nm: JointVec,
    /// The last cycle's torques after the limiter (None: it wrote nothing), and its flags.
    torque_setpoint_nm: Option<JointVec>,
    limit_flags: [u8; MAX_JOINTS],
    cycle_fault: Option<u32>,
    /// The jaws' last fresh reading.
    jaw: Option<crate::task::JawReading>,
    force_estimate: Option<nalgebra::Vector3<f64>>,
    guard: Option<crate::control::guard::GuardReading>,
    force_source: Option<ForceSource>,
    period_s: f64,
    deadline_misses: u64,
    compute_s: f64,
    /// The arrival of the latest streamed setpoint no write has carried yet.
    setpoint_pending: Option<std::time::Instant>,
    setpoint_latency: Histogram,
    setpoint_queue: Histogram,
    setpoints_superseded: u64,
    /// The p99 figures for the telemetry, refreshed at 10 Hz: jitter, compute, bus, latency.
    p99_s: [f32; 4],
    next_p99_s: f64,
    next_timing_log_s: f64,
    notifier: Notifier,
    next_watchdog_s: f64,
    ready_sent: bool,
    /// The last 10 s of cycles at 200 Hz, written to `log_dir` when a fault fires.
    blackbox: BlackBox<2000>,
    log_dir: Option<PathBuf>,
    /// The law uses the wrist sensor (the cycle turns its readings into the tool's wrench).
    has_sensor: bool,
    /// `runtime.base_still`: the configuration states the base still for the whole run.
    base_still_cfg: bool,
    /// Since when the sensorless estimate has been blind in contact, s; when that was last
    /// said to the ground station.
    blind_since: Option<f64>,
    blind_warned_s: Option<f64>,
    /// Since when a blind estimate has seen again (a joint slipping for a cycle or two does
    /// not end the blind spell).
    seen_since: Option<f64>,
    /// Whether the autopilot's presence was said yet ([`autopilot_news`]).
    autopilot_said: bool,
    /// When the keep-out checks next may log a cut approach, s.
    next_keepout_log_s: f64,
}

impl Operator {
    /// The commander for a cycle that starts at the joints `q0` (`n` of them), in standby.
    pub(super) fn new(
        exec: Executive,
        rt: RuntimeSide,
        stop: watch::Receiver<bool>,
        law: LawInputs,
        q0: JointVec,
        log_dir: Option<PathBuf>,
        has_sensor: bool,
    ) -> Self {
        let n = q0.len();
        Self {
            exec,
            rt,
            stop,
            law,
            order: Order {
                active: false,
                setpoint: Setpoint::hold(q0),
                jaw: JointCommand::None,
                vehicle: VehicleMotion::default(),
            },
            fresh: true,
            q: q0,
            qd: JointVec::zeros(n),
            current_a: JointVec::zeros(n),
            torque_nm: JointVec::zeros(n),
            torque_setpoint_nm: None,
            limit_flags: [0; MAX_JOINTS],
            cycle_fault: None,
            jaw: None,
            force_estimate: None,
            guard: None,
            force_source: None,
            period_s: 0.0,
            deadline_misses: 0,
            compute_s: 0.0,
            setpoint_pending: None,
            setpoint_latency: Histogram::new(),
            setpoint_queue: Histogram::new(),
            setpoints_superseded: 0,
            p99_s: [0.0; 4],
            next_p99_s: 0.0,
            next_timing_log_s: 0.0,
            next_keepout_log_s: 0.0,
            notifier: Notifier::from_env(),
            next_watchdog_s: 0.0,
            ready_sent: false,
            blackbox: BlackBox::new(),
            log_dir,
            has_sensor,
            base_still_cfg: false,
            blind_since: None,
            blind_warned_s: None,
            seen_since: None,
            autopilot_said: false,
        }
    }

    /// `runtime.base_still`: the configuration states the base still for the whole run (the
    /// BASE_STILL parameter may also state it while running).
    pub(super) fn with_base_still(mut self, still: bool) -> Self {
        self.base_still_cfg = still;
        self
    }

    /// The vehicle's motion over the run, in the log; the ATTITUDE messages folded in.
    pub(super) fn vehicle_summary(&self) -> u64 {
        let attitude_messages = self.rt.vehicle.borrow().attitude_count;
        log::info!(
            "vehicle motion: {}",
            self.rt.vehicle.borrow().summary(std::time::Instant::now())
        );
        attitude_messages
    }

    /// The run is over: the last telemetry says standby, and the service manager is told.
    pub(super) fn stopped(&mut self) {
        let mut last = *self.exec.telemetry();
        last.state = crate::task::OperatingState::Standby;
        self.rt.telemetry.send_replace(last);
        self.notifier.stopping();
    }

    /// The setpoints' latency and queueing, and how many were superseded.
    pub(super) fn setpoint_figures(&self) -> (Histogram, Histogram, u64) {
        (
            self.setpoint_latency,
            self.setpoint_queue,
            self.setpoints_superseded,
        )
    }

    fn emit(reports: &tokio::sync::mpsc::Sender<Report>) -> impl FnMut(Report) + '_ {
        move |r| {
            if reports.try_send(r).is_err() {
                log::debug!("a report to the component was dropped (queue full)");
            }
        }
    }
}

impl Commander<AnyController> for Operator {
    fn command(&mut self, t_s: f64, cmd: &mut Command) -> bool {
        if *self.stop.borrow() {
            return false;
        }
        let now = std::time::Instant::now();
        let vehicle = self.rt.vehicle.borrow().predicted(now);
        let age = vehicle.attitude_age(now).map(|a| a.as_secs_f64());
        let force_max = f64::from(self.rt.params.borrow().get("FORCE_MAX_N"));
        if force_max.is_finite() {
            self.exec.set_force_max_n(force_max);
        }
        cmd.max_contact_force_n = force_max.is_finite().then(|| limiter_force_n(force_max));
        let still = self.base_still_cfg || self.rt.params.borrow().get("BASE_STILL") >= 0.5;
        self.exec.set_base_still(still);
        if !self.autopilot_said && t_s >= AUTOPILOT_WAIT_S {
            self.autopilot_said = true;
            let v = self.rt.vehicle.borrow();
            let (warn, text) =
                autopilot_news(v.attitude_stamp.is_some(), v.velocity_ned.is_some(), still);
            drop(v);
            tell(&self.rt, warn, text);
        }
        {
            let p = self.rt.params.borrow();
            self.exec.set_grip(
                f64::from(p.get("GRIP_CURRENT_A")),
                GripLossAction::from_param(p.get("GRIP_LOSS_ACT")),
            );
        }
        {
            let mut emit = Self::emit(&self.rt.reports);
            while let Ok(req) = self.rt.requests.try_recv() {
                if let Some(at) = req.received {
                    self.setpoint_queue.record(at.elapsed());
                    if self.setpoint_pending.replace(at).is_some() {
                        self.setpoints_superseded += 1;
                    }
                }
                self.exec.on_request(req, t_s, &vehicle, &mut emit);
            }
            let obs = Observed {
                t_s,
                fresh: self.fresh,
                q: &self.q,
                qd: &self.qd,
                current_a: &self.current_a,
                torque_nm: &self.torque_nm,
                torque_setpoint_nm: self.torque_setpoint_nm.as_ref(),
                limit_flags: &self.limit_flags,
                cycle_fault: self.cycle_fault,
                force_estimate_n: self.force_estimate,
                guard: self.guard,
                force_source: self.force_source,
                period_s: self.period_s,
                deadline_misses: self.deadline_misses,
                compute_s: self.compute_s,
                jaw: self.jaw,
            };
            self.exec
                .update(&obs, &vehicle, age, &mut self.order, &mut emit);
        }
        let mut telemetry = *self.exec.telemetry();
        let [jitter, compute, bus, latency] = self.p99_s;
        telemetry.timing.jitter_p99_s = jitter;
        telemetry.timing.compute_p99_s = compute;
        telemetry.timing.bus_p99_s = bus;
        telemetry.timing.setpoint_latency_p99_s = latency;
        telemetry.wrench.blind_s = self
            .blind_since
            .map_or(0.0, |t0| (t_s - t0).max(0.0) as f32);
        self.rt.telemetry.send_replace(telemetry);
        cmd.active = self.order.active;
        cmd.setpoint = self.order.setpoint;
        cmd.jaw = self.order.jaw;
        cmd.vehicle = self.order.vehicle;
        cmd.tare_sensor = false;
        if self.exec.take_tare_request() {
            if self.has_sensor {
                cmd.tare_sensor = true;
            } else {
                log::info!("tare: the observer tares its offset by itself while out of contact")
            }
        }
        true
    }

    fn replace_law(&mut self) -> Option<AnyController> {
        let kind = self.exec.take_law_request()?;
        let params = self.rt.params.borrow().clone();
        match self.law.build(kind, &self.q, &params) {
            Ok(law) => {
                log::info!("law: {} from the next cycle", law_summary(&law));
                self.exec.law_changed(kind);
                Some(law)
            }
            Err(e) => {
                log::warn!("law: cannot build {e}; keeping the current one");
                let _ = self.rt.reports.try_send(Report {
                    ticket: 0,
                    progress: Progress::Failed(format!("cannot build the {} law", kind.as_str())),
                });
                None
            }
        }
    }

    fn observe(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        self.note_cycle(report);
        self.note_blind(t_s, report);
        self.log_keepout(t_s, report);
        self.refresh_timing(t_s, report);
        self.record(t_s, report);
        self.tell_service_manager(t_s, report);
    }
}

impl Operator {
    /// The keep-out checks' nearest obstacle, in the log at most every 2 s while they cut an
    /// approach.
    fn log_keepout(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        use crate::control::keepout::Obstacle;
        let Some((k, r)) = report.keepout else { return };
        let Some(n) = r.nearest.filter(|_| r.limited_pairs > 0) else {
            return;
        };
        if t_s < self.next_keepout_log_s {
            return;
        }
        self.next_keepout_log_s = t_s + 2.0;
        let what = match n.obstacle {
            Obstacle::Volume(i) => k.volume_name(i).to_owned(),
            Obstacle::Link(b) => format!("link {}", b + 1),
        };
        log::info!(
            "keep-out: link {} {:.0} mm from {what}, approach cut ({} pairs near)",
            n.body + 1,
            n.distance_m * 1e3,
            r.near_pairs
        );
    }

    /// What the executive observes of the cycle, as the cycle reported it.
    fn note_cycle(&mut self, report: &CycleReport<'_, AnyController>) {
        let st = report.step;
        self.fresh = st.link_ok && st.fresh;
        if self.fresh {
            self.q = *report.q;
            self.qd = *report.qd;
            self.current_a = *report.current_a;
            self.torque_nm = *report.torque_measured_nm;
        }
        match report.commanded {
            Some((tau, flags)) => {
                // velocity commands: no torque setpoint (NaN in MANIPULATOR_JOINTS)
                self.torque_setpoint_nm = report.commanded_velocity.is_none().then_some(*tau);
                self.limit_flags = *flags;
            }
            None => {
                self.torque_setpoint_nm = None;
                self.limit_flags = [0; MAX_JOINTS];
            }
        }
        self.cycle_fault = st.fault.map(|f| match f {
            Fault::DeviceFlags { .. } => fault_bits::DEVICE,
            Fault::LinkLost | Fault::Stale => fault_bits::BUS_TIMEOUT,
        });
        self.jaw = report
            .jaw
            .filter(|j| !j.stale)
            .map(|j| crate::task::JawReading {
                position_m: j.position,
                velocity_m_s: j.velocity,
                current_a: j.current_a,
            });
        self.force_estimate = report.output.force_estimate_n;
        self.guard = report.guard.copied();
        self.force_source = report.output.force_source;
        self.period_s = report.period_s;
        self.deadline_misses = report.stats.deadline_misses;
        self.compute_s = report.compute_s;
        // the first write after a streamed setpoint carries the command made from it
        if let (Some(at), Some(written)) = (self.setpoint_pending, report.written_at) {
            self.setpoint_latency
                .record(written.saturating_duration_since(at));
            self.setpoint_pending = None;
        }
    }

    /// Whether the law's sensorless estimate is blind in contact (smc: in contact, with the
    /// estimate's visibility along the force below [`BLIND_VISIBILITY`]), since when, and a
    /// warning to the ground station when it goes blind (at most every
    /// [`BLIND_WARN_EVERY_S`]).
    fn note_blind(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        let blind = match report.law {
            AnyController::Smc(s) => {
                let st = s.status();
                report.output.force_source != Some(ForceSource::Sensor)
                    && st.in_contact
                    && st.estimate_visibility < BLIND_VISIBILITY
            }
            _ => false,
        };
        if blind {
            self.seen_since = None;
        }
        match (blind, self.blind_since) {
            (true, None) => {
                self.blind_since = Some(t_s);
                if self
                    .blind_warned_s
                    .is_none_or(|t| t_s - t >= BLIND_WARN_EVERY_S)
                {
                    self.blind_warned_s = Some(t_s);
                    let msg = "contact: the sensorless force estimate is blind (the joints that \
                               carry the push are held by their friction): the push is held \
                               where it was, the true force may differ from the reading";
                    log::warn!("{msg}");
                    let _ = self.rt.reports.try_send(Report {
                        ticket: 0,
                        progress: Progress::Failed(msg.into()),
                    });
                }
            }
            (false, Some(t0)) => {
                let since = *self.seen_since.get_or_insert(t_s);
                if t_s - since >= BLIND_SEEN_AGAIN_S {
                    log::debug!(
                        "contact: the force estimate sees again after {:.1} s",
                        t_s - t0
                    );
                    self.blind_since = None;
                    self.seen_since = None;
                }
            }
            _ => {}
        }
    }

    /// The p99 figures for the telemetry, and the timing in the debug log.
    fn refresh_timing(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        if t_s >= self.next_p99_s {
            self.next_p99_s = t_s + 0.1;
            let tm = report.timing;
            self.p99_s = [
                tm.jitter.p99_us(),
                tm.compute.p99_us(),
                tm.bus.p99_us(),
                self.setpoint_latency.p99_us(),
            ]
            .map(|us| us as f32 * 1e-6);
        }
        if t_s >= self.next_timing_log_s {
            if self.next_timing_log_s > 0.0 {
                log::debug!(
                    "timing: {} | setpoint to arm write {}",
                    report.timing.summary(),
                    self.setpoint_latency.brief()
                );
                log::debug!(
                    "vehicle motion: {}",
                    self.rt.vehicle.borrow().summary(std::time::Instant::now())
                );
            }
            self.next_timing_log_s = t_s + TIMING_LOG_EVERY_S;
        }
    }

    /// The cycle into the black box, and the black box to a file when a fault fires.
    fn record(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        let st = report.step;
        self.blackbox.push(CycleRecord {
            t_s,
            period_s: report.period_s,
            link_ok: st.link_ok,
            fresh: st.fresh,
            controlled: st.controlled,
            fault: match st.fault {
                None => 0,
                Some(Fault::LinkLost) => 1,
                Some(Fault::Stale) => 2,
                Some(Fault::DeviceFlags { .. }) => 3,
            },
            q: *report.q,
            torque_nm: report.output.torque_nm,
        });
        if let (Some(f), Some(dir)) = (st.entered, &self.log_dir) {
            // rare: the copy and the file are made off the cycle, on a thread of their own
            let records = self.blackbox.to_vec();
            let path = dir.join(format!(
                "blackbox-{}.csv",
                super::super::recorder::unix_us() / 1000
            ));
            log::warn!(
                "black box: {f}: the last {} cycles to {}",
                records.len(),
                path.display()
            );
            std::thread::spawn(move || {
                if let Err(e) = std::fs::create_dir_all(path.parent().unwrap_or(Path::new(".")))
                    .and_then(|()| write_csv(&path, &records))
                {
                    log::warn!("black box: writing {} failed: {e}", path.display());
                }
            });
        }
    }

    /// Ready once the arm answered, and the watchdog while the cycle runs.
    fn tell_service_manager(&mut self, t_s: f64, report: &CycleReport<'_, AnyController>) {
        if !self.ready_sent && report.step.link_ok {
            self.notifier.ready();
            self.ready_sent = true;
        }
        if let Some(every) = self.notifier.watchdog_every() {
            if t_s >= self.next_watchdog_s {
                self.notifier.watchdog();
                self.next_watchdog_s = t_s + every.as_secs_f64();
            }
        }
    }
}
