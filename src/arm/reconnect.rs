//! The serial port of a bus and the policy both drivers use to reopen it when it goes away.
//!
//! A [`Reconnect`] owns the port (`None` while it is lost). A loss (end of file, an I/O error,
//! the device file gone) drops the port; the first reopen attempt is due [`Reconnect`]'s
//! `first` pause later, each failed attempt doubles the pause up to `max` (the bus's
//! `reconnect_backoff_max_s`), and a successful open counts a reconnect and starts the next
//! loss from `first` again. While no attempt is due a caller is told at once that the bus is
//! down ([`BusError::Disconnected`], no I/O and no waiting), so a control cycle never stalls on
//! a missing adapter.
//!
//! The timing decisions take the current [`Instant`] as an argument: they are tested here with
//! made-up instants, without a clock or a port.

use std::fmt::Display;
use std::time::{Duration, Instant};

use tokio_serial::{SerialPortBuilderExt, SerialStream};

use super::{BusConfig, BusError};

/// Open `cfg.port` at `cfg.baud`, 8 data bits, no parity, one stop bit, no flow control.
pub(crate) fn open_serial(cfg: &BusConfig) -> Result<SerialStream, tokio_serial::Error> {
    tokio_serial::new(&cfg.port, cfg.baud)
        .data_bits(tokio_serial::DataBits::Eight)
        .parity(tokio_serial::Parity::None)
        .stop_bits(tokio_serial::StopBits::One)
        .flow_control(tokio_serial::FlowControl::None)
        .open_native_async()
        .and_then(|mut port| {
            // TIOCEXCL: no other process opens this port while we hold it
            port.set_exclusive(true)?;
            Ok(port)
        })
}

/// Write `bytes` to `port` without an executor (for `Drop`): non-blocking writes, pausing 1 ms
/// while the port's buffer is full, at most [`UNAWAITED_TRIES`] writes. Returns how many bytes
/// went out.
pub(crate) fn write_unawaited(port: &mut SerialStream, bytes: &[u8]) -> std::io::Result<usize> {
    let mut at = 0;
    for _ in 0..UNAWAITED_TRIES {
        if at >= bytes.len() {
            break;
        }
        match port.try_write(&bytes[at..]) {
            Ok(0) => break,
            Ok(n) => at += n,
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(1))
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(at)
}

/// Writes [`write_unawaited`] tries before it gives up (about 50 ms on a full buffer).
pub(crate) const UNAWAITED_TRIES: usize = 50;

/// The longest pause a config can ask for.
pub(crate) const MAX_PAUSE: Duration = Duration::from_secs(3600);

/// A port that may be lost and reopened with exponential back-off.
#[derive(Debug)]
pub(crate) struct Reconnect<P> {
    port: Option<P>,
    /// The device path, for errors and logs.
    path: String,
    /// The driver, for logs ("BPL", "dynamixel").
    who: &'static str,
    first: Duration,
    max: Duration,
    /// The pause before the next attempt (doubled by each failure).
    pause: Duration,
    next_attempt: Instant,
    reconnects: u64,
}

impl<P> Reconnect<P> {
    /// An open `port`. `first` is the pause after a loss, `max` the longest pause between two
    /// attempts (a `max` below `first` caps `first` too; zero retries on every call).
    pub(crate) fn new(
        port: P,
        path: &str,
        who: &'static str,
        first: Duration,
        max: Duration,
    ) -> Self {
        Self {
            port: Some(port),
            path: path.to_owned(),
            who,
            first,
            max,
            pause: first.min(max),
            next_attempt: Instant::now(),
            reconnects: 0,
        }
    }

    /// The open port of the bus `cfg` describes; `max` from its `reconnect_backoff_max_s`.
    pub(crate) fn for_bus(port: P, cfg: &BusConfig, who: &'static str, first: Duration) -> Self {
        Self::new(port, &cfg.port, who, first, Self::max_of(cfg))
    }

    /// The pause bound of a bus config: `reconnect_backoff_max_s`, within 0 (negative or NaN)
    /// and [`MAX_PAUSE`].
    pub(crate) fn max_of(cfg: &BusConfig) -> Duration {
        let s = cfg.reconnect_backoff_max_s;
        if s >= MAX_PAUSE.as_secs_f64() {
            MAX_PAUSE
        } else {
            Duration::try_from_secs_f64(s).unwrap_or(Duration::ZERO)
        }
    }

    /// The open port (None while lost).
    pub(crate) fn port(&mut self) -> Option<&mut P> {
        self.port.as_mut()
    }

    pub(crate) fn is_open(&self) -> bool {
        self.port.is_some()
    }

    /// Successful reopens since the bus was created.
    pub(crate) fn reconnects(&self) -> u64 {
        self.reconnects
    }

    /// The error that says the bus is down, and why.
    pub(crate) fn down(&self, reason: String) -> BusError {
        BusError::Disconnected {
            port: self.path.clone(),
            reason,
        }
    }

    /// The port went away at `now`: drop it and schedule the first reopen `first` later.
    /// A second loss before a reopen changes nothing (the back-off runs on). Returns the error
    /// to hand the caller.
    pub(crate) fn lose(&mut self, now: Instant, reason: String) -> BusError {
        if self.port.take().is_some() {
            log::warn!("{} port {} lost: {reason}", self.who, self.path);
            self.pause = self.first.min(self.max);
            self.next_attempt = now + self.pause;
        }
        self.down(reason)
    }

    /// How long until the next reopen attempt is due (zero: now); `None` while open.
    pub(crate) fn wait(&self, now: Instant) -> Option<Duration> {
        match self.port {
            Some(_) => None,
            None => Some(self.next_attempt.saturating_duration_since(now)),
        }
    }

    /// Make sure the port is open at `now`: `Ok(false)` when it was, `Ok(true)` when `open`
    /// just reopened it (the caller then resets what it knew of the devices), or
    /// [`BusError::Disconnected`] when no attempt is due yet or the attempt failed (the pause
    /// then doubles, up to `max`). `open` is only called when an attempt is due.
    pub(crate) fn ensure<E: Display>(
        &mut self,
        now: Instant,
        open: impl FnOnce() -> Result<P, E>,
    ) -> Result<bool, BusError> {
        match self.wait(now) {
            None => return Ok(false),
            Some(left) if !left.is_zero() => {
                return Err(self.down(format!(
                    "reconnecting, next attempt in {:.3} s",
                    left.as_secs_f64()
                )))
            }
            Some(_) => {}
        }
        match open() {
            Ok(p) => {
                log::info!("{} port {} reopened", self.who, self.path);
                self.port = Some(p);
                self.reconnects += 1;
                self.pause = self.first.min(self.max);
                Ok(true)
            }
            Err(e) => {
                self.pause = (self.pause * 2).min(self.max);
                self.next_attempt = now + self.pause;
                Err(self.down(format!(
                    "reopen failed: {e}; next attempt in {:.3} s",
                    self.pause.as_secs_f64()
                )))
            }
        }
    }
}

impl Reconnect<SerialStream> {
    /// Open the serial port of the bus `cfg` describes ([`BusError::Open`] when it cannot be).
    pub(crate) fn open(
        cfg: &BusConfig,
        who: &'static str,
        first: Duration,
    ) -> Result<Self, BusError> {
        let port = open_serial(cfg).map_err(|source| BusError::Open {
            port: cfg.port.clone(),
            source,
        })?;
        Ok(Self::for_bus(port, cfg, who, first))
    }

    /// [`Reconnect::ensure`] with [`open_serial`] at this moment.
    pub(crate) fn reopen_if_due(&mut self, cfg: &BusConfig) -> Result<bool, BusError> {
        self.ensure(Instant::now(), || open_serial(cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(k: u64) -> Duration {
        Duration::from_millis(k)
    }

    fn link(first_ms: u64, max_ms: u64) -> Reconnect<u32> {
        Reconnect::new(7, "/dev/ttyX", "test", ms(first_ms), ms(max_ms))
    }

    /// Attempts `r` makes on calls every millisecond from `t0` for `until` ms, all failing:
    /// the offsets (ms) at which it tried to open.
    fn attempts(r: &mut Reconnect<u32>, t0: Instant, until: u64) -> Vec<u64> {
        let mut tried = Vec::new();
        for k in 0..=until {
            let res = r.ensure(t0 + ms(k), || {
                tried.push(k);
                Err::<u32, _>("no such file")
            });
            assert!(matches!(res, Err(BusError::Disconnected { .. })), "{res:?}");
        }
        tried
    }

    #[test]
    fn an_open_port_is_left_alone() {
        let mut r = link(20, 1000);
        let res = r.ensure(Instant::now(), || -> Result<u32, &str> {
            panic!("opened while open")
        });
        assert!(matches!(res, Ok(false)));
        assert_eq!(r.wait(Instant::now()), None);
        assert_eq!(r.port(), Some(&mut 7));
    }

    #[test]
    fn back_off_doubles_from_the_loss_up_to_the_cap() {
        let mut r = link(20, 100);
        let t0 = Instant::now();
        let e = r.lose(t0, "end of file".into());
        assert!(matches!(e, BusError::Disconnected { .. }));
        assert!(!r.is_open());
        assert_eq!(r.wait(t0), Some(ms(20)));
        // Due at 20, then pauses of 40, 80, and 100 (the cap) from there on.
        assert_eq!(attempts(&mut r, t0, 600), [20, 60, 140, 240, 340, 440, 540]);
        assert_eq!(r.reconnects(), 0);
    }

    #[test]
    fn calls_before_the_attempt_is_due_fail_at_once_and_say_when() {
        let mut r = link(50, 1000);
        let t0 = Instant::now();
        r.lose(t0, "read: EIO".into());
        let res = r.ensure(t0 + ms(10), || -> Result<u32, &str> { panic!("not due") });
        match res {
            Err(BusError::Disconnected { port, reason }) => {
                assert_eq!(port, "/dev/ttyX");
                assert!(reason.contains("0.040 s"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_good_open_counts_and_resets_the_back_off() {
        let mut r = link(10, 1000);
        let t0 = Instant::now();
        r.lose(t0, "gone".into());
        assert_eq!(attempts(&mut r, t0, 100), [10, 30, 70]);
        // The next is due at 70 + 80 = 150.
        assert!(r.ensure(t0 + ms(149), || Ok::<u32, &str>(8)).is_err());
        assert!(matches!(
            r.ensure(t0 + ms(150), || Ok::<u32, &str>(8)),
            Ok(true)
        ));
        assert_eq!(r.reconnects(), 1);
        assert_eq!(r.port(), Some(&mut 8));
        // Lost again: back to the first pause, not the doubled one.
        let t1 = t0 + ms(200);
        r.lose(t1, "gone again".into());
        assert_eq!(r.wait(t1), Some(ms(10)));
        assert_eq!(attempts(&mut r, t1, 35), [10, 30]);
        assert!(matches!(
            r.ensure(t1 + ms(70), || Ok::<u32, &str>(9)),
            Ok(true)
        ));
        assert_eq!(r.reconnects(), 2);
    }

    #[test]
    fn a_second_loss_does_not_restart_the_back_off() {
        let mut r = link(10, 1000);
        let t0 = Instant::now();
        r.lose(t0, "a".into());
        assert_eq!(attempts(&mut r, t0, 40), [10, 30]);
        // Next due at 70; another loss report at 50 must not pull it in to 60.
        r.lose(t0 + ms(50), "b".into());
        assert_eq!(r.wait(t0 + ms(50)), Some(ms(20)));
    }

    #[test]
    fn a_cap_below_the_first_pause_caps_it_and_zero_retries_every_call() {
        let mut r = link(50, 30);
        let t0 = Instant::now();
        r.lose(t0, "x".into());
        assert_eq!(attempts(&mut r, t0, 100), [30, 60, 90]);
        let mut r = link(50, 0);
        r.lose(t0, "x".into());
        assert_eq!(attempts(&mut r, t0, 3), [0, 1, 2, 3]);
    }

    #[test]
    fn the_cap_comes_from_the_config() {
        let mut cfg = BusConfig {
            protocol: super::super::Protocol::Dxl,
            port: "/dev/null".into(),
            baud: 57_600,
            half_duplex: false,
            read_timeout_s: 0.01,
            reconnect_backoff_max_s: 1.5,
            stream_rate_hz: 0.0,
            reply_spin_s: 0.0,
            safe_mode: super::super::ArmMode::Hold,
            joints: Vec::new(),
            ..Default::default()
        };
        assert_eq!(Reconnect::<u32>::max_of(&cfg), Duration::from_millis(1500));
        cfg.reconnect_backoff_max_s = -1.0;
        assert_eq!(Reconnect::<u32>::max_of(&cfg), Duration::ZERO);
        cfg.reconnect_backoff_max_s = f64::NAN;
        assert_eq!(Reconnect::<u32>::max_of(&cfg), Duration::ZERO);
        cfg.reconnect_backoff_max_s = f64::INFINITY;
        assert_eq!(Reconnect::<u32>::max_of(&cfg), MAX_PAUSE);
    }
}
