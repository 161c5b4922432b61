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

use crate::contact::{ContactFrame, Shape};
use crate::scenario::{Phase, Scenario, ScenarioError, Trajectory};
use mavarm::control::{
    ik_dls, min_jerk, ForceSetpoint, IkOptions, OrientationMode, SurfaceFrame, ToolSetpoint,
};
use mavarm::joints::JointLimits;

/// Where the arm should be now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    pub phase: usize,
    pub q_rad: [f64; MAX_DOF],
    /// The tool target in the phase's frame (base for joint-space phases).
    pub tool_m: Option<Vector3<f64>>,
    pub jaw_m: Option<f64>,
    /// The same tool target in the arm's BASE frame, as an operational-space law takes it: the
    /// position, the rotation when the phase's orientation mode uses it, and the feed-forward
    /// velocity of the phase's path.
    pub tool: Option<ToolSetpoint>,
    /// The contact force to regulate in a phase with a force set-point: along the normal of
    /// the obstacle nearest the phase's target, pointing into it, base frame.
    pub force: Option<ForceSetpoint>,
    /// The tool target as a ground station sends it: in the phase's frame, with its
    /// orientation (when the phase gives one) and its path's velocity. `None` in joint-space
    /// phases.
    pub in_frame: Option<FrameTarget>,
}

/// A tool target in the phase's own frame (world NED about the scenario's origin, or base).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTarget {
    pub frame: ContactFrame,
    pub position_m: Vector3<f64>,
    pub rotation: Option<UnitQuaternion<f64>>,
    pub velocity_m_s: Vector3<f64>,
}

impl Target {
    /// Hold `q` (no tool or force target).
    pub fn hold(q_rad: [f64; MAX_DOF]) -> Self {
        Self {
            phase: 0,
            q_rad,
            tool_m: None,
            jaw_m: None,
            tool: None,
            force: None,
            in_frame: None,
        }
    }
}

/// An obstacle's shape and the frame it is given in (for the contact normal of force phases).
#[derive(Debug, Clone, Copy)]
struct Surface {
    frame: ContactFrame,
    shape: Shape,
}

/// Distance from `p` to a shape's surface and its outward normal there (the shape's frame).
fn nearest_face(shape: &Shape, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
    match shape {
        Shape::Plane { point, normal } => ((p - point).dot(normal).abs(), *normal),
        Shape::Box {
            center,
            rotation,
            half_extents,
        } => {
            // the face whose plane the point is farthest out of (or least deep inside)
            let local = rotation.tr_mul(&(p - center));
            let mut best = (f64::NEG_INFINITY, Vector3::z());
            for k in 0..3 {
                let out = local[k].abs() - half_extents[k];
                if out > best.0 {
                    let s = if local[k] >= 0.0 { 1.0 } else { -1.0 };
                    best = (out, rotation.column(k) * s);
                }
            }
            (best.0.abs(), best.1)
        }
    }
}

/// A phase-frame point in the base frame.
fn point_to_base(
    frame: ContactFrame,
    p: &Vector3<f64>,
    t_world_base: &Isometry3<f64>,
) -> Vector3<f64> {
    match frame {
        ContactFrame::Base => *p,
        ContactFrame::World => {
            t_world_base
                .inverse_transform_point(&Point3::from(*p))
                .coords
        }
    }
}

/// A phase-frame direction in the base frame.
fn vector_to_base(
    frame: ContactFrame,
    v: &Vector3<f64>,
    t_world_base: &Isometry3<f64>,
) -> Vector3<f64> {
    match frame {
        ContactFrame::Base => *v,
        ContactFrame::World => t_world_base.inverse_transform_vector(v),
    }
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
    surfaces: Vec<Surface>,
    /// The outward normal (and its frame) of the surface the current phase pushes on.
    contact_normal: Option<(ContactFrame, Vector3<f64>)>,
}

impl PhaseTracker {
    pub fn new(scn: &Scenario, model: Model, limits: Vec<JointLimits>) -> Result<Self, ModelError> {
        let n = model.dof();
        let mut q = [0.0; MAX_DOF];
        let m = n.min(scn.initial.joint_positions_rad.len());
        q[..m].copy_from_slice(&scn.initial.joint_positions_rad[..m]);
        let ws = model.workspace();
        let starts = scn.phase_infos().iter().map(|p| p.start_s).collect();
        let surfaces = match scn.contact.environment() {
            Ok(env) => env
                .obstacles
                .iter()
                .map(|o| Surface {
                    frame: o.frame,
                    shape: o.shape,
                })
                .collect(),
            Err(e) => {
                log::warn!(
                    "scenario {}: no contact normals for force phases: {e}",
                    scn.name
                );
                Vec::new()
            }
        };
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
            surfaces,
            contact_normal: None,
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
            self.contact_normal = if ph.force_setpoint_n > 0.0 {
                self.nearest_surface(ph, t_world_base)
            } else {
                None
            };
        }
        let tau = t_s - self.starts.get(k).copied().unwrap_or(0.0);
        let mut tool = None;
        let mut tool_sp = None;
        let mut in_frame = None;
        if let Some(jt) = &ph.joint_positions_rad {
            let s = min_jerk(tau / ph.move_time());
            for ((t, q0), j) in self.q_target[..n]
                .iter_mut()
                .zip(&self.q_phase_start[..n])
                .zip(jt)
            {
                *t = q0 + (j - q0) * s;
            }
            let pose = self
                .model
                .forward_kinematics(&self.q_target[..n], &mut self.ws)?;
            let rot = (n >= 6).then(|| {
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
                    pose.rotation,
                ))
            });
            tool_sp = Some(ToolSetpoint::at(pose.translation, rot));
            tool = Some(pose.translation);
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
            // feed-forward velocity of the phase's path (central difference, phase frame)
            let h = 1e-3;
            let v = match (
                ph.tool_target(tau + h, &self.phase_start_tool),
                ph.tool_target((tau - h).max(0.0), &self.phase_start_tool),
            ) {
                (Some(a), Some(b)) if ph.trajectory != Trajectory::Step => {
                    (a - b) / (tau + h - (tau - h).max(0.0))
                }
                _ => Vector3::zeros(),
            };
            in_frame = Some(FrameTarget {
                frame: ph.frame,
                position_m: p,
                rotation: r_goal.map(|r| {
                    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
                }),
                velocity_m_s: v,
            });
            tool_sp = Some(ToolSetpoint {
                velocity_m_s: vector_to_base(ph.frame, &v, t_world_base),
                ..ToolSetpoint::at(
                    pb,
                    rb.map(|r| {
                        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r))
                    }),
                )
            });
        }
        let force = self.contact_normal.and_then(|(frame, normal)| {
            let d = -vector_to_base(frame, &normal, t_world_base);
            (d.norm() > 1e-9).then(|| ForceSetpoint {
                force_n: ph.force_setpoint_n,
                direction: d.normalize(),
                surface: match frame {
                    ContactFrame::World => SurfaceFrame::Earth,
                    ContactFrame::Base => SurfaceFrame::Base,
                },
            })
        });
        Ok(Target {
            phase: k,
            q_rad: self.q_target,
            tool_m: tool,
            jaw_m: ph.jaw_position_m,
            tool: tool_sp,
            force,
            in_frame,
        })
    }

    /// The surface nearest the end target of a force phase, as (its frame, its outward normal
    /// there in that frame); `None` without a tool target or an obstacle.
    fn nearest_surface(
        &self,
        ph: &Phase,
        t_world_base: &Isometry3<f64>,
    ) -> Option<(ContactFrame, Vector3<f64>)> {
        let end = ph.tool_target(ph.duration_s, &self.phase_start_tool)?;
        let end_base = point_to_base(ph.frame, &end, t_world_base);
        let mut best: Option<(f64, ContactFrame, Vector3<f64>)> = None;
        for s in &self.surfaces {
            let p = match s.frame {
                ContactFrame::Base => end_base,
                ContactFrame::World => (t_world_base * Point3::from(end_base)).coords,
            };
            let (d, n) = nearest_face(&s.shape, &p);
            if best.is_none_or(|(b, _, _)| d < b) {
                best = Some((d, s.frame, n));
            }
        }
        best.map(|(_, f, n)| (f, n))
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
