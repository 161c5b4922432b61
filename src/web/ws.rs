//! `GET /ws`: the state pushed to each client at [`PUSH_HZ`], from the telemetry snapshot
//! (the cycle never waits on a client). A client's frames are not queued: a tick missed while
//! a send is slow is dropped, and a client whose send takes longer than [`SEND_TIMEOUT`] is
//! disconnected. At most `[web].max_clients` at once.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;

use super::api::error;
use super::App;

/// Pushes a second to each client.
pub const PUSH_HZ: f64 = 25.0;
/// The longest a frame may take to go out before the client is dropped.
const SEND_TIMEOUT: Duration = Duration::from_secs(1);

pub(crate) async fn upgrade(State(app): State<Arc<App>>, ws: WebSocketUpgrade) -> Response {
    let n = app.clients.fetch_add(1, Ordering::SeqCst);
    if n >= app.cfg.max_clients {
        app.clients.fetch_sub(1, Ordering::SeqCst);
        return error(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("{n} clients already (web.max_clients)"),
        );
    }
    ws.on_upgrade(move |socket| async move {
        push(&app, socket).await;
        app.clients.fetch_sub(1, Ordering::SeqCst);
    })
}

async fn push(app: &App, mut socket: WebSocket) {
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / PUSH_HZ));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        tokio::select! {
            _ = tick.tick() => {
                let text = app.state_json().to_string();
                match tokio::time::timeout(SEND_TIMEOUT, socket.send(Message::Text(text.into()))).await {
                    Ok(Ok(())) => {}
                    Ok(Err(_)) => return,
                    Err(_) => {
                        log::info!("web: a WebSocket client too slow for {SEND_TIMEOUT:?}: dropped");
                        return;
                    }
                }
            }
            msg = socket.recv() => match msg {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => return,
                Some(Ok(_)) => {}
            },
        }
    }
}
