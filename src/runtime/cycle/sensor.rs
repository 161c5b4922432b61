//! The wrist force/torque sensor seen from the tool: its reading, less a tare taken in free
//! space, moved to the tool point in the base frame, for the laws that use the sensor.

use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector3};

use crate::arm::Wrench;
use crate::control::ToolWrench;
use crate::joints::JointVec;

/// The wrist force/torque sensor's reading turned into the wrench at the tool point: the tool
/// pose at the measured joints (the cycle's model, [`Cycle::with_model`]), the sensor's frame
/// in the tool frame, and the tare (a reading in free space, taken on the first reading and on
/// request).
pub struct SensorPath {
    t_tool_sensor: Isometry3<f64>,
    tare: Option<Wrench>,
    tare_next: bool,
    wrench: Option<ToolWrench>,
    logged: u32,
}

impl SensorPath {
    /// The sensor at `t_tool_sensor` (its frame in the tool frame); with `tare_first`, its
    /// first reading is taken as the tare.
    pub fn new(t_tool_sensor: Isometry3<f64>, tare_first: bool) -> Self {
        Self {
            t_tool_sensor,
            tare: None,
            tare_next: tare_first,
            wrench: None,
            logged: 0,
        }
    }

    /// The wrench at the tool point (base frame) from the latest update; `None` without a
    /// fresh reading (none, or older than 50 ms).
    pub fn wrench(&self) -> Option<&ToolWrench> {
        self.wrench.as_ref()
    }

    /// Take the next reading as the tare.
    pub fn tare_next(&mut self) {
        self.tare_next = true;
    }

    /// The reading with the tool at `t_base_tool` (the forward kinematics at the joints `q`,
    /// model order; `None` if it failed), its age judged at `now` (the cycle's clock).
    pub fn update(
        &mut self,
        q: &JointVec,
        t_base_tool: Option<&Isometry3<f64>>,
        reading: Option<&Wrench>,
        now: Instant,
    ) {
        self.wrench = None;
        let Some(r) = reading else { return };
        // a reading older than 50 ms is not used
        if r.stamp
            .is_none_or(|s| now.saturating_duration_since(s) > Duration::from_millis(50))
        {
            return;
        }
        if self.tare_next {
            log::info!(
                "force/torque sensor tared at [{:.2}, {:.2}, {:.2}] N",
                r.force_n[0],
                r.force_n[1],
                r.force_n[2]
            );
            self.tare = Some(*r);
            self.tare_next = false;
        }
        if let Some(pose) = t_base_tool {
            let w = tool_wrench_from_sensor(r, self.tare.as_ref(), pose, &self.t_tool_sensor);
            self.logged = self.logged.wrapping_add(1);
            if self.logged % 200 == 0 {
                log::debug!(
                    "F/T {:?} -> tool {:?} (q {:?})",
                    r.force_n,
                    w.force_n,
                    &q[..]
                );
            }
            self.wrench = Some(w);
        }
    }
}

/// The wrist force/torque sensor's reading (`reading`: the environment's wrench on the tool in
/// the sensor frame, the moment about the sensor origin), less `tare` (a reading taken in free
/// space, same frame), as the wrench at the tool point in the base frame. `t_base_tool`: the
/// tool pose from the forward kinematics at the measured joints; `t_tool_sensor`: the sensor
/// frame in the tool frame (the Bravo 7's wrist flange sits 0.12 m behind the tool point).
pub fn tool_wrench_from_sensor(
    reading: &Wrench,
    tare: Option<&Wrench>,
    t_base_tool: &Isometry3<f64>,
    t_tool_sensor: &Isometry3<f64>,
) -> ToolWrench {
    let (mut f, mut m) = (
        Vector3::from(reading.force_n),
        Vector3::from(reading.torque_nm),
    );
    if let Some(t) = tare {
        f -= Vector3::from(t.force_n);
        m -= Vector3::from(t.torque_nm);
    }
    let t_base_sensor = t_base_tool * t_tool_sensor;
    let f_base = t_base_sensor.rotation * f;
    let m_sensor_base = t_base_sensor.rotation * m;
    // the moment about the tool point: M_tool = M_sensor + (p_sensor - p_tool) x F
    let arm = t_base_sensor.translation.vector - t_base_tool.translation.vector;
    ToolWrench {
        force_n: f_base,
        moment_nm: m_sensor_base + arm.cross(&f_base),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn a_point_force_at_the_tool_has_no_moment_there() {
        let t_base_tool = Isometry3::from_parts(
            Translation3::new(0.5, 0.1, -0.2),
            UnitQuaternion::from_euler_angles(0.3, -1.1, 0.7),
        );
        let t_tool_sensor = Isometry3::translation(-0.12, 0.0, 0.0);
        let f_base = Vector3::new(-10.0, 2.0, 1.0);
        // what the sensor reads for that force applied at the tool point
        let t_bs = t_base_tool * t_tool_sensor;
        let r = t_bs.rotation.inverse();
        let lever = t_base_tool.translation.vector - t_bs.translation.vector;
        let reading = Wrench {
            force_n: (r * f_base).into(),
            torque_nm: (r * lever.cross(&f_base)).into(),
            stamp: None,
        };
        let bias = Wrench {
            force_n: [0.5, -0.2, 0.1],
            torque_nm: [0.01, 0.02, -0.03],
            stamp: None,
        };
        let biased = Wrench {
            force_n: (Vector3::from(reading.force_n) + Vector3::from(bias.force_n)).into(),
            torque_nm: (Vector3::from(reading.torque_nm) + Vector3::from(bias.torque_nm)).into(),
            stamp: None,
        };
        let w = tool_wrench_from_sensor(&biased, Some(&bias), &t_base_tool, &t_tool_sensor);
        assert!((w.force_n - f_base).norm() < 1e-9, "{:?}", w.force_n);
        assert!(w.moment_nm.norm() < 1e-9, "{:?}", w.moment_nm);
    }
}
