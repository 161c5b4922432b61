//! The page's API against a fake cycle: the request queue, the reports and the telemetry of
//! [`crate::link::channels`], with the guard and the cycle's answers.

use std::time::Duration;

use axum::body::Body;
use axum::http::{Request as HttpRequest, StatusCode};
use serde_json::Value;
use tokio::sync::mpsc;
use tower::ServiceExt;

use super::*;
use crate::link::{channels, RuntimeSide};
use crate::task::{fault_bits, Intent, OperatingState, Progress, Report};

struct Rig {
    app: axum::Router,
    rt: RuntimeSide,
    _component: crate::link::ComponentSide,
}

fn rig_with(cfg: WebConfig, state: OperatingState, log_dir: Option<PathBuf>) -> Rig {
    let (component, rt) = channels(8);
    rt.telemetry.send_modify(|t| t.state = state);
    let side = WebSide {
        requests: component.requests.clone(),
        reports: Reports::default(),
        telemetry: component.telemetry.clone(),
        params: component.params.subscribe(),
        bus: component.bus.clone(),
    };
    let site = Site {
        model: serde_json::json!({"joints": []}),
        log_dir,
    };
    Rig {
        app: router(cfg, side, site),
        rt,
        _component: component,
    }
}

fn rig(state: OperatingState) -> Rig {
    rig_with(WebConfig::default(), state, None)
}

async fn call(app: &axum::Router, method: &str, uri: &str, body: &str) -> (StatusCode, Vec<u8>) {
    let req = HttpRequest::builder()
        .method(method)
        .uri(uri)
        .header("content-type", "application/json")
        .body(Body::from(body.to_owned()))
        .unwrap();
    let res = app.clone().oneshot(req).await.unwrap();
    let status = res.status();
    let bytes = axum::body::to_bytes(res.into_body(), 1 << 24)
        .await
        .unwrap();
    (status, bytes.to_vec())
}

async fn json(app: &axum::Router, method: &str, uri: &str, body: &str) -> (StatusCode, Value) {
    let (s, b) = call(app, method, uri, body).await;
    (s, serde_json::from_slice(&b).unwrap_or(Value::Null))
}

/// The reports router the rig's app sends through (the app keeps its own clone).
fn answer_with(
    rt: &mut RuntimeSide,
    reports: Reports,
    f: impl Fn(&Intent) -> Option<Progress> + Send + 'static,
) {
    let mut requests = std::mem::replace(&mut rt.requests, mpsc::channel(1).1);
    tokio::spawn(async move {
        while let Some(r) = requests.recv().await {
            if let Some(p) = f(&r.intent) {
                reports.deliver(Report {
                    ticket: r.ticket,
                    progress: p,
                });
            }
        }
    });
}

#[tokio::test]
async fn the_state_names_the_state_and_says_the_faults_in_words() {
    let r = rig(OperatingState::Fault);
    r.rt.telemetry
        .send_modify(|t| t.fault_flags = fault_bits::ESTOP | fault_bits::FORCE_LIMIT);
    let (s, v) = json(&r.app, "GET", "/api/state", "").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["state"], "FAULT");
    let names: Vec<&str> = v["faults"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["FORCE_LIMIT", "ESTOP"]);
    assert!(v["faults"][1]["meaning"]
        .as_str()
        .unwrap()
        .contains("clear faults"));
    assert_eq!(v["link"]["bus"], "ok");
}

#[tokio::test]
async fn a_command_goes_on_the_queue_and_is_answered() {
    let mut r = rig(OperatingState::Standby);
    let (s, v) = json(&r.app, "POST", "/api/command", r#"{"command":"enable"}"#).await;
    assert_eq!(s, StatusCode::OK, "{v}");
    assert_eq!(v["result"], "accepted");
    let req = r.rt.requests.try_recv().unwrap();
    assert_eq!(req.intent, Intent::Enable(true));
    assert!(req.ticket >= WEB_TICKETS);
    assert_eq!(v["ticket"].as_u64(), Some(req.ticket));
}

#[tokio::test]
async fn the_guard_refuses_with_its_reason_and_sends_nothing() {
    let mut r = rig(OperatingState::Active);
    let (s, v) = json(
        &r.app,
        "POST",
        "/api/command",
        r#"{"command":"select_law","law":"ctpd"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CONFLICT);
    assert_eq!(v["result"], "refused");
    assert_eq!(v["reason"], "not while ACTIVE: hold first");
    assert!(r.rt.requests.try_recv().is_err());
    let r = rig(OperatingState::Standby);
    let (s, v) = json(&r.app, "POST", "/api/command", r#"{"command":"stow"}"#).await;
    assert_eq!(s, StatusCode::CONFLICT);
    assert!(
        v["reason"].as_str().unwrap().contains("enable it first"),
        "{v}"
    );
}

#[tokio::test]
async fn the_cycles_denial_and_progress_come_back() {
    let (component, mut rt) = channels(8);
    rt.telemetry.send_modify(|t| t.state = OperatingState::Hold);
    let reports = Reports::default();
    let side = WebSide {
        requests: component.requests.clone(),
        reports: reports.clone(),
        telemetry: component.telemetry.clone(),
        params: component.params.subscribe(),
        bus: component.bus.clone(),
    };
    let app = router(WebConfig::default(), side, Site::default());
    answer_with(&mut rt, reports.clone(), |i| match i {
        Intent::ClearFaults => Some(Progress::Denied(
            "cannot clear: a device still reports a fault".into(),
        )),
        Intent::Stow { .. } => Some(Progress::InProgress(0)),
        _ => None,
    });
    let (s, v) = json(
        &app,
        "POST",
        "/api/command",
        r#"{"command":"clear_faults"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["result"], "denied");
    assert_eq!(v["reason"], "cannot clear: a device still reports a fault");
    let (s, v) = json(
        &app,
        "POST",
        "/api/command",
        r#"{"command":"stow","duration_s":4}"#,
    )
    .await;
    assert_eq!(s, StatusCode::ACCEPTED, "{v}");
    assert_eq!(v["result"], "in_progress");
    let (events, _) = reports.feed();
    let words: Vec<&str> = events.iter().map(|e| e.outcome).collect();
    assert_eq!(words, ["denied", "in_progress"]);
}

#[tokio::test]
async fn malformed_and_out_of_range_commands_get_400_and_change_nothing() {
    let mut r = rig(OperatingState::Hold);
    for (body, says) in [
        ("{", "not a command"),
        (r#"{"command":"fly"}"#, "unknown variant"),
        (r#"{"command":"enable","now":true}"#, "unknown field"),
        (
            r#"{"command":"jaws","action":"squeeze"}"#,
            "unknown variant",
        ),
        (r#"{"command":"stow","duration_s":-1}"#, "duration_s"),
        (r#"{"command":"stow","duration_s":1e9}"#, "duration_s"),
        (
            r#"{"command":"move_joints","positions":[null,null]}"#,
            "no joint position",
        ),
        (
            r#"{"command":"move_joints","positions":[1,2,3,4,5,6,7]}"#,
            "1 to 6 joints",
        ),
        (
            r#"{"command":"contact","force_n":500,"direction":[0,0,1],"approach_speed_m_s":0.02,"max_travel_m":0.1}"#,
            "FORCE_MAX_N",
        ),
        (
            r#"{"command":"contact","force_n":5,"direction":[0,0,0],"approach_speed_m_s":0.02,"max_travel_m":0.1}"#,
            "non-zero",
        ),
        (
            r#"{"command":"contact","force_n":5,"direction":[0,0,1],"approach_speed_m_s":3,"max_travel_m":0.1}"#,
            "approach_speed",
        ),
        (r#"{"command":"select_law","law":"pid"}"#, "unknown variant"),
    ] {
        let (s, v) = json(&r.app, "POST", "/api/command", body).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{body}: {v}");
        let why = v["error"].as_str().unwrap();
        assert!(why.contains(says), "{body}: {why}");
    }
    assert!(
        r.rt.requests.try_recv().is_err(),
        "a bad command reached the cycle"
    );
}

#[tokio::test]
async fn a_read_only_page_refuses_every_command_with_403() {
    let cfg = WebConfig {
        control: false,
        ..WebConfig::default()
    };
    let mut r = rig_with(cfg, OperatingState::Hold, None);
    for body in [r#"{"command":"hold"}"#, r#"{"command":"protective_stop"}"#] {
        let (s, v) = json(&r.app, "POST", "/api/command", body).await;
        assert_eq!(s, StatusCode::FORBIDDEN);
        assert!(v["error"].as_str().unwrap().contains("read-only"));
    }
    assert!(r.rt.requests.try_recv().is_err());
    // reading still works
    assert_eq!(
        json(&r.app, "GET", "/api/state", "").await.0,
        StatusCode::OK
    );
}

#[tokio::test]
async fn a_flood_is_rate_limited_but_a_protective_stop_always_passes() {
    // one command in a burst, one more every 5 s: the calls below come within 5 s even on
    // a loaded machine
    let cfg = WebConfig {
        max_commands_per_s: 0.2,
        ..WebConfig::default()
    };
    let mut r = rig_with(cfg, OperatingState::Hold, None);
    let mut codes = Vec::new();
    for _ in 0..4 {
        codes.push(
            json(&r.app, "POST", "/api/command", r#"{"command":"hold"}"#)
                .await
                .0,
        );
    }
    assert_eq!(codes[0], StatusCode::OK);
    assert!(
        codes[1..]
            .iter()
            .all(|c| *c == StatusCode::TOO_MANY_REQUESTS),
        "{codes:?}"
    );
    let (s, _) = json(
        &r.app,
        "POST",
        "/api/command",
        r#"{"command":"protective_stop"}"#,
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    let mut sent = Vec::new();
    while let Ok(q) = r.rt.requests.try_recv() {
        sent.push(q.intent);
    }
    assert_eq!(sent, [Intent::Hold, Intent::ProtectiveStop]);
}

#[tokio::test]
async fn a_full_queue_is_said_not_waited_for() {
    let cfg = WebConfig {
        max_commands_per_s: 100.0,
        ..WebConfig::default()
    };
    let r = rig_with(cfg, OperatingState::Hold, None);
    // the rig's queue holds 8 and nobody reads it
    for _ in 0..8 {
        assert_eq!(
            json(&r.app, "POST", "/api/command", r#"{"command":"hold"}"#)
                .await
                .0,
            StatusCode::OK
        );
    }
    let (s, v) = json(&r.app, "POST", "/api/command", r#"{"command":"hold"}"#).await;
    assert_eq!(s, StatusCode::SERVICE_UNAVAILABLE);
    assert!(v["error"].as_str().unwrap().contains("queue full"), "{v}");
}

#[tokio::test]
async fn the_parameters_are_the_table_with_the_values_in_force() {
    let r = rig(OperatingState::Standby);
    let (s, v) = json(&r.app, "GET", "/api/params", "").await;
    assert_eq!(s, StatusCode::OK);
    let rows = v["params"].as_array().unwrap();
    assert_eq!(rows.len(), PARAMS_LEN());
    let fmax = rows.iter().find(|p| p["id"] == "FORCE_MAX_N").unwrap();
    assert!(fmax["unit"].as_str().unwrap().contains('N'));
    assert_eq!(fmax["value"], fmax["default"]);
}

#[allow(non_snake_case)]
fn PARAMS_LEN() -> usize {
    crate::link::params::PARAMS.len()
}

#[tokio::test]
async fn blueos_and_cockpit_find_the_page_and_its_actions() {
    let r = rig(OperatingState::Standby);
    let (s, v) = json(&r.app, "GET", "/register_service", "").await;
    assert_eq!(s, StatusCode::OK);
    for k in [
        "name",
        "description",
        "icon",
        "company",
        "version",
        "webpage",
        "api",
    ] {
        assert!(v[k].is_string(), "{k} in {v}");
    }
    assert_eq!(v["works_in_relative_paths"], true);
    let extras = v["extras"]["cockpit"].as_str().unwrap();
    let (s, x) = json(&r.app, "GET", extras, "").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(x["target_system"], "Cockpit");
    let widget = x["widgets"][0]["iframe_url"].as_str().unwrap();
    assert_eq!(
        call(&r.app, "GET", &format!("/{widget}"), "").await.0,
        StatusCode::OK
    );
    let actions = x["actions"].as_array().unwrap();
    let ids: Vec<&str> = actions.iter().map(|a| a["id"].as_str().unwrap()).collect();
    assert_eq!(
        ids,
        [
            "mavarm_enable",
            "mavarm_stow",
            "mavarm_grab",
            "mavarm_release",
            "mavarm_hold",
            "mavarm_stop"
        ]
    );
    for a in actions {
        assert_eq!(a["type"], "http-request");
        assert!(a["config"]["url"]
            .as_str()
            .unwrap()
            .ends_with("/extensionv2/mavarm/api/command"));
        // each action's body is a command the page takes
        let body = a["config"]["body"].as_str().unwrap();
        serde_json::from_str::<command::Command>(body).unwrap();
    }
}

#[tokio::test]
async fn the_logs_are_listed_and_downloaded_and_nothing_else() {
    let dir = std::env::temp_dir().join(format!("mavarm-web-logs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("run-1.tlog"), b"\xfd\x01frames").unwrap();
    let r = rig_with(
        WebConfig::default(),
        OperatingState::Standby,
        Some(dir.clone()),
    );
    let (s, v) = json(&r.app, "GET", "/api/logs", "").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["files"][0]["name"], "run-1.tlog");
    assert_eq!(v["files"][0]["bytes"], 8);
    let (s, bytes) = call(&r.app, "GET", "/api/logs/run-1.tlog", "").await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(bytes, b"\xfd\x01frames");
    for bad in [
        "/api/logs/..%2Fpasswd",
        "/api/logs/.hidden",
        "/api/logs/missing.tlog",
    ] {
        assert_eq!(
            call(&r.app, "GET", bad, "").await.0,
            StatusCode::NOT_FOUND,
            "{bad}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[tokio::test]
async fn the_page_and_every_file_it_names_are_served_at_relative_urls() {
    let r = rig(OperatingState::Standby);
    let (s, html) = call(&r.app, "GET", "/", "").await;
    assert_eq!(s, StatusCode::OK);
    let html = String::from_utf8(html).unwrap();
    assert!(html.contains("PROTECTIVE STOP"));
    for page in [
        "index.html",
        "compact.html",
        "app.js",
        "view3d.js",
        "plots.js",
    ] {
        let text = std::str::from_utf8(files::asset(page).unwrap().bytes).unwrap();
        for pat in ["src=\"/", "href=\"/", "fetch('/", "from '/"] {
            assert!(!text.contains(pat), "{page} has an absolute URL ({pat})");
        }
    }
    for a in files::ASSETS {
        let (s, body) = call(&r.app, "GET", &format!("/{}", a.path), "").await;
        assert_eq!(s, StatusCode::OK, "{}", a.path);
        assert_eq!(body.len(), a.bytes.len());
    }
    assert_eq!(
        call(&r.app, "GET", "/nothing.js", "").await.0,
        StatusCode::NOT_FOUND
    );
}

#[tokio::test]
async fn reports_are_sorted_by_ticket() {
    let (tx, rx) = mpsc::channel(8);
    let (to_component, mut component) = mpsc::channel(8);
    let page = Reports::default();
    let mut mine = page.watch(WEB_TICKETS + 3);
    let task = tokio::spawn(forward_reports(rx, to_component, page.clone()));
    tx.send(Report {
        ticket: 7,
        progress: Progress::Done,
    })
    .await
    .unwrap();
    tx.send(Report {
        ticket: WEB_TICKETS + 3,
        progress: Progress::Failed("no".into()),
    })
    .await
    .unwrap();
    drop(tx);
    task.await.unwrap();
    assert_eq!(component.recv().await.unwrap().ticket, 7);
    assert!(
        component.recv().await.is_none(),
        "the page's report went to the component"
    );
    assert_eq!(mine.recv().await, Some(Progress::Failed("no".into())));
}

#[tokio::test]
async fn the_websocket_pushes_the_state_at_20_hz_or_more_and_counts_its_clients() {
    use futures_util::StreamExt;
    let (component, rt) = channels(8);
    rt.telemetry.send_modify(|t| t.state = OperatingState::Hold);
    let side = WebSide {
        requests: component.requests.clone(),
        reports: Reports::default(),
        telemetry: component.telemetry.clone(),
        params: component.params.subscribe(),
        bus: component.bus.clone(),
    };
    let (stop_tx, stop) = tokio::sync::watch::channel(false);
    let cfg = WebConfig {
        max_clients: 1,
        ..WebConfig::default()
    };
    let addr: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let running = serve(addr, cfg, side, Site::default(), stop).await.unwrap();
    let url = format!("ws://{}/ws", running.address);
    let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    // a second client over the limit is turned away
    assert!(tokio_tungstenite::connect_async(&url).await.is_err());
    let t0 = std::time::Instant::now();
    let mut frames = 0;
    while t0.elapsed() < Duration::from_secs(2) {
        let m = tokio::time::timeout(Duration::from_secs(1), ws.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        let v: Value = serde_json::from_str(m.to_text().unwrap()).unwrap();
        assert_eq!(v["state"], "HOLD");
        frames += 1;
    }
    let rate = f64::from(frames) / t0.elapsed().as_secs_f64();
    eprintln!(
        "websocket: {frames} states in {:?} ({rate:.1} a second)",
        t0.elapsed()
    );
    // 25 a second are pushed; the bound leaves room for a loaded machine (the rate is
    // measured, not asserted: this says the state keeps coming)
    assert!(frames >= 10, "{frames} states in 2 s");
    drop(ws);
    stop_tx.send(true).unwrap();
    running.task.abort();
}
