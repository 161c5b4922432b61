//! Answers to commands: COMMAND_ACK, a refusal with its reason in STATUSTEXT, and the progress
//! of long commands as the runtime reports it (IN_PROGRESS with a percentage, then ACCEPTED,
//! FAILED or DENIED; FAILED when the runtime goes silent for CMD_TIMEOUT_S).

use std::time::{Duration, Instant};

use super::commands::command_name;
use super::{Component, Dest};
use crate::link::dialect::{self as d, MavCmd, MavMessage, MavResult};
use crate::task::{Progress, Report};

/// A long command waiting for the runtime.
#[derive(Debug, Clone)]
pub(super) struct Pending {
    pub(super) command: MavCmd,
    pub(super) link: usize,
    pub(super) requester: (u8, u8),
    pub(super) last_news: Instant,
}

impl Component {
    /// Reports of long commands.
    pub(super) fn take_reports(&mut self, now: Instant) {
        while let Ok(r) = self.side.reports.try_recv() {
            self.on_report(r, now);
        }
    }

    /// Long commands the runtime went silent about fail.
    pub(super) fn expire_pending(&mut self, now: Instant) {
        let timeout = Duration::from_secs_f64(f64::from(self.params.get("CMD_TIMEOUT_S")));
        let stale: Vec<u64> = self
            .pending
            .iter()
            .filter(|(_, p)| now.saturating_duration_since(p.last_news) > timeout)
            .map(|(k, _)| *k)
            .collect();
        for k in stale {
            self.on_report(
                Report {
                    ticket: k,
                    progress: Progress::Failed("no news from the controller".into()),
                },
                now,
            );
        }
    }

    pub(super) fn ack(
        &mut self,
        link: usize,
        requester: (u8, u8),
        command: MavCmd,
        result: MavResult,
    ) {
        self.ack_progress(link, requester, command, result, 0);
    }

    pub(super) fn ack_progress(
        &mut self,
        link: usize,
        requester: (u8, u8),
        command: MavCmd,
        result: MavResult,
        progress: u8,
    ) {
        let msg = MavMessage::COMMAND_ACK(d::COMMAND_ACK_DATA {
            command,
            result,
            progress,
            result_param2: 0,
            target_system: requester.0,
            target_component: requester.1,
        });
        self.send(Dest::Link(link), &msg);
    }

    pub(super) fn refuse(
        &mut self,
        link: usize,
        requester: (u8, u8),
        command: MavCmd,
        result: MavResult,
        why: &str,
        now: Instant,
    ) {
        self.ack(link, requester, command, result);
        let msg = format!("{}: {why}", command_name(command));
        log::info!("command refused: {msg}");
        self.warn(&msg, Dest::Link(link), now);
    }

    fn on_report(&mut self, r: Report, now: Instant) {
        if self.put_back_law_param(&r, now) {
            return;
        }
        let Some(p) = self.pending.get_mut(&r.ticket) else {
            // A short command already acknowledged that the runtime could not carry out: say
            // why, at least; and news of no command (a stream that ended) as it is.
            match &r.progress {
                Progress::Failed(why) | Progress::Denied(why) => self.warn(why, Dest::All, now),
                Progress::Note(text) => {
                    self.text(d::MavSeverity::MAV_SEVERITY_INFO, text, Dest::All, now)
                }
                Progress::InProgress(_) | Progress::Done => {}
            }
            return;
        };
        p.last_news = now;
        let p = p.clone();
        match r.progress {
            Progress::InProgress(pct) => self.ack_progress(
                p.link,
                p.requester,
                p.command,
                MavResult::MAV_RESULT_IN_PROGRESS,
                pct.min(100),
            ),
            Progress::Done => {
                self.pending.remove(&r.ticket);
                self.ack_progress(
                    p.link,
                    p.requester,
                    p.command,
                    MavResult::MAV_RESULT_ACCEPTED,
                    100,
                );
            }
            Progress::Failed(why) => {
                self.pending.remove(&r.ticket);
                self.refuse(
                    p.link,
                    p.requester,
                    p.command,
                    MavResult::MAV_RESULT_FAILED,
                    &why,
                    now,
                );
            }
            Progress::Denied(why) => {
                self.pending.remove(&r.ticket);
                self.refuse(
                    p.link,
                    p.requester,
                    p.command,
                    MavResult::MAV_RESULT_DENIED,
                    &why,
                    now,
                );
            }
            Progress::Note(text) => {
                self.text(d::MavSeverity::MAV_SEVERITY_INFO, &text, Dest::All, now)
            }
        }
    }
}
