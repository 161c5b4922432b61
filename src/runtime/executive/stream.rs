//! Streamed tool setpoints (MANIPULATOR_SETPOINT) and force setpoints
//! (MANIPULATOR_FORCE_SETPOINT): the tool reference walks toward the latest target at the
//! capped tool speed, on a leash to the measured tool; the arm holds where it is once the
//! stream stops.

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use super::reference::{frame_to_base, ned_base, world_point_velocity};
use super::{Asked, Executive, Task, STREAM_TIMEOUT_S};
use crate::control::{ik_dls, ForceSetpoint, IkOptions, OrientationMode, SurfaceFrame};
use crate::joints::JointVec;
use crate::link::vehicle::VehicleMotion;
use crate::task::{Intent, Progress, Report};

/// How far a streamed reference may run ahead of the measured tool, m.
const STREAM_LEASH_M: f64 = 0.05;
/// A streamed target farther than this from where the IK gets the tool is out of reach, m.
const REACH_TOLERANCE_M: f64 = 0.01;
/// The operator is told a streamed target is out of reach at most this often, s (a pilot who
/// alternates two streams, one in reach and one not, would be told every message).
const REACH_WARN_EVERY_S: f64 = 5.0;

/// The last streamed tool setpoint, kept in its frame: the arm's base, or the world of
/// LOCAL_POSITION_NED (`world`), where the target stays put while the vehicle moves and is
/// moved into the base frame every cycle. The reference walks to the target (extrapolated
/// with the velocity feed-forward) at the capped tool speed, in the same frame, so that the
/// cap limits the operator's motion, not the vehicle-motion compensation. The law is given the
/// walk's own velocity (the stream's, or the capped walk's), plus for a world target what the
/// vehicle's rates and velocity do to it, and the joints' reference velocity solved from that:
/// never the reference's change over a cycle, which jumps whenever a setpoint arrives early or
/// late.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stream {
    pub(super) world: bool,
    target: Vector3<f64>,
    rotation: Option<UnitQuaternion<f64>>,
    velocity: Vector3<f64>,
    reference: Vector3<f64>,
    stamp: f64,
    /// The target was found out of reach (said once per stream).
    out_of_reach: bool,
}

impl Stream {
    /// A streamed tool setpoint: a new stream, or the next target of the one running.
    pub(super) fn setpoint(
        ex: &mut Executive,
        asked: &Asked<'_>,
        intent: &Intent,
        emit: &mut impl FnMut(Report),
    ) {
        let &Intent::ToolSetpoint {
            frame,
            position_m,
            q_frame_tool,
            velocity_m_s,
            force_normal_n,
            ..
        } = intent
        else {
            return;
        };
        let (ticket, t_s, vehicle) = (asked.ticket, asked.t_s, asked.vehicle);
        // base <- the setpoint's frame, now
        let t_bf = match frame_to_base(frame, vehicle, &ex.cfg.t_body_base, &ex.tool_ref) {
            Some(t) => t,
            None => {
                return Executive::deny(
                    ticket,
                    format!("frame {frame}: unknown, or LOCAL_POSITION_NED missing"),
                    emit,
                )
            }
        };
        // a world setpoint is kept in the world; the others in the base frame
        let world = frame == 2;
        let (t_sf, t_sb) = if world {
            (Isometry3::identity(), t_bf.inverse())
        } else {
            (t_bf, Isometry3::identity())
        };
        let prev = match ex.task {
            Task::Stream(st) if st.world == world => Some(st),
            _ => None,
        };
        let here = t_sb.transform_point(&ex.tool_ref.position_m.into()).coords;
        let target = position_m
            .map(|p| t_sf.transform_point(&p.into()).coords)
            .or(prev.map(|st| st.target))
            .unwrap_or(here);
        let (target, out_of_reach) = within_reach(ex, prev, target, &t_sb, t_s, emit);
        let rotation = match (q_frame_tool, ex.cfg.orientation) {
            (Some(q), true) => Some(
                t_sf.rotation
                    * UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        q[0], q[1], q[2], q[3],
                    )),
            ),
            _ => prev.map_or_else(
                || ex.tool_ref.rotation.map(|r| t_sb.rotation * r),
                |st| st.rotation,
            ),
        };
        if prev.is_none() && !matches!(ex.task, Task::Stream(_)) {
            ex.end_task(
                || Progress::Failed("superseded by streamed setpoints".into()),
                emit,
            );
            ex.teleop = false;
        }
        ex.force = match force_normal_n {
            Some(f) if f > 0.0 && ex.law_has_force => Some(ForceSetpoint {
                force_n: f.min(ex.cfg.force_max_n),
                direction: ex.force.map_or(Vector3::z(), |f| f.direction),
                surface: SurfaceFrame::Unknown,
            }),
            Some(_) => {
                ex.force_ned = None;
                None
            }
            None => ex.force,
        };
        ex.task = Task::Stream(Stream {
            world,
            target,
            rotation,
            velocity: velocity_m_s.map_or(Vector3::zeros(), |v| t_sf.rotation * v),
            reference: prev.map_or(here, |st| st.reference),
            stamp: t_s,
            out_of_reach,
        });
    }

    /// A force setpoint: the force target (within the limit) for the stream, or for the
    /// tool held where it is.
    pub(super) fn force(
        ex: &mut Executive,
        asked: &Asked<'_>,
        frame: u8,
        force_n: Vector3<f64>,
        max_force_n: Option<f64>,
        emit: &mut impl FnMut(Report),
    ) {
        let (ticket, t_s, vehicle) = (asked.ticket, asked.t_s, asked.vehicle);
        if !ex.law_has_force {
            return Executive::deny(
                ticket,
                format!("the {} law has no contact-force estimate", ex.law.as_str()),
                emit,
            );
        }
        // base <- the frame (a tool-frame force is the tool's reference rotation)
        let rot = match frame_to_base(frame, vehicle, &ex.cfg.t_body_base, &ex.tool_ref) {
            Some(t) => t.rotation,
            None => {
                return Executive::deny(
                    ticket,
                    format!("frame {frame}: unknown, or LOCAL_POSITION_NED missing"),
                    emit,
                )
            }
        };
        ex.force_ned = if frame == 2 {
            force_n.try_normalize(1e-6)
        } else {
            None
        };
        let f = rot * force_n;
        let limit = max_force_n
            .unwrap_or(ex.cfg.force_max_n)
            .min(ex.cfg.force_max_n);
        ex.force = f.try_normalize(1e-6).map(|d| ForceSetpoint {
            force_n: f.norm().min(limit),
            direction: d,
            surface: SurfaceFrame::Unknown,
        });
        if matches!(ex.task, Task::Hold) {
            let p = ex.tool_ref.position_m;
            ex.task = Task::Stream(Stream {
                world: false,
                target: p,
                rotation: ex.tool_ref.rotation,
                velocity: Vector3::zeros(),
                reference: p,
                stamp: t_s,
                out_of_reach: false,
            });
        }
    }

    /// One cycle: the reference walks toward the target; the arm holds once the stream
    /// stops or a world target loses the vehicle's position.
    pub(super) fn advance(
        &mut self,
        ex: &mut Executive,
        t_s: f64,
        vehicle: &VehicleMotion,
        dt: f64,
        emit: &mut impl FnMut(Report),
    ) {
        if t_s - self.stamp > STREAM_TIMEOUT_S {
            ex.fired(crate::task::Event::StreamEnded);
            Executive::note("streamed setpoints ended: holding where the arm is", emit);
            ex.hold_here();
            return;
        }
        let ned = ned_base(vehicle, &ex.cfg.t_body_base);
        // base <- the stream's frame, this cycle
        let t_bs = match (self.world, ned) {
            (false, _) => Isometry3::identity(),
            (true, Some(t)) => t.inverse(),
            (true, None) => {
                ex.hold_here();
                return;
            }
        };
        let goal = self.target + self.velocity * (t_s - self.stamp);
        let off = goal - self.reference;
        let step = ex.cfg.tool_speed_m_s * dt;
        // the reference and its velocity in the stream's frame: walking at the capped
        // speed, or on the stream's own path at the stream's own velocity
        let (reference, walk_velocity) = if off.norm() > step {
            (
                self.reference + off * (step / off.norm()),
                off * (ex.cfg.tool_speed_m_s / off.norm()),
            )
        } else {
            (goal, self.velocity)
        };
        self.reference = reference;
        if let (Some(d), Some(f), Some(t)) = (ex.force_ned, ex.force.as_mut(), ned) {
            f.direction = t.inverse().rotation * d;
        }
        let mut p = t_bs.transform_point(&self.reference.into()).coords;
        // on a leash to the measured tool: a tool held back (a surface, a limit) is not
        // left behind by a reference that goes on into it
        if let Ok((p_meas, _)) = ex.tool_pose(&ex.measured.clone()) {
            let off = p - p_meas;
            if off.norm() > STREAM_LEASH_M {
                p = p_meas + off * (STREAM_LEASH_M / off.norm());
                self.reference = t_bs.inverse_transform_point(&p.into()).coords;
            }
        }
        // the reference's velocity in the base frame: the stream's, plus, for a point
        // held in the world, what the vehicle's rates and velocity do to it. Not the
        // change of the reference over the cycle: that jumps at every setpoint by its
        // velocity times the jitter of its arrival, and at every navigation update by
        // the prediction's error (live, over UDP, it doubled the cycle-to-cycle change
        // of smc's torques and the sensorless estimate's error in free motion)
        let carried = if self.world {
            world_point_velocity(vehicle, &ex.cfg.t_body_base, &p)
        } else {
            Vector3::zeros()
        };
        // (the joints' velocity from it too: the IK's change over the cycle jumps with
        // the reference)
        let rot = self.rotation.map(|r| t_bs.rotation * r);
        ex.track_tool_at(p, rot, t_bs.rotation * walk_velocity + carried);
    }
}

impl Executive {
    /// Where the arm gets the tool closest to `p` (base frame), and how far off that is, when
    /// it cannot get there (the IK from the joint reference, its position only); `None` when
    /// it can, or the IK fails.
    fn reachable(&mut self, p: &Vector3<f64>) -> Option<(Vector3<f64>, f64)> {
        let opts = IkOptions {
            orientation: OrientationMode::Free,
            ..self.ik
        };
        let sol = ik_dls(
            &self.model,
            &mut self.ws,
            &self.q_ref,
            p,
            None,
            &self.cfg.limits[..self.n],
            &opts,
        )
        .ok()?;
        if sol.position_error_m <= REACH_TOLERANCE_M {
            return None;
        }
        let q = JointVec::from_array(&sol.q, self.n);
        let (closest, _) = self.tool_pose(&q).ok()?;
        Some((closest, (closest - p).norm()))
    }
}

/// A new target out of reach is held at the closest point the arm reaches, and the operator
/// told once per stream (and at most every REACH_WARN_EVERY_S): the target (in the stream's frame) and whether it is out of reach.
fn within_reach(
    ex: &mut Executive,
    prev: Option<Stream>,
    target: Vector3<f64>,
    t_sb: &Isometry3<f64>,
    t_s: f64,
    emit: &mut impl FnMut(Report),
) -> (Vector3<f64>, bool) {
    let mut out_of_reach = prev.is_some_and(|st| st.out_of_reach);
    let moved = prev.is_none_or(|st| (st.target - target).norm() > 1e-3);
    let target = match moved
        .then(|| ex.reachable(&t_sb.inverse_transform_point(&target.into()).coords))
        .flatten()
    {
        Some((closest, off)) => {
            let told_lately = ex
                .reach_warned_s
                .is_some_and(|t| t_s - t < REACH_WARN_EVERY_S);
            if !out_of_reach && !told_lately {
                ex.reach_warned_s = Some(t_s);
                let msg = format!(
                    "streamed target out of reach ({:.0} mm beyond): the tool held \
                         at the closest point the arm reaches",
                    off * 1e3
                );
                log::warn!("{msg}");
                emit(Report {
                    ticket: 0,
                    progress: Progress::Failed(msg),
                });
            }
            out_of_reach = true;
            t_sb.transform_point(&closest.into()).coords
        }
        None if moved => {
            out_of_reach = false;
            target
        }
        // (a target that has not moved keeps what its check found)
        None if out_of_reach => prev.map_or(target, |st| st.target),
        None => target,
    };
    (target, out_of_reach)
}
