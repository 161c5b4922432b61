//! The operator's page ([`crate::web`]) started beside the MAVLink component when `[web]`
//! has a `listen` address: it gets the component's handles (the request queue, the telemetry,
//! the parameters, the bus's trouble), and the cycle's reports are sorted between the two.

use tokio::sync::{mpsc, watch};

use super::{arm_model, ProgramError};
use crate::config::Config;
use crate::link::{ComponentSide, RuntimeSide};
use crate::web::{self, forward_reports, Reports, Site, WebSide};

/// Start the page if configured; `rt`'s reports then go through the sorter. A page that
/// cannot listen is logged and left off.
pub(super) async fn start(
    cfg: &Config,
    component: &ComponentSide,
    rt: &mut RuntimeSide,
    stop: watch::Receiver<bool>,
) -> Result<Option<web::Running>, ProgramError> {
    let Some(address) = cfg
        .web
        .address()
        .map_err(|e| ProgramError::WebConfig(e.message))?
    else {
        return Ok(None);
    };
    let params = arm_model(cfg)?;
    let site = Site {
        model: web::model_json(&params, cfg),
        log_dir: cfg.runtime.log_dir.clone(),
    };
    let (tx, rx) = mpsc::channel(256);
    let to_component = std::mem::replace(&mut rt.reports, tx);
    let reports = Reports::default();
    tokio::spawn(forward_reports(rx, to_component, reports.clone()));
    let side = WebSide {
        requests: component.requests.clone(),
        reports,
        telemetry: component.telemetry.clone(),
        params: component.params.subscribe(),
        bus: component.bus.clone(),
    };
    // the page is the arm's second window, not its controller: a port in use is said, and
    // the arm runs without it
    let running = match web::serve(address, cfg.web.clone(), side, site, stop).await {
        Ok(r) => r,
        Err(e) => {
            log::error!("{e}: the operator's page is off (the arm runs; MAVLink commands it)");
            return Ok(None);
        }
    };
    log::info!(
        "operator's page on http://{}/ ({})",
        running.address,
        if cfg.web.control {
            "control on"
        } else {
            "read-only"
        }
    );
    Ok(Some(running))
}
