//! The whole simulated vehicle in real time: the plant on its own thread, the arm's devices on a
//! pty (BPL or Dynamixel), the ArduSub-like autopilot behind a MAVLink hub, all on one clock.
//! `mavarm-sitl serve` runs this alone; `mavarm-sitl demo` adds a controller that sees it only
//! through the serial protocol and MAVLink.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::Vector3;
use tokio::sync::watch;

use mavarm::arm::{BusConfig, BusJoint, Protocol as BusProtocol};
use mavarm::config::{to_model, ArmFile};
use mavarm::model::MAX_DOF;

use crate::autopilot::{Autopilot, AutopilotConfig, Clock, MonotonicClock};
use crate::bpl_device::{BplEmulator, BplLink, BplUdpServer};
use crate::dxl_device::DxlEmulator;
use crate::hub::{Hub, HubConfig};
use crate::io::{DeviceMode, SharedArm, WireFaults};
use crate::plant::{Plant, Truth};
use crate::pty::PtyPort;
use crate::report::ReportSample;
use crate::scenario::{FaultKind, Protocol, Scenario, SimSetup, VehicleBase};
use crate::vehicle_motion::VehicleKinematics;

/// Errors while building or running the simulated system, with what failed.
#[derive(Debug, thiserror::Error)]
pub enum SystemError {
    #[error("arm description: {0}")]
    Arm(String),
    #[error("scenario: {0}")]
    Scenario(#[from] crate::scenario::ScenarioError),
    #[error("plant: {0}")]
    Plant(#[from] crate::plant::PlantError),
    #[error("vehicle motion: {0}")]
    Vehicle(#[from] crate::vehicle_motion::VehicleMotionError),
    #[error(transparent)]
    Hub(#[from] crate::hub::HubError),
    #[error("serial device {path}: {source}")]
    Pty {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// The vehicle as the plant sees it and as the autopilot reports it: one motion model.
#[derive(Clone)]
pub struct MountedBase {
    base: VehicleBase,
    world_origin_ned: Vector3<f64>,
}

impl MountedBase {
    pub fn new(base: VehicleBase) -> Self {
        let world_origin_ned = Vector3::from(base.motion.config().mean_position_ned_m);
        Self {
            base,
            world_origin_ned,
        }
    }

    /// Where the scenario's world origin is in NED (the vehicle's mean position).
    pub fn world_origin_ned(&self) -> Vector3<f64> {
        self.world_origin_ned
    }

    pub fn kinematics(&self, t_s: f64) -> VehicleKinematics {
        self.base.motion.sample(t_s)
    }

    pub fn source(&self) -> VehicleBase {
        self.base.clone()
    }
}

/// What the controller tells the logger each cycle (targets, estimates, timing).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerNote {
    pub q_target_rad: [f64; MAX_DOF],
    /// In the active phase's frame.
    pub tool_target_m: Option<[f64; 3]>,
    /// The contact-force estimate the controller reported (N, along the force set-point) and
    /// its source.
    pub force_estimate_n: Option<f64>,
    pub force_source: Option<mavarm::control::ForceSource>,
    /// When the controller made that estimate, on the plant's clock (the runtime runs on it),
    /// s: the report pairs it with the plant's truth at that instant, not at the later one the
    /// ground station heard it.
    pub force_estimate_t_s: Option<f64>,
    pub cycle_period_s: Option<f64>,
}

pub type SharedNote = Arc<Mutex<ControllerNote>>;

/// Options of a simulated system.
#[derive(Debug, Clone)]
pub struct SystemOptions {
    /// The symlink the arm's serial device appears at.
    pub link: PathBuf,
    pub hub: HubConfig,
    /// Serial speed of the emulated bus.
    pub baud: u32,
    /// Devices start in their hold mode (as a powered arm does) rather than off.
    pub start_holding: bool,
    /// BPL only: also answer BPL over UDP on this address (the Bravo's Ethernet port; port 0:
    /// any free one), with the same devices and wire faults as the pty.
    pub bpl_udp: Option<std::net::SocketAddr>,
}

/// A running simulated vehicle + arm.
pub struct SimSystem {
    pub scenario: Scenario,
    pub arm_file: ArmFile,
    pub setup: SimSetup,
    pub clock: Arc<PlantClock>,
    pub arm: SharedArm,
    pub hub: Hub,
    pub autopilot: Autopilot,
    pub base: MountedBase,
    pub note: SharedNote,
    pub link: PathBuf,
    pub baud: u32,
    /// Where the arm answers BPL over UDP, when asked to.
    pub bpl_udp: Option<std::net::SocketAddr>,
    samples: Arc<Mutex<Vec<ReportSample>>>,
    /// The plant's latest true state, updated after every batch of physics steps (about every
    /// millisecond), whatever the scenario's log rate.
    truth: Arc<Mutex<Option<Truth>>>,
    stop: Arc<AtomicBool>,
    physics: Option<std::thread::JoinHandle<Result<Truth, crate::plant::PlantError>>>,
    serial: tokio::task::JoinHandle<()>,
    faults: tokio::task::JoinHandle<()>,
}

impl SimSystem {
    /// Start everything. Must be called inside a multi-threaded tokio runtime.
    pub async fn start(
        scenario: Scenario,
        arm_file: ArmFile,
        opts: SystemOptions,
    ) -> Result<Self, SystemError> {
        let setup = SimSetup::from_arm(&arm_file, scenario.water_density_kg_m3)?;
        let (true_params, true_acts) =
            scenario
                .mismatch
                .apply(&setup.nominal, &setup.actuators, scenario.seed);
        let names = setup.joint_names();
        let plant_faults =
            scenario.plant_faults(&names, &setup.joint_device_ids, setup.jaw_device_id)?;
        let cfg = scenario.plant_config(true_params, true_acts, setup.jaw.clone(), plant_faults)?;
        let mut plant = Plant::new(cfg)?;
        let mut sim_arm = plant.make_sim_arm(&setup.joint_device_ids, setup.jaw_device_id)?;
        if opts.start_holding {
            for d in &mut sim_arm.devices {
                d.mode = DeviceMode::Hold;
            }
        }
        let arm: SharedArm = Arc::new(Mutex::new(sim_arm));

        let base = MountedBase::new(scenario.vehicle_base(to_model::mount_pose(&arm_file))?);
        let clock = Arc::new(PlantClock::new());
        let (kin_tx, kin_rx) = watch::channel(base.kinematics(0.0));

        let hub = Hub::start(&opts.hub).await?;
        let autopilot = Autopilot::spawn(
            hub.attach(),
            kin_rx,
            clock.clone(),
            AutopilotConfig {
                water_density_kg_m3: scenario.water_density_kg_m3,
                seed: scenario.seed,
                ..AutopilotConfig::default()
            },
        );

        // the arm's serial device
        let seed = scenario.seed;
        let wire = scenario.faults.wire.clone();
        let serial_faults: Arc<Mutex<Option<Arc<Mutex<WireFaults>>>>> = Arc::new(Mutex::new(None));
        let pty_err = |source| SystemError::Pty {
            path: opts.link.display().to_string(),
            source,
        };
        let mut bpl_udp = None;
        let serial = match scenario.protocol {
            Protocol::Bpl => {
                // tokio timers pace the wire (1 ms resolution): spinning for the last
                // millisecond would compete with the plant thread for the CPU
                let torque_mode = arm_file.capabilities.torque_mode;
                let emu = BplEmulator::new(arm.clone(), opts.baud, wire, seed)
                    .with_precise_timing(false)
                    .with_torque_mode(torque_mode);
                let mut link = BplLink::start(&opts.link, emu).map_err(pty_err)?;
                *lock(&serial_faults) = Some(link.faults());
                let udp_server = match opts.bpl_udp {
                    Some(addr) => {
                        let emu =
                            BplEmulator::new(arm.clone(), opts.baud, WireFaults::default(), seed)
                                .with_faults_handle(link.faults())
                                .with_precise_timing(false)
                                .with_torque_mode(torque_mode);
                        let server = BplUdpServer::start(addr, emu).await.map_err(|source| {
                            SystemError::Pty {
                                path: format!("udp {addr}"),
                                source,
                            }
                        })?;
                        bpl_udp = Some(server.addr());
                        Some(server)
                    }
                    None => None,
                };
                let events: Vec<_> = scenario
                    .wire_events()
                    .filter(|e| e.kind == FaultKind::Unplug)
                    .cloned()
                    .collect();
                let clock = clock.clone();
                tokio::spawn(async move {
                    for e in events {
                        sleep_until_sim(&clock, e.start_s).await;
                        log::warn!(
                            "fault: unplugging the arm's serial port at t = {:.1} s",
                            e.start_s
                        );
                        let _ = link.unplug().await;
                        if let Some(end) = e.end_s {
                            sleep_until_sim(&clock, end).await;
                            log::warn!("fault: replugging the arm's serial port at t = {end:.1} s");
                            let _ = link.replug();
                        }
                    }
                    // keep the devices alive for the rest of the run
                    let _keep = udp_server;
                    std::future::pending::<()>().await;
                })
            }
            Protocol::Dxl => {
                let (port, master) = PtyPort::create(&opts.link).map_err(pty_err)?;
                let mut emu = DxlEmulator::new(arm.clone(), opts.baud, wire, seed);
                *lock(&serial_faults) = Some(emu.faults());
                tokio::spawn(async move {
                    let _keep = port;
                    if let Err(e) = emu.serve(master).await {
                        log::warn!("Dynamixel emulator stopped: {e}");
                    }
                })
            }
        };

        // timed wire faults: silent devices
        let silent: Vec<_> = scenario
            .wire_events()
            .filter(|e| e.kind == FaultKind::Silent)
            .cloned()
            .collect();
        let faults_handle = lock(&serial_faults).clone();
        let fclock = clock.clone();
        let faults = tokio::spawn(async move {
            let Some(handle) = faults_handle else { return };
            let mut edges: Vec<(f64, u8, bool)> = Vec::new();
            for e in &silent {
                if let Some(id) = e.device_id {
                    edges.push((e.start_s, id, true));
                    if let Some(end) = e.end_s {
                        edges.push((end, id, false));
                    }
                }
            }
            edges.sort_by(|a, b| a.0.total_cmp(&b.0));
            for (t, id, on) in edges {
                sleep_until_sim(&fclock, t).await;
                let mut f = lock(&handle);
                if on {
                    log::warn!("fault: device {id} goes silent at t = {t:.1} s");
                    f.silent_devices.push(id);
                } else {
                    log::warn!("fault: device {id} answers again at t = {t:.1} s");
                    f.silent_devices.retain(|d| *d != id);
                }
            }
        });

        let note: SharedNote = Arc::new(Mutex::new(ControllerNote::default()));
        let samples = Arc::new(Mutex::new(Vec::new()));
        let truth = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let physics = {
            let truth = truth.clone();
            let (arm, base, clock, note, samples, stop, scn) = (
                arm.clone(),
                base.clone(),
                clock.clone(),
                note.clone(),
                samples.clone(),
                stop.clone(),
                scenario.clone(),
            );
            std::thread::Builder::new()
                .name("plant".into())
                .spawn(move || {
                    physics_loop(
                        &mut plant, &arm, &base, &clock, &kin_tx, &note, &samples, &truth, &stop,
                        &scn,
                    )
                })
                .map_err(|e| SystemError::Pty {
                    path: "plant thread".into(),
                    source: e,
                })?
        };
        Ok(Self {
            scenario,
            arm_file,
            setup,
            clock,
            arm,
            hub,
            autopilot,
            base,
            note,
            link: opts.link,
            baud: opts.baud,
            bpl_udp,
            samples,
            truth,
            stop,
            physics: Some(physics),
            serial,
            faults,
        })
    }

    /// The bus configuration a controller uses to reach this arm.
    pub fn bus_config(&self) -> BusConfig {
        let mut joints: Vec<BusJoint> = self
            .arm_file
            .joint
            .iter()
            .map(|j| BusJoint {
                name: j.name.clone(),
                device_id: j.device_id,
                scale: 1.0,
                offset: 0.0,
                direction: 1.0,
                linear: false,
            })
            .collect();
        if let Some(j) = &self.arm_file.jaw {
            joints.push(BusJoint {
                name: mavarm::config::JAW_NAME.into(),
                device_id: j.device_id,
                scale: 1.0,
                offset: 0.0,
                direction: 1.0,
                linear: true,
            });
        }
        BusConfig {
            protocol: match self.scenario.protocol {
                Protocol::Bpl => BusProtocol::Bpl,
                Protocol::Dxl => BusProtocol::Dxl,
            },
            port: self.link.display().to_string(),
            baud: self.baud,
            half_duplex: false,
            read_timeout_s: 0.05,
            reconnect_backoff_max_s: 0.5,
            stream_rate_hz: 0.0,
            reply_spin_s: 0.0,
            safe_mode: mavarm::arm::ArmMode::Hold,
            joints,
            ..Default::default()
        }
    }

    /// The bus configuration of a controller reaching this arm over UDP (None unless the
    /// system was started with `bpl_udp`).
    pub fn bus_config_udp(&self) -> Option<BusConfig> {
        let addr = self.bpl_udp?;
        let serial = self.bus_config();
        let mut c = BusConfig::udp(addr.to_string());
        c.bind = if addr.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        }
        .into();
        c.read_timeout_s = 0.01;
        c.reconnect_backoff_max_s = 0.5;
        c.force_torque = true;
        c.joints = serial.joints;
        Some(c)
    }

    /// Simulated time now, s.
    pub fn now_s(&self) -> f64 {
        self.clock.now_s()
    }

    /// The latest logged instant (the true state and contact force), if any yet.
    pub fn latest_sample(&self) -> Option<ReportSample> {
        lock(&self.samples).last().copied()
    }

    /// The plant's latest true state (joints, jaws, tool, contact, base), if it has stepped:
    /// fresher than [`Self::latest_sample`], which comes at the scenario's log rate.
    pub fn latest_truth(&self) -> Option<Truth> {
        *lock(&self.truth)
    }

    /// Stop the physics and the devices; returns the logged samples.
    pub fn stop(mut self) -> Vec<ReportSample> {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(h) = self.physics.take() {
            match h.join() {
                Ok(Ok(_)) => {}
                Ok(Err(e)) => log::error!("plant stopped with an error: {e}"),
                Err(_) => log::error!("plant thread panicked"),
            }
        }
        self.serial.abort();
        self.faults.abort();
        std::mem::take(&mut *lock(&self.samples))
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    match m.lock() {
        Ok(g) => g,
        Err(p) => p.into_inner(),
    }
}

/// The simulation's clock: the plant's own time. It follows real time while the machine keeps
/// up and lags (never runs ahead) when it does not, so that everything that speaks of simulated
/// time (the autopilot's timestamps, the scheduled faults, the controller's phases and the
/// report) agrees with the physics even on a slow or loaded machine.
#[derive(Debug)]
pub struct PlantClock {
    bits: AtomicU64,
    wall: MonotonicClock,
}

impl PlantClock {
    /// At 0, with the real-time reference starting now.
    pub fn new() -> Self {
        Self {
            bits: AtomicU64::new(0f64.to_bits()),
            wall: MonotonicClock::new(),
        }
    }

    /// Real time since the clock was made, s: where the plant should be.
    pub fn wall_s(&self) -> f64 {
        self.wall.now_s()
    }

    /// Simulated time over real time so far (1 when the plant keeps up).
    pub fn real_time_factor(&self) -> f64 {
        self.now_s() / self.wall_s().max(1e-9)
    }

    fn set(&self, t_s: f64) {
        self.bits.store(t_s.to_bits(), Ordering::Release);
    }
}

impl Default for PlantClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for PlantClock {
    fn now_s(&self) -> f64 {
        f64::from_bits(self.bits.load(Ordering::Acquire))
    }
    /// Polled in steps of at most 20 ms: the plant may lag real time.
    fn wait_hint(&self, t_s: f64) -> Option<Duration> {
        let now = self.now_s();
        (now < t_s).then(|| Duration::from_secs_f64((t_s - now).min(0.02)))
    }
}

/// Until the simulated time reaches `t_s`.
async fn sleep_until_sim(clock: &PlantClock, t_s: f64) {
    mavarm::runtime::sleep_until(clock, t_s).await
}

/// The plant in real time: step towards real time, publish the plant's time on the clock and
/// the vehicle's state, log.
#[allow(clippy::too_many_arguments)]
fn physics_loop(
    plant: &mut Plant,
    arm: &SharedArm,
    base: &MountedBase,
    clock: &PlantClock,
    kin_tx: &watch::Sender<VehicleKinematics>,
    note: &SharedNote,
    samples: &Mutex<Vec<ReportSample>>,
    truth: &Mutex<Option<Truth>>,
    stop: &AtomicBool,
    scn: &Scenario,
) -> Result<Truth, crate::plant::PlantError> {
    let log_dt = 1.0 / scn.log_rate_hz.max(1.0);
    let mut next_log = 0.0;
    let mut source = base.source();
    // The plant steps on its own copy of the devices; the shared one is locked once per batch
    // to exchange commands and measurements, so the emulators never wait on a physics step.
    let mut local = lock(arm).clone();
    let dt = plant.dt_s();
    while !stop.load(Ordering::SeqCst) {
        let t = clock.wall_s();
        {
            let shared = lock(arm);
            for (l, s) in local.devices.iter_mut().zip(&shared.devices) {
                l.mode = s.mode;
                l.position_limits = s.position_limits;
                l.velocity_limit = s.velocity_limit;
                l.current_limit_a = s.current_limit_a;
            }
        }
        // at most 50 ms of simulated time per batch: a slow machine lags, it does not stall
        let until = t.min(plant.time_s() + 0.05);
        while plant.time_s() + 0.5 * dt < until {
            plant.step(&mut local, &mut source)?;
        }
        {
            let mut shared = lock(arm);
            for (l, s) in local.devices.iter().zip(shared.devices.iter_mut()) {
                s.position = l.position;
                s.velocity = l.velocity;
                s.current_a = l.current_a;
                s.temperature_c = l.temperature_c;
                s.supply_voltage_v = l.supply_voltage_v;
                s.over_temperature = l.over_temperature;
                s.stalled = l.stalled;
            }
            shared.force_torque = local.force_torque;
        }
        clock.set(plant.time_s());
        let _ = kin_tx.send(base.kinematics(plant.time_s()));
        let tr = *plant.truth();
        *lock(truth) = Some(tr);
        if tr.t_s >= next_log {
            next_log += log_dt;
            let c = *lock(note);
            let mut all = lock(samples);
            // a stamped estimate goes to the sample of its own instant (the telemetry reaches
            // the ground station some tens of ms after the cycle that made it)
            let (now_estimate, stamped) = match (c.force_estimate_n, c.force_estimate_t_s) {
                (Some(e), Some(t_e)) => (None, Some((e, t_e))),
                (e, _) => (e, None),
            };
            all.push(scn.report_sample(
                &tr,
                c.q_target_rad,
                c.tool_target_m,
                now_estimate,
                c.force_source,
                c.cycle_period_s,
            ));
            if let Some((e, t_e)) = stamped {
                place_estimate(&mut all, e, t_e, log_dt);
            }
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    Ok(*plant.truth())
}

/// Put the estimate `e` made at `t_e` into the sample nearest that instant (within half a log
/// period), unless it has one already; an estimate from before the first sample or after the
/// last is dropped.
pub fn place_estimate(samples: &mut [ReportSample], e: f64, t_e: f64, log_dt: f64) {
    if !(t_e.is_finite() && e.is_finite()) {
        return;
    }
    let i = samples.partition_point(|s| s.t_s < t_e);
    let best = [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter(|&k| k < samples.len())
        .min_by(|&a, &b| {
            (samples[a].t_s - t_e)
                .abs()
                .total_cmp(&(samples[b].t_s - t_e).abs())
        });
    if let Some(k) = best {
        if (samples[k].t_s - t_e).abs() <= 0.5 * log_dt + 1e-9
            && samples[k].force_estimate_n.is_none()
        {
            samples[k].force_estimate_n = Some(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::place_estimate;
    use crate::report::ReportSample;

    fn at(t_s: f64) -> ReportSample {
        ReportSample {
            t_s,
            phase: 0,
            n: 0,
            q_rad: [0.0; mavarm::model::MAX_DOF],
            q_target_rad: [0.0; mavarm::model::MAX_DOF],
            tool_m: [0.0; 3],
            tool_target_m: None,
            orientation_error_rad: None,
            force_true_n: 0.0,
            force_setpoint_n: 0.0,
            force_estimate_n: None,
            force_source: None,
            base_position_world_m: [0.0; 3],
            base_rpy_rad: [0.0; 3],
            cycle_period_s: None,
        }
    }

    /// A stamped estimate lands in the sample of its own instant, once; outside the log it is
    /// dropped.
    #[test]
    fn an_estimate_goes_to_the_sample_of_its_instant() {
        let mut s: Vec<_> = (0..5).map(|k| at(0.01 * k as f64)).collect();
        place_estimate(&mut s, 7.0, 0.021, 0.01);
        assert_eq!(s[2].force_estimate_n, Some(7.0));
        place_estimate(&mut s, 8.0, 0.019, 0.01); // the same sample: the first stays
        assert_eq!(s[2].force_estimate_n, Some(7.0));
        place_estimate(&mut s, 9.0, 0.0149, 0.01);
        assert_eq!(s[1].force_estimate_n, Some(9.0));
        place_estimate(&mut s, 1.0, 0.2, 0.01);
        place_estimate(&mut s, 1.0, -0.2, 0.01);
        place_estimate(&mut s, f64::NAN, 0.03, 0.01);
        let filled: Vec<_> = s.iter().map(|x| x.force_estimate_n).collect();
        assert_eq!(filled, vec![None, Some(9.0), Some(7.0), None, None]);
    }
}
