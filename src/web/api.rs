//! The routes: the page's files, `/api/*`, the WebSocket, and BlueOS's and Cockpit's files.
//! An error is JSON `{"error": reason}` with its status: 400 malformed or out of range, 403
//! read-only, 404 unknown, 429 too many commands, 503 the controller busy or gone.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::body::Body;
use axum::extract::{ConnectInfo, Path, Request, State};
use axum::http::{header, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde_json::json;

use super::command::{Command, Rejection};
use super::{blueos, files, state, App};
use crate::link::params::PARAMS;

/// The largest request body taken, bytes.
const MAX_BODY: usize = 16 * 1024;

pub(crate) fn routes(app: Arc<App>) -> Router {
    Router::new()
        .route("/api/state", get(get_state))
        .route("/api/events", get(get_events))
        .route("/api/command", post(post_command))
        .route("/api/params", get(get_params))
        .route("/api/model", get(get_model))
        .route("/api/logs", get(get_logs))
        .route("/api/logs/{name}", get(get_log))
        .route("/ws", get(super::ws::upgrade))
        .route(
            "/register_service",
            get(|| async { Json(blueos::register_service()) }),
        )
        .route(
            "/cockpit_extras.json",
            get(|| async { Json(blueos::cockpit_extras()) }),
        )
        .fallback(get(get_asset))
        .with_state(app)
}

pub(crate) fn error(status: StatusCode, reason: impl Into<String>) -> Response {
    (status, Json(json!({"error": reason.into()}))).into_response()
}

impl IntoResponse for Rejection {
    fn into_response(self) -> Response {
        let status = StatusCode::from_u16(self.status).unwrap_or(StatusCode::BAD_REQUEST);
        error(status, self.reason)
    }
}

impl App {
    pub(crate) fn state_json(&self) -> serde_json::Value {
        let t = *self.side.telemetry.borrow();
        let bus = self.side.bus.borrow().clone();
        let (_, seq) = self.side.reports.feed();
        state::state_json(&t, bus.as_deref(), seq)
    }
}

async fn get_state(State(app): State<Arc<App>>) -> Response {
    Json(app.state_json()).into_response()
}

async fn get_events(State(app): State<Arc<App>>) -> Response {
    let (events, seq) = app.side.reports.feed();
    Json(json!({"events": events, "seq": seq})).into_response()
}

async fn post_command(State(app): State<Arc<App>>, req: Request) -> Response {
    let source = match req.extensions().get::<ConnectInfo<SocketAddr>>() {
        Some(ConnectInfo(a)) => format!("web {a}"),
        None => "web".to_owned(),
    };
    let body = match axum::body::to_bytes(req.into_body(), MAX_BODY).await {
        Ok(b) => b,
        Err(e) => return error(StatusCode::BAD_REQUEST, format!("the body: {e}")),
    };
    let cmd: Command = match serde_json::from_slice(&body) {
        Ok(c) => c,
        Err(e) => return error(StatusCode::BAD_REQUEST, format!("not a command: {e}")),
    };
    match app.command(&cmd, &source).await {
        Ok(answer) => {
            let status = match answer.result {
                "refused" | "denied" => StatusCode::CONFLICT,
                "failed" => StatusCode::UNPROCESSABLE_ENTITY,
                "in_progress" => StatusCode::ACCEPTED,
                _ => StatusCode::OK,
            };
            (status, Json(answer)).into_response()
        }
        Err(r) => r.into_response(),
    }
}

async fn get_params(State(app): State<Arc<App>>) -> Response {
    let values = app.side.params.borrow().clone();
    let rows: Vec<_> = PARAMS
        .iter()
        .map(|p| {
            json!({
                "id": p.id,
                "type": p.ty.as_str(),
                "unit": p.unit,
                "min": p.min,
                "max": p.max,
                "default": p.default,
                "value": values.get(p.id),
                "description": p.description,
            })
        })
        .collect();
    Json(json!({"params": rows})).into_response()
}

async fn get_model(State(app): State<Arc<App>>) -> Response {
    Json(app.site.model.clone()).into_response()
}

async fn get_logs(State(app): State<Arc<App>>) -> Response {
    let Some(dir) = &app.site.log_dir else {
        return Json(json!({"dir": null, "files": []})).into_response();
    };
    match files::list_logs(dir) {
        Ok(list) => Json(json!({"dir": dir, "files": list})).into_response(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            Json(json!({"dir": dir, "files": []})).into_response()
        }
        Err(e) => error(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("{}: {e}", dir.display()),
        ),
    }
}

async fn get_log(State(app): State<Arc<App>>, Path(name): Path<String>) -> Response {
    let Some(path) = app
        .site
        .log_dir
        .as_deref()
        .and_then(|d| files::log_path(d, &name))
    else {
        return error(StatusCode::NOT_FOUND, format!("no log file {name:?}"));
    };
    match tokio::fs::read(&path).await {
        Ok(bytes) => (
            [
                (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
                (
                    header::CONTENT_DISPOSITION,
                    format!("attachment; filename=\"{name}\""),
                ),
            ],
            Body::from(bytes),
        )
            .into_response(),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, format!("{name}: {e}")),
    }
}

async fn get_asset(uri: Uri) -> Response {
    let path = uri.path().trim_start_matches('/');
    match files::asset(path) {
        Some(a) => ([(header::CONTENT_TYPE, a.mime)], a.bytes).into_response(),
        None => error(StatusCode::NOT_FOUND, format!("no page {path:?}")),
    }
}
