//! The force estimate's tare.

use nalgebra::Vector3;

/// The estimate's offset in free motion (the model's error at this pose, a sensor's bias),
/// tracked through a first-order low-pass and subtracted; kept where it is while the law has a
/// force target or a contact is expected
/// ([`Setpoint::tracks_tare`](crate::control::Setpoint::tracks_tare)), so a
/// contact force is not tared away. Both laws that report an estimate use it, so their
/// estimates compare.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ForceTare {
    offset: Vector3<f64>,
}

impl ForceTare {
    /// The default time constant, s.
    pub const TIME_S: f64 = 0.2;

    /// `f` less the offset, the offset first tracked toward `f` over `dt_s` with time
    /// constant `time_s` when `track` (no tracking with a zero or negative time constant).
    pub fn apply(&mut self, f: Vector3<f64>, track: bool, time_s: f64, dt_s: f64) -> Vector3<f64> {
        if track && dt_s > 0.0 && time_s > 0.0 && f.iter().all(|x| x.is_finite()) {
            let a = dt_s / (time_s + dt_s);
            self.offset += (f - self.offset) * a;
        }
        f - self.offset
    }
    pub fn reset(&mut self) {
        self.offset = Vector3::zeros();
    }
}
