//! What the commands and parameter sets mean in each state, and how refusals say why.

use std::time::{Duration, Instant};

use super::tests::{decode, gcs};
use super::*;
use crate::link::dialect::{self as d, MavCmd, MavMessage, MavResult};
use crate::link::frame::Inbound;
use crate::task::{ControllerKind, Intent, Progress, Report};
use crate::task::{OperatingState, Telemetry};

fn setup(state: OperatingState) -> (Component, RuntimeSide, Instant) {
    let (c, r) = channels(8);
    let now = Instant::now();
    let (comp, _) = Component::new(ComponentConfig::default(), c, now);
    r.telemetry.send_replace(Telemetry {
        state,
        controller: Some(ControllerKind::Smc),
        ..Default::default()
    });
    (comp, r, now)
}

fn text_of(t: &d::STATUSTEXT_DATA) -> String {
    let b: Vec<u8> = t.text.iter().copied().take_while(|b| *b != 0).collect();
    String::from_utf8_lossy(&b).into_owned()
}

/// The ACKs, the PARAM_VALUEs (id, value) and the STATUSTEXTs sent.
fn answers(c: &mut Component) -> (Vec<MavResult>, Vec<(String, f32)>, Vec<String>) {
    let (mut a, mut v, mut t) = (Vec::new(), Vec::new(), Vec::new());
    for m in decode(c.take_outgoing()) {
        match m {
            MavMessage::COMMAND_ACK(x) => a.push(x.result),
            MavMessage::PARAM_VALUE(x) => {
                let b: Vec<u8> = x.param_id.iter().copied().take_while(|b| *b != 0).collect();
                v.push((String::from_utf8_lossy(&b).into_owned(), x.param_value));
            }
            MavMessage::STATUSTEXT(x) => t.push(text_of(&x)),
            _ => {}
        }
    }
    // a long text comes in chunks: the texts of one batch joined
    let joined = t.concat();
    (a, v, if joined.is_empty() { t } else { vec![joined] })
}

fn storage(p1: f32) -> Inbound {
    Inbound::Message(
        gcs(),
        MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 25,
            command: MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
            param1: p1,
            ..Default::default()
        }),
    )
}

fn param_set(id: &str, value: f32) -> Inbound {
    let mut b = [0u8; 16];
    b[..id.len()].copy_from_slice(id.as_bytes());
    Inbound::Message(
        gcs(),
        MavMessage::PARAM_SET(d::PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 25,
            param_id: b.into(),
            param_type: d::MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
    )
}

fn requests(r: &mut RuntimeSide) -> Vec<(u64, Intent)> {
    std::iter::from_fn(|| r.requests.try_recv().ok())
        .map(|q| (q.ticket, q.intent))
        .collect()
}

#[test]
fn preflight_storage_without_a_param_file_is_denied_with_the_key_to_set() {
    let (mut c, _r, t0) = setup(OperatingState::Standby);
    c.poll(t0);
    c.take_outgoing();
    for p1 in [0.0, 1.0] {
        c.handle(0, storage(p1), t0);
        let (acks, _, texts) = answers(&mut c);
        assert_eq!(acks, vec![MavResult::MAV_RESULT_DENIED], "param1 {p1}");
        assert!(
            texts.iter().any(|t| t.contains("[runtime].param_file")),
            "param1 {p1}: {texts:?}"
        );
    }
    // the defaults can be restored in memory: done, and said to be in memory only
    c.handle(0, param_set("FORCE_MAX_N", 80.0), t0);
    c.take_outgoing();
    c.handle(0, storage(2.0), t0 + Duration::from_secs(1));
    let (acks, _, texts) = answers(&mut c);
    assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED]);
    assert!(
        texts.iter().any(|t| t.contains("in memory only")),
        "{texts:?}"
    );
    assert_eq!(c.params().get("FORCE_MAX_N"), 50.0);
}

#[test]
fn preflight_storage_with_a_param_file_writes_it() {
    let dir = std::env::temp_dir().join(format!("mavarm-storage-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("params.json");
    let (cs, r) = channels(8);
    let t0 = Instant::now();
    let cfg = ComponentConfig {
        param_file: Some(file.clone()),
        ..Default::default()
    };
    let (mut c, _) = Component::new(cfg, cs, t0);
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Standby,
        ..Default::default()
    });
    c.handle(0, storage(1.0), t0);
    let (acks, _, _) = answers(&mut c);
    assert_eq!(acks, vec![MavResult::MAV_RESULT_ACCEPTED]);
    assert!(file.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_kind_while_active_is_refused_with_the_value_in_force_and_why() {
    let (mut c, mut r, t0) = setup(OperatingState::Active);
    c.poll(t0);
    c.take_outgoing();
    c.handle(0, param_set("CTRL_KIND", 1.0), t0);
    let (_, values, texts) = answers(&mut c);
    assert_eq!(
        values,
        vec![("CTRL_KIND".to_owned(), 0.0)],
        "the value in force"
    );
    assert!(
        texts.iter().any(|t| t.contains("CTRL_KIND")
            && t.contains("STANDBY or HOLD")
            && t.contains("ACTIVE")),
        "{texts:?}"
    );
    assert_eq!(c.params().get("CTRL_KIND"), 0.0);
    assert!(requests(&mut r).is_empty(), "nothing for the runtime");
    // the value in force again changes nothing: echoed, in any state
    c.handle(0, param_set("CTRL_KIND", 0.0), t0);
    let (_, values, texts) = answers(&mut c);
    assert_eq!(values, vec![("CTRL_KIND".to_owned(), 0.0)]);
    assert!(texts.is_empty(), "{texts:?}");
    // a gain of the laws is refused the same way while ACTIVE
    c.handle(0, param_set("SMC_LAMBDA", 5.0), t0);
    let (_, values, texts) = answers(&mut c);
    assert_eq!(values, vec![("SMC_LAMBDA".to_owned(), 0.0)]);
    assert!(
        texts.iter().any(|t| t.starts_with("SMC_LAMBDA")),
        "{texts:?}"
    );
    assert!(requests(&mut r).is_empty());
    // so is anything that would change the law while a fault is latched
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Fault,
        ..Default::default()
    });
    c.handle(0, param_set("CTRL_KIND", 1.0), t0);
    let (_, values, texts) = answers(&mut c);
    assert_eq!(values, vec![("CTRL_KIND".to_owned(), 0.0)]);
    assert!(
        texts.iter().any(|t| t.contains("clear faults")),
        "{texts:?}"
    );
}

#[test]
fn ctrl_kind_in_standby_or_hold_selects_the_law_as_select_controller_does() {
    let (mut c, mut r, t0) = setup(OperatingState::Standby);
    c.handle(0, param_set("CTRL_KIND", 1.0), t0);
    let (_, values, _) = answers(&mut c);
    assert_eq!(values, vec![("CTRL_KIND".to_owned(), 1.0)]);
    let got = requests(&mut r);
    assert!(
        matches!(
            got[..],
            [(_, Intent::SelectController(ControllerKind::Impedance))]
        ),
        "{got:?}"
    );
    // a gain in HOLD rebuilds the law in force with it
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Hold,
        controller: Some(ControllerKind::Impedance),
        ..Default::default()
    });
    c.handle(0, param_set("IMP_K", 800.0), t0);
    let got = requests(&mut r);
    assert!(
        matches!(
            got[..],
            [(_, Intent::SelectController(ControllerKind::Impedance))]
        ),
        "{got:?}"
    );
    assert_eq!(c.params().get("IMP_K"), 800.0);
    c.take_outgoing();
    // the runtime refuses the selection (the arm went ACTIVE meanwhile): the value is
    // put back and every link learns it
    c.handle(0, param_set("CTRL_KIND", 2.0), t0);
    let ticket = match requests(&mut r)[..] {
        [(t, Intent::SelectController(ControllerKind::Ctpd))] => t,
        ref other => panic!("{other:?}"),
    };
    c.take_outgoing();
    r.reports
        .try_send(Report {
            ticket,
            progress: Progress::Denied("not while ACTIVE: hold first".into()),
        })
        .unwrap();
    c.poll(t0 + Duration::from_millis(10));
    let (_, values, texts) = answers(&mut c);
    assert!(
        values.contains(&("CTRL_KIND".to_owned(), 1.0)),
        "{values:?}"
    );
    assert_eq!(c.params().get("CTRL_KIND"), 1.0);
    assert!(
        texts.iter().any(|t| t.contains("CTRL_KIND put back")),
        "{texts:?}"
    );
}

#[test]
fn a_parameter_read_at_start_says_when_it_takes_effect() {
    let (mut c, mut r, t0) = setup(OperatingState::Hold);
    c.handle(0, param_set("CTRL_PERIOD_S", 0.01), t0);
    let (_, values, texts) = answers(&mut c);
    assert_eq!(values, vec![("CTRL_PERIOD_S".to_owned(), 0.01)]);
    assert!(
        texts.iter().any(|t| t.contains("starts again")),
        "{texts:?}"
    );
    assert!(requests(&mut r).is_empty());
}

#[test]
fn an_arm_bus_that_cannot_be_opened_is_said_every_few_seconds_and_refusals_say_why() {
    let (mut c, r, t0) = setup(OperatingState::Init);
    let why = "arm bus /dev/ttyUSB9: serial port /dev/ttyUSB9: No such file or directory; \
               retrying every 1 s";
    r.bus.send_replace(Some(why.to_owned()));
    let said = |c: &mut Component, t: Instant| {
        c.poll(t);
        let (_, _, texts) = answers(c);
        texts
            .iter()
            .any(|x| x.contains("/dev/ttyUSB9: No such file or directory"))
    };
    assert!(said(&mut c, t0), "at once");
    assert!(!said(&mut c, t0 + Duration::from_secs(1)), "rate-limited");
    assert!(said(&mut c, t0 + Duration::from_secs(5)), "again after 5 s");
    // a command meanwhile is refused because the arm cannot be reached, not "starting"
    c.handle(
        0,
        Inbound::Message(
            gcs(),
            MavMessage::COMMAND_LONG(d::COMMAND_LONG_DATA {
                target_system: 1,
                target_component: 25,
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                param1: 1.0,
                ..Default::default()
            }),
        ),
        t0 + Duration::from_secs(6),
    );
    let (acks, _, texts) = answers(&mut c);
    assert_eq!(acks, vec![MavResult::MAV_RESULT_TEMPORARILY_REJECTED]);
    assert!(
        texts
            .iter()
            .any(|x| x.contains("ARM_DISARM: the arm is not reachable") && x.contains("ttyUSB9")),
        "{texts:?}"
    );
    // once open, no more
    r.bus.send_replace(None);
    assert!(!said(&mut c, t0 + Duration::from_secs(20)));
}

#[test]
fn ctrl_kind_follows_a_law_selected_by_command() {
    let (mut c, mut r, t0) = setup(OperatingState::Standby);
    c.poll(t0);
    c.take_outgoing();
    // SELECT_CONTROLLER to impedance: once the law runs, CTRL_KIND reads it, on every link
    c.handle(
        0,
        super::tests::long(
            MavCmd::MAV_CMD_USER_5,
            [
                ControllerKind::Impedance as u8 as f32,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        ),
        t0,
    );
    let _ = requests(&mut r);
    c.take_outgoing();
    assert_eq!(c.params().get("CTRL_KIND"), 0.0, "not before the law runs");
    r.telemetry.send_replace(Telemetry {
        state: OperatingState::Standby,
        controller: Some(ControllerKind::Impedance),
        ..Default::default()
    });
    c.poll(t0 + Duration::from_millis(10));
    let (_, values, _) = answers(&mut c);
    assert_eq!(c.params().get("CTRL_KIND"), 1.0);
    assert_eq!(values, vec![("CTRL_KIND".to_owned(), 1.0)]);
    // said once: the next poll sends nothing more
    c.poll(t0 + Duration::from_millis(20));
    let (_, values, _) = answers(&mut c);
    assert!(values.is_empty(), "{values:?}");
}
