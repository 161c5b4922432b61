//! Objects the jaws can pick up: a cylinder or a box resting in the world until the jaws close
//! on it, then carried while the grip holds it, slipping when it does not, dropped once it has
//! slipped out of the fingers.
//!
//! An object between the fingers (the tool point within `capture_radius_m` of its centre while
//! the jaws are open wider than it) stops the jaws at its width: a stiff one-sided spring whose
//! force is the grip force `N`. Held, it rides with the tool point, and the fingers must give it
//! the force that moves it with the tool,
//! `F = (m + m_a) a_tool − (m − ρV) g ẑ − F_drag`, world frame (NED, z down),
//! with `m_a = C_a ρ V` its added mass and `F_drag = −½ ρ C_d A |v| v` against the water. Two
//! finger pads hold at most `2 μ N`: beyond, the object slides relative to the fingers under the
//! excess, and once it has slid `grip_depth_m` it is out of the jaws (dropped). The force on the
//! tool is `−F` (held) or the friction's `2 μ N` against the slide; until it is lifted 2 mm off
//! where it rested, its support carries its weight. Opening the jaws wider than the object lets
//! go of it where it is (released). The truth (held, slipping, dropped,
//! released) is kept per object with the time of each change.

use nalgebra::Vector3;

use mavarm::model::STANDARD_GRAVITY_M_S2;

/// An object lifted this far off where it rested is off its support, m.
const SUPPORT_M: f64 = 0.002;

/// An object's shape, m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Held across its diameter.
    Cylinder { radius_m: f64, length_m: f64 },
    /// Held across `size_m[1]`.
    Box { size_m: [f64; 3] },
}

impl Shape {
    pub fn volume_m3(&self) -> f64 {
        match *self {
            Shape::Cylinder { radius_m, length_m } => {
                std::f64::consts::PI * radius_m.powi(2) * length_m
            }
            Shape::Box { size_m } => size_m[0] * size_m[1] * size_m[2],
        }
    }
    /// The width the jaws close on, m.
    pub fn width_m(&self) -> f64 {
        match *self {
            Shape::Cylinder { radius_m, .. } => 2.0 * radius_m,
            Shape::Box { size_m } => size_m[1],
        }
    }
    /// The area it shows the water (the largest face), m².
    fn area_m2(&self) -> f64 {
        match *self {
            Shape::Cylinder { radius_m, length_m } => 2.0 * radius_m * length_m,
            Shape::Box { size_m } => {
                let [a, b, c] = size_m;
                (a * b).max(b * c).max(a * c)
            }
        }
    }
}

/// One object of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectSpec {
    pub name: String,
    pub shape: Shape,
    pub mass_kg: f64,
    pub volume_m3: f64,
    /// Between the finger pads and the object.
    pub friction_coefficient: f64,
    /// Where it rests, world (NED) frame, m.
    pub position_world_m: Vector3<f64>,
    /// How far it may slide in the fingers before it is out of them, m.
    pub grip_depth_m: f64,
    /// The tool point this close to its centre has it between the fingers, m.
    pub capture_radius_m: f64,
    pub drag_coefficient: f64,
    pub added_mass_coefficient: f64,
    pub water_density_kg_m3: f64,
    /// The contact's stiffness and damping between the fingers, N/m, N·s/m.
    pub stiffness_n_per_m: f64,
    pub damping_n_s_per_m: f64,
}

impl ObjectSpec {
    /// Its weight less its buoyancy, N (positive: it sinks).
    pub fn net_weight_n(&self) -> f64 {
        (self.mass_kg - self.water_density_kg_m3 * self.volume_m3) * STANDARD_GRAVITY_M_S2
    }
}

/// What an object is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectPhase {
    Resting,
    Held,
    Slipping,
    Dropped,
    Released,
}

/// A change of an object's phase, at `t_s`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ObjectEvent {
    pub t_s: f64,
    pub object: String,
    pub phase: ObjectPhase,
    /// How far it had slid in the fingers, m.
    pub slip_m: f64,
}

#[derive(Debug, Clone)]
struct ObjectState {
    phase: ObjectPhase,
    /// Between the fingers (they stop at its width).
    between: bool,
    p_world: Vector3<f64>,
    /// Where it sits relative to the tool point (world axes) while in the jaws, m.
    offset_world: Vector3<f64>,
    slip_m: f64,
    slip_v: Vector3<f64>,
    /// Where it rested last (its support carries its weight until it is lifted off).
    rest_world: Vector3<f64>,
}

/// The scenario's objects and their truth.
#[derive(Debug, Clone, Default)]
pub struct Objects {
    specs: Vec<ObjectSpec>,
    state: Vec<ObjectState>,
    events: Vec<ObjectEvent>,
    /// The grip force of the last jaw step, N.
    grip_n: f64,
    last_v_tool: Option<Vector3<f64>>,
    a_tool: Vector3<f64>,
    /// The force the objects put on the tool point, world frame, N.
    force_on_tool_world: Vector3<f64>,
}

/// The tool as the objects see it: where it is and how it moves (world frame).
#[derive(Debug, Clone, Copy)]
pub struct ToolMotion {
    pub p_world: Vector3<f64>,
    pub v_world: Vector3<f64>,
    pub water_world_m_s: Vector3<f64>,
}

impl Objects {
    pub fn new(specs: Vec<ObjectSpec>) -> Self {
        let state = specs
            .iter()
            .map(|s| ObjectState {
                phase: ObjectPhase::Resting,
                between: false,
                p_world: s.position_world_m,
                offset_world: Vector3::zeros(),
                slip_m: 0.0,
                slip_v: Vector3::zeros(),
                rest_world: s.position_world_m,
            })
            .collect();
        Self {
            specs,
            state,
            ..Self::default()
        }
    }

    pub fn is_empty(&self) -> bool {
        self.specs.is_empty()
    }

    /// Every change of phase so far.
    pub fn events(&self) -> &[ObjectEvent] {
        &self.events
    }

    /// Each object's phase and position now.
    pub fn phases(&self) -> impl Iterator<Item = (&str, ObjectPhase, Vector3<f64>)> {
        self.specs
            .iter()
            .zip(&self.state)
            .map(|(s, st)| (s.name.as_str(), st.phase, st.p_world))
    }

    /// The width the jaws stop at, the object's contact stiffness and damping, if one is
    /// between the fingers.
    pub fn jaw_stop(&self) -> Option<(f64, f64, f64)> {
        self.specs
            .iter()
            .zip(&self.state)
            .find(|(_, st)| st.between)
            .map(|(s, _)| (s.shape.width_m(), s.stiffness_n_per_m, s.damping_n_s_per_m))
    }

    /// The grip force of this step (the fingers' push on the object), N.
    pub fn set_grip_force(&mut self, n: f64) {
        self.grip_n = n.max(0.0);
    }

    /// The force the objects put on the tool point last step, world frame, N.
    pub fn force_on_tool_world(&self) -> Vector3<f64> {
        self.force_on_tool_world
    }

    /// One step of `dt` at `t_s`: who is between the fingers, held, slipping or out.
    pub fn step(&mut self, t_s: f64, dt: f64, tool: &ToolMotion, jaw_opening_m: f64) {
        if let Some(v0) = self.last_v_tool {
            let a = (tool.v_world - v0) / dt;
            // low-passed at about 20 Hz: the difference of a 2 kHz velocity is noisy
            let k = 1.0 - (-std::f64::consts::TAU * 20.0 * dt).exp();
            self.a_tool += k * (a - self.a_tool);
        }
        self.last_v_tool = Some(tool.v_world);
        self.force_on_tool_world = Vector3::zeros();
        for i in 0..self.specs.len() {
            self.step_one(i, t_s, dt, tool, jaw_opening_m);
        }
    }

    fn step_one(&mut self, i: usize, t_s: f64, dt: f64, tool: &ToolMotion, opening: f64) {
        let s = &self.specs[i];
        let width = s.shape.width_m();
        let st = &mut self.state[i];
        let before = st.phase;
        match st.phase {
            ObjectPhase::Resting | ObjectPhase::Released => {
                let near = (tool.p_world - st.p_world).norm() <= s.capture_radius_m;
                if near && opening > width {
                    st.between = true;
                } else if !near {
                    st.between = false;
                }
                if st.between && self.grip_n > 0.0 && opening <= width + 1e-4 {
                    st.phase = ObjectPhase::Held;
                    st.offset_world = st.p_world - tool.p_world;
                    st.slip_m = 0.0;
                    st.slip_v = Vector3::zeros();
                }
            }
            ObjectPhase::Held | ObjectPhase::Slipping => {
                if opening > width + 5e-4 {
                    st.phase = ObjectPhase::Released;
                    st.between = false;
                    st.rest_world = st.p_world;
                } else {
                    let f = Self::carry(s, st, &self.a_tool, tool, self.grip_n, dt);
                    self.force_on_tool_world += f;
                    st.p_world = tool.p_world + st.offset_world;
                    if st.slip_m > s.grip_depth_m {
                        st.phase = ObjectPhase::Dropped;
                        st.between = false;
                    }
                }
            }
            ObjectPhase::Dropped => {}
        }
        if st.phase != before {
            self.events.push(ObjectEvent {
                t_s,
                object: s.name.clone(),
                phase: st.phase,
                slip_m: st.slip_m,
            });
        }
    }

    /// The force the fingers need to carry the object with the tool, what they can give, the
    /// slide when they cannot; the force on the tool (world frame).
    fn carry(
        s: &ObjectSpec,
        st: &mut ObjectState,
        a_tool: &Vector3<f64>,
        tool: &ToolMotion,
        grip_n: f64,
        dt: f64,
    ) -> Vector3<f64> {
        let rho = s.water_density_kg_m3;
        let m_eff = s.mass_kg + s.added_mass_coefficient * rho * s.volume_m3;
        let v_rel = tool.v_world + st.slip_v - tool.water_world_m_s;
        let drag = -0.5 * rho * s.drag_coefficient * s.shape.area_m2() * v_rel.norm() * v_rel;
        // its support carries its weight until it is lifted off it (NED: up is -z)
        let lifted = st.p_world.z < st.rest_world.z - SUPPORT_M;
        let weight = Vector3::new(0.0, 0.0, if lifted { s.net_weight_n() } else { 0.0 });
        // what the fingers must give for the object to move with the tool
        let need = m_eff * a_tool - weight - drag;
        let capacity = 2.0 * s.friction_coefficient * grip_n;
        if need.norm() <= capacity && st.slip_v.norm() < 1e-4 {
            st.slip_v = Vector3::zeros();
            st.phase = ObjectPhase::Held;
            return -need;
        }
        // sliding: the friction at its capacity, against the slide (or against the need
        // when it starts)
        let dir = if st.slip_v.norm() > 1e-9 {
            -st.slip_v.normalize()
        } else {
            need.normalize()
        };
        let friction = capacity * dir;
        let a_rel = (friction - need) / m_eff;
        let v1 = st.slip_v + a_rel * dt;
        // the slide stops when the friction would reverse it
        st.slip_v = if v1.dot(&st.slip_v) < 0.0 {
            Vector3::zeros()
        } else {
            v1
        };
        let step = st.slip_v * dt;
        st.offset_world += step;
        st.slip_m += step.norm();
        st.phase = ObjectPhase::Slipping;
        -friction
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cylinder(mass_kg: f64) -> ObjectSpec {
        let shape = Shape::Cylinder {
            radius_m: 0.004,
            length_m: 0.08,
        };
        ObjectSpec {
            name: "sample".into(),
            shape,
            mass_kg,
            volume_m3: shape.volume_m3(),
            friction_coefficient: 0.5,
            position_world_m: Vector3::new(0.5, 0.0, 0.1),
            grip_depth_m: 0.01,
            capture_radius_m: 0.02,
            drag_coefficient: 1.0,
            added_mass_coefficient: 1.0,
            water_density_kg_m3: 1025.0,
            stiffness_n_per_m: 2.0e4,
            damping_n_s_per_m: 50.0,
        }
    }

    fn still_at(p: Vector3<f64>) -> ToolMotion {
        ToolMotion {
            p_world: p,
            v_world: Vector3::zeros(),
            water_world_m_s: Vector3::zeros(),
        }
    }

    /// Close on the object, squeeze with `grip_n`, lift it 30 mm (up: -z), hold still.
    fn grab(mass_kg: f64, grip_n: f64) -> Objects {
        let mut o = Objects::new(vec![cylinder(mass_kg)]);
        let tool = still_at(Vector3::new(0.505, 0.0, 0.1));
        o.step(0.0, 5e-4, &tool, 0.012);
        assert!(o.jaw_stop().is_some(), "between the fingers");
        for k in 1..4000 {
            o.set_grip_force(grip_n);
            let up = (k as f64 * 1e-5).min(0.03);
            let tool = still_at(Vector3::new(0.505, 0.0, 0.1 - up));
            o.step(k as f64 * 5e-4, 5e-4, &tool, 0.008);
            if k == 100 {
                // still on its support, which carries its weight
                assert_eq!(o.force_on_tool_world(), Vector3::zeros());
                assert_eq!(o.phases().next().unwrap().1, ObjectPhase::Held);
            }
        }
        o
    }

    #[test]
    fn a_light_object_is_held_and_pulls_the_tool_down_by_its_net_weight() {
        let o = grab(0.2, 10.0);
        let (_, phase, _) = o.phases().next().unwrap();
        assert_eq!(phase, ObjectPhase::Held);
        let w = cylinder(0.2).net_weight_n();
        assert!((o.force_on_tool_world().z - w).abs() < 1e-6 * w.abs().max(1.0));
        assert_eq!(o.events().len(), 1);
    }

    #[test]
    fn a_heavy_object_slips_out_and_drops() {
        // 3 kg: 29 N of net weight against 2 x 0.5 x 10 N of friction
        let o = grab(3.0, 10.0);
        // it slides down the fingers as they rise (its ledge under it), then out of them
        let phases: Vec<_> = o.events().iter().map(|e| e.phase).collect();
        assert_eq!(phases[..2], [ObjectPhase::Held, ObjectPhase::Slipping]);
        assert_eq!(phases.last(), Some(&ObjectPhase::Dropped), "{phases:?}");
        let drop = o.events().last().unwrap();
        assert!(drop.slip_m > 0.01);
        assert!(o.jaw_stop().is_none(), "the jaws close on through");
    }

    #[test]
    fn opening_the_jaws_releases_it_and_far_away_it_is_not_caught() {
        let mut o = grab(0.2, 10.0);
        let tool = still_at(Vector3::new(0.505, 0.0, 0.07));
        o.set_grip_force(0.0);
        o.step(2.0, 5e-4, &tool, 0.012);
        assert_eq!(o.phases().next().unwrap().1, ObjectPhase::Released);
        let mut far = Objects::new(vec![cylinder(0.2)]);
        far.step(0.0, 5e-4, &still_at(Vector3::new(0.6, 0.0, 0.1)), 0.012);
        assert!(far.jaw_stop().is_none());
    }
}
