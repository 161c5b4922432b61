//! The sim-only runner: a scenario played in-process against the plant with one of the
//! library's control laws, no serial protocol or MAVLink in between.

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

use mavarm::model::{Model, MAX_DOF};

use crate::demo::{make_controller, normal_force_estimate, ControllerKind, ControllerSpec};
use crate::io::DeviceMode;
use crate::plant::{BaseMotionSource, Plant, GRAVITY_M_S2};
use crate::report::{PhaseInfo, ReportSample};
use crate::targets::PhaseTracker;
use mavarm::arm::Wrench;
use mavarm::control::{ControlInput, ControlOutput, Controller, ForceSource, Setpoint, SmcStatus};
use mavarm::joints::{JointLimits, JointVec};
use mavarm::model::BaseMotion;
use mavarm::runtime::tool_wrench_from_sensor;

use super::{Scenario, ScenarioError, SimSetup};

/// The result of a sim-only run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    pub phases: Vec<PhaseInfo>,
    pub samples: Vec<ReportSample>,
    pub controller_rate_hz: f64,
    /// The report's `controller`: the law's name first.
    pub controller: String,
    /// One row per controller cycle of the sliding-mode law's status (empty for the other
    /// laws), for `smc_status.csv`.
    pub smc_trace: Vec<SmcTraceRow>,
}

/// One controller cycle of the sliding-mode law: when, the phase, its status, and the torques
/// it asked for (before the limiter) and those that reached the joints (after it).
#[derive(Debug, Clone, Copy)]
pub struct SmcTraceRow {
    pub t_s: f64,
    pub phase: usize,
    pub status: SmcStatus,
    pub n: usize,
    pub q_rad: [f64; MAX_DOF],
    pub qd_rad_s: [f64; MAX_DOF],
    pub torque_nm: [f64; MAX_DOF],
    pub torque_applied_nm: [f64; MAX_DOF],
    /// The true normal contact force at that instant (the plant's), N.
    pub force_true_n: f64,
}

impl SmcTraceRow {
    /// The CSV header of [`SmcTraceRow::csv_line`] for `n` joints.
    pub fn csv_header(n: usize) -> String {
        let mut h = String::from(
            "t_s,phase,task_dim,singular,condition,manipulability,damping,lyapunov,\
             push_n,force_true_n,force_offset_m,in_contact",
        );
        for what in ["e", "s", "dhat"] {
            for i in 0..6 {
                h.push_str(&format!(",{what}{i}"));
            }
        }
        for what in ["q", "qd", "tau", "tau_applied"] {
            for i in 0..n {
                h.push_str(&format!(",{what}{i}"));
            }
        }
        h
    }

    pub fn csv_line(&self) -> String {
        let st = &self.status;
        let mut l = format!(
            "{:.4},{},{},{},{:.3},{:.4},{:.4},{:.5e},{:.3},{:.3},{:.5},{}",
            self.t_s,
            self.phase,
            st.task_dim,
            u8::from(st.singular),
            st.condition_number,
            st.manipulability,
            st.damping,
            st.lyapunov,
            st.push_force_n,
            self.force_true_n,
            st.force_offset_m,
            u8::from(st.in_contact)
        );
        for v in [&st.error, &st.s, &st.adaptive] {
            for x in v.iter() {
                l.push_str(&format!(",{x:.5}"));
            }
        }
        for v in [
            &self.q_rad,
            &self.qd_rad_s,
            &self.torque_nm,
            &self.torque_applied_nm,
        ] {
            for x in &v[..self.n] {
                l.push_str(&format!(",{x:.4}"));
            }
        }
        l
    }
}

/// What a sim-only run runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OfflineOptions {
    pub controller: ControllerKind,
    pub force_source: ForceSource,
    /// Tare the wrist sensor on its first reading.
    pub tare: bool,
    /// smc's robust term.
    pub robust: mavarm::control::RobustLaw,
}

impl Default for OfflineOptions {
    /// The joint hold: the plant tests' reference law (the demo's default is
    /// [`ControllerKind::default_kind`]).
    fn default() -> Self {
        Self {
            controller: ControllerKind::JointPd,
            force_source: ForceSource::Observer,
            tare: true,
            robust: mavarm::control::RobustLaw::BoundaryLayer,
        }
    }
}

/// Run a scenario in-process: plant (true arm) + the library's law `opts.controller` (built by
/// [`make_controller`]) on the measured states at the scenario's `controller_rate_hz` (200 Hz in
/// the shipped scenarios, the Bravo 7's rate over Ethernet), commanding `DeviceMode::Current`
/// directly (what the real driver's `JointCommand::Current` does through the emulator), with
/// the torque measured from the devices' currents and the wrist sensor's reading moved to the
/// tool point. World-frame targets are re-solved every cycle against the base pose the plant
/// last saw (a real controller would use the vehicle's navigation estimate).
pub fn run_offline(
    scn: &Scenario,
    setup: &SimSetup,
    base: &mut dyn BaseMotionSource,
    opts: &OfflineOptions,
) -> Result<RunOutput, ScenarioError> {
    let n = setup.nominal.joints.len();
    let (true_params, true_acts) = scn
        .mismatch
        .apply(&setup.nominal, &setup.actuators, scn.seed);
    let names: Vec<String> = setup
        .nominal
        .joints
        .iter()
        .map(|j| j.name.clone())
        .collect();
    let faults = scn.plant_faults(&names, &setup.joint_device_ids, setup.jaw_device_id)?;
    let cfg = scn.plant_config(true_params, true_acts, setup.jaw.clone(), faults)?;
    let mut plant = Plant::new(cfg)?;
    let mut arm = plant.make_sim_arm(&setup.joint_device_ids, setup.jaw_device_id)?;
    let nominal = Model::new(&setup.nominal)?;
    let limits: Vec<JointLimits> = setup.actuators.iter().map(|a| a.limits()).collect();
    let t0 = base.sample(0.0).t_world_base;
    // Reachability against the base's pose at t = 0 (the waves may have it displaced from its
    // nominal pose, against which `joint_targets` is the hard check): warn only.
    if let Err(e) = scn.joint_targets(&nominal, &t0, &limits) {
        log::warn!("scenario {}: {e} (base pose at t = 0)", scn.name);
    }
    let mut law = make_controller(
        opts.controller,
        &ControllerSpec {
            params: &setup.nominal,
            model: &nominal,
            q_ref: &scn.initial.joint_positions_rad,
            limits: &limits,
            period_s: 1.0 / scn.controller_rate_hz.max(1.0),
            force_source: opts.force_source,
            robust: opts.robust,
            actuation: mavarm::control::Actuation::Torque,
        },
    )
    .map_err(|e| ScenarioError::Invalid {
        field: "controller".into(),
        reason: e.to_string(),
    })?;
    let description = law.description.clone();
    let t_tool_sensor = scn.sensors.force_torque_spec().map(|s| s.t_tool_sensor);
    let mut tare: Option<Wrench> = None;
    let mut ws = nominal.workspace();
    let mut out = ControlOutput::zeros(n);
    let mut last_t: Option<f64> = None;
    let mut tracker = PhaseTracker::new(scn, nominal, limits.clone())?;

    let phases = scn.phase_infos();
    let total = scn.total_duration_s();
    let ctrl_every = (scn.physics_rate_hz / scn.controller_rate_hz)
        .round()
        .max(1.0) as u64;
    let log_every = (scn.physics_rate_hz / scn.log_rate_hz).round().max(1.0) as u64;
    let steps = (total * scn.physics_rate_hz).round() as u64;
    let mut samples = Vec::with_capacity((steps / log_every + 2) as usize);
    let mut smc_trace = Vec::new();

    let mut q_target = [0.0; MAX_DOF];
    q_target[..n].copy_from_slice(&scn.initial.joint_positions_rad);
    let mut q_meas = [0.0; MAX_DOF];
    let mut qd_meas = [0.0; MAX_DOF];
    let mut tau_meas = [0.0; MAX_DOF];
    let mut tool_target: Option<Vector3<f64>> = None;
    let mut estimate: Option<f64> = None;
    let g_world = Vector3::new(0.0, 0.0, GRAVITY_M_S2);

    for step in 0..steps {
        let t = step as f64 / scn.physics_rate_hz;
        if step % ctrl_every == 0 {
            let t_wb = if step == 0 {
                t0
            } else {
                plant.truth().t_world_base
            };
            let target = tracker.update(scn, t, &t_wb)?;
            q_target = target.q_rad;
            tool_target = target.tool_m;
            for i in 0..n {
                q_meas[i] = arm.devices[i].position;
                qd_meas[i] = arm.devices[i].velocity;
                // the controller's (nominal) torque constant, as the runtime's transmission
                tau_meas[i] = arm.devices[i].current_a * setup.actuators[i].torque_per_amp_nm_per_a;
            }
            let r_wb = t_wb.rotation.to_rotation_matrix().into_inner();
            let base_motion = BaseMotion::fixed(r_wb.transpose() * g_world);
            let q = JointVec::from_array(&q_meas, n);
            let qd = JointVec::from_array(&qd_meas, n);
            let tau_measured = JointVec::from_array(&tau_meas, n);
            let setpoint = Setpoint {
                tool: target.tool,
                force: target.force,
                ..Setpoint::hold(JointVec::from_array(&q_target, n))
            };
            let sensor = match (t_tool_sensor, arm.force_torque) {
                (Some(t_ts), Some(r)) => {
                    let reading = Wrench {
                        force_n: [r[0], r[1], r[2]],
                        torque_nm: [r[3], r[4], r[5]],
                        stamp: None,
                    };
                    if opts.tare && tare.is_none() {
                        tare = Some(reading);
                    }
                    tracker
                        .model()
                        .forward_kinematics(&q_meas[..n], &mut ws)
                        .ok()
                        .map(|pose| {
                            let t_base_tool = Isometry3::from_parts(
                                Translation3::from(pose.translation),
                                UnitQuaternion::from_rotation_matrix(
                                    &Rotation3::from_matrix_unchecked(pose.rotation),
                                ),
                            );
                            tool_wrench_from_sensor(&reading, tare.as_ref(), &t_base_tool, &t_ts)
                        })
                }
                _ => None,
            };
            let input = ControlInput {
                dt_s: last_t.map_or(0.0, |l| t - l),
                q: &q,
                qd: &qd,
                tau_measured: &tau_measured,
                base: &base_motion,
                setpoint: &setpoint,
                sensor_wrench: sensor.as_ref(),
            };
            last_t = Some(t);
            if law.law.update(&input, &mut out).is_err() {
                out = ControlOutput::zeros(n);
            }
            estimate = normal_force_estimate(out.force_estimate_n.as_ref(), target.force.as_ref());
            let mut applied = [0.0; MAX_DOF];
            for (i, a) in setup.actuators.iter().enumerate().take(n) {
                // the limiter: effort, then current (the runtime's cycle does the same)
                let l = &limits[i];
                let tau = l.clamp_effort(out.torque_nm[i]);
                let tpa = if a.torque_per_amp_nm_per_a > 0.0 {
                    a.torque_per_amp_nm_per_a
                } else {
                    1.0
                };
                let current = l.clamp_current(tau / tpa);
                applied[i] = current * tpa;
                arm.devices[i].mode = DeviceMode::Current(current);
            }
            if let Some(st) = law.law.smc_status() {
                let mut torque = [0.0; MAX_DOF];
                torque[..n].copy_from_slice(&out.torque_nm[..n]);
                smc_trace.push(SmcTraceRow {
                    t_s: t,
                    phase: target.phase,
                    status: *st,
                    n,
                    q_rad: q_meas,
                    qd_rad_s: qd_meas,
                    torque_nm: torque,
                    torque_applied_nm: applied,
                    force_true_n: plant.truth().contact.normal_force_n,
                });
            }
            if let (Some(jp), Some(_)) = (target.jaw_m, &setup.jaw) {
                if let Some(d) = arm.devices.get_mut(n) {
                    d.mode = DeviceMode::Position(jp);
                }
            }
        }
        plant.step(&mut arm, base)?;
        if step % log_every == 0 {
            samples.push(scn.report_sample(
                plant.truth(),
                q_target,
                tool_target.map(Into::into),
                estimate,
                out.force_source,
                Some(1.0 / scn.controller_rate_hz),
            ));
        }
    }
    Ok(RunOutput {
        phases,
        samples,
        controller_rate_hz: scn.physics_rate_hz / ctrl_every as f64,
        controller: description,
        smc_trace,
    })
}
