//! The cycle's reports for the page: the page's requests carry tickets from [`WEB_TICKETS`]
//! up (the MAVLink component's count from 1), and [`forward_reports`] sends each report to
//! the page or to the component by its ticket. What the page's commands came to, and the
//! cycle's notes, are kept as a short feed of events.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::Serialize;
use tokio::sync::mpsc;

use crate::task::{Progress, Report};

/// The page's first ticket.
pub const WEB_TICKETS: u64 = 1 << 48;
/// Events kept for the page.
const FEED: usize = 50;

/// One line of the feed.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Event {
    /// Seconds since the Unix epoch.
    pub t_s: f64,
    /// The page's ticket (0: news of no command).
    pub ticket: u64,
    /// `accepted`, `in_progress`, `done`, `failed`, `denied`, `refused`, `note`.
    pub outcome: &'static str,
    pub text: String,
}

#[derive(Default)]
struct Inner {
    waiting: HashMap<u64, mpsc::Sender<Progress>>,
    feed: VecDeque<Event>,
    seq: u64,
}

/// The reports of the page's tickets, and the feed.
#[derive(Clone, Default)]
pub struct Reports(Arc<Mutex<Inner>>);

pub(crate) fn now_s() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// The word for a report.
pub(crate) fn outcome(p: &Progress) -> (&'static str, String) {
    match p {
        Progress::InProgress(pct) => ("in_progress", format!("{pct}%")),
        Progress::Done => ("done", String::new()),
        Progress::Failed(why) => ("failed", why.clone()),
        Progress::Denied(why) => ("denied", why.clone()),
        Progress::Note(text) => ("note", text.clone()),
    }
}

impl Reports {
    /// Reports for `ticket` from now on, on a small queue (a report that does not fit is
    /// in the feed all the same).
    pub(crate) fn watch(&self, ticket: u64) -> mpsc::Receiver<Progress> {
        let (tx, rx) = mpsc::channel(16);
        if let Ok(mut g) = self.0.lock() {
            g.waiting.insert(ticket, tx);
        }
        rx
    }

    /// Add a line to the feed.
    pub(crate) fn push(&self, ticket: u64, outcome: &'static str, text: String) {
        if let Ok(mut g) = self.0.lock() {
            g.seq += 1;
            if g.feed.len() == FEED {
                g.feed.pop_front();
            }
            g.feed.push_back(Event {
                t_s: now_s(),
                ticket,
                outcome,
                text,
            });
        }
    }

    /// The feed, oldest first, and the count of events ever pushed.
    pub fn feed(&self) -> (Vec<Event>, u64) {
        match self.0.lock() {
            Ok(g) => (g.feed.iter().cloned().collect(), g.seq),
            Err(_) => (Vec::new(), 0),
        }
    }

    /// A report of one of the page's tickets, or a note.
    pub fn deliver(&self, r: Report) {
        let (word, text) = outcome(&r.progress);
        let ended = !matches!(r.progress, Progress::InProgress(_) | Progress::Note(_));
        if let Ok(mut g) = self.0.lock() {
            if let Some(tx) = g.waiting.get(&r.ticket) {
                if tx.try_send(r.progress.clone()).is_err() || ended {
                    g.waiting.remove(&r.ticket);
                }
            }
        }
        // progress percentages would flood the feed
        if !matches!(r.progress, Progress::InProgress(p) if p != 0) {
            self.push(r.ticket, word, text);
        }
    }
}

/// Sort the cycle's reports (`from_cycle`) until it closes: the page's tickets to `page`,
/// the rest to the MAVLink component (`to_component`), and into the page's feed as well
/// (but for their progress).
pub async fn forward_reports(
    mut from_cycle: mpsc::Receiver<Report>,
    to_component: mpsc::Sender<Report>,
    page: Reports,
) {
    while let Some(r) = from_cycle.recv().await {
        if r.ticket >= WEB_TICKETS {
            page.deliver(r);
            continue;
        }
        if !matches!(r.progress, Progress::InProgress(_)) {
            page.deliver(r.clone());
        }
        if to_component.send(r).await.is_err() {
            break;
        }
    }
}
