//! The scenario's phases turned into joint targets, cycle by cycle: the built-in joint hold's
//! reference (tool targets through damped-least-squares IK on the nominal model, with each
//! phase's orientation mode). The one source of phase targets of the sim-only runner
//! ([`crate::scenario::run_offline`]) and the demo's controller; also the up-front reachability
//! check of every phase ([`Scenario::joint_targets`]) and the minimum-jerk profile.
//!
//! Only the scenario's schema types are used here: the runner imports this module, never the
//! other way round.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};

use mavarm::model::{Model, ModelError, Workspace, MAX_DOF};

use crate::contact::ContactFrame;
use crate::scenario::{Phase, Scenario, ScenarioError, Trajectory};
use mavarm::control::{ik_dls, min_jerk, IkOptions, OrientationMode};
use mavarm::joints::JointLimits;

/// Where the arm should be now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub phase: usize,
    pub q_rad: [f64; MAX_DOF],
    /// The tool target in the phase's frame (base for joint-space phases).
    pub tool_m: Option<Vector3<f64>>,
    pub jaw_m: Option<f64>,
}

/// Follows the phases of a scenario.
pub struct PhaseTracker {
    model: Model,
    ws: Workspace,
    limits: Vec<JointLimits>,
    starts: Vec<f64>,
    q_target: [f64; MAX_DOF],
    q_phase_start: [f64; MAX_DOF],
    phase_start_tool: Vector3<f64>,
    /// Tool rotation at the phase start, in the phase's frame.
    phase_start_rot: UnitQuaternion<f64>,
    current: usize,
    ik: IkOptions,
}

impl PhaseTracker {
    pub fn new(scn: &Scenario, model: Model, limits: Vec<JointLimits>) -> Result<Self, ModelError> {
        let n = model.dof();
        let mut q = [0.0; MAX_DOF];
        let m = n.min(scn.initial.joint_positions_rad.len());
        q[..m].copy_from_slice(&scn.initial.joint_positions_rad[..m]);
        let ws = model.workspace();
        let starts = scn.phase_infos().iter().map(|p| p.start_s).collect();
        Ok(Self {
            model,
            ws,
            limits,
            starts,
            q_target: q,
            q_phase_start: q,
            phase_start_tool: Vector3::zeros(),
            phase_start_rot: UnitQuaternion::identity(),
            current: usize::MAX,
            ik: IkOptions {
                max_iterations: 10,
                ..IkOptions::default()
            },
        })
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The target at time `t_s` with the base at `t_world_base` (world-frame targets are solved
    /// against it).
    pub fn update(
        &mut self,
        scn: &Scenario,
        t_s: f64,
        t_world_base: &Isometry3<f64>,
    ) -> Result<Target, ModelError> {
        let n = self.model.dof();
        let k = scn.phase_at(t_s);
        let ph: &Phase = &scn.phase[k];
        if k != self.current {
            self.current = k;
            self.q_phase_start = self.q_target;
            let pose = self
                .model
                .forward_kinematics(&self.q_target[..n], &mut self.ws)?;
            let r_base_tool = UnitQuaternion::from_rotation_matrix(
                &Rotation3::from_matrix_unchecked(pose.rotation),
            );
            (self.phase_start_tool, self.phase_start_rot) = match ph.frame {
                ContactFrame::Base => (pose.translation, r_base_tool),
                ContactFrame::World => (
                    (t_world_base * Point3::from(pose.translation)).coords,
                    t_world_base.rotation * r_base_tool,
                ),
            };
        }
        let tau = t_s - self.starts.get(k).copied().unwrap_or(0.0);
        let mut tool = None;
        if let Some(jt) = &ph.joint_positions_rad {
            let s = min_jerk(tau / ph.move_time());
            for ((t, q0), j) in self.q_target[..n]
                .iter_mut()
                .zip(&self.q_phase_start[..n])
                .zip(jt)
            {
                *t = q0 + (j - q0) * s;
            }
            tool = Some(
                self.model
                    .forward_kinematics(&self.q_target[..n], &mut self.ws)?
                    .translation,
            );
        } else if let Some(p) = ph.tool_target(tau, &self.phase_start_tool) {
            // the orientation turns from where the phase started to its target on the same
            // minimum-jerk profile as the position (a step would snap the wrist)
            let s = min_jerk(tau / ph.move_time());
            let r_goal = ph.tool_rotation().map(|r| {
                let goal =
                    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
                self.phase_start_rot
                    .try_slerp(&goal, s, 1e-9)
                    .unwrap_or(goal)
                    .to_rotation_matrix()
                    .into_inner()
            });
            let (pb, rb) = match ph.frame {
                ContactFrame::Base => (p, r_goal),
                ContactFrame::World => {
                    let inv = t_world_base.inverse();
                    let r = inv.rotation.to_rotation_matrix().into_inner();
                    ((inv * Point3::from(p)).coords, r_goal.map(|rw| r * rw))
                }
            };
            // the phase's orientation mode decides whether and how the rotation counts
            let (rb, opt) = ph.ik_request(n, rb, &self.ik);
            let sol = ik_dls(
                &self.model,
                &mut self.ws,
                &self.q_target[..n],
                &pb,
                rb.as_ref(),
                &self.limits,
                &opt,
            )?;
            self.q_target = sol.q;
            tool = Some(p);
        }
        Ok(Target {
            phase: k,
            q_rad: self.q_target,
            tool_m: tool,
            jaw_m: ph.jaw_position_m,
        })
    }
}

/// Reachability of a scenario's phases on the nominal model.
impl Scenario {
    /// Joint target at the END of every phase, by DLS IK from the previous one, with the base at
    /// `t_world_base` (its nominal pose): fails with the phase's name if a target is unreachable.
    pub fn joint_targets(
        &self,
        model: &Model,
        t_world_base: &nalgebra::Isometry3<f64>,
        limits: &[JointLimits],
    ) -> Result<Vec<[f64; MAX_DOF]>, ScenarioError> {
        let n = model.dof();
        let mut ws = model.workspace();
        let mut q = [0.0; MAX_DOF];
        q[..n].copy_from_slice(
            &self.initial.joint_positions_rad[..n.min(self.initial.joint_positions_rad.len())],
        );
        let mut out = Vec::new();
        for p in &self.phase {
            if let Some(j) = &p.joint_positions_rad {
                if j.len() != n {
                    return Err(ScenarioError::Invalid {
                        field: format!("phase {:?}.joint_positions_rad", p.name),
                        reason: format!("{} values for {n} joints", j.len()),
                    });
                }
                q[..n].copy_from_slice(j);
            } else {
                // the end target, and for a circle points all around it
                let mut points = Vec::new();
                if let (Trajectory::Circle, Some(c)) = (p.trajectory, p.circle) {
                    points.extend((0..=16).map(|k| c.point(c.period_s * k as f64 / 16.0)));
                } else {
                    points.push(p.tool_target(p.duration_s, &Vector3::zeros()).ok_or_else(
                        || ScenarioError::Invalid {
                            field: format!("phase {:?}", p.name),
                            reason: "no target".into(),
                        },
                    )?);
                }
                let mut q_end = q;
                for (k, end) in points.iter().enumerate() {
                    let (pos, rot) = to_base(p, end, t_world_base);
                    let (rot, opt) = p.ik_request(n, rot, &IkOptions::default());
                    let sol = ik_dls(
                        model,
                        &mut ws,
                        &q_end[..n],
                        &pos,
                        rot.as_ref(),
                        limits,
                        &opt,
                    )?;
                    // position_first: the orientation residual is what the arm cannot do
                    let full = p.orientation_mode(n) == OrientationMode::Full;
                    if sol.position_error_m > 2e-3 || (full && sol.orientation_error_rad > 0.02) {
                        return Err(ScenarioError::Unreachable {
                            phase: p.name.clone(),
                            residual_m: sol.position_error_m,
                        });
                    }
                    q_end = sol.q;
                    if k == 0 {
                        q = sol.q;
                    }
                }
                if points.len() == 1 {
                    q = q_end;
                }
            }
            out.push(q);
        }
        Ok(out)
    }
}

/// A phase-frame position (and the phase's orientation) in the base frame.
fn to_base(
    p: &Phase,
    pos: &Vector3<f64>,
    t_world_base: &nalgebra::Isometry3<f64>,
) -> (Vector3<f64>, Option<Matrix3<f64>>) {
    match p.frame {
        ContactFrame::Base => (*pos, p.tool_rotation()),
        ContactFrame::World => {
            let inv = t_world_base.inverse();
            let r = inv.rotation.to_rotation_matrix().into_inner();
            (
                (inv * nalgebra::Point3::from(*pos)).coords,
                p.tool_rotation().map(|rw| r * rw),
            )
        }
    }
}
