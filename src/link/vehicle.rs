//! The vehicle's motion as the autopilot streams it, folded into a snapshot the control cycle
//! reads without waiting.
//!
//! [`VehicleMotion::fold`] is pure: it takes one decoded message and the time it arrived.
//! [`VehicleLink`] is the I/O around it: one MAVLink connection to the vehicle's router, our
//! HEARTBEAT at 1 Hz, the stream requests ArduSub needs (ATTITUDE and HIGHRES_IMU are not sent
//! fast enough, or at all, by default), renewed now and then because ground stations reset rates.

use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::{AsyncConnection, AsyncMavConnection, MavHeader, MessageData};
use nalgebra::{UnitQuaternion, Vector3};
use tokio::sync::watch;

use super::dialect::{self as d, MavMessage};

/// What the controller knows of the vehicle's motion, body frame FRD / world NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleMotion {
    /// Attitude, NED <- body.
    pub q_ned_body: UnitQuaternion<f64>,
    /// Body angular velocity, rad/s, FRD.
    pub omega_body: Vector3<f64>,
    /// Specific force measured by the IMU, m/s², FRD (reads (0, 0, -9.81) at rest, level).
    pub specific_force_body: Option<Vector3<f64>>,
    /// Velocity, m/s, NED (from LOCAL_POSITION_NED).
    pub velocity_ned: Option<Vector3<f64>>,
    /// Position, m, local NED (from LOCAL_POSITION_NED).
    pub position_ned: Option<Vector3<f64>>,
    /// When the attitude last arrived; `None` before the first ATTITUDE.
    pub attitude_stamp: Option<Instant>,
    pub imu_stamp: Option<Instant>,
    /// When LOCAL_POSITION_NED last arrived.
    pub position_stamp: Option<Instant>,
    /// Messages folded in, by kind.
    pub attitude_count: u64,
    pub imu_count: u64,
    /// Which message the attitude and the specific force last came from.
    pub attitude_source: AttitudeSource,
    pub imu_source: ImuSource,
}

/// Where the attitude comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AttitudeSource {
    #[default]
    None,
    /// ATTITUDE (Euler angles; what ArduSub streams by default).
    Euler,
    /// ATTITUDE_QUATERNION.
    Quaternion,
}

/// Where the specific force comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ImuSource {
    #[default]
    None,
    /// HIGHRES_IMU (m/s²), preferred.
    Highres,
    /// SCALED_IMU / SCALED_IMU2 / RAW_IMU in milli-g (ArduPilot's units), used only while no
    /// HIGHRES_IMU has come for [`IMU_FALLBACK_AFTER`].
    MilliG,
}

/// How long HIGHRES_IMU may be missing before the milli-g IMU messages are used instead.
pub const IMU_FALLBACK_AFTER: Duration = Duration::from_millis(500);

impl Default for VehicleMotion {
    fn default() -> Self {
        Self {
            q_ned_body: UnitQuaternion::identity(),
            omega_body: Vector3::zeros(),
            specific_force_body: None,
            velocity_ned: None,
            position_ned: None,
            attitude_stamp: None,
            imu_stamp: None,
            position_stamp: None,
            attitude_count: 0,
            imu_count: 0,
            attitude_source: AttitudeSource::None,
            imu_source: ImuSource::None,
        }
    }
}

impl VehicleMotion {
    /// Fold one message from the autopilot in. Returns true when it changed the snapshot.
    pub fn fold(&mut self, msg: &MavMessage, now: Instant) -> bool {
        match msg {
            MavMessage::ATTITUDE(a) => {
                let (r, p, y) = (a.roll as f64, a.pitch as f64, a.yaw as f64);
                if !(r.is_finite() && p.is_finite() && y.is_finite()) {
                    return false;
                }
                self.q_ned_body = UnitQuaternion::from_euler_angles(r, p, y);
                let w = Vector3::new(a.rollspeed as f64, a.pitchspeed as f64, a.yawspeed as f64);
                if w.iter().all(|v| v.is_finite()) {
                    self.omega_body = w;
                }
                self.attitude_stamp = Some(now);
                self.attitude_count += 1;
                self.attitude_source = AttitudeSource::Euler;
                true
            }
            MavMessage::ATTITUDE_QUATERNION(a) => {
                let q = nalgebra::Quaternion::new(a.q1, a.q2, a.q3, a.q4).cast::<f64>();
                let w = Vector3::new(a.rollspeed, a.pitchspeed, a.yawspeed).cast::<f64>();
                let n = q.norm();
                if !(n.is_finite() && n > 0.5 && n < 1.5) {
                    return false;
                }
                self.q_ned_body = UnitQuaternion::from_quaternion(q);
                if w.iter().all(|v| v.is_finite()) {
                    self.omega_body = w;
                }
                self.attitude_stamp = Some(now);
                self.attitude_count += 1;
                self.attitude_source = AttitudeSource::Quaternion;
                true
            }
            MavMessage::SCALED_IMU(m) => self.fold_milli_g([m.xacc, m.yacc, m.zacc], now),
            MavMessage::SCALED_IMU2(m) => self.fold_milli_g([m.xacc, m.yacc, m.zacc], now),
            MavMessage::RAW_IMU(m) => self.fold_milli_g([m.xacc, m.yacc, m.zacc], now),
            MavMessage::HIGHRES_IMU(m) => {
                let f = Vector3::new(m.xacc as f64, m.yacc as f64, m.zacc as f64);
                if !f.iter().all(|v| v.is_finite()) {
                    return false;
                }
                self.specific_force_body = Some(f);
                self.imu_stamp = Some(now);
                self.imu_count += 1;
                self.imu_source = ImuSource::Highres;
                true
            }
            MavMessage::LOCAL_POSITION_NED(m) => {
                let v = Vector3::new(m.vx as f64, m.vy as f64, m.vz as f64);
                let p = Vector3::new(m.x as f64, m.y as f64, m.z as f64);
                if !(v.iter().chain(p.iter()).all(|x| x.is_finite())) {
                    return false;
                }
                self.velocity_ned = Some(v);
                self.position_ned = Some(p);
                self.position_stamp = Some(now);
                true
            }
            _ => false,
        }
    }

    /// A milli-g accelerometer reading (SCALED_IMU, RAW_IMU as ArduPilot fills it), taken only
    /// while HIGHRES_IMU is missing.
    fn fold_milli_g(&mut self, acc_mg: [i16; 3], now: Instant) -> bool {
        let highres_fresh = self.imu_source == ImuSource::Highres
            && self
                .imu_stamp
                .is_some_and(|t| now.saturating_duration_since(t) < IMU_FALLBACK_AFTER);
        if highres_fresh {
            return false;
        }
        const MILLI_G: f64 = 9.80665e-3;
        self.specific_force_body = Some(Vector3::from(acc_mg.map(|a| f64::from(a) * MILLI_G)));
        self.imu_stamp = Some(now);
        self.imu_count += 1;
        self.imu_source = ImuSource::MilliG;
        true
    }

    /// The motion carried forward to `now`: the position by the velocity over its age, the
    /// attitude by the body rate over its age (each age capped, so that a stalled stream is
    /// not extrapolated far). The autopilot sends the position at a few Hz and the attitude at
    /// tens: a target held still in the world moves in the arm's base frame in steps between
    /// messages, and a step is a velocity spike to the control law; carried forward, it moves
    /// smoothly. Stamps and counts are kept.
    pub fn predicted(&self, now: Instant) -> Self {
        let mut m = *self;
        let age = |t: Option<Instant>, cap: f64| {
            t.map_or(0.0, |t| {
                now.saturating_duration_since(t).as_secs_f64().min(cap)
            })
        };
        if let (Some(p), Some(v)) = (m.position_ned.as_mut(), m.velocity_ned) {
            *p += v * age(self.position_stamp, 0.5);
        }
        let dt = age(self.attitude_stamp, 0.2);
        if dt > 0.0 {
            m.q_ned_body = self.q_ned_body * UnitQuaternion::from_scaled_axis(self.omega_body * dt);
        }
        m
    }

    /// Age of the attitude at `now`; `None` if none has arrived.
    pub fn attitude_age(&self, now: Instant) -> Option<Duration> {
        self.attitude_stamp
            .map(|t| now.saturating_duration_since(t))
    }
}

/// Our identity on the vehicle's MAVLink network.
#[derive(Debug, Clone)]
pub struct LinkIdentity {
    pub system_id: u8,
    pub component_id: u8,
    /// The autopilot to ask for streams.
    pub autopilot_system_id: u8,
    pub autopilot_component_id: u8,
    /// Rates asked of the autopilot, Hz.
    pub attitude_hz: f64,
    pub imu_hz: f64,
    pub position_hz: f64,
}

impl Default for LinkIdentity {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: d::MavComponent::MAV_COMP_ID_USER1 as u8,
            autopilot_system_id: 1,
            autopilot_component_id: 1,
            attitude_hz: 50.0,
            imu_hz: 50.0,
            position_hz: 10.0,
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("MAVLink connection {address}: {source}")]
    Connect {
        address: String,
        #[source]
        source: std::io::Error,
    },
}

/// How often stream requests are renewed.
const RENEW_STREAMS: Duration = Duration::from_secs(10);

/// One MAVLink connection to the vehicle: it keeps a [`VehicleMotion`] up to date in a watch
/// channel and sends our heartbeat.
pub struct VehicleLink {
    conn: Arc<AsyncConnection<MavMessage>>,
    id: LinkIdentity,
}

impl VehicleLink {
    /// Connect to `address` (mavlink crate syntax: `tcpout:127.0.0.1:5777`, `udpout:...`).
    pub async fn connect(address: &str, id: LinkIdentity) -> Result<Self, LinkError> {
        let conn = mavlink::connect_async::<MavMessage>(address)
            .await
            .map_err(|source| LinkError::Connect {
                address: address.to_owned(),
                source,
            })?;
        Ok(Self {
            conn: Arc::from(conn),
            id,
        })
    }

    fn header(&self) -> MavHeader {
        MavHeader {
            system_id: u32::from(self.id.system_id),
            component_id: self.id.component_id,
            sequence: 0,
        }
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(d::HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: d::MavType::MAV_TYPE_GENERIC,
            autopilot: d::MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: d::MavModeFlag::empty(),
            system_status: d::MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn interval_request(&self, msg_id: u32, hz: f64) -> MavMessage {
        MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            target_system: self.id.autopilot_system_id,
            target_component: self.id.autopilot_component_id,
            command: d::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            confirmation: 0,
            param1: msg_id as f32,
            param2: if hz > 0.0 { (1e6 / hz) as f32 } else { -1.0 },
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
        })
    }

    /// Run until `stop` flips to true: receive and fold, heartbeat at 1 Hz, renew the stream
    /// requests every 10 s. Send errors are logged (rate-limited by their 1 Hz cadence) and
    /// the loop goes on; the snapshot's stamps tell the cycle how old the data is.
    pub async fn run(self, tx: watch::Sender<VehicleMotion>, mut stop: watch::Receiver<bool>) {
        let sender = self.conn.clone();
        let header = self.header();
        let requests = [
            self.interval_request(d::ATTITUDE_DATA::ID, self.id.attitude_hz),
            self.interval_request(d::HIGHRES_IMU_DATA::ID, self.id.imu_hz),
            self.interval_request(d::LOCAL_POSITION_NED_DATA::ID, self.id.position_hz),
        ];
        let mut beat = tokio::time::interval(Duration::from_secs(1));
        let mut renew = tokio::time::interval(RENEW_STREAMS);
        loop {
            tokio::select! {
                _ = stop.changed() => {
                    if *stop.borrow() { return; }
                }
                _ = beat.tick() => {
                    if let Err(e) = sender.send(&header, &Self::heartbeat()).await {
                        log::warn!("MAVLink heartbeat not sent: {e}");
                    }
                }
                _ = renew.tick() => {
                    for r in &requests {
                        if let Err(e) = sender.send(&header, r).await {
                            log::warn!("MAVLink stream request not sent: {e}");
                        }
                    }
                }
                got = self.conn.recv() => {
                    match got {
                        Ok((h, msg)) => {
                            if h.system_id == u32::from(self.id.autopilot_system_id)
                                && h.component_id == self.id.autopilot_component_id
                            {
                                let now = Instant::now();
                                tx.send_if_modified(|m| m.fold(&msg, now));
                            }
                        }
                        Err(e) => {
                            log::debug!("MAVLink receive: {e}");
                            tokio::time::sleep(Duration::from_millis(10)).await;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn attitude(r: f32, p: f32, y: f32) -> MavMessage {
        MavMessage::ATTITUDE(d::ATTITUDE_DATA {
            time_boot_ms: 0,
            roll: r,
            pitch: p,
            yaw: y,
            rollspeed: 0.1,
            pitchspeed: -0.2,
            yawspeed: 0.0,
        })
    }

    #[test]
    fn non_finite_values_are_not_folded() {
        let mut m = VehicleMotion::default();
        assert!(!m.fold(&attitude(f32::NAN, 0.0, 0.0), Instant::now()));
        assert!(m.attitude_stamp.is_none());
    }

    #[test]
    fn the_fallbacks_fill_in_for_attitude_and_highres_imu_and_say_so() {
        let t0 = Instant::now();
        let mut m = VehicleMotion::default();
        // a quarter turn of yaw as a quaternion [w, x, y, z]
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert!(m.fold(
            &MavMessage::ATTITUDE_QUATERNION(d::ATTITUDE_QUATERNION_DATA {
                q1: h,
                q4: h,
                yawspeed: 0.3,
                ..Default::default()
            }),
            t0
        ));
        assert_eq!(m.attitude_source, AttitudeSource::Quaternion);
        assert!((m.q_ned_body.euler_angles().2 - std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        assert!((m.omega_body.z - 0.3).abs() < 1e-6);
        // a quaternion far from unit length is not an attitude
        assert!(!m.fold(
            &MavMessage::ATTITUDE_QUATERNION(d::ATTITUDE_QUATERNION_DATA::default()),
            t0
        ));
        // milli-g, while there is no HIGHRES_IMU
        let scaled = MavMessage::SCALED_IMU(d::SCALED_IMU_DATA {
            zacc: -1000,
            ..Default::default()
        });
        assert!(m.fold(&scaled, t0));
        assert_eq!(m.imu_source, ImuSource::MilliG);
        assert!((m.specific_force_body.unwrap().z + 9.80665).abs() < 1e-9);
        // HIGHRES_IMU takes over, and the milli-g messages are ignored while it keeps coming
        let highres = MavMessage::HIGHRES_IMU(d::HIGHRES_IMU_DATA {
            zacc: -9.7,
            ..Default::default()
        });
        assert!(m.fold(&highres, t0));
        assert!(!m.fold(&scaled, t0 + Duration::from_millis(100)));
        assert_eq!(m.imu_source, ImuSource::Highres);
        // ... and used again once it has stopped
        assert!(m.fold(&scaled, t0 + Duration::from_secs(1)));
        assert_eq!(m.imu_source, ImuSource::MilliG);
    }

    #[test]
    fn the_motion_is_carried_forward_by_the_rates_over_its_age_and_no_further_than_the_caps() {
        let t0 = Instant::now();
        let mut m = VehicleMotion::default();
        assert!(m.fold(&attitude(0.0, 0.0, 0.0), t0));
        assert!(m.fold(
            &MavMessage::LOCAL_POSITION_NED(d::LOCAL_POSITION_NED_DATA {
                time_boot_ms: 0,
                x: 1.0,
                y: 2.0,
                z: 5.0,
                vx: 0.2,
                vy: -0.1,
                vz: 0.0,
            }),
            t0
        ));
        let p = m.predicted(t0 + Duration::from_millis(100));
        let pos = p.position_ned.expect("position");
        assert!((pos - Vector3::new(1.02, 1.99, 5.0)).norm() < 1e-6, "{pos}");
        // 0.1 s at (0.1, -0.2, 0) rad/s
        let (r, pi, _) = p.q_ned_body.euler_angles();
        assert!(
            (r - 0.01).abs() < 1e-4 && (pi + 0.02).abs() < 1e-4,
            "{r} {pi}"
        );
        // stamps and counts untouched; a stalled stream is carried 0.5 s (position) at most
        assert_eq!(p.position_stamp, m.position_stamp);
        assert_eq!(p.attitude_count, 1);
        let far = m.predicted(t0 + Duration::from_secs(10));
        let pos = far.position_ned.expect("position");
        assert!((pos - Vector3::new(1.1, 1.95, 5.0)).norm() < 1e-6, "{pos}");
        // nothing to carry without a velocity
        let still = VehicleMotion::default().predicted(t0);
        assert_eq!(still.position_ned, None);
    }
}
