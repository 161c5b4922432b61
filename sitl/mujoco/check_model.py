#!/usr/bin/env python3
"""The MuJoCo model against mavarm's own: at a few poses, the joint torques that hold the arm
still (gravity and buoyancy) from MuJoCo and from `mavarm model eval`, and the tool point.

    check_model.py MAVARM [--arm bravo7]

Prints one JSON object: the largest differences (N·m, m) over the poses, with and without water.
"""
import argparse
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import model  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
POSES = {
    "bravo7": [[3.1416, 2.4, 1.0, 0.0, 2.6, 0.0], [0.5, 1.0, 1.5, 0.3, 2.0, -0.4],
               [1.0, 0.3, 2.8, 6.0, 0.4, 3.0]],
    "alpha5": [[3.1416, 1.4, 1.4, 1.5708], [0.5, 1.0, 1.5, 0.3], [5.0, 3.0, 0.4, 2.0]],
}


def evaluate(mavarm, arm, q, water):
    z = ",".join("0" for _ in q)
    args = [mavarm, "model", "eval", "--arm", arm, "--q", ",".join(map(str, q)), "--qd", z,
            "--qdd", z, "--json"] + ([] if water else ["--no-hydro"])
    return json.loads(subprocess.run(args, capture_output=True, text=True, check=True).stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mavarm")
    ap.add_argument("--arm", default="bravo7", choices=sorted(POSES))
    a = ap.parse_args()
    urdf = model.urdf_from_mavarm(a.mavarm, a.arm)
    arm_file = os.path.join(ROOT, "config", "arms", a.arm + ".toml")
    out = {"arm": a.arm, "poses": len(POSES[a.arm])}
    for water, density in (("dry", 0.0), ("water", 1025.0)):
        m = model.Arm(arm_file, urdf, density_kg_m3=density)
        dtau, dx = 0.0, 0.0
        for q in POSES[a.arm]:
            e = evaluate(a.mavarm, a.arm, q, density > 0)
            tau = m.holding_torques(q)
            dtau = max(dtau, max(abs(x - y) for x, y in zip(e["gravity"], tau)))
            dx = max(dx, max(abs(x - y) for x, y in zip(e["ee_position"], m.tool())))
        out[water] = {"torque_nm": dtau, "tool_m": dx}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
