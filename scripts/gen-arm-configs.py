#!/usr/bin/env python3
"""Writes config/arms/alpha5.toml and bravo7.toml from the shared reference table.

Run once by a developer when the reference changes (it needs ../shared/reference/reach_arms.toml);
the generated files are committed, so nothing at build or test time depends on this script.
Besides transcribing the datasheet facts, it derives each link's hydrodynamic cylinder:
axis along the segment between the link's joint axis and the next joint (in the link's DH
frame), length = that segment (at least 40 mm), radius from the displaced volume
(V = pi r^2 L), centred on the centre of buoyancy.
"""
import math
import os
import sys
import tomllib
from pathlib import Path


ROOT = Path(__file__).resolve().parent.parent
# ../shared next to the checkout (a worktree sits one level deeper), or $REACH_ARMS_REF
REF = next(
    (p for p in [Path(os.environ["REACH_ARMS_REF"])] if p.exists())
    if os.environ.get("REACH_ARMS_REF")
    else (d / "shared" / "reference" / "reach_arms.toml" for d in ROOT.parents
          if (d / "shared" / "reference" / "reach_arms.toml").exists()),
    ROOT.parent / "shared" / "reference" / "reach_arms.toml",
)


def _dh(theta, d, a, alpha):
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return [[ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0]]


def mul(a, b):
    return [[sum(a[i][k] * b[k][j] for k in range(4)) for j in range(4)] for i in range(4)]


def inv_rigid(t):
    r = [[t[j][i] for j in range(3)] for i in range(3)]
    p = [-sum(r[i][k] * t[k][3] for k in range(3)) for i in range(3)]
    return [r[0] + [p[0]], r[1] + [p[1]], r[2] + [p[2]], [0.0, 0.0, 0.0, 1.0]]


def apply(t, v):
    return [sum(t[i][k] * v[k] for k in range(3)) + t[i][3] for i in range(3)]


def norm(v):
    return math.sqrt(sum(x * x for x in v))


def frames_at_zero(rows):
    """Origins of DH frames {0}..{N} at q = 0, as 4x4 transforms from {0}."""
    t = [[1.0 if i == j else 0.0 for j in range(4)] for i in range(4)]
    out = [t]
    for r in rows:
        t = mul(t, _dh(r["theta_offset_rad"], r["d_m"], r["a_m"], r["alpha_rad"]))
        out.append(t)
    return out


def fmt(x):
    if isinstance(x, (list, tuple)):
        return "[" + ", ".join(fmt(v) for v in x) + "]"
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, str):
        return '"' + x + '"'
    v = float(x)
    if abs(v) < 1e-12:
        return "0.0"
    s = repr(round(v, 15)) if abs(v) >= 1e-4 else repr(v)
    if "e" not in s and "." not in s:
        s += ".0"
    return s


def cylinder(rows, link, frames, attached=False):
    """The link's cylinder in its DH frame (see the module docstring)."""
    j = link["dh_frame"]
    inv = inv_rigid(frames[j])
    moved_by = link.get("moved_by_dh_row")
    if moved_by is None:  # the fixed base: a short stub around its COB
        cob = link["cob_dh_m"]
        p0 = [cob[0], cob[1], cob[2] - 0.02]
        p1 = [cob[0], cob[1], cob[2] + 0.02]
    elif attached:  # rigid with an earlier link (closed jaws): from its frame to the tool
        a = [frames[j][i][3] for i in range(3)]
        b = [frames[-1][i][3] for i in range(3)]
        p0 = apply(inv, a)
        p1 = apply(inv, b)
    else:
        a = [frames[moved_by][i][3] for i in range(3)]
        # the next movable joint's origin, or the tool frame
        nxt = None
        for k in range(moved_by + 1, len(rows)):
            if rows[k]["kind"] != "fixed":
                nxt = k
                break
        f = frames[nxt] if nxt is not None else frames[moved_by + 1]
        b = [f[i][3] for i in range(3)]
        p0 = apply(inv, a)
        p1 = apply(inv, b)
    seg = [p1[i] - p0[i] for i in range(3)]
    length = norm(seg)
    if length < 0.04:
        # compact link: along the body axis of least inertia (diagonal of the tensor)
        inertia = link["inertia_com_dh_kg_m2"]
        k = min(range(3), key=lambda i: inertia[i][i])
        axis = [1.0 if i == k else 0.0 for i in range(3)]
        length = 0.04
    else:
        axis = [x / length for x in seg]
    radius = math.sqrt(link["volume_m3"] / (math.pi * length))
    return dict(radius_m=radius, length_m=length, axis=axis, center_m=link["cob_dh_m"])


# Joint friction IDENTIFIED on a real Bravo 7 (public Bravo 7 compliance stack of Heriot-Watt
# University; shared/reference/README.md, last section), base to wrist G..B: Coulomb and viscous
# per joint; static (breakaway) friction about 400 mA on every joint, i.e. 0.4 A x Kt x 120
# (no efficiency term, as that stack maps current to torque).
IDENTIFIED = {
    "bravo7": dict(
        coulomb={"G": 5.88, "F": 6.82, "E": 7.29, "D": 6.59, "C": 7.14, "B": 6.94},
        viscous={"G": 34.4, "F": 27.3, "E": 14.8, "D": 11.4, "C": 15.7, "B": 18.3},
        static_current_a=0.4,
        source="identified on a real Bravo 7 (Heriot-Watt Bravo 7 compliance stack; shared/reference/README.md)",
    ),
}

# Breakaway (static-friction) currents of a public Alpha 5 stack (shared/reference/README.md,
# the uvms-simulator section): about 43 mA on E, D, C and 10 mA on B. Through this file's own
# current-to-torque map (Kt x gear ratio x efficiency), the one the controller reads currents by.
STATIC_CURRENT_A = {"alpha5": {"E": 0.043, "D": 0.043, "C": 0.043, "B": 0.010}}

# Figures no datasheet gives: estimates, marked so in the files.
ESTIMATES = {
    "alpha5": dict(
        effort={"E": 9.0, "D": 9.0, "C": 9.0, "B": 4.0},
        current={"E": 0.6, "D": 0.4, "C": 0.4, "B": 0.4},
        viscous={"E": 0.5, "D": 0.5, "C": 0.5, "B": 0.1},
        coulomb={"E": 0.3, "D": 0.3, "C": 0.3, "B": 0.05},
        jaw_current=0.4,
        # reflected rotor inertia Jm * Gr^2 with Jm ~ 1e-7 kg m^2 (a 13 mm motor), Gr 1754 / 340
        armature={"E": 0.3, "D": 0.3, "C": 0.3, "B": 0.01},
        mount_rpy=[math.pi, 0.0, 0.0],
        mount_pos=[0.2, 0.0, 0.15],
    ),
    "bravo7": dict(
        effort={"G": 40.0, "F": 40.0, "E": 40.0, "D": 20.0, "C": 20.0, "B": 20.0},
        current={"G": 2.0, "F": 2.0, "E": 2.0, "D": 1.0, "C": 1.0, "B": 1.0},
        velocity=0.5,
        jaw_current=1.0,
        # reflected rotor inertia Jm * Gr^2 with Jm ~ 1e-5 kg m^2, Gr 120
        armature={k: 0.15 for k in "GFEDCB"},
        mount_rpy=[math.pi, 0.0, 0.0],
        mount_pos=[0.25, 0.0, 0.2],
    ),
}


def joint_limits(arm, name, jdata):
    if arm == "alpha5":
        sdk = jdata["position_rad_sdk_urdf"]
        rdml = jdata["position_rad_rdml_config"]
        lo, hi = max(sdk[0], rdml[0]), min(sdk[1], rdml[1])
        # the most conservative of the sources
        vel = min(jdata["velocity_rad_s_rdml_ros2_control"], jdata["velocity_rad_s_urdf"])
        return lo, hi, vel, False
    if jdata.get("continuous_sdk_mk2_urdf"):
        return None, None, ESTIMATES[arm]["velocity"], True
    lo, hi = jdata["position_rad_sdk_mk2_urdf"]
    return lo, hi, ESTIMATES[arm]["velocity"], False


# Torque mode (BPL MODE 0x30, TORQUE 0x0B in N·m) exists on the Bravo MKII only (protocols.md).
# Off in both files: the Bravo 7 file's numbers are the MKII datasheet's, but the same file
# serves a Bravo 7 MKI, and only the arm in hand says which it is.
TORQUE_MODE_NOTE = {
    "alpha5": "the Alpha has no torque mode (MODE 0x30): current mode only",
    "bravo7": "true only on a Bravo MKII (MODE 0x30 / TORQUE 0x0B; not the MKI): "
              "then [bus] torque_interface = \"torque\" is allowed",
}


def write(arm, d, title):
    est = ESTIMATES[arm]
    rows = d["dh"]
    frames = frames_at_zero(rows)
    acts = {a["joint"]: a for a in d["actuator"]}
    out = []
    w = out.append
    w(f"# {title}: generated by scripts/gen-arm-configs.py from shared/reference/reach_arms.toml")
    w("# (datasheets DS-A/DS-B, see the reference README). SI units; every key has its unit in its name.")
    w("# Values marked 'estimate' are not given by any source and are ours: tune them on the arm.")
    w(f'name = "{arm}"')
    w(f'description = "{d["name"]}"')
    w("")
    w("# Arm base (DH frame {0}) in the vehicle's FRD body frame. Default: DH z up (roll pi),")
    w("# mounted under the front of the vehicle. Set it to your vehicle.")
    w("[mount]")
    w(f"position_m = {fmt(est['mount_pos'])}   # estimate")
    w(f"rpy_rad = {fmt(est['mount_rpy'])}")
    w("")
    w("[hydrodynamics]   # per-link cylinders below; coefficients are textbook values for a cylinder")
    w("drag_coefficient_normal = 1.1")
    w("drag_coefficient_axial = 0.9")
    w("linear_drag_n_s_per_m2 = 2.0   # estimate: N per metre of cylinder per m/s (low-speed term)")
    w("added_mass_coefficient = 1.0")
    w("")
    w("# Standard (distal) DH rows, base to tip: T = Rz(theta) Tz(d) Tx(a) Rx(alpha), theta = q + theta_offset.")
    for r in rows:
        w("[[dh]]")
        w(f'kind = "{r["kind"]}"')
        if r["kind"] != "fixed":
            w(f'joint = "{r["joint"]}"')
        for k in ("d_m", "a_m", "alpha_rad", "theta_offset_rad"):
            w(f"{k} = {fmt(r[k])}")
        w("")
    w("# Joints, base to tip (the jaws are separate, below).")
    for r in rows:
        if r["kind"] == "fixed":
            continue
        name = r["joint"]
        jdata = next(j for j in d["joint"] if j["name"] == name)
        a = acts[name]
        lo, hi, vel, cont = joint_limits(arm, name, jdata)
        kt = a.get("kt_nm_per_a", a.get("kt_nm_per_a_rms"))
        eff = a.get("efficiency_max")
        w("[[joint]]")
        w(f'name = "{name}"')
        w(f"device_id = {r['device_id']}")
        if cont:
            w("continuous = true")
        else:
            w(f"position_min_rad = {fmt(lo)}")
            w(f"position_max_rad = {fmt(hi)}")
        w(f"velocity_max_rad_s = {fmt(vel)}")
        w(f"effort_max_nm = {fmt(est['effort'][name])}   # estimate")
        w(f"current_max_a = {fmt(est['current'][name])}   # estimate")
        w(f"motor_torque_constant_nm_per_a = {fmt(kt)}")
        w(f"gear_ratio = {fmt(a['gear_ratio'])}")
        if eff is not None:
            w(f"efficiency = {fmt(eff)}")
        else:
            # no efficiency in the datasheet: the public Bravo 7 stacks convert without one
            w(
                "efficiency = 1.0   # none: the public Bravo 7 stacks convert mA = 1000 τ / (Kt · 120) "
                "(Heriot-Watt compliance stack, libreach; shared/reference/README.md)"
            )
        ident = IDENTIFIED.get(arm)
        if ident is not None:
            fs = ident["static_current_a"] * kt * a["gear_ratio"]
            w(f"# friction {ident['source']}")
            w(f"friction_viscous_nm_s_per_rad = {fmt(ident['viscous'][name])}")
            w(f"friction_coulomb_nm = {fmt(ident['coulomb'][name])}")
            w(f"friction_static_nm = {fmt(round(fs, 3))}   # {ident['static_current_a'] * 1000:.0f} mA x Kt x gear ratio")
        else:
            w(f"friction_viscous_nm_s_per_rad = {fmt(est['viscous'][name])}   # estimate")
            w(f"friction_coulomb_nm = {fmt(est['coulomb'][name])}   # estimate")
            static = STATIC_CURRENT_A.get(arm, {}).get(name)
            if static is not None:
                fs = static * kt * a["gear_ratio"] * (eff if eff is not None else 1.0)
                w(f"friction_static_nm = {fmt(round(fs, 3))}   # breakaway: {static * 1000:.0f} mA "
                  "(a public Alpha 5 stack's static-friction current, shared/reference/README.md) "
                  "x Kt x gear ratio x efficiency")
        w(f"armature_kg_m2 = {fmt(est['armature'][name])}   # estimate: rotor inertia x gear ratio^2 (rotor inertia not in the datasheet)")
        w("")
    jaw = d["jaw"]
    w("[jaw]")
    w(f"device_id = {jaw['device_id']}")
    lim = jaw.get("position_m_sdk_urdf", jaw.get("position_m_sdk_mk2_urdf"))
    w(f"position_min_m = {fmt(lim[0])}")
    w(f"position_max_m = {fmt(lim[1])}")
    w(f"velocity_max_m_s = {fmt(jaw.get('velocity_m_s_rdml_ros2_control', 0.003))}")
    w(f"current_max_a = {fmt(est['jaw_current'])}   # estimate")
    w(f"grip_current_a = {fmt(0.5 * est['jaw_current'])}   # the grip of GRIP_CURRENT_A = 0: half the limit")
    w("")
    w("# What this arm's devices can do beyond the common set (everything off unless declared).")
    w("[capabilities]")
    w(f"torque_mode = false   # {TORQUE_MODE_NOTE[arm]}")
    w("")
    w("# Links with their inertial and hydrostatic data, in the DH frame {dh_frame} they are rigid with.")
    seen = set()
    for link in d["link"]:
        mb = link.get("moved_by_dh_row")
        c = cylinder(rows, link, frames, attached=mb is not None and mb in seen)
        seen.add(mb)
        w("[[link]]")
        w(f'name = "{link["name"]}"')
        w(f"dh_frame = {link['dh_frame']}")
        w(f"mass_kg = {fmt(link['mass_kg'])}")
        w(f"com_m = {fmt(link['com_dh_m'])}")
        w(f"inertia_com_kg_m2 = {fmt(link['inertia_com_dh_kg_m2'])}")
        w(f"volume_m3 = {fmt(link['volume_m3'])}")
        w(f"cob_m = {fmt(link['cob_dh_m'])}")
        w(f"cylinder = {{ radius_m = {fmt(c['radius_m'])}, length_m = {fmt(c['length_m'])}, "
          f"axis = {fmt(c['axis'])}, center_m = {fmt(c['center_m'])} }}   # derived")
        w("")
    (ROOT / "config" / "arms" / f"{arm}.toml").write_text("\n".join(out))


def main():
    ref = tomllib.loads(REF.read_text())
    write("alpha5", ref["alpha5"], "Reach Alpha 5 (MKII)")
    write("bravo7", ref["bravo7"], "Reach Bravo 7 (MKII)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
