//! What BlueOS and Cockpit read: `GET /register_service` (the extension's page, found by
//! BlueOS's service scan) and `GET /cockpit_extras.json` (a compact widget for Cockpit, HTTP
//! actions for its joystick buttons, and button suggestions).

use serde_json::{json, Value};

/// The extension's name, as BlueOS proxies it at `/extensionv2/mavarm/`.
pub const NAME: &str = "mavarm";

/// `/register_service`: every path relative to the page.
pub fn register_service() -> Value {
    json!({
        "name": "mavarm",
        "description": "Position/force controller for underwater manipulators (Reach Alpha 5, Bravo 7): \
                        the arm's state, 3D view, plots, controls and parameters",
        "icon": "mdi-robot-industrial",
        "company": "mavarm",
        "version": env!("CARGO_PKG_VERSION"),
        "webpage": "/",
        "api": "/api/state",
        "new_page": false,
        "works_in_relative_paths": true,
        "extras": {"cockpit": "/cockpit_extras.json"},
    })
}

/// The page's actions offered to Cockpit's buttons: (id, name, command body).
pub const ACTIONS: &[(&str, &str, &str)] = &[
    ("mavarm_enable", "Arm: enable", r#"{"command":"enable"}"#),
    ("mavarm_stow", "Arm: stow", r#"{"command":"stow"}"#),
    (
        "mavarm_grab",
        "Arm: jaws grab",
        r#"{"command":"jaws","action":"grab"}"#,
    ),
    (
        "mavarm_release",
        "Arm: jaws release",
        r#"{"command":"jaws","action":"release"}"#,
    ),
    ("mavarm_hold", "Arm: hold", r#"{"command":"hold"}"#),
    (
        "mavarm_stop",
        "Arm: protective stop",
        r#"{"command":"protective_stop"}"#,
    ),
];

/// `/cockpit_extras.json`. Cockpit sends the actions itself, from outside the extension's
/// path, so their URLs go through BlueOS's proxy (`{{ vehicle-address }}` is Cockpit's).
pub fn cockpit_extras() -> Value {
    let actions: Vec<Value> = ACTIONS
        .iter()
        .map(|(id, name, body)| {
            json!({
                "id": id,
                "name": name,
                "type": "http-request",
                "config": {
                    "name": name,
                    "url": format!("http://{{{{ vehicle-address }}}}/extensionv2/{NAME}/api/command"),
                    "method": "POST",
                    "headers": {"Content-Type": "application/json"},
                    "urlParams": {},
                    "body": body,
                },
                "version": "1.0.0",
                "description": format!("{name} (the same guard and acknowledgement as MAVLink)"),
            })
        })
        .collect();
    let buttons: Vec<Value> = [
        ("mavarm_grab", 6),
        ("mavarm_release", 7),
        ("mavarm_stow", 10),
        ("mavarm_stop", 11),
    ]
    .iter()
    .map(|(id, button)| {
        let name = ACTIONS.iter().find(|a| a.0 == *id).map_or(*id, |a| a.1);
        json!({
            "id": format!("{id}_button"),
            "actionProtocol": "cockpit-action",
            "actionName": name,
            "actionId": id,
            "button": button,
            "modifierKey": "shift",
            "description": name,
        })
    })
    .collect();
    json!({
        "target_system": "Cockpit",
        "target_cockpit_api_version": "1.0.0",
        "widgets": [{
            "name": "mavarm arm",
            "iframe_url": "compact.html",
            "iframe_icon": "compact-icon.svg",
            "version": "1.0.0",
        }],
        "actions": actions,
        "joystickSuggestions": [{
            "id": "mavarm_arm_buttons",
            "name": "mavarm: the arm on shifted buttons",
            "description": "Jaws grab and release, stow and the protective stop on shift + buttons 6, 7, 10, 11",
            "buttonMappingSuggestions": buttons,
            "version": "1.0.0",
            "targetVehicleTypes": ["MAV_TYPE_SUBMARINE"],
        }],
    })
}
