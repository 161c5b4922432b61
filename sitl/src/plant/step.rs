//! The physics step, one private function per stage, in the order [`Plant::step`] runs them.

use nalgebra::{Matrix3, Vector3};
use rand_distr::{Distribution, StandardNormal};

use mavarm::model::{cholesky_solve, BaseMotion, Pose, Terms, Wrench, MAX_DOF};

use crate::contact::ContactState;
use crate::io::{DeviceMode, SimArm, SimDevice};

use super::{
    quantise, BaseMotionSource, BaseSample, Measured, Plant, PlantError, PlantFaultKind, MAX_DELAY,
};

/// The state the step starts from: time, base, and the joints before integration.
struct StepStart {
    t: f64,
    bs: BaseSample,
    r_wb: Matrix3<f64>,
    /// The base's motion with the scenario's water current added.
    motion: BaseMotion,
    q: [f64; MAX_DOF],
    qd: [f64; MAX_DOF],
}

/// What the actuators stage produces.
struct Drive {
    /// Motor torque plus the stops', N·m.
    tau: [f64; MAX_DOF],
    /// Motor torque alone, N·m.
    tau_motor: [f64; MAX_DOF],
    cur: [f64; MAX_DOF],
}

/// The tool and the contact at the start of the step.
struct Kinematics {
    pose: Pose,
    tw: [f64; 6],
    p_tool: Vector3<f64>,
    v_tool: Vector3<f64>,
    w_base_world: Vector3<f64>,
    v_base_world: Vector3<f64>,
    contact: ContactState,
    wrench: Wrench,
}

fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl Plant {
    /// The joints' friction is the stick/slip model (not the model's smooth one, nor off).
    fn stick_slip(&self) -> bool {
        self.cfg.terms.friction && !self.cfg.smooth_friction
    }

    fn has_friction(&self, k: usize) -> bool {
        self.cfg.params.joints[k].friction_coulomb > 0.0
            || self.cfg.actuators[k].friction_static_nm > 0.0
    }

    fn stalled(&self, j: usize) -> bool {
        self.cfg
            .faults
            .iter()
            .any(|f| f.kind == PlantFaultKind::Stall { joint: j } && f.active_at(self.t))
    }
    fn over_temperature(&self, d: usize) -> bool {
        self.cfg
            .faults
            .iter()
            .any(|f| f.kind == PlantFaultKind::OverTemperature { device: d } && f.active_at(self.t))
    }

    fn resolve(&mut self, arm: &SimArm) -> Result<(), PlantError> {
        let count = self.n + usize::from(self.cfg.jaw.is_some());
        for k in 0..count {
            let name = if k < self.n {
                self.names[k].as_str()
            } else {
                self.cfg.jaw.as_ref().map_or("jaw", |j| j.name.as_str())
            };
            let ok = self.dev[k]
                .index
                .is_some_and(|i| arm.devices.get(i).is_some_and(|d| d.joint == name));
            if !ok {
                let idx = arm.devices.iter().position(|d| d.joint == name);
                if idx.is_none() {
                    return Err(PlantError::MissingDevice {
                        joint: name.to_string(),
                    });
                }
                self.dev[k].index = idx;
            }
        }
        Ok(())
    }

    /// The motor current a device drives this step, from its mode and its own (undelayed) encoder.
    fn device_current(&mut self, k: usize, dev: &SimDevice) -> f64 {
        let linear = k >= self.n;
        let (gains, x_true, max_a) = if linear {
            let j = self.cfg.jaw.as_ref();
            (
                self.cfg.jaw_loops,
                self.jaw_x,
                j.map_or(0.0, |j| j.current_max_a),
            )
        } else {
            (
                self.cfg.joint_loops,
                self.q[k],
                self.cfg.actuators[k].current_max_a,
            )
        };
        let k_out = if linear {
            self.cfg
                .jaw
                .as_ref()
                .map_or(1.0, |j| j.force_per_amp_n_per_a)
        } else {
            self.cfg.actuators[k].torque_per_amp_nm_per_a
        };
        let k_out = if k_out > 0.0 { k_out } else { 1.0 };
        let limit = dev.current_limit_a.map_or(max_a, |l| l.abs().min(max_a));
        let st = &mut self.dev[k];
        let mode_changed =
            std::mem::discriminant(&st.last_mode) != std::mem::discriminant(&dev.mode);
        if mode_changed {
            st.integral = 0.0;
            if dev.mode == DeviceMode::Hold {
                st.hold_position = if st.enc_init { st.enc_pos } else { x_true };
            }
        }
        st.last_mode = dev.mode;
        let (x, v) = (st.enc_pos, st.enc_vel);
        let dt = self.dt;
        let i = match dev.mode {
            DeviceMode::Off => 0.0,
            DeviceMode::Current(i) => i,
            // the same motor and clamps as current mode: the device's own conversion
            DeviceMode::Torque(t) => t / k_out,
            DeviceMode::Hold => {
                (gains.hold_kp * (st.hold_position - x) - gains.hold_kd * v) / k_out
            }
            DeviceMode::Position(p) => {
                let p = dev
                    .position_limits
                    .map_or(p, |(lo, hi)| if lo < hi { p.clamp(lo, hi) } else { p });
                (gains.position_kp * (p - x) - gains.position_kd * v) / k_out
            }
            DeviceMode::Velocity(vs) => {
                let vs = dev
                    .velocity_limit
                    .map_or(vs, |l| vs.clamp(-l.abs(), l.abs()));
                let e = vs - v;
                let unclamped =
                    (gains.velocity_kp * e + gains.velocity_ki * (st.integral + e * dt)) / k_out;
                // anti-windup: integrate only while not saturated in the same direction
                if unclamped.abs() < limit || unclamped.signum() != e.signum() {
                    st.integral += e * dt;
                }
                (gains.velocity_kp * e + gains.velocity_ki * st.integral) / k_out
            }
        };
        let i = if i.is_finite() {
            i.clamp(-limit, limit)
        } else {
            0.0
        };
        st.current_a = i;
        i
    }

    /// One physics step: read the devices' commands, integrate, write the sensors back.    /// One physics step: read the devices' commands, integrate, write the sensors back.
    pub fn step(
        &mut self,
        arm: &mut SimArm,
        base: &mut dyn BaseMotionSource,
    ) -> Result<(), PlantError> {
        self.resolve(arm)?;
        let dt = self.dt;
        let t = self.t;
        let bs = base.sample(t);
        let r_wb = bs.t_world_base.rotation.to_rotation_matrix().into_inner();
        let mut motion = bs.motion;
        motion.water_velocity += r_wb.transpose() * self.cfg.water_current_world_m_s;

        let drive = self.actuators(arm);
        let start = StepStart {
            t,
            bs,
            r_wb,
            motion,
            q: self.q,
            qd: self.qd,
        };
        let mut kin = self.kinematics_and_contact(&start)?;
        // what an object in the jaws pulls on the tool with (as a force on the environment)
        let f_obj = r_wb.transpose() * self.objects.force_on_tool_world();
        kin.wrench -= Wrench::new(f_obj.x, f_obj.y, f_obj.z, 0.0, 0.0, 0.0);
        self.read_force_torque(arm, &kin);
        self.record_truth(&start, &drive, &kin);
        let qdd = self.accelerations(&start, &drive.tau, &kin.wrench)?;
        self.integrate(&qdd, t)?;
        let jaw_cur = self.drive_jaw(arm);
        self.step_objects(t, dt);

        self.t = (self.steps + 1) as f64 * dt;
        self.steps += 1;

        self.publish_sensors(arm, &drive.cur, jaw_cur);
        Ok(())
    }

    /// The joints' motor currents and torques from the devices' modes, plus the stops.
    fn actuators(&mut self, arm: &SimArm) -> Drive {
        let n = self.n;
        let mut tau = [0.0; MAX_DOF];
        let mut tau_motor = [0.0; MAX_DOF];
        let mut cur = [0.0; MAX_DOF];
        for k in 0..n {
            let idx = self.dev[k].index.unwrap_or(0);
            let dev = arm.devices[idx].clone_mode();
            let i = self.device_current(k, &dev);
            let a = &self.cfg.actuators[k];
            let tm = (i * a.torque_per_amp_nm_per_a).clamp(-a.effort_max_nm, a.effort_max_nm);
            cur[k] = i;
            tau_motor[k] = tm;
            tau[k] = tm;
            self.apply_stop(k, &mut tau[k]);
        }
        Drive {
            tau,
            tau_motor,
            cur,
        }
    }

    /// Joint `k`'s stop, a one-sided spring-damper past either position limit, added to `tau`.
    fn apply_stop(&self, k: usize, tau: &mut f64) {
        let a = &self.cfg.actuators[k];
        if let Some((lo, hi)) = a.position_limits_rad {
            let s = &self.cfg.stops;
            let (q, qd) = (self.q[k], self.qd[k]);
            if q > hi {
                *tau -= (s.stiffness_nm_per_rad * (q - hi) + s.damping_nm_s_per_rad * qd).max(0.0);
            } else if q < lo {
                *tau += (s.stiffness_nm_per_rad * (lo - q) - s.damping_nm_s_per_rad * qd).max(0.0);
            }
        }
    }

    /// The tool's pose and twist at the present state, and the environment's reaction to it.
    fn kinematics_and_contact(&mut self, s: &StepStart) -> Result<Kinematics, PlantError> {
        let n = self.n;
        let (q, qd) = (&s.q, &s.qd);
        let pose = self
            .model
            .tool_jacobian(&q[..n], &mut self.ws, &mut self.jac)?;
        let mut tw = [0.0; 6];
        for (r, tr) in tw.iter_mut().enumerate() {
            *tr = (0..n).map(|c| self.jac[(r, c)] * qd[c]).sum();
        }
        let p_tool = pose.translation;
        let v_tool = Vector3::new(tw[0], tw[1], tw[2]);
        let w_base_world = s.r_wb * s.motion.omega;
        let v_base_world = s.r_wb * s.motion.linear_velocity;
        let contact = self.cfg.environment.evaluate(
            &p_tool,
            &v_tool,
            &s.bs.t_world_base,
            &v_base_world,
            &w_base_world,
        );
        let fe = contact.force_on_env_base;
        let wrench = Wrench::new(fe.x, fe.y, fe.z, 0.0, 0.0, 0.0);
        Ok(Kinematics {
            pose,
            tw,
            p_tool,
            v_tool,
            w_base_world,
            v_base_world,
            contact,
            wrench,
        })
    }

    /// The wrist force/torque sensor's reading of the contact force, when the arm has one.
    fn read_force_torque(&mut self, arm: &mut SimArm, kin: &Kinematics) {
        let fe = kin.contact.force_on_env_base;
        if let Some(ft) = &self.cfg.force_torque {
            let mut r = ft.ideal_reading(&kin.pose.isometry(), &(-fe));
            for (k, v) in r.iter_mut().enumerate() {
                let std = if k < 3 {
                    ft.force_noise_std_n
                } else {
                    ft.torque_noise_std_nm
                };
                let z: f64 = StandardNormal.sample(&mut self.ft_rng);
                *v += ft.bias[k] + std * z;
            }
            arm.force_torque = Some(r);
        }
    }

    /// The truth at the start of the step, and its log entry when one is due.
    fn record_truth(&mut self, s: &StepStart, d: &Drive, kin: &Kinematics) {
        let (r_wb, tw) = (s.r_wb, kin.tw);
        let t_base_tool = kin.pose.isometry();
        let t_world_tool = s.bs.t_world_base * t_base_tool;
        let r_tool = r_wb * kin.v_tool;
        let lin_w = kin.v_base_world + kin.w_base_world.cross(&(r_wb * kin.p_tool)) + r_tool;
        let ang_w = kin.w_base_world + r_wb * Vector3::new(tw[3], tw[4], tw[5]);
        let tr = &mut self.truth;
        tr.t_s = s.t;
        tr.n = self.n;
        tr.q = s.q;
        tr.qd = s.qd;
        tr.tau_motor = d.tau_motor;
        tr.current_a = d.cur;
        tr.jaw_m = self.jaw_x;
        tr.jaw_m_s = self.jaw_v;
        tr.t_base_tool = t_base_tool;
        tr.t_world_tool = t_world_tool;
        tr.twist_tool_base = tw;
        tr.twist_tool_world = [lin_w.x, lin_w.y, lin_w.z, ang_w.x, ang_w.y, ang_w.z];
        tr.contact = kin.contact;
        tr.t_world_base = s.bs.t_world_base;
        if self.log_every > 0
            && self.steps % self.log_every == 0
            && self.log.len() < self.log.capacity()
        {
            self.log.push(self.truth);
        }
    }

    /// Joint accelerations from `M q̈ = τ + τ_f − h − Jᵀ F` (`h` without the model's friction;
    /// `τ_f`, the stick/slip friction, is [`Plant::solve_friction`]'s).
    fn accelerations(
        &mut self,
        s: &StepStart,
        tau: &[f64; MAX_DOF],
        wrench: &Wrench,
    ) -> Result<[f64; MAX_DOF], PlantError> {
        let n = self.n;
        let (q, qd) = (&s.q, &s.qd);
        // the stick/slip friction is solved below; the smooth one is the model's own term
        let terms = Terms {
            friction: self.cfg.terms.friction && self.cfg.smooth_friction,
            ..self.cfg.terms
        };
        let mut h = [0.0; MAX_DOF];
        self.model.bias(
            &q[..n],
            &qd[..n],
            &s.motion,
            terms,
            &mut self.ws,
            &mut h[..n],
        )?;
        self.model
            .mass_matrix(&q[..n], terms, &mut self.ws, &mut self.m)?;
        let mut ext = [0.0; MAX_DOF];
        for k in 0..n {
            ext[k] = tau[k] - h[k] - self.jac.column(k).dot(wrench);
        }
        self.solve_friction(&ext, s.t)
    }

    /// Semi-implicit Euler on the joints; a slipping joint whose velocity would reverse sticks.
    fn integrate(&mut self, qdd: &[f64; MAX_DOF], t: f64) -> Result<(), PlantError> {
        let dt = self.dt;
        let friction_on = self.stick_slip();
        for k in 0..self.n {
            if self.stuck[k] || self.stalled(k) {
                self.qd[k] = 0.0;
                continue;
            }
            let v0 = self.qd[k];
            let mut v1 = v0 + qdd[k] * dt;
            if friction_on && self.has_friction(k) && v0 != 0.0 && v1 * v0 < 0.0 {
                v1 = 0.0;
                self.stuck[k] = true;
            }
            self.qd[k] = v1;
            self.q[k] += v1 * dt;
            if !self.q[k].is_finite() || !v1.is_finite() || v1.abs() > 1.0e3 {
                return Err(PlantError::Diverged {
                    t_s: t,
                    joint: k,
                    q: self.q[k],
                    qd: v1,
                });
            }
        }
        Ok(())
    }

    /// The jaws' device loop and axis for one step; the current it drew (0 without jaws).
    fn drive_jaw(&mut self, arm: &SimArm) -> f64 {
        let n = self.n;
        if self.cfg.jaw.is_some() {
            let idx = self.dev[n].index.unwrap_or(0);
            let dev = arm.devices[idx].clone_mode();
            let i = self.device_current(n, &dev);
            self.step_jaw(i);
            i
        } else {
            0.0
        }
    }

    /// The devices measure the new state and publish the delayed measurement, with their
    /// temperature, stall and supply flags.
    fn publish_sensors(&mut self, arm: &mut SimArm, cur: &[f64; MAX_DOF], jaw_cur: f64) {
        let n = self.n;
        let dt = self.dt;
        let sens = self.cfg.sensors;
        let alpha = 1.0 - (-std::f64::consts::TAU * sens.velocity_filter_hz * dt).exp();
        let count = n + usize::from(self.cfg.jaw.is_some());
        for k in 0..count {
            let (x, res, i) = if k < n {
                (self.q[k], sens.position_resolution_rad, cur[k])
            } else {
                (self.jaw_x, sens.position_resolution_m, jaw_cur)
            };
            let noise: f64 = StandardNormal.sample(&mut self.rng);
            let st = &mut self.dev[k];
            let xq = quantise(x, res);
            if st.enc_init {
                let raw = (xq - st.enc_prev) / dt;
                st.enc_vel += alpha * (raw - st.enc_vel);
            } else {
                st.enc_init = true;
            }
            st.enc_prev = xq;
            st.enc_pos = xq;
            let m = Measured {
                position: xq,
                velocity: st.enc_vel,
                current_a: i + sens.current_noise_std_a * noise,
            };
            st.delay_head = (st.delay_head + 1) % MAX_DELAY;
            st.delay[st.delay_head] = m;
            let out = st.delay[(st.delay_head + MAX_DELAY - sens.delay_steps) % MAX_DELAY];
            let stalled = k < n && self.stalled(k);
            let hot = self.over_temperature(k);
            if let Some(d) = self.dev[k].index.and_then(|i| arm.devices.get_mut(i)) {
                d.position = out.position;
                d.velocity = out.velocity;
                d.current_a = out.current_a;
                d.temperature_c = if hot {
                    sens.over_temperature_c
                } else {
                    sens.temperature_c
                };
                d.over_temperature = hot;
                d.stalled = stalled;
                d.supply_voltage_v = sens.supply_voltage_v;
            }
        }
    }

    /// Accelerations with the stick/slip friction model (see the module doc).
    fn solve_friction(
        &mut self,
        ext: &[f64; MAX_DOF],
        _t: f64,
    ) -> Result<[f64; MAX_DOF], PlantError> {
        let n = self.n;
        let friction_on = self.stick_slip();
        let mut fric = [0.0; MAX_DOF];
        let mut locked = [false; MAX_DOF];
        for k in 0..n {
            let j = &self.cfg.params.joints[k];
            if self.stalled(k) {
                locked[k] = true;
                self.stuck[k] = true;
            } else if self.stuck[k] || (friction_on && self.qd[k] == 0.0 && self.has_friction(k)) {
                // at rest: held unless the holding torque exceeds the static friction
                locked[k] = true;
                self.stuck[k] = true;
            } else if friction_on {
                fric[k] = -j.friction_coulomb * sign(self.qd[k]) - j.friction_viscous * self.qd[k];
            }
        }
        let mut qdd = [0.0; MAX_DOF];
        for _ in 0..=n {
            let mut a = self.m;
            let mut b = [0.0; MAX_DOF];
            for r in 0..n {
                if locked[r] {
                    for c in 0..n {
                        a[(r, c)] = 0.0;
                        a[(c, r)] = 0.0;
                    }
                    a[(r, r)] = 1.0;
                    b[r] = 0.0;
                } else {
                    b[r] = ext[r] + fric[r];
                }
            }
            cholesky_solve(&mut a, n, &mut b[..n])?;
            qdd = b;
            // holding torques of the stuck (not stalled) joints
            let mut worst: Option<(usize, f64, f64)> = None;
            for k in 0..n {
                if !locked[k] || self.stalled(k) {
                    continue;
                }
                let mq: f64 = (0..n).map(|c| self.m[(k, c)] * qdd[c]).sum();
                let need = mq - ext[k];
                let fs = if friction_on {
                    self.cfg.actuators[k]
                        .friction_static_nm
                        .max(self.cfg.params.joints[k].friction_coulomb)
                } else {
                    0.0
                };
                let excess = need.abs() - fs;
                if excess > 1e-12 && worst.is_none_or(|(_, e, _)| excess > e) {
                    worst = Some((k, excess, need));
                }
            }
            match worst {
                None => break,
                Some((k, _, need)) => {
                    locked[k] = false;
                    self.stuck[k] = false;
                    fric[k] = if friction_on {
                        self.cfg.params.joints[k].friction_coulomb * sign(need)
                    } else {
                        0.0
                    };
                }
            }
        }
        for k in 0..n {
            if locked[k] {
                qdd[k] = 0.0;
            }
        }
        Ok(qdd)
    }

    /// The objects against the tool as it is now (the truth of this step) and the jaws.
    fn step_objects(&mut self, t: f64, dt: f64) {
        if self.objects.is_empty() {
            return;
        }
        let tr = &self.truth;
        let w = tr.twist_tool_world;
        let tool = super::objects::ToolMotion {
            p_world: tr.t_world_tool.translation.vector,
            v_world: Vector3::new(w[0], w[1], w[2]),
            water_world_m_s: self.cfg.water_current_world_m_s,
        };
        let closed = self.cfg.jaw.as_ref().map_or(0.0, |j| j.position_min_m);
        self.objects.step(t, dt, &tool, self.jaw_x - closed);
    }

    fn step_jaw(&mut self, current_a: f64) {
        let Some(j) = self.cfg.jaw.clone() else {
            return;
        };
        let dt = self.dt;
        let s = &self.cfg.stops;
        let mut f = current_a * j.force_per_amp_n_per_a;
        let (x, v) = (self.jaw_x, self.jaw_v);
        // an object between the fingers stops them at its width: its push is the grip force
        let mut grip = 0.0;
        if let Some((width, k, c)) = self.objects.jaw_stop() {
            let at = j.position_min_m + width;
            if x < at {
                grip = (k * (at - x) - c * v).max(0.0);
                f += grip;
            }
        }
        self.objects.set_grip_force(grip);
        if x > j.position_max_m {
            f -= (s.jaw_stiffness_n_per_m * (x - j.position_max_m) + s.jaw_damping_n_s_per_m * v)
                .max(0.0);
        } else if x < j.position_min_m {
            f += (s.jaw_stiffness_n_per_m * (j.position_min_m - x) - s.jaw_damping_n_s_per_m * v)
                .max(0.0);
        }
        let m = j.moving_mass_kg.max(1e-6);
        if self.jaw_stuck {
            if f.abs() <= j.friction_static_n.max(j.friction_coulomb_n) {
                self.jaw_v = 0.0;
                return;
            }
            self.jaw_stuck = false;
            let a = (f - j.friction_coulomb_n * sign(f)) / m;
            self.jaw_v = a * dt;
        } else {
            // viscous part implicit (it is stiff for a light jaw)
            let fc = -j.friction_coulomb_n * sign(v);
            let v1 = (v * m + (f + fc) * dt) / (m + j.friction_viscous_n_s_per_m * dt);
            if v != 0.0 && v1 * v < 0.0 || v == 0.0 && f.abs() <= j.friction_static_n {
                self.jaw_v = 0.0;
                self.jaw_stuck = true;
                return;
            }
            self.jaw_v = v1;
        }
        self.jaw_x += self.jaw_v * dt;
    }
}

/// The part of a device the plant reads, copied so that no borrow of the arm is held.
trait CloneMode {
    fn clone_mode(&self) -> SimDevice;
}

impl CloneMode for SimDevice {
    fn clone_mode(&self) -> SimDevice {
        // `joint` is not needed by the loops: keep the copy allocation-free.
        SimDevice {
            device_id: self.device_id,
            joint: String::new(),
            linear: self.linear,
            continuous: self.continuous,
            position: self.position,
            velocity: self.velocity,
            current_a: self.current_a,
            temperature_c: self.temperature_c,
            supply_voltage_v: self.supply_voltage_v,
            over_temperature: self.over_temperature,
            stalled: self.stalled,
            mode: self.mode,
            position_limits: self.position_limits,
            velocity_limit: self.velocity_limit,
            current_limit_a: self.current_limit_a,
        }
    }
}
