//! One cycle, stage by stage: read the arm, make the model-order state, let the supervisor
//! judge, follow the commander's standby/active, then the law, the limiter and the write (or
//! a poll when nothing is written). Every instant the cycle reads comes from its clock.

use std::time::Duration;

use nalgebra::Vector3;

use crate::arm::ArmBus;
use crate::config::Freshness;
use crate::control::{ControlInput, Controller, LimiterInput};
use crate::joints::{ArmMode, JointCommand, JointVec};
use crate::model::{Jacobian, Pose, MAX_DOF};

use super::super::clock::Clock;
use super::super::supervisor::{Fault, Verdict};
use super::super::vehicle::base_motion;
use super::{Command, Cycle, Step};

/// What the supervisor's verdict left this cycle to do.
struct Assessed {
    /// The law may run.
    control: bool,
    /// A fault entered this cycle.
    entered: Option<Fault>,
}

impl<C: Controller> Cycle<C> {
    /// One cycle at time `t_s` (the cycle's time base); the sample ages and the compute and
    /// bus times are measured with `clock`'s instants.
    pub async fn step_on<B: ArmBus, K: Clock + ?Sized>(
        &mut self,
        bus: &mut B,
        clock: &K,
        t_s: f64,
        cmd: &Command,
    ) -> Step {
        self.write_s = 0.0;
        self.written_at = None;
        self.guard_reading = None;
        let (link_ok, read_s) = self.read(bus, clock).await;
        self.side_readings(bus, t_s, link_ok).await;
        let fresh = self.model_state(clock, link_ok);
        self.sensor_at_tool(clock, cmd, fresh);
        let assessed = self.assess(bus, t_s, link_ok, fresh).await;
        self.keep_safe(bus, link_ok).await;
        self.follow_standby(bus, cmd, link_ok).await;
        let mut controlled = false;
        if assessed.control && self.active && cmd.active {
            controlled = self.control(bus, clock, t_s, cmd).await;
        }
        // nothing written: ask for the next state all the same, so that the next read does
        // not have to ask and wait (BPL over UDP; other drivers do nothing)
        if !controlled && link_ok {
            let poll_started = clock.instant();
            if let Err(e) = bus.poll().await {
                log::debug!("cycle: poll failed: {e}");
            }
            self.write_s = clock.instant().duration_since(poll_started).as_secs_f64();
        }
        // the bus's share of the cycle: the read and the write (health polls and mode changes,
        // rare, are left out)
        self.bus_s = read_s + self.write_s;
        self.timing.bus.record_s(self.bus_s);
        self.stats.cycles += 1;
        Step {
            link_ok,
            fresh,
            controlled,
            fault: self.supervisor.fault(),
            entered: assessed.entered,
        }
    }

    /// The arm's state from the bus: whether the link answered, and how long the read took, s.
    async fn read<B: ArmBus, K: Clock + ?Sized>(&mut self, bus: &mut B, clock: &K) -> (bool, f64) {
        let read_started = clock.instant();
        let read = bus.read_state(&mut self.state).await;
        let read_s = clock.instant().duration_since(read_started).as_secs_f64();
        let link_ok = match read {
            Ok(()) => {
                if self.link_down {
                    log::info!("cycle: the arm's link is back");
                    self.link_down = false;
                }
                true
            }
            Err(e) => {
                self.stats.bus_errors += 1;
                if !self.link_down {
                    log::warn!("cycle: reading the arm failed: {e}");
                    self.link_down = true;
                }
                false
            }
        };
        (link_ok, read_s)
    }

    /// The wrist sensor's reading that came with the read, and the devices' flags now and then.
    async fn side_readings<B: ArmBus>(&mut self, bus: &mut B, t_s: f64, link_ok: bool) {
        // the wrist sensor's reading, when the driver gets it with every read
        if let Some(w) = bus.latest_force_torque() {
            self.force_torque = Some(w);
        }
        // the devices' own flags, now and then (each poll costs a round of the bus)
        if link_ok && t_s >= self.next_health_s {
            self.next_health_s = t_s + self.cfg.supervisor.health_poll_s;
            match bus.health().await {
                Ok(h) => {
                    self.flags = h
                        .devices
                        .iter()
                        .find(|d| d.hardware_flags != 0)
                        .map(|d| (d.device_id, d.hardware_flags));
                    if h.force_torque.is_some() {
                        self.force_torque = h.force_torque;
                    }
                }
                Err(e) => log::debug!("cycle: health poll failed: {e}"),
            }
        }
    }

    /// The model-order joint state and torques from the bus's; whether every model joint is
    /// fresh (or recent enough to be controlled on).
    fn model_state<K: Clock + ?Sized>(&mut self, clock: &K, link_ok: bool) -> bool {
        // a joint whose reply is late is used at its previous sample while that is recent
        // (validated to 0-0.1 s with the config; a bad value built in code counts as 0)
        let max_age =
            Duration::try_from_secs_f64(self.cfg.supervisor.max_sample_age_s).unwrap_or_default();
        let state = self.map.model_state_aged(
            &self.state,
            Some((clock.instant(), max_age)),
            &mut self.q,
            &mut self.qd,
            &mut self.current_a,
        );
        let fresh = link_ok && state != Freshness::Stale;
        if link_ok && state != Freshness::Fresh {
            self.stats.stale_cycles += 1;
            if fresh {
                self.stats.held_cycles += 1;
            }
        }
        if fresh {
            for k in 0..self.map.dof() {
                let tr = &self.map.model_joint(k).transmission;
                self.tau_measured[k] = tr.torque_from_current(self.current_a[k]);
            }
        }
        fresh
    }

    /// The wrist sensor's reading at the tool point, at the joints read with it.
    fn sensor_at_tool<K: Clock + ?Sized>(&mut self, clock: &K, cmd: &Command, fresh: bool) {
        let Some(s) = self.sensor.as_deref_mut() else {
            return;
        };
        if cmd.tare_sensor {
            s.tare_next();
        }
        let reading = self.force_torque.as_ref().filter(|_| fresh);
        let pose = match (reading, self.kinematics.as_deref_mut()) {
            (Some(_), Some(k)) => k
                .model
                .forward_kinematics(&self.q, &mut k.ws)
                .ok()
                .map(|p| p.isometry()),
            _ => None,
        };
        s.update(&self.q, pose.as_ref(), reading, clock.instant());
    }

    /// The supervisor's verdict on this cycle: a fault entered, or cleared (the arm enabled
    /// again if it was being controlled, else in standby).
    async fn assess<B: ArmBus>(
        &mut self,
        bus: &mut B,
        t_s: f64,
        link_ok: bool,
        fresh: bool,
    ) -> Assessed {
        let mut out = Assessed {
            control: false,
            entered: None,
        };
        match self.supervisor.assess(t_s, link_ok, fresh, self.flags) {
            Verdict::Control => out.control = true,
            Verdict::Skip | Verdict::Holding => {}
            Verdict::Enter(f) => {
                self.stats.faults += 1;
                log::warn!("cycle: {f}: arm to {:?}", self.cfg.safe_mode);
                self.safe_pending = true;
                out.entered = Some(f);
            }
            // back from a fault: enabled again if the arm was being controlled, else standby
            Verdict::Resume => match bus
                .set_mode(if self.active {
                    ArmMode::Enabled
                } else {
                    self.cfg.safe_mode
                })
                .await
            {
                Ok(()) => {
                    log::info!("cycle: fault cleared, controlling again");
                    self.controller.reset();
                    self.last_control_t = None;
                    out.control = true;
                }
                Err(e) => {
                    log::warn!("cycle: could not enable the arm again: {e}");
                    self.supervisor.hold(Fault::LinkLost);
                    self.safe_pending = true;
                }
            },
        }
        out
    }

    /// While a fault holds: count the cycle, and ask for the safe mode until it is known set
    /// (the link may be down).
    async fn keep_safe<B: ArmBus>(&mut self, bus: &mut B, link_ok: bool) {
        if self.supervisor.fault().is_none() {
            return;
        }
        self.stats.safe_cycles += 1;
        if self.safe_pending && link_ok {
            match bus.set_mode(self.cfg.safe_mode).await {
                Ok(()) => self.safe_pending = false,
                Err(e) => log::debug!("cycle: safe mode not set yet: {e}"),
            }
        }
    }

    /// Standby <-> active as the command asks: the arm enabled (and the law reset) or put in
    /// its safe mode.
    async fn follow_standby<B: ArmBus>(&mut self, bus: &mut B, cmd: &Command, link_ok: bool) {
        if cmd.active == self.active || !link_ok || self.supervisor.fault().is_some() {
            return;
        }
        let mode = if cmd.active {
            ArmMode::Enabled
        } else {
            self.cfg.safe_mode
        };
        match bus.set_mode(mode).await {
            Ok(()) => {
                log::info!(
                    "cycle: arm {}",
                    if cmd.active { "enabled" } else { "to standby" }
                );
                self.active = cmd.active;
                self.controller.reset();
                self.last_control_t = None;
            }
            Err(e) => log::warn!("cycle: could not set the arm to {mode:?}: {e}"),
        }
    }

    /// The law, the limiter and the write. False when nothing was written.
    async fn control<B: ArmBus, K: Clock + ?Sized>(
        &mut self,
        bus: &mut B,
        clock: &K,
        t_s: f64,
        cmd: &Command,
    ) -> bool {
        self.base = base_motion(&cmd.vehicle, &self.cfg.t_body_base, &Vector3::zeros());
        let dt = self.last_control_t.map_or(0.0, |l| (t_s - l).max(0.0));
        self.last_control_t = Some(t_s);
        if let Some(f) = cmd
            .max_contact_force_n
            .filter(|f| f.is_finite() && *f > 0.0)
        {
            self.limiter.set_max_contact_force_n(f);
        }
        if !self.update_law(clock, dt, cmd) {
            return false;
        }
        self.update_guard(dt);
        self.limit_to_commands(cmd);
        self.write(bus, clock).await
    }

    /// The law's update at the measured state; false if it failed.
    fn update_law<K: Clock + ?Sized>(&mut self, clock: &K, dt: f64, cmd: &Command) -> bool {
        let n = self.map.dof();
        // a continuous joint's reference is an angle modulo a turn: the law follows the one
        // nearest the measured angle (which the joint map unwrapped), never a turn away
        let mut setpoint = cmd.setpoint;
        for k in 0..n.min(setpoint.q.len()) {
            let l = &self.map.model_joint(k).limits;
            setpoint.q[k] = l.nearest_turn(setpoint.q[k], self.q[k]);
        }
        let input = ControlInput {
            dt_s: dt,
            q: &self.q,
            qd: &self.qd,
            tau_measured: &self.tau_measured,
            base: &self.base,
            setpoint: &setpoint,
            sensor_wrench: self.sensor.as_ref().and_then(|s| s.wrench()),
        };
        let started = clock.instant();
        // a torque law leaves this None (a law replaced mid-run does not inherit velocities)
        self.out.velocity_rad_s = None;
        let updated = self.controller.update(&input, &mut self.out);
        self.compute_s = clock.instant().duration_since(started).as_secs_f64();
        self.timing.compute.record_s(self.compute_s);
        if let Err(e) = updated {
            log::warn!("cycle: the {} law failed: {e}", self.controller.name());
            return false;
        }
        true
    }

    /// The law-independent force guard's reading this cycle, if the cycle has one.
    fn update_guard(&mut self, dt: f64) {
        let Some(g) = self.guard.as_deref_mut() else {
            self.guard_reading = None;
            return;
        };
        // a gap in the control (standby, a fault) restarts its observer
        if dt > 0.1 {
            g.reset();
        }
        let sensor = self.sensor.as_ref().and_then(|s| s.wrench());
        self.guard_reading = match g.update(
            &self.q,
            &self.qd,
            &self.tau_measured,
            &self.base,
            sensor,
            dt,
        ) {
            Ok(r) => Some(r),
            Err(e) => {
                log::warn!("cycle: the force guard failed: {e}");
                None
            }
        };
    }

    /// The limiter, never bypassed (the contact force and tool speed with the model's
    /// Jacobian, each joint's velocity, position envelope and effort), then the joint map's
    /// bus commands, the jaw's with them.
    fn limit_to_commands(&mut self, cmd: &Command) {
        let n = self.map.dof();
        // the bodies' poses (base frame) for the keep-out checks, from the Jacobian's FK
        let mut poses: [Pose; MAX_DOF] = std::array::from_fn(|_| Pose::identity());
        let jacobian: Option<&Jacobian> = match self.kinematics.as_deref_mut() {
            Some(k) => k
                .model
                .tool_jacobian(&self.q, &mut k.ws, &mut k.jac)
                .ok()
                .map(|_| {
                    for (i, p) in poses.iter_mut().enumerate().take(n) {
                        *p = k.ws.body_pose(i);
                    }
                    &k.jac
                }),
            None => None,
        };
        let keepout = self.limiter.keepout().filter(|_| jacobian.is_some());
        let contact_force_n = match (&self.guard, &self.guard_reading) {
            (Some(_), Some(r)) => Some(r.limiting_force_n()),
            (Some(_), None) => None,
            (None, _) => self.out.force_estimate_n,
        };
        let limiter_input = LimiterInput {
            q: &self.q,
            qd: &self.qd,
            jacobian,
            contact_force_n,
        };
        match self.out.velocity_rad_s {
            None => {
                self.limited_velocity = None;
                self.limited.clone_from(&self.out.torque_nm);
                self.keepout_report =
                    keepout.map(|k| k.limit_torque(&poses[..n], &self.qd, &mut self.limited));
                self.limiter.apply_flagged(
                    &limiter_input,
                    &mut self.limited,
                    &mut self.stats.limiter,
                    &mut self.limit_flags,
                );
                // the joint map's command for each torque: within the effort limit, then as
                // motor current within the current limit (or, in torque mode, the torque itself)
                for k in 0..n {
                    let (c, clamped) = self.map.torque_command(k, self.limited[k]);
                    if clamped.any() {
                        self.stats.clamped_commands += 1;
                    }
                    self.model_cmds[k] = c;
                }
            }
            Some(v) => {
                // velocity-resolved: the limiter's velocity form (velocity limit, position
                // envelope, contact force, tool speed), then each joint's velocity command
                // within its limits (model order; the driver maps it to the device)
                let mut v = v;
                self.keepout_report = keepout.map(|k| k.limit_velocity(&poses[..n], &mut v));
                self.limiter.apply_velocity(
                    &limiter_input,
                    &mut v,
                    &mut self.stats.limiter,
                    &mut self.limit_flags,
                );
                self.limited = JointVec::zeros(n);
                for k in 0..n {
                    let limits = &self.map.model_joint(k).limits;
                    let (c, clamped) = limits.enforce(JointCommand::Velocity(v[k]));
                    if clamped.any() {
                        self.stats.clamped_commands += 1;
                    }
                    self.model_cmds[k] = c;
                }
                self.limited_velocity = Some(v);
            }
        }
        let jaw = match self.map.jaw() {
            Some(j) => {
                let (c, clamped) = j.limits.enforce(cmd.jaw);
                if clamped.any() {
                    self.stats.clamped_commands += 1;
                }
                c
            }
            None => JointCommand::None,
        };
        self.map
            .bus_commands(&self.model_cmds[..n], jaw, &mut self.bus_cmds);
    }

    /// The bus commands out; false if the write failed.
    async fn write<B: ArmBus, K: Clock + ?Sized>(&mut self, bus: &mut B, clock: &K) -> bool {
        let nb = self.map.bus_len();
        let write_started = clock.instant();
        let written = bus.write(&self.bus_cmds[..nb]).await;
        let now = clock.instant();
        self.write_s = now.duration_since(write_started).as_secs_f64();
        if let Err(e) = written {
            self.stats.bus_errors += 1;
            log::warn!("cycle: writing the arm failed: {e}");
            return false;
        }
        self.written_at = Some(now);
        self.stats.controlled_cycles += 1;
        true
    }
}
