"""The arm as a MuJoCo model: the kinematics and inertials of `mavarm model urdf`, the rest from
the arm file (config/arms/*.toml).

From the arm file: each joint's friction (viscous -> `damping`, Coulomb -> `frictionloss`, a dry
friction constraint of MuJoCo's own), its `armature`, whether it is continuous (no hard stops
then, whatever the URDF's +-2 pi), and per link the displaced volume and the centre of buoyancy,
applied by the plant as a force (buoyancy is not in URDF). The base frame (DH {0}) is MuJoCo's
world, z up, as on a level vehicle with the arm file's default mount (roll pi).
"""
import subprocess
import tomllib

import mujoco
import numpy as np

GRAVITY_M_S2 = 9.80665


def load_arm(path):
    with open(path, "rb") as f:
        return tomllib.load(f)


def urdf_from_mavarm(mavarm, arm_name):
    out = subprocess.run([mavarm, "model", "urdf", "--arm", arm_name], check=True,
                         capture_output=True, text=True)
    return out.stdout


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def link_point_in_body(rows, dh_frame, p):
    """A point given in DH frame {dh_frame} as (URDF body name, point in that body's frame).

    The URDF's body of the joint on row r is DH{r} * Rz(theta_r), and DH{r+1} is that body times
    Tz(d) Tx(a) Rx(alpha) of row r; a fixed row's Rz(theta_offset) is passed on to the row before.
    """
    p = np.asarray(p, dtype=float)
    j = dh_frame
    while j > 0:
        row = rows[j - 1]
        p = np.array([row["a_m"], 0.0, row["d_m"]]) + _rx(row["alpha_rad"]) @ p
        if row["kind"] == "revolute":
            return row["joint"] + "_link", p
        p = _rz(row["theta_offset_rad"]) @ p
        j -= 1
    return "base_link", p


class Arm:
    """The compiled model and what the plant needs of the arm file, joints base to tip."""

    def __init__(self, arm_file, urdf, timestep_s=0.001, density_kg_m3=1025.0):
        self.cfg = load_arm(arm_file)
        self.joints = self.cfg["joint"]
        self.names = [j["name"] for j in self.joints]
        self.density = density_kg_m3
        spec = mujoco.MjSpec.from_string(_with_compiler(urdf))
        spec.option.timestep = timestep_s
        spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
        spec.option.gravity = [0.0, 0.0, -GRAVITY_M_S2]
        for j in self.joints:
            sj = spec.joint(j["name"])
            sj.damping = j.get("friction_viscous_nm_s_per_rad", 0.0)
            sj.frictionloss = j.get("friction_coulomb_nm", 0.0)
            sj.armature = j.get("armature_kg_m2", 0.0)
            if j.get("continuous", False):
                sj.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        spec.body("tool").add_site(name="tool", pos=[0, 0, 0])
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.dof = [m.joint(n).dofadr[0] for n in self.names]
        self.qadr = [m.joint(n).qposadr[0] for n in self.names]
        self.tool_site = m.site("tool").id
        self.tool_body = m.body("tool").id
        self.continuous = [bool(j.get("continuous", False)) for j in self.joints]
        # output torque per ampere: Kt x gear ratio, no efficiency term (as the public Bravo
        # stacks convert: mA = 1000 tau / (Kt Gr); shared/reference/README.md)
        self.nm_per_a = [j["motor_torque_constant_nm_per_a"] * j["gear_ratio"] for j in self.joints]
        self.current_max_a = [j["current_max_a"] for j in self.joints]
        rows = self.cfg["dh"]
        per_body = {}
        for link in self.cfg["link"]:
            body, cob = link_point_in_body(rows, link["dh_frame"], link["cob_m"])
            if body == "base_link":
                continue  # fixed to the world: nothing to move
            v = link["volume_m3"]
            b = per_body.setdefault(m.body(body).id, [0.0, np.zeros(3)])
            b[0] += v
            b[1] += v * cob
        # the lifts on one body are parallel: one lift at their volume-weighted centre is the same
        bodies = sorted(per_body)
        lifts = np.array([per_body[b][0] * density_kg_m3 * GRAVITY_M_S2 for b in bodies])
        cobs = np.array([per_body[b][1] / per_body[b][0] for b in bodies]).reshape(-1, 3)
        # a slice where the bodies run on (numpy's fancy indexing costs 10 us a call)
        sel = (slice(bodies[0], bodies[-1] + 1) if bodies == list(range(bodies[0], bodies[-1] + 1))
               else np.array(bodies, dtype=int)) if bodies else np.array([], dtype=int)
        self.buoyancy = (sel, lifts, cobs[:, :, None])
        self.dof = np.array(self.dof)
        self.qadr = np.array(self.qadr)
        self._jacp = np.zeros((3, m.nv))

    def set_q(self, q):
        for a, v in zip(self.qadr, q):
            self.data.qpos[a] = v
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def q(self):
        return self.data.qpos[self.qadr]

    def qd(self):
        return self.data.qvel[self.dof]

    def tool(self):
        return self.data.site_xpos[self.tool_site]

    def tool_velocity(self):
        mujoco.mj_jacSite(self.model, self.data, self._jacp, None, self.tool_site)
        return self._jacp @ self.data.qvel

    def buoyancy_xfrc(self, xfrc):
        """Add every link's buoyancy (up, at its centre of buoyancy) to the Cartesian forces
        `xfrc` (nbody x 6: force, then torque about the body's centre of mass, world frame);
        kinematics must be current."""
        bodies, lifts, cobs = self.buoyancy
        if len(lifts) == 0:
            return
        d = self.data
        rot = d.xmat[bodies].reshape(-1, 3, 3)
        arm = d.xpos[bodies] + (rot @ cobs)[:, :, 0] - d.xipos[bodies]
        xfrc[bodies, 2] += lifts
        # the moment of a vertical force: r x (0, 0, L) = (r_y L, -r_x L, 0)
        xfrc[bodies, 3] += arm[:, 1] * lifts
        xfrc[bodies, 4] -= arm[:, 0] * lifts

    def holding_torques(self, q):
        """The joint torques that hold the arm still at `q` against gravity and buoyancy."""
        self.set_q(q)
        d = self.data
        d.xfrc_applied[:] = 0.0
        self.buoyancy_xfrc(d.xfrc_applied)
        d.qacc[:] = 0.0
        mujoco.mj_inverse(self.model, d)
        # qfrc_inverse includes what xfrc_applied does: the joints supply the rest
        applied = np.zeros(self.model.nv)
        for b in range(self.model.nbody):
            f = d.xfrc_applied[b]
            if f.any():
                mujoco.mj_applyFT(self.model, d, f[:3].copy(), f[3:].copy(), d.xipos[b].copy(), b,
                                  applied)
        tau = [float(d.qfrc_inverse[a] - applied[a]) for a in self.dof]
        d.xfrc_applied[:] = 0.0
        return tau


def _with_compiler(urdf):
    """Keep every link a body (the tool point included) and the URDF's inertials as given."""
    tag = '<mujoco><compiler fusestatic="false" discardvisual="true" inertiafromgeom="false"/></mujoco>'
    i = urdf.index(">", urdf.index("<robot")) + 1
    return urdf[:i] + tag + urdf[i:]
