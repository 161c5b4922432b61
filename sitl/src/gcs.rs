//! The scenario played as a ground station would play it: `mavarm-sitl demo` runs mavarm's
//! runtime (the one `mavarm run` is) and commands it only over MAVLink, through the hub.
//!
//! The station joins the hub as one more node (system 255, component 190, as a ground station
//! is). It waits for the manipulator's heartbeat and for it to leave INIT, asks for the wrench
//! at the report's rate, selects the law, tares the wrist sensor and enables the arm, each
//! command waiting for its COMMAND_ACK. Then, every 20 ms of simulated time, it sends what the
//! scenario's phase asks for: a MOVE_JOINTS command at the start of a joint-space phase; in a
//! tool phase a MANIPULATOR_SETPOINT in the phase's frame (the world frame of
//! LOCAL_POSITION_NED for world phases, so that the runtime, not the station, compensates the
//! vehicle's motion) with the path's velocity and the normal force, preceded in force phases
//! by a MANIPULATOR_FORCE_SETPOINT giving the contact normal. At the end it disables the arm.
//!
//! What the runtime reports (MANIPULATOR_WRENCH, MANIPULATOR_STATUS) goes into the report's
//! controller note; every STATUSTEXT is printed, as a ground station shows it.

use std::time::Duration;

use nalgebra::{Isometry3, Translation3, Vector3};
use tokio::sync::mpsc;

use mavarm::control::ForceSource;
use mavarm::link::dialect::{self as d, MavMessage};
use mavarm::runtime::sleep_until;
use mavarm::task::ControllerKind;
use mavlink::MavHeader;

use crate::contact::ContactFrame;
use crate::error::DemoError;
use crate::hub::{HubSender, RawFrame};
use crate::report::normal_force_estimate;
use crate::system::{ControllerNote, SimSystem};
use crate::targets::{PhaseTracker, Target};

/// How the station plays the scenario.
#[derive(Debug, Clone)]
pub struct GcsConfig {
    /// The manipulator's system and component ids.
    pub manipulator: (u8, u8),
    pub controller: ControllerKind,
    /// Send TARE before enabling (the arm in free space).
    pub tare: bool,
    /// MANIPULATOR_SETPOINT rate, Hz (of simulated time).
    pub setpoint_hz: f64,
    /// MANIPULATOR_WRENCH rate asked for, Hz.
    pub wrench_hz: f64,
    /// Print a progress line every this many seconds (0 = never).
    pub progress_every_s: f64,
    /// How long to wait for the manipulator to come up (it opens and measures its bus first).
    pub startup_timeout: Duration,
    /// Parameters set (PARAM_SET, confirmed by the PARAM_VALUE echo) before the law is
    /// selected: id and value.
    pub params: Vec<(&'static str, f32)>,
}

impl Default for GcsConfig {
    fn default() -> Self {
        Self {
            manipulator: (1, 25),
            controller: ControllerKind::Smc,
            tare: true,
            setpoint_hz: 50.0,
            wrench_hz: 100.0,
            progress_every_s: 0.0,
            startup_timeout: Duration::from_secs(30),
            params: Vec::new(),
        }
    }
}

/// What the station saw.
#[derive(Debug, Clone, Default)]
pub struct GcsOutcome {
    pub setpoints_sent: u64,
    pub commands_sent: u64,
    /// Commands answered with anything but ACCEPTED (or IN_PROGRESS), with the result.
    pub refused: Vec<String>,
    pub texts: Vec<String>,
    /// The last cycle rate the manipulator reported, Hz.
    pub cycle_rate_hz: Option<f64>,
}

const GCS_ID: (u8, u8) = (255, 190);

/// A parameter's MAVLink type, from mavarm's table (REAL32 for an id it does not know).
fn param_type(id: &str) -> d::MavParamType {
    use mavarm::link::params::{ParamType, PARAMS};
    match PARAMS.iter().find(|p| p.id == id).map(|p| p.ty) {
        Some(ParamType::Uint8) => d::MavParamType::MAV_PARAM_TYPE_UINT8,
        Some(ParamType::Int32) => d::MavParamType::MAV_PARAM_TYPE_INT32,
        _ => d::MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}
/// MANIPULATOR_STATE values (dialects/mavarm.xml).
const STATE_INIT: u8 = 0;
const STATE_STANDBY: u8 = 1;
const STATE_FAULT: u8 = 4;

struct Station<'a> {
    sys: &'a SimSystem,
    cfg: &'a GcsConfig,
    tx: HubSender,
    rx: mpsc::Receiver<RawFrame>,
    seq: u8,
    heard: bool,
    state: Option<u8>,
    /// The last wrench: force on the tool, base frame, and its source.
    wrench: Option<(Vector3<f64>, Option<ForceSource>)>,
    /// Its sample time on the controller's clock (the plant's, in the demo), s.
    wrench_t_s: Option<f64>,
    /// PARAM_VALUE echoes heard: id and value.
    param_values: Vec<(String, f32)>,
    acks: Vec<(d::MavCmd, d::MavResult)>,
    out: GcsOutcome,
}

impl Station<'_> {
    fn send(&mut self, msg: &MavMessage) {
        let header = MavHeader {
            system_id: u32::from(GCS_ID.0),
            component_id: GCS_ID.1,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        match RawFrame::encode_v2(header, msg) {
            Ok(f) => self.tx.send(&f),
            Err(e) => log::warn!("gcs: cannot encode {msg:?}: {e}"),
        }
    }

    fn heartbeat(&mut self) {
        self.send(&MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: d::MavType::MAV_TYPE_GCS,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: d::MavModeFlag::empty(),
            system_status: d::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
    }

    fn handle(&mut self, frame: &RawFrame) {
        let (m_sys, m_comp) = self.cfg.manipulator;
        if frame.sys_id() != m_sys || frame.comp_id() != m_comp {
            return;
        }
        let Ok((_, msg)) = frame.decode() else {
            return;
        };
        match msg {
            MavMessage::HEARTBEAT(_) => self.heard = true,
            MavMessage::MANIPULATOR_STATUS(s) => {
                self.state = Some(s.state as u8);
                self.out.cycle_rate_hz = (s.cycle_rate > 0.0).then_some(f64::from(s.cycle_rate));
            }
            MavMessage::MANIPULATOR_WRENCH(w) => {
                use d::ManipulatorWrenchSource as S;
                let f = Vector3::from(w.force.map(f64::from));
                let source = match w.source {
                    S::MANIPULATOR_WRENCH_SOURCE_OBSERVER => Some(ForceSource::Observer),
                    S::MANIPULATOR_WRENCH_SOURCE_RESIDUAL => Some(ForceSource::Residual),
                    S::MANIPULATOR_WRENCH_SOURCE_SENSOR => Some(ForceSource::Sensor),
                    S::MANIPULATOR_WRENCH_SOURCE_NONE => None,
                };
                self.wrench =
                    (f.iter().all(|v| v.is_finite()) && source.is_some()).then_some((f, source));
                self.wrench_t_s = self.wrench.map(|_| w.time_usec as f64 * 1e-6);
            }
            MavMessage::PARAM_VALUE(p) => {
                let id = p.param_id.to_str().unwrap_or("").to_owned();
                self.param_values.push((id, p.param_value));
            }
            MavMessage::COMMAND_ACK(a) if a.target_system == GCS_ID.0 => {
                self.acks.push((a.command, a.result));
            }
            MavMessage::STATUSTEXT(t) => {
                let text = t
                    .text
                    .to_str()
                    .unwrap_or("?")
                    .trim_end_matches('\0')
                    .to_owned();
                println!("mavarm: {text}");
                self.out.texts.push(text);
            }
            _ => {}
        }
    }

    fn drain(&mut self) {
        while let Ok(f) = self.rx.try_recv() {
            self.handle(&f);
        }
    }

    /// Receive until `done` holds or `timeout` (real time) passes.
    async fn wait(&mut self, timeout: Duration, mut done: impl FnMut(&Self) -> bool) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        let mut next_heartbeat = tokio::time::Instant::now();
        while !done(self) {
            let now = tokio::time::Instant::now();
            if now >= deadline {
                return false;
            }
            if now >= next_heartbeat {
                self.heartbeat();
                next_heartbeat = now + Duration::from_secs(1);
            }
            let until = deadline.min(next_heartbeat);
            match tokio::time::timeout_at(until, self.rx.recv()).await {
                Ok(Some(f)) => self.handle(&f),
                Ok(None) => return false,
                Err(_) => {}
            }
        }
        true
    }

    fn command_msg(&self, command: d::MavCmd, p: [f32; 7], confirmation: u8) -> MavMessage {
        let (ts, tc) = self.cfg.manipulator;
        MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: ts,
            target_component: tc,
            confirmation,
        })
    }

    /// Set a parameter and wait for its PARAM_VALUE echo (resent twice, as ground stations do,
    /// if none comes within 1 s). `Ok` if the echo carries the value.
    async fn set_param(&mut self, id: &str, value: f32) -> Result<(), String> {
        let (ts, tc) = self.cfg.manipulator;
        let mut name = [0u8; 16];
        let n = id.len().min(16);
        name[..n].copy_from_slice(&id.as_bytes()[..n]);
        for _ in 0..3 {
            self.param_values.clear();
            self.send(&MavMessage::PARAM_SET(d::PARAM_SET_DATA {
                param_value: value,
                target_system: ts,
                target_component: tc,
                param_id: name.into(),
                param_type: param_type(id),
            }));
            let heard = self
                .wait(Duration::from_secs(1), |s| {
                    s.param_values.iter().any(|(i, _)| i == id)
                })
                .await;
            if heard {
                return match self.param_values.iter().rev().find(|(i, _)| i == id) {
                    Some((_, v)) if *v == value => Ok(()),
                    Some((_, v)) => Err(format!("PARAM_SET {id} = {value}: it stays at {v}")),
                    None => Err(format!("PARAM_SET {id}: no PARAM_VALUE")),
                };
            }
        }
        let why = format!("PARAM_SET {id}: no PARAM_VALUE");
        self.out.refused.push(why.clone());
        Err(why)
    }

    /// Send a command and wait for its final acknowledgement (resent twice, as ground
    /// stations do, if none comes within 1 s). `Ok` if ACCEPTED.
    async fn command(&mut self, name: &str, command: d::MavCmd, p: [f32; 7]) -> Result<(), String> {
        let mut rejected = 0;
        let mut confirmation = 0u8;
        while confirmation < 3 {
            self.acks.clear();
            let msg = self.command_msg(command, p, confirmation);
            self.send(&msg);
            self.out.commands_sent += 1;
            let answered = self
                .wait(Duration::from_secs(1), |s| {
                    s.acks
                        .iter()
                        .any(|(c, r)| *c == command && *r != d::MavResult::MAV_RESULT_IN_PROGRESS)
                })
                .await;
            if !answered {
                confirmation += 1;
                continue;
            }
            // refused for now (a fault on the arm's bus, say): as an operator would, wait
            // for the fault to clear and ask again
            let now_rejected = self
                .acks
                .iter()
                .any(|(c, r)| *c == command && *r == d::MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
            if now_rejected && rejected < 5 {
                rejected += 1;
                self.wait(Duration::from_secs(5), |s| {
                    s.state.is_some_and(|x| x != STATE_FAULT)
                })
                .await;
                tokio::time::sleep(Duration::from_millis(200)).await;
                continue;
            }
            break;
        }
        match self.acks.iter().rev().find(|(c, _)| *c == command) {
            Some((_, d::MavResult::MAV_RESULT_ACCEPTED)) => Ok(()),
            Some((_, r)) => {
                let why = format!("{name}: {r:?}");
                self.out.refused.push(why.clone());
                Err(why)
            }
            None => {
                let why = format!("{name}: no COMMAND_ACK");
                self.out.refused.push(why.clone());
                Err(why)
            }
        }
    }

    /// Send a command without waiting (a long one, judged by the phases' clock).
    fn command_nowait(&mut self, command: d::MavCmd, p: [f32; 7]) {
        let msg = self.command_msg(command, p, 0);
        self.send(&msg);
        self.out.commands_sent += 1;
    }

    /// The phase's tool target as a MANIPULATOR_SETPOINT (and, with a force, the contact
    /// normal as a MANIPULATOR_FORCE_SETPOINT first).
    fn stream(
        &mut self,
        target: &Target,
        t_world_base: &Isometry3<f64>,
        origin: &Vector3<f64>,
        t_s: f64,
        force_update: bool,
    ) {
        use d::ManipulatorSetpointTypeMask as M;
        let Some(ft) = target.in_frame else { return };
        let (ts, tc) = self.cfg.manipulator;
        let (frame, p, v) = match ft.frame {
            // the scenario's world is NED about the vehicle's mean position
            ContactFrame::World => (
                d::ManipulatorFrame::MANIPULATOR_FRAME_LOCAL_NED,
                ft.position_m + origin,
                ft.velocity_m_s,
            ),
            ContactFrame::Base => (
                d::ManipulatorFrame::MANIPULATOR_FRAME_BASE,
                ft.position_m,
                ft.velocity_m_s,
            ),
        };
        let time_boot_ms = (t_s * 1e3) as u32;
        // a law without a contact-force estimate refuses force set-points: a ground station
        // that knows which law it selected does not send them
        let law_has_force = matches!(
            self.cfg.controller,
            ControllerKind::Smc | ControllerKind::Impedance
        );
        if let (Some(f), true, true) = (target.force, force_update, law_has_force) {
            // the normal in the setpoint's frame
            let n = match ft.frame {
                ContactFrame::World => t_world_base.rotation * f.direction,
                ContactFrame::Base => f.direction,
            } * f.force_n;
            self.send(&MavMessage::MANIPULATOR_FORCE_SETPOINT(
                d::MANIPULATOR_FORCE_SETPOINT_DATA {
                    time_boot_ms,
                    target_system: ts,
                    target_component: tc,
                    frame,
                    force: [n.x as f32, n.y as f32, n.z as f32],
                    torque: [0.0; 3],
                    approach_speed: 0.0,
                    max_force: 0.0,
                },
            ));
        }
        let mut mask = M::MANIPULATOR_SETPOINT_TYPE_MASK_ANGULAR_VELOCITY_IGNORE;
        let q = match ft.rotation {
            Some(r) => [r.w as f32, r.i as f32, r.j as f32, r.k as f32],
            None => {
                mask |= M::MANIPULATOR_SETPOINT_TYPE_MASK_ORIENTATION_IGNORE;
                [1.0, 0.0, 0.0, 0.0]
            }
        };
        self.send(&MavMessage::MANIPULATOR_SETPOINT(
            d::MANIPULATOR_SETPOINT_DATA {
                time_boot_ms,
                target_system: ts,
                target_component: tc,
                frame,
                type_mask: mask,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                q,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
                wx: 0.0,
                wy: 0.0,
                wz: 0.0,
                force_normal: target.force.map_or(0.0, |f| f.force_n as f32),
            },
        ));
        self.out.setpoints_sent += 1;
    }

    fn note(&self, target: &Target) {
        let estimate = self
            .wrench
            .and_then(|(f, _)| normal_force_estimate(Some(&f), target.force.as_ref()));
        let mut note = match self.sys.note.lock() {
            Ok(g) => g,
            Err(p) => p.into_inner(),
        };
        *note = ControllerNote {
            q_target_rad: target.q_rad,
            tool_target_m: target.tool_m.map(Into::into),
            force_estimate_n: estimate,
            force_source: self.wrench.and_then(|(_, s)| s),
            force_estimate_t_s: estimate.and(self.wrench_t_s),
            cycle_period_s: self.out.cycle_rate_hz.map(|hz| 1.0 / hz),
        };
    }
}

/// The vehicle's true base pose in the scenario's world (the station computes the phases'
/// joint targets for the report with it; the runtime has only what the autopilot reports).
fn true_base_pose(sys: &SimSystem, t_s: f64, t_body_base: &Isometry3<f64>) -> Isometry3<f64> {
    let k = sys.base.kinematics(t_s);
    let p = k.position_ned_m - sys.base.world_origin_ned();
    Isometry3::from_parts(Translation3::from(p), k.q_ned_body) * t_body_base
}

/// Play `sys`'s scenario until `end_s` (simulated time) against the manipulator on the hub.
pub async fn play(
    sys: &SimSystem,
    end_s: f64,
    cfg: &GcsConfig,
    mut tracker: PhaseTracker,
) -> Result<GcsOutcome, DemoError> {
    use d::MavCmd as C;
    let (tx, rx) = sys.hub.attach().split();
    let mut st = Station {
        sys,
        cfg,
        tx,
        rx,
        seq: 0,
        heard: false,
        state: None,
        wrench: None,
        wrench_t_s: None,
        param_values: Vec::new(),
        acks: Vec::new(),
        out: GcsOutcome::default(),
    };
    let (m_sys, m_comp) = cfg.manipulator;
    let up = st
        .wait(cfg.startup_timeout, |s| {
            s.heard && s.state.is_some_and(|x| x != STATE_INIT)
        })
        .await;
    if !up {
        return Err(DemoError::Other(format!(
            "gcs: no manipulator {m_sys}/{m_comp} out of INIT on the hub within {:.0} s",
            cfg.startup_timeout.as_secs_f64()
        )));
    }
    println!("gcs: manipulator {m_sys}/{m_comp} is up; commanding it over MAVLink");
    let interval_us = (1e6 / cfg.wrench_hz.max(1.0)) as f32;
    let wrench_id = 61005.0; // MANIPULATOR_WRENCH
    let fail = |e: String| DemoError::Other(format!("gcs: {e}"));
    st.command(
        "SET_MESSAGE_INTERVAL",
        C::MAV_CMD_SET_MESSAGE_INTERVAL,
        [wrench_id, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .await
    .map_err(fail)?;
    // the state at 10 Hz, to follow faults as they come and go
    st.command(
        "SET_MESSAGE_INTERVAL",
        C::MAV_CMD_SET_MESSAGE_INTERVAL,
        [61000.0, 1e5, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .await
    .map_err(fail)?;
    for (id, v) in cfg.params.clone() {
        st.set_param(id, v).await.map_err(fail)?;
    }
    st.command(
        "SELECT_CONTROLLER",
        C::MAV_CMD_USER_5,
        [
            f32::from(cfg.controller as u8),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
    )
    .await
    .map_err(fail)?;
    if cfg.tare {
        st.command("TARE", C::MAV_CMD_USER_4, [0.0; 7])
            .await
            .map_err(fail)?;
    }
    st.command(
        "ARM_DISARM",
        C::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    )
    .await
    .map_err(fail)?;
    println!("gcs: arm enabled with the {} law", cfg.controller.as_str());

    let scn = &sys.scenario;
    let t_body_base = mavarm::config::to_model::mount_pose(&sys.arm_file);
    let origin = sys.base.world_origin_ned();
    let period = 1.0 / cfg.setpoint_hz.max(1.0);
    let mut next = sys.now_s();
    let mut phase = usize::MAX;
    let mut jaw: Option<f64> = None;
    let mut next_force = 0.0;
    let mut was_fault = false;
    let mut next_heartbeat = 0.0;
    let mut next_progress = cfg.progress_every_s;
    loop {
        sleep_until(&*sys.clock, next).await;
        next += period;
        st.drain();
        let t = sys.now_s();
        if t >= end_s {
            break;
        }
        if t >= next_heartbeat {
            st.heartbeat();
            next_heartbeat = t + 1.0;
        }
        // a fault came and went (the runtime holds the arm where it is once its bus is
        // back): enable again if it fell to standby, and resume the phase's move
        let resumed = was_fault && st.state.is_some_and(|x| x != STATE_FAULT);
        was_fault = st.state == Some(STATE_FAULT);
        if resumed {
            println!("gcs: t = {t:.1} s: the fault cleared; resuming the phase");
            if st.state == Some(STATE_STANDBY) {
                let _ = st
                    .command(
                        "ARM_DISARM",
                        C::MAV_CMD_COMPONENT_ARM_DISARM,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    )
                    .await;
            }
        }
        let t_wb = true_base_pose(sys, t, &t_body_base);
        let target = tracker.update(scn, t, &t_wb)?;
        let new_phase = target.phase != phase;
        if new_phase || resumed {
            phase = target.phase;
            let ph = &scn.phase[phase];
            if let Some(q) = &ph.joint_positions_rad {
                // the phase's move, or what is left of it (at least 1 s) after a fault
                let left = scn.phase_infos()[phase].start_s + ph.move_time() - t;
                let mut p = [f32::NAN; 7];
                p[0] = if new_phase {
                    ph.move_time()
                } else {
                    left.max(1.0)
                } as f32;
                for (k, v) in q.iter().take(6).enumerate() {
                    p[k + 1] = *v as f32;
                }
                st.command_nowait(C::MAV_CMD_WAYPOINT_USER_1, p);
            }
        }
        if target.jaw_m != jaw {
            if let Some(j) = target.jaw_m {
                // DO_GRIPPER: param2 1 = grab (closed at 0 m), 0 = release
                let grab = if j <= 1e-3 { 1.0 } else { 0.0 };
                st.command_nowait(C::MAV_CMD_DO_GRIPPER, [0.0, grab, 0.0, 0.0, 0.0, 0.0, 0.0]);
            }
            jaw = target.jaw_m;
        }
        let force_update = new_phase || t >= next_force;
        if force_update {
            next_force = t + 1.0;
        }
        st.stream(&target, &t_wb, &origin, t, force_update);
        st.note(&target);
        if cfg.progress_every_s > 0.0 && t >= next_progress {
            next_progress += cfg.progress_every_s;
            println!(
                "t = {t:6.1} s / {end_s:.1} s  phase {:<10}  cycle {:5.1} Hz  real-time factor {:.2}",
                scn.phase[phase].name,
                st.out.cycle_rate_hz.unwrap_or(0.0),
                sys.clock.real_time_factor(),
            );
        }
    }
    // the scenario is over: outputs off, as an operator would leave it
    if let Err(e) = st
        .command(
            "ARM_DISARM",
            C::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
        .await
    {
        println!("gcs: disabling the arm: {e}");
    }
    Ok(st.out)
}
