//! The supervisor: whether this cycle controls the arm, skips, or puts it in its safe mode, and
//! when it comes back. A pure state machine; the cycle feeds it what the bus said.

use crate::config::SupervisorConfig;

/// Why the arm went to its safe mode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// The serial link failed (the port vanished, a write or read error).
    LinkLost,
    /// Some joint's state was not refreshed for longer than the grace time.
    Stale,
    /// A device reported a hardware status flag (over-temperature, stall, ...).
    DeviceFlags { device_id: u8, flags: u32 },
}

impl std::fmt::Display for Fault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Fault::LinkLost => write!(f, "the arm's serial link is lost"),
            Fault::Stale => write!(f, "joint states are stale"),
            Fault::DeviceFlags { device_id, flags } => {
                write!(f, "device {device_id} reports hardware flags {flags:#010x}")
            }
        }
    }
}

/// What the controller does this cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Compute and send commands.
    Control,
    /// Send nothing this cycle (a stale read inside the grace time).
    Skip,
    /// Put the arm in its safe mode now.
    Enter(Fault),
    /// Stay in the safe mode.
    Holding,
    /// The fault has cleared for long enough: enable the arm and control again.
    Resume,
}

/// The fault policy: the configured safe mode on a lost link, on joints stale for longer than
/// `grace_s`, or on a device's hardware flag; back to control after `resume_after` fresh cycles
/// with no fault (stale blips shorter than the grace time in between are tolerated, as they are
/// while controlling). Pure: time comes in as `t_s`.
#[derive(Debug, Clone)]
pub struct Supervisor {
    pub grace_s: f64,
    pub resume_after: u32,
    safe: Option<Fault>,
    stale_since: Option<f64>,
    clean: u32,
}

impl Supervisor {
    /// With the `[supervisor]` table's thresholds.
    pub fn from_config(c: &SupervisorConfig) -> Self {
        Self::new(c.stale_grace_s, c.resume_after_cycles)
    }

    pub fn new(grace_s: f64, resume_after: u32) -> Self {
        Self {
            grace_s,
            resume_after,
            safe: None,
            stale_since: None,
            clean: 0,
        }
    }

    /// Hold the arm for `f` from now on, whatever the latch thought (e.g. enabling it again
    /// failed); the clean count starts again.
    pub fn hold(&mut self, f: Fault) {
        self.safe = Some(f);
        self.clean = 0;
    }

    /// The fault the arm is held for, if it is.
    pub fn fault(&self) -> Option<Fault> {
        self.safe
    }

    /// One cycle: was the link usable, were all joints fresh, does a device report a flag.
    pub fn assess(
        &mut self,
        t_s: f64,
        link_ok: bool,
        fresh: bool,
        flags: Option<(u8, u32)>,
    ) -> Verdict {
        if link_ok && fresh {
            self.stale_since = None;
        } else if link_ok {
            self.stale_since.get_or_insert(t_s);
        }
        let fault = if !link_ok {
            Some(Fault::LinkLost)
        } else if let Some((device_id, flags)) = flags {
            Some(Fault::DeviceFlags { device_id, flags })
        } else {
            match self.stale_since {
                Some(since) if t_s - since > self.grace_s => Some(Fault::Stale),
                _ => None,
            }
        };
        match (self.safe, fault) {
            (None, None) if fresh => Verdict::Control,
            (None, None) => Verdict::Skip,
            (None, Some(f)) => {
                self.safe = Some(f);
                self.clean = 0;
                Verdict::Enter(f)
            }
            (Some(cur), Some(f)) => {
                self.clean = 0;
                if f == cur {
                    Verdict::Holding
                } else {
                    // a new fault while held: said, and the safe mode asked for again
                    self.safe = Some(f);
                    Verdict::Enter(f)
                }
            }
            (Some(_), None) if fresh => {
                self.clean += 1;
                if self.clean >= self.resume_after {
                    self.safe = None;
                    self.clean = 0;
                    Verdict::Resume
                } else {
                    Verdict::Holding
                }
            }
            // a stale blip inside the grace time neither counts nor restarts the count
            (Some(_), None) => Verdict::Holding,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.02;

    #[test]
    fn fresh_cycles_are_controlled() {
        let mut l = Supervisor::new(0.25, 5);
        for k in 0..10 {
            assert_eq!(l.assess(k as f64 * DT, true, true, None), Verdict::Control);
        }
        assert_eq!(l.fault(), None);
    }

    #[test]
    fn a_short_stale_spell_is_skipped_a_long_one_holds_the_arm() {
        let mut l = Supervisor::new(0.25, 5);
        assert_eq!(l.assess(0.0, true, true, None), Verdict::Control);
        // 0.2 s of stale reads: inside the grace time, nothing is commanded
        for k in 1..=10 {
            assert_eq!(l.assess(k as f64 * DT, true, false, None), Verdict::Skip);
        }
        assert_eq!(l.assess(0.22, true, true, None), Verdict::Control);
        // stale from 0.24 s on: held once more than 0.25 s have passed
        let mut entered = None;
        for k in 12..40 {
            if let Verdict::Enter(f) = l.assess(k as f64 * DT, true, false, None) {
                entered = Some((k, f));
                break;
            }
        }
        let (k, f) = entered.expect("held");
        assert_eq!(f, Fault::Stale);
        let held_after = (k - 12) as f64 * DT;
        assert!(
            held_after > 0.25 && held_after <= 0.25 + 2.0 * DT,
            "{held_after}"
        );
        assert_eq!(l.fault(), Some(Fault::Stale));
    }

    #[test]
    fn a_lost_link_holds_at_once_and_resumes_after_clean_cycles() {
        let mut l = Supervisor::new(0.25, 5);
        assert_eq!(
            l.assess(0.0, false, false, None),
            Verdict::Enter(Fault::LinkLost)
        );
        assert_eq!(l.assess(DT, false, false, None), Verdict::Holding);
        // back: a stale blip does not count, a fault restarts the count
        for k in 2..5 {
            assert_eq!(l.assess(k as f64 * DT, true, true, None), Verdict::Holding);
        }
        assert_eq!(l.assess(5.0 * DT, true, false, None), Verdict::Holding);
        assert_eq!(l.assess(6.0 * DT, true, true, None), Verdict::Holding);
        assert_eq!(l.assess(7.0 * DT, false, false, None), Verdict::Holding);
        for k in 8..12 {
            assert_eq!(l.assess(k as f64 * DT, true, true, None), Verdict::Holding);
        }
        assert_eq!(l.assess(12.0 * DT, true, true, None), Verdict::Resume);
        assert_eq!(l.fault(), None);
        assert_eq!(l.assess(12.0 * DT, true, true, None), Verdict::Control);
    }

    #[test]
    fn a_new_fault_while_held_is_entered_again() {
        let mut l = Supervisor::new(0.0, 3);
        assert_eq!(l.assess(0.0, true, false, None), Verdict::Skip);
        assert_eq!(
            l.assess(DT, true, false, None),
            Verdict::Enter(Fault::Stale)
        );
        assert_eq!(l.assess(2.0 * DT, true, false, None), Verdict::Holding);
        assert_eq!(
            l.assess(3.0 * DT, false, false, None),
            Verdict::Enter(Fault::LinkLost)
        );
        assert_eq!(l.assess(4.0 * DT, false, false, None), Verdict::Holding);
        assert_eq!(l.fault(), Some(Fault::LinkLost));
    }

    #[test]
    fn a_failed_resume_holds_again() {
        let mut l = Supervisor::new(0.25, 1);
        assert_eq!(
            l.assess(0.0, false, false, None),
            Verdict::Enter(Fault::LinkLost)
        );
        assert_eq!(l.assess(DT, true, true, None), Verdict::Resume);
        l.hold(Fault::LinkLost);
        assert_eq!(l.fault(), Some(Fault::LinkLost));
        assert_eq!(l.assess(2.0 * DT, true, true, None), Verdict::Resume);
    }

    #[test]
    fn a_device_flag_holds_until_it_clears() {
        let mut l = Supervisor::new(0.25, 2);
        let flag = Some((3u8, 0x4u32));
        assert_eq!(
            l.assess(0.0, true, true, flag),
            Verdict::Enter(Fault::DeviceFlags {
                device_id: 3,
                flags: 4
            })
        );
        for k in 1..20 {
            assert_eq!(l.assess(k as f64 * DT, true, true, flag), Verdict::Holding);
        }
        assert_eq!(l.assess(0.5, true, true, None), Verdict::Holding);
        assert_eq!(l.assess(0.52, true, true, None), Verdict::Resume);
    }
}
