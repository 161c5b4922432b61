//! Keep-out volumes: every link kept a margin away from the vehicle's body (boxes, cylinders,
//! spheres fixed to it) and from the arm's own non-adjacent links.
//!
//! The links are capsules around the model's link cylinders (the segment along the cylinder's
//! axis over its length, the cylinder's radius: the capsule contains the cylinder). parry3d
//! gives each pair's distance, witness points and normal. Per pair closer than the influence
//! distance a velocity damper (Faverjon and Tournassoud's, as in Kanoun's task-priority
//! avoidance) bounds the closing speed of the witness points along the normal:
//!
//! ```text
//! s = m · (J_a − J_b) q̇  ≤  s_max = v_max · clamp((d − d_s) / (d_i − d_s), 0, 1)
//! ```
//!
//! with m the unit normal from the link toward the obstacle, d the distance, d_s the margin and
//! d_i the influence distance: full speed at d_i, no approach at all at the margin. Joint
//! velocity commands ([`Keepout::limit_velocity`]) lose the excess by the least-norm change
//! along j = (J_a − J_b)ᵀ m; joint torques ([`Keepout::limit_torque`]) get a damping force
//! −c (s − s_max) m through jᵀ, and inside the margin a spring pushing out. Run it before the
//! [`Limiter`](super::Limiter), whose effort clamp stays the last word.
//!
//! Pure, and no allocation per cycle (parry's penetration solver allocates, on a penetration
//! only). Frames: everything in the arm's base frame; the volumes are given in the vehicle's
//! FRD frame and moved into the base frame once, with the mount.

// Index loops over joints read better than iterator chains in this numeric code.
#![allow(clippy::needless_range_loop)]

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d_f64::query;
use parry3d_f64::shape::{Ball, Capsule, Cuboid, Cylinder, Shape};

use crate::joints::{JointVec, MAX_JOINTS};
use crate::model::{JointKind, ModelParams, Pose, MAX_DOF};

/// A volume's shape, in its own frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VolumeShape {
    /// A box, half its sizes along x, y, z, m.
    Box {
        half_extents_m: Vector3<f64>,
    },
    /// A cylinder along its frame's z axis.
    Cylinder {
        radius_m: f64,
        length_m: f64,
    },
    Sphere {
        radius_m: f64,
    },
}

/// A volume fixed to the vehicle.
#[derive(Debug, Clone, PartialEq)]
pub struct Volume {
    pub name: String,
    pub shape: VolumeShape,
    /// The volume's frame in the vehicle's FRD body frame.
    pub t_vehicle_volume: Isometry3<f64>,
}

/// The damper's settings (SI).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeepoutConfig {
    /// No approach at all closer than this, m.
    pub margin_m: f64,
    /// Pairs farther apart than this are free, m (> margin).
    pub influence_m: f64,
    /// The closing speed allowed at the influence distance, m/s.
    pub max_approach_m_s: f64,
    /// Torque form: damping of the closing speed above the allowed one, N·s/m.
    pub damping_n_s_per_m: f64,
    /// Torque form: the push out per metre inside the margin, N/m.
    pub stiffness_n_per_m: f64,
}

impl Default for KeepoutConfig {
    fn default() -> Self {
        Self {
            margin_m: 0.03,
            influence_m: 0.10,
            max_approach_m_s: 0.25,
            damping_n_s_per_m: 400.0,
            stiffness_n_per_m: 2000.0,
        }
    }
}

/// Why the keep-out cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum KeepoutError {
    #[error("keepout: {0}")]
    Config(String),
    #[error("keepout volume {name}: {reason}")]
    Volume { name: String, reason: String },
}

/// What is nearest to the arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    pub distance_m: f64,
    /// The model body (joint index) of the link.
    pub body: usize,
    pub obstacle: Obstacle,
}

/// A link's obstacle: a volume (its index) or another body of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Obstacle {
    Volume(usize),
    Link(usize),
}

/// What one cycle's checks found and did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KeepoutReport {
    pub nearest: Option<Nearest>,
    /// Pairs within the influence distance.
    pub near_pairs: u32,
    /// Pairs whose approach was cut.
    pub limited_pairs: u32,
}

#[derive(Debug, Clone, Copy)]
struct LinkCapsule {
    body: usize,
    /// The capsule in its body's frame.
    shape: Capsule,
    /// Bounding sphere in the body frame: centre and radius.
    center: Point3<f64>,
    bound: f64,
}

#[derive(Debug, Clone, Copy)]
enum Solid {
    Cuboid(Cuboid),
    Cylinder(Cylinder),
    Ball(Ball),
}

impl Solid {
    fn shape(&self) -> &dyn Shape {
        match self {
            Solid::Cuboid(s) => s,
            Solid::Cylinder(s) => s,
            Solid::Ball(s) => s,
        }
    }
}

#[derive(Debug, Clone)]
struct BaseVolume {
    name: String,
    solid: Solid,
    /// In the arm's base frame (parry's cylinder along y already turned to z).
    t_base: Isometry3<f64>,
    bound: f64,
}

/// The keep-out checks of one arm on one vehicle.
#[derive(Debug, Clone)]
pub struct Keepout {
    cfg: KeepoutConfig,
    n: usize,
    kinds: [JointKind; MAX_DOF],
    /// Per body: the bodies it moves with (its ancestors and itself), as bits.
    chain: [u32; MAX_DOF],
    links: Vec<LinkCapsule>,
    volumes: Vec<BaseVolume>,
    /// (link, volume) pairs checked.
    vehicle_pairs: Vec<(u16, u16)>,
    /// (link, link) pairs checked: non-adjacent bodies.
    self_pairs: Vec<(u16, u16)>,
}

/// One pair's geometry: the distance, the unit normal from the link toward the obstacle,
/// the witness points (base frame) and the bodies they are on.
struct PairGeometry {
    d: f64,
    m: Vector3<f64>,
    pa: Vector3<f64>,
    body_a: usize,
    pb: Vector3<f64>,
    body_b: Option<usize>,
}

impl Keepout {
    /// The keep-out of the arm `params` (its link cylinders as capsules, bodies from
    /// `first_body` on checked against the volumes: the base-most body turns in place on the
    /// mount), the `volumes` in the vehicle frame, the arm's base frame at `t_vehicle_base`.
    /// Pairs of links closer than the margin at `q_ref` (e.g. the zero pose: neighbours of
    /// neighbours at a compact wrist) are left out, as they could never move.
    pub fn new(
        params: &ModelParams,
        volumes: &[Volume],
        t_vehicle_base: &Isometry3<f64>,
        first_body: usize,
        ref_poses: &[Pose],
        cfg: KeepoutConfig,
    ) -> Result<Self, KeepoutError> {
        if !(cfg.margin_m >= 0.0 && cfg.influence_m > cfg.margin_m && cfg.max_approach_m_s >= 0.0) {
            return Err(KeepoutError::Config(format!(
                "needs 0 <= margin ({}) < influence ({}) and max approach >= 0",
                cfg.margin_m, cfg.influence_m
            )));
        }
        let n = params.joints.len().min(MAX_DOF);
        let mut kinds = [JointKind::Revolute; MAX_DOF];
        let mut chain = [0u32; MAX_DOF];
        for (i, j) in params.joints.iter().take(n).enumerate() {
            kinds[i] = j.kind;
            chain[i] = (1 << i) | j.parent.map_or(0, |p| chain[p]);
        }
        let links = link_capsules(params, n);
        let t_base_vehicle = t_vehicle_base.inverse();
        let volumes = volumes
            .iter()
            .map(|v| base_volume(v, &t_base_vehicle))
            .collect::<Result<Vec<_>, _>>()?;
        let mut vehicle_pairs = Vec::new();
        for (li, l) in links.iter().enumerate() {
            if l.body >= first_body {
                for vi in 0..volumes.len() {
                    vehicle_pairs.push((li as u16, vi as u16));
                }
            }
        }
        let mut k = Self {
            cfg,
            n,
            kinds,
            chain,
            links,
            volumes,
            vehicle_pairs,
            self_pairs: Vec::new(),
        };
        k.self_pairs = k.free_self_pairs(params, ref_poses);
        Ok(k)
    }

    /// Non-adjacent link pairs, less those already within the margin at `ref_poses`.
    fn free_self_pairs(&self, params: &ModelParams, ref_poses: &[Pose]) -> Vec<(u16, u16)> {
        let adjacent = |a: usize, b: usize| {
            a == b
                || params.joints.get(a).and_then(|j| j.parent) == Some(b)
                || params.joints.get(b).and_then(|j| j.parent) == Some(a)
        };
        let mut pairs = Vec::new();
        for a in 0..self.links.len() {
            for b in a + 1..self.links.len() {
                let (la, lb) = (&self.links[a], &self.links[b]);
                if adjacent(la.body, lb.body) {
                    continue;
                }
                let close = self
                    .self_geometry(ref_poses, a, b, self.cfg.margin_m)
                    .is_some_and(|g| g.d < self.cfg.margin_m);
                if !close {
                    pairs.push((a as u16, b as u16));
                }
            }
        }
        pairs
    }

    pub fn config(&self) -> &KeepoutConfig {
        &self.cfg
    }

    /// The volumes' names, in order.
    pub fn volume_names(&self) -> impl Iterator<Item = &str> {
        self.volumes.iter().map(|v| v.name.as_str())
    }

    pub fn volume_name(&self, i: usize) -> &str {
        self.volumes.get(i).map_or("?", |v| v.name.as_str())
    }

    /// Pairs checked each cycle: (link-volume, link-link).
    pub fn pair_counts(&self) -> (usize, usize) {
        (self.vehicle_pairs.len(), self.self_pairs.len())
    }

    /// The volume a point of the base frame is inside, or within the margin of: a tool
    /// target there is refused.
    pub fn point_inside(&self, p_base: &Vector3<f64>) -> Option<&str> {
        let p = Point3::from(*p_base);
        self.volumes
            .iter()
            .find(|v| {
                let d = query::distance(
                    &v.t_base,
                    v.solid.shape(),
                    &Isometry3::translation(p.x, p.y, p.z),
                    &Ball::new(0.0),
                )
                .unwrap_or(f64::INFINITY);
                d <= self.cfg.margin_m
            })
            .map(|v| v.name.as_str())
    }

    fn link_pose(&self, poses: &[Pose], l: &LinkCapsule) -> Option<Isometry3<f64>> {
        poses.get(l.body).map(Pose::isometry)
    }

    /// The geometry of link `li` against volume `vi` if nearer than `within`.
    fn vehicle_geometry(&self, poses: &[Pose], li: usize, vi: usize) -> Option<PairGeometry> {
        let l = &self.links[li];
        let v = &self.volumes[vi];
        let iso = self.link_pose(poses, l)?;
        let within = self.cfg.influence_m;
        let c = iso * l.center;
        if (c - v.t_base.translation.vector).coords.norm() - l.bound - v.bound > within {
            return None;
        }
        let k = query::contact(&iso, &l.shape, &v.t_base, v.solid.shape(), within).ok()??;
        Some(PairGeometry {
            d: k.dist,
            m: k.normal1.into_inner(),
            pa: k.point1.coords,
            body_a: l.body,
            pb: k.point2.coords,
            body_b: None,
        })
    }

    /// The geometry of links `a` and `b` if nearer than `within`.
    fn self_geometry(
        &self,
        poses: &[Pose],
        a: usize,
        b: usize,
        within: f64,
    ) -> Option<PairGeometry> {
        let (la, lb) = (&self.links[a], &self.links[b]);
        let (ia, ib) = (self.link_pose(poses, la)?, self.link_pose(poses, lb)?);
        if ((ia * la.center) - (ib * lb.center)).norm() - la.bound - lb.bound > within {
            return None;
        }
        let k = query::contact(&ia, &la.shape, &ib, &lb.shape, within).ok()??;
        Some(PairGeometry {
            d: k.dist,
            m: k.normal1.into_inner(),
            pa: k.point1.coords,
            body_a: la.body,
            pb: k.point2.coords,
            body_b: Some(lb.body),
        })
    }

    /// Every pair within the influence distance, in turn (no allocation).
    fn for_each_near(&self, poses: &[Pose], mut f: impl FnMut(&PairGeometry, Obstacle)) {
        for &(li, vi) in &self.vehicle_pairs {
            if let Some(g) = self.vehicle_geometry(poses, li as usize, vi as usize) {
                f(&g, Obstacle::Volume(vi as usize));
            }
        }
        for &(a, b) in &self.self_pairs {
            let within = self.cfg.influence_m;
            if let Some(g) = self.self_geometry(poses, a as usize, b as usize, within) {
                f(&g, Obstacle::Link(self.links[b as usize].body));
            }
        }
    }

    /// j = (J_a − J_b)ᵀ m: how each joint's rate moves the pair's witness points together.
    fn closing_row(&self, poses: &[Pose], g: &PairGeometry) -> [f64; MAX_JOINTS] {
        let mut j = [0.0; MAX_JOINTS];
        let mut add = |p: &Vector3<f64>, body: usize, sign: f64| {
            for k in 0..self.n.min(MAX_JOINTS) {
                if self.chain[body] & (1 << k) == 0 {
                    continue;
                }
                let Some(pose) = poses.get(k) else { continue };
                let z = pose.rotation.column(2).into_owned();
                let col = match self.kinds[k] {
                    JointKind::Revolute => z.cross(&(p - pose.translation)),
                    JointKind::Prismatic => z,
                };
                j[k] += sign * col.dot(&g.m);
            }
        };
        add(&g.pa, g.body_a, 1.0);
        if let Some(b) = g.body_b {
            add(&g.pb, b, -1.0);
        }
        j
    }

    /// The closing speed allowed at distance `d`.
    fn allowed_speed(&self, d: f64) -> f64 {
        let c = &self.cfg;
        c.max_approach_m_s * ((d - c.margin_m) / (c.influence_m - c.margin_m)).clamp(0.0, 1.0)
    }

    /// The nearest obstacle and the pairs within the influence distance at `poses` (the
    /// bodies' poses in the base frame, model order).
    pub fn scan(&self, poses: &[Pose]) -> KeepoutReport {
        let mut r = KeepoutReport::default();
        self.for_each_near(poses, |g, o| note(&mut r, g, o));
        r
    }

    /// Limit the joint velocity command `velocity` (rad/s or m/s, model order) so that no
    /// pair closes faster than the damper allows.
    pub fn limit_velocity(&self, poses: &[Pose], velocity: &mut JointVec) -> KeepoutReport {
        let n = self.n.min(velocity.len());
        let mut r = KeepoutReport::default();
        self.for_each_near(poses, |g, o| {
            note(&mut r, g, o);
            let j = self.closing_row(poses, g);
            let s: f64 = (0..n).map(|k| j[k] * velocity[k]).sum();
            let excess = s - self.allowed_speed(g.d);
            let norm2: f64 = j[..n].iter().map(|x| x * x).sum();
            if excess > 0.0 && norm2 > 1e-12 {
                for k in 0..n {
                    velocity[k] -= excess / norm2 * j[k];
                }
                r.limited_pairs += 1;
            }
        });
        r
    }

    /// Add to the joint torques `torque` the damping of each pair's closing speed (at joint
    /// rates `qd`) above the allowed one, and inside the margin a push out.
    pub fn limit_torque(
        &self,
        poses: &[Pose],
        qd: &JointVec,
        torque: &mut JointVec,
    ) -> KeepoutReport {
        let n = self.n.min(torque.len()).min(qd.len());
        let c = self.cfg;
        let mut r = KeepoutReport::default();
        self.for_each_near(poses, |g, o| {
            note(&mut r, g, o);
            let j = self.closing_row(poses, g);
            let s: f64 = (0..n)
                .map(|k| j[k] * if qd[k].is_finite() { qd[k] } else { 0.0 })
                .sum();
            let excess = (s - self.allowed_speed(g.d)).max(0.0);
            let inside = (c.margin_m - g.d).max(0.0);
            let push = c.damping_n_s_per_m * excess + c.stiffness_n_per_m * inside;
            if push > 0.0 {
                for k in 0..n {
                    torque[k] -= push * j[k];
                }
                r.limited_pairs += 1;
            }
        });
        r
    }
}

fn note(r: &mut KeepoutReport, g: &PairGeometry, o: Obstacle) {
    r.near_pairs += 1;
    if r.nearest.is_none_or(|x| g.d < x.distance_m) {
        r.nearest = Some(Nearest {
            distance_m: g.d,
            body: g.body_a,
            obstacle: o,
        });
    }
}

/// The model's link cylinders as capsules, in their bodies' frames.
fn link_capsules(params: &ModelParams, n: usize) -> Vec<LinkCapsule> {
    let mut links = Vec::new();
    for (i, j) in params.joints.iter().take(n).enumerate() {
        for c in j.bodies.iter().filter_map(|b| b.cylinder.as_ref()) {
            let half = c.axis * (c.length_m / 2.0);
            let (a, b) = (
                Point3::from(c.center_m - half),
                Point3::from(c.center_m + half),
            );
            links.push(LinkCapsule {
                body: i,
                shape: Capsule::new(a, b, c.radius_m),
                center: Point3::from(c.center_m),
                bound: c.length_m / 2.0 + c.radius_m,
            });
        }
    }
    links
}

fn base_volume(v: &Volume, t_base_vehicle: &Isometry3<f64>) -> Result<BaseVolume, KeepoutError> {
    let bad = |reason: &str| KeepoutError::Volume {
        name: v.name.clone(),
        reason: reason.into(),
    };
    let positive = |x: f64| x.is_finite() && x > 0.0;
    let (solid, bound, turn) = match v.shape {
        VolumeShape::Box { half_extents_m: h } => {
            if !h.iter().all(|x| positive(*x)) {
                return Err(bad("sizes must be finite and > 0"));
            }
            (Solid::Cuboid(Cuboid::new(h)), h.norm(), None)
        }
        VolumeShape::Cylinder { radius_m, length_m } => {
            if !(positive(radius_m) && positive(length_m)) {
                return Err(bad("radius and length must be finite and > 0"));
            }
            let half = length_m / 2.0;
            // parry's cylinder is along y: turned so that it lies along the volume's z
            let y_to_z = UnitQuaternion::rotation_between(&Vector3::y(), &Vector3::z());
            (
                Solid::Cylinder(Cylinder::new(half, radius_m)),
                (half * half + radius_m * radius_m).sqrt(),
                y_to_z,
            )
        }
        VolumeShape::Sphere { radius_m } => {
            if !positive(radius_m) {
                return Err(bad("radius must be finite and > 0"));
            }
            (Solid::Ball(Ball::new(radius_m)), radius_m, None)
        }
    };
    let mut t_base = t_base_vehicle * v.t_vehicle_volume;
    if let Some(r) = turn {
        t_base *= Isometry3::from_parts(Translation3::identity(), r);
    }
    Ok(BaseVolume {
        name: v.name.clone(),
        solid,
        t_base,
        bound,
    })
}

#[cfg(test)]
mod tests;
