//! X-series units: protocol units stay in this module; everything outside the codec is SI.

/// Position ticks per turn.
pub const TICKS_PER_TURN: f64 = 4096.0;
/// The tick that is 0 rad: the centre of the single-turn range.
pub const POSITION_CENTRE: i32 = 2048;
/// One velocity unit, rpm.
pub const VELOCITY_UNIT_RPM: f64 = 0.229;
/// One current unit, A (XM430).
pub const CURRENT_UNIT_A: f64 = 0.00269;
/// One input-voltage unit, V.
pub const VOLTAGE_UNIT_V: f64 = 0.1;

/// Present/Goal Position ticks to rad (2048 = 0 rad; 4096 ticks per turn).
pub fn position_to_rad(ticks: i32) -> f64 {
    (ticks as f64 - POSITION_CENTRE as f64) * core::f64::consts::TAU / TICKS_PER_TURN
}
/// rad to the nearest position tick (saturating).
pub fn rad_to_position(rad: f64) -> i32 {
    let t = (rad * TICKS_PER_TURN / core::f64::consts::TAU).round() + POSITION_CENTRE as f64;
    t.clamp(i32::MIN as f64, i32::MAX as f64) as i32
}
/// Velocity units (0.229 rpm) to rad/s.
pub fn velocity_to_rad_s(units: i32) -> f64 {
    units as f64 * VELOCITY_UNIT_RPM * core::f64::consts::TAU / 60.0
}
/// rad/s to the nearest velocity unit (saturating).
pub fn rad_s_to_velocity(rad_s: f64) -> i32 {
    let u = (rad_s * 60.0 / (core::f64::consts::TAU * VELOCITY_UNIT_RPM)).round();
    u.clamp(i32::MIN as f64, i32::MAX as f64) as i32
}
/// Current units (2.69 mA) to A.
pub fn current_to_a(units: i16) -> f64 {
    units as f64 * CURRENT_UNIT_A
}
/// A to the nearest current unit (saturating).
pub fn a_to_current(a: f64) -> i16 {
    (a / CURRENT_UNIT_A)
        .round()
        .clamp(i16::MIN as f64, i16::MAX as f64) as i16
}
/// Present Input Voltage units (0.1 V) to V.
pub fn voltage_to_v(units: u16) -> f64 {
    units as f64 / 10.0
}
pub fn v_to_voltage(v: f64) -> u16 {
    (v / VOLTAGE_UNIT_V).round().clamp(0.0, u16::MAX as f64) as u16
}

/// Present current, velocity and position, as one SYNC_READ of addresses 126..136 returns them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PresentCvp {
    pub current: i16,
    pub velocity: i32,
    pub position: i32,
}

/// Bytes of [`PresentCvp`] on the wire.
pub const PRESENT_CVP_LEN: u16 = 10;

impl PresentCvp {
    pub fn parse(data: &[u8]) -> Option<Self> {
        if data.len() != PRESENT_CVP_LEN as usize {
            return None;
        }
        Some(Self {
            current: i16::from_le_bytes([data[0], data[1]]),
            velocity: i32::from_le_bytes([data[2], data[3], data[4], data[5]]),
            position: i32::from_le_bytes([data[6], data[7], data[8], data[9]]),
        })
    }
    pub fn to_bytes(self) -> [u8; 10] {
        let mut b = [0u8; 10];
        b[0..2].copy_from_slice(&self.current.to_le_bytes());
        b[2..6].copy_from_slice(&self.velocity.to_le_bytes());
        b[6..10].copy_from_slice(&self.position.to_le_bytes());
        b
    }
}
