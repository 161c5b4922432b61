//! The operator's page and its API, served by `mavarm run` on the program's tokio runtime,
//! off the control thread (`[web]` in the configuration).
//!
//! The page reaches the arm as the MAVLink component does: a command becomes a
//! [`crate::task::Request`] judged by the state machine's one guard ([`crate::task::refusal`])
//! and sent on the same bounded queue to the cycle, which answers with [`crate::task::Report`]s;
//! the state it shows is the cycle's [`crate::task::Telemetry`] snapshot (a watch channel,
//! never waited on by the cycle). Every URL is relative, so the page works behind BlueOS's
//! proxy at `/extensionv2/<name>/`.
//!
//! - `api`: the routes (state, commands, parameters, model, logs) and their errors;
//! - `command`: the page's commands into intents, the rate limit, the acknowledgement;
//! - `reports`: the cycle's reports for the page's tickets, the event feed;
//! - `state`: the telemetry snapshot as JSON, faults in words;
//! - `ws`: the state pushed at 25 Hz to each WebSocket client, frames dropped for a slow one;
//! - `blueos`: `/register_service` and Cockpit's extras;
//! - `files`: the embedded page and the logs' downloads;
//! - `model`: the kinematic chain and the link cylinders for the 3D view.

mod api;
mod blueos;
mod command;
mod files;
mod model;
mod reports;
mod state;
mod ws;

#[cfg(test)]
mod tests;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, AtomicUsize};
use std::sync::{Arc, Mutex};

use tokio::sync::{mpsc, watch};

use crate::config::web::WebConfig;
use crate::link::params::ParamValues;
use crate::task::{Request, Telemetry};

pub use model::model_json;
pub use reports::{forward_reports, Reports, WEB_TICKETS};

/// What the page reads and sends: the handles the MAVLink component has too.
#[derive(Clone)]
pub struct WebSide {
    /// The cycle's request queue (shared with the MAVLink component).
    pub requests: mpsc::Sender<Request>,
    /// The cycle's reports for the page's tickets ([`forward_reports`] sorts them out).
    pub reports: Reports,
    pub telemetry: watch::Receiver<Telemetry>,
    pub params: watch::Receiver<ParamValues>,
    /// Why the arm's bus cannot be opened (`None`: open).
    pub bus: watch::Receiver<Option<String>>,
}

/// What the site serves beside the live state.
#[derive(Debug, Clone, Default)]
pub struct Site {
    /// `GET /api/model` (see [`model_json`]).
    pub model: serde_json::Value,
    /// `[runtime].log_dir`: the files `GET /api/logs` lists.
    pub log_dir: Option<PathBuf>,
}

/// Why the page cannot be served.
#[derive(Debug, thiserror::Error)]
pub enum WebError {
    #[error("web.listen {address}: {source}")]
    Bind {
        address: SocketAddr,
        #[source]
        source: std::io::Error,
    },
}

/// The server's shared state.
pub(crate) struct App {
    pub(crate) cfg: WebConfig,
    pub(crate) side: WebSide,
    pub(crate) site: Site,
    pub(crate) next_ticket: AtomicU64,
    pub(crate) bucket: Mutex<command::Bucket>,
    pub(crate) clients: AtomicUsize,
}

/// A running server: its address; it stops when `stop` turns true.
pub struct Running {
    pub address: SocketAddr,
    pub task: tokio::task::JoinHandle<()>,
}

/// The router of the page and its API over `side` (for the server and the tests).
pub fn router(cfg: WebConfig, side: WebSide, site: Site) -> axum::Router {
    let bucket = command::Bucket::new(cfg.max_commands_per_s);
    let app = Arc::new(App {
        cfg,
        side,
        site,
        next_ticket: AtomicU64::new(WEB_TICKETS),
        bucket: Mutex::new(bucket),
        clients: AtomicUsize::new(0),
    });
    api::routes(app)
}

/// Serve the page on `address` until `stop` turns true.
pub async fn serve(
    address: SocketAddr,
    cfg: WebConfig,
    side: WebSide,
    site: Site,
    mut stop: watch::Receiver<bool>,
) -> Result<Running, WebError> {
    let listener = tokio::net::TcpListener::bind(address)
        .await
        .map_err(|source| WebError::Bind { address, source })?;
    let address = listener
        .local_addr()
        .map_err(|source| WebError::Bind { address, source })?;
    let app = router(cfg, side, site).into_make_service_with_connect_info::<SocketAddr>();
    let task = tokio::spawn(async move {
        let shutdown = async move {
            while !*stop.borrow() {
                if stop.changed().await.is_err() {
                    break;
                }
            }
        };
        if let Err(e) = axum::serve(listener, app)
            .with_graceful_shutdown(shutdown)
            .await
        {
            log::error!("web: {e}");
        }
    });
    Ok(Running { address, task })
}
