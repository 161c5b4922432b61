//! Model parameters (what an arm is), term selection, base motion, errors and output types.

use nalgebra::{Isometry3, Matrix3, SMatrix, Vector3, Vector6};

/// Most joints a model holds.
pub const MAX_DOF: usize = 8;

/// Standard gravity, m/s² (the model's; link keeps its own for the protocol's units).
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// Density of sea water, kg/m³ (the default water; fresh water is 1000).
pub const SEA_WATER_DENSITY_KG_M3: f64 = 1025.0;

/// Strips per cylinder in the quadratic normal drag (midpoint rule along the axis).
pub const DRAG_STRIPS: usize = 4;

/// Joint-space matrix, padded to `MAX_DOF`: only the top-left `n x n` block is meaningful, the
/// rest is written as zero.
pub type JointMatrix = SMatrix<f64, MAX_DOF, MAX_DOF>;

/// Tool Jacobian, 6 x `MAX_DOF`: rows are linear velocity (m/s) then angular velocity (rad/s) of
/// the tool point; columns past `n` are zero.
pub type Jacobian = SMatrix<f64, 6, MAX_DOF>;

/// What a joint does about / along its frame's z axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation `Rz(q)`, q in rad.
    Revolute,
    /// Translation `Tz(q)`, q in m.
    Prismatic,
}

/// A solid cylinder used for the hydrodynamics (added mass, drag) of one body.
#[derive(Debug, Clone, PartialEq)]
pub struct Cylinder {
    pub radius_m: f64,
    pub length_m: f64,
    /// Unit axis, in the body frame.
    pub axis: Vector3<f64>,
    /// Centre of the cylinder, in the body frame, m.
    pub center_m: Vector3<f64>,
}

/// One rigid piece rigidly attached to a joint's body frame.
#[derive(Debug, Clone, PartialEq)]
pub struct BodySpec {
    pub mass_kg: f64,
    /// Centre of mass in the body frame, m.
    pub com_m: Vector3<f64>,
    /// Inertia about the COM in body axes, standard tensor convention (`Ixy = -∫xy dm`).
    pub inertia_com_kg_m2: Matrix3<f64>,
    /// Displaced volume, m³.
    pub volume_m3: f64,
    /// Centre of buoyancy in the body frame, m.
    pub cob_m: Vector3<f64>,
    /// Hydrodynamic shape (added mass, drag); `None` = no added mass, no drag for this piece.
    pub cylinder: Option<Cylinder>,
}

/// One joint and the body it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    pub name: String,
    pub kind: JointKind,
    /// Parent joint index (must be < this joint's index); `None` = the base (fixed to the vehicle).
    pub parent: Option<usize>,
    /// Pose of this joint's frame in the parent's body frame (or the base frame) at q = 0.
    pub origin: Isometry3<f64>,
    /// Pieces rigid with this joint's body frame `B = origin * Rz(q)` (or `* Tz(q)`); merged by `Model::new`.
    pub bodies: Vec<BodySpec>,
    /// Viscous friction, N·m·s/rad (N·s/m).
    pub friction_viscous: f64,
    /// Coulomb friction, N·m (N).
    pub friction_coulomb: f64,
    /// Coulomb smoothing: the term is `Fc * tanh(qd / v_s)`, rad/s (m/s). Must be > 0 when Fc > 0.
    pub friction_smoothing_velocity: f64,
    /// Reflected rotor inertia added to M's diagonal, kg·m² (kg).
    pub armature_kg_m2: f64,
}

/// Water properties and the hydrodynamic coefficients of the cylinder model.
///
/// Drag on a cylinder (radius r, length L, axis a) moving at velocity v relative to the water:
/// - normal (quadratic), per strip of length `ds = L / DRAG_STRIPS` at the strip's midpoint:
///   `dF = -½ ρ Cd_n (2 r ds) |v_n| v_n`, with `v_n` the velocity component normal to the axis;
/// - axial (quadratic), once per cylinder (the axial velocity is uniform along the axis):
///   `F = -½ ρ Cd_a (π r²) |v_a| v_a`, applied at the centre;
/// - linear (skin friction / low-speed), per strip: `dF = -c_lin · ds · v` (the full relative
///   velocity of the strip), `c_lin = linear_drag_n_s_per_m2` in N·s/m² (force per metre of
///   cylinder per m/s).
///
/// Added mass per cylinder (strip theory, Newman, Marine Hydrodynamics §4.13): transverse
/// `m_n = Ca ρ π r² L`; axial `m_a = ½ ρ (4/3) π r³` (end effect approximated as the added mass of
/// a sphere of the same radius, independent of Ca); rotation about the two transverse axes through
/// the centre `I_t = m_n L² / 12`; none about the cylinder's own axis. It is folded into the body's
/// spatial inertia (a 6 x 6 body-fixed inertia), so it enters M, the velocity products and the
/// response to base acceleration, but not the weight.
#[derive(Debug, Clone, PartialEq)]
pub struct WaterParams {
    pub density_kg_m3: f64,
    /// Quadratic drag coefficient across the cylinder axis (≈ 1.0-1.2 for a circular cylinder).
    pub drag_coefficient_normal: f64,
    /// Quadratic drag coefficient along the axis, on the end area π r² (≈ 0.8-1.0).
    pub drag_coefficient_axial: f64,
    /// Linear drag per metre of cylinder length, N·s/m² (see above).
    pub linear_drag_n_s_per_m2: f64,
    /// Transverse added-mass coefficient Ca (1.0 for a circular cylinder).
    pub added_mass_coefficient: f64,
}

impl WaterParams {
    /// Fresh water, Cd_n = 1.1, Cd_a = 0.9, no linear drag, Ca = 1.
    pub fn fresh() -> Self {
        Self {
            density_kg_m3: 1000.0,
            drag_coefficient_normal: 1.1,
            drag_coefficient_axial: 0.9,
            linear_drag_n_s_per_m2: 0.0,
            added_mass_coefficient: 1.0,
        }
    }
}

/// Everything that defines an arm model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelParams {
    pub joints: Vec<JointSpec>,
    /// Joint whose body carries the tool.
    pub tool_parent: usize,
    /// Tool frame in that joint's body frame.
    pub tool_offset: Isometry3<f64>,
    pub water: WaterParams,
    /// Gravity in the base frame with the vehicle level, m/s² (e.g. (0, 0, 9.81) for a
    /// base z axis pointing down, or (0, 0, -9.81) for z up).
    pub gravity_base_default: Vector3<f64>,
}

/// Which physical terms a computation includes. Inertia (rigid + armature) and the rigid
/// velocity products are always included.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Terms {
    pub gravity: bool,
    pub buoyancy: bool,
    pub added_mass: bool,
    pub drag: bool,
    pub friction: bool,
}

impl Terms {
    /// Every term.
    pub const fn all() -> Self {
        Self {
            gravity: true,
            buoyancy: true,
            added_mass: true,
            drag: true,
            friction: true,
        }
    }
    /// Rigid body in air: gravity only (no hydrodynamics, no friction).
    pub const fn rigid() -> Self {
        Self {
            gravity: true,
            buoyancy: false,
            added_mass: false,
            drag: false,
            friction: false,
        }
    }
    /// No hydrodynamics (CLI `--no-hydro`): gravity and friction.
    pub const fn dry() -> Self {
        Self {
            gravity: true,
            buoyancy: false,
            added_mass: false,
            drag: false,
            friction: true,
        }
    }
    /// Nothing but inertia and velocity products.
    pub const fn none() -> Self {
        Self {
            gravity: false,
            buoyancy: false,
            added_mass: false,
            drag: false,
            friction: false,
        }
    }
}

/// Motion of the base (the vehicle frame the arm is mounted in), everything in the BASE frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseMotion {
    /// Angular velocity of the base, rad/s.
    pub omega: Vector3<f64>,
    /// Angular acceleration of the base, rad/s².
    pub domega: Vector3<f64>,
    /// Velocity of the base origin (relative to the earth), m/s: enters the drag only.
    pub linear_velocity: Vector3<f64>,
    /// Classical acceleration of the base origin WITHOUT gravity, m/s².
    pub linear_acceleration: Vector3<f64>,
    /// Gravity vector in the base frame (from the vehicle attitude), m/s².
    pub gravity: Vector3<f64>,
    /// Water current (relative to the earth) in the base frame, m/s.
    pub water_velocity: Vector3<f64>,
}

impl BaseMotion {
    /// A base at rest in still water, with this gravity (base frame).
    pub fn fixed(gravity: Vector3<f64>) -> Self {
        Self {
            omega: Vector3::zeros(),
            domega: Vector3::zeros(),
            linear_velocity: Vector3::zeros(),
            linear_acceleration: Vector3::zeros(),
            gravity,
            water_velocity: Vector3::zeros(),
        }
    }
}

/// Joint limits for the URDF writer: position (rad or m), velocity (rad/s or m/s), effort (N·m or N).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimit {
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
    pub effort: f64,
}

/// A wrench, force then moment, as a 6-vector (N, N·m).
pub type Wrench = Vector6<f64>;
/// A twist, linear then angular, as a 6-vector (m/s, rad/s).
pub type Twist = Vector6<f64>;

/// Errors from building or evaluating a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("model has {0} joints; it needs between 1 and {MAX_DOF}")]
    DofCount(usize),
    #[error("joint {joint} ({name}): parent {parent} must be a joint listed before it")]
    ParentOrder {
        joint: usize,
        name: String,
        parent: usize,
    },
    #[error("tool_parent {0} is not a joint index")]
    ToolParent(usize),
    #[error("{field}: value {value} is not finite")]
    NotFinite { field: String, value: f64 },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{what}: expected length {expected}, got {got}")]
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("mass matrix is not positive definite (pivot {pivot} = {value})")]
    NotPositiveDefinite { pivot: usize, value: f64 },
}
