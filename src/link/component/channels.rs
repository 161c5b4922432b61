//! The component's and the runtime's ends of what they share: the request queue (bounded, so
//! that a flood of commands cannot grow memory), the reports back, and the snapshots
//! (telemetry, parameters, vehicle motion, the arm bus's trouble) in watch channels, which
//! neither side waits on.

use tokio::sync::{mpsc, watch};

use crate::link::params::ParamValues;
use crate::link::vehicle::VehicleMotion;
use crate::task::Telemetry;
use crate::task::{Report, Request};

/// The component's ends of the channels to the runtime.
pub struct ComponentSide {
    pub requests: mpsc::Sender<Request>,
    pub reports: mpsc::Receiver<Report>,
    pub telemetry: watch::Receiver<Telemetry>,
    pub params: watch::Sender<ParamValues>,
    pub vehicle: watch::Sender<VehicleMotion>,
    /// Why the arm's bus cannot be opened (`None`: open, or not tried yet).
    pub bus: watch::Receiver<Option<String>>,
}

/// The runtime's ends: read `requests` with `try_recv` each cycle, send `reports` for long
/// requests, publish `telemetry` with `send_replace`, read `params` with `borrow`.
pub struct RuntimeSide {
    pub requests: mpsc::Receiver<Request>,
    pub reports: mpsc::Sender<Report>,
    pub telemetry: watch::Sender<Telemetry>,
    pub params: watch::Receiver<ParamValues>,
    /// The vehicle's motion from the autopilot's streams (see [`ComponentConfig::autopilot`]).
    pub vehicle: watch::Receiver<VehicleMotion>,
    /// Why the arm's bus cannot be opened, e.g. "arm bus /dev/ttyUSB0: No such file or
    /// directory; retrying every 1 s" (`None` once it is open): told to the ground station.
    pub bus: watch::Sender<Option<String>>,
}

/// Make the channels between the component and the runtime.
pub fn channels(queue: usize) -> (ComponentSide, RuntimeSide) {
    let (rq_tx, rq_rx) = mpsc::channel(queue.max(1));
    let (rp_tx, rp_rx) = mpsc::channel(256);
    let (t_tx, t_rx) = watch::channel(Telemetry::default());
    let (p_tx, p_rx) = watch::channel(ParamValues::default());
    let (v_tx, v_rx) = watch::channel(VehicleMotion::default());
    let (b_tx, b_rx) = watch::channel(None);
    (
        ComponentSide {
            requests: rq_tx,
            reports: rp_rx,
            telemetry: t_rx,
            params: p_tx,
            vehicle: v_tx,
            bus: b_rx,
        },
        RuntimeSide {
            requests: rq_rx,
            reports: rp_tx,
            telemetry: t_tx,
            params: p_rx,
            vehicle: v_rx,
            bus: b_tx,
        },
    )
}
