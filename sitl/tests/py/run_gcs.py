#!/usr/bin/env python3
"""A ground station (pymavlink) driving `mavarm run` through the simulator's hub.

Usage: run_gcs.py HUB_HOST:PORT DIALECT_DIR LAW [moving]

With `moving`: enable, start an 8 s joint move, print {"moving": true} and watch the states
(the test stops mavarm meanwhile), then print what it saw. Without it, the session a pilot would run: a move while disabled (refused), enable, select the law, move the
tool 5 cm, a 10 N contact task along base +x, slide 3 cm along the wall with streamed
setpoints, hold, retract to the starting joints, disable. Prints one JSON object (every ACK, the
telemetry at each step, wall-clock marks for the push) that the Rust test
(sitl/tests/all/run_e2e.rs) judges against the simulator's true contact force.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..",
                                "scripts"))
import pydialect  # noqa: E402
from mavarm_gcs import OneArm as Gcs  # noqa: E402

SYS, COMP = 1, 25
NAN = float("nan")


def moving(g, d):
    """Enable, start a long joint move, and report the states seen until the component goes."""
    out = {"texts": g.texts}
    st = g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 1, 60)
    out["enable"] = g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)
    g.wait_for(lambda m: m.get_type() == "MANIPULATOR_JOINT_STATE", 3)
    q = list(g.joints.position[:6])
    p = [8.0] + [NAN] * 6
    p[2] = q[1] - 0.3
    g.mav.command_long_send(SYS, COMP, d.MAV_CMD_WAYPOINT_USER_1, 0, *p)
    ack = g.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == d.MAV_CMD_WAYPOINT_USER_1, 5)
    out["move_ack"] = ack is not None and [ack.result, ack.progress]
    g.wait_for(lambda m: False, 1.0)
    print(json.dumps({"moving": st is not None}), flush=True)
    states = []
    for msg in g.messages(time.monotonic() + 12):
        if msg.get_type() == "MANIPULATOR_STATUS":
            states.append(msg.state)
    out["states"] = states
    print(json.dumps(out), flush=True)


def main():
    addr, dialect_dir, law = sys.argv[1], sys.argv[2], int(sys.argv[3])
    dialect = pydialect.load(dialect_dir)
    d = dialect
    g = Gcs(addr, dialect)
    if len(sys.argv) > 4 and sys.argv[4] == "moving":
        return moving(g, d)
    out = {"texts": g.texts}
    hb = g.wait_for(lambda m: m.get_type() == "HEARTBEAT", 30)
    out["heartbeat"] = hb is not None and {"type": hb.type, "autopilot": hb.autopilot}
    st = g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 1, 30)
    out["standby"] = st is not None
    if st is None:
        print(json.dumps(out))
        return
    x0 = g.tool()
    out["refused_while_disabled"] = g.command(
        d.MAV_CMD_SPATIAL_USER_1, [2.0, NAN, NAN, NAN, x0[0] + 0.05, x0[1], x0[2]], 5)
    out["enable"] = g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)
    g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 2, 5)
    out["select"] = g.command(d.MAV_CMD_USER_5, [law], 5)
    g.wait_for(lambda m: m.get_type() == "MANIPULATOR_JOINT_STATE", 3)
    q_start = list(g.joints.position[:g.joints.count])
    g.wait_for(lambda m: False, 1.0)  # settle on the new law
    x0 = g.tool()
    goal = [x0[0] + 0.05, x0[1], x0[2]]
    out["move_goal"] = goal
    out["move"] = g.command(d.MAV_CMD_SPATIAL_USER_1, [3.0, NAN, NAN, NAN] + goal, 25)
    out["move_reached"] = g.tool()
    # contact: 10 N along base +x, 3 cm/s, at most 30 cm
    out["contact_sent"] = time.time()
    out["contact"] = g.command(d.MAV_CMD_SPATIAL_USER_3, [10.0, 0.03, 0.30, 0, 1.0, 0.0, 0.0], 40)
    out["contact_tool"] = g.tool()
    t0 = time.time()
    g.wait_for(lambda m: False, 3.0)
    out["push"] = [t0, time.time()]
    out["push_estimate_n"] = [-s.force[0] for (t, s) in g.statuses if t >= t0]
    out["push_state"] = g.status.state
    out["push_force_setpoint"] = g.status.force_setpoint
    # slide 3 cm along base +y at 1 cm/s, pushing 10 N
    p = g.tool()
    mask = 2 | 4 | 8  # ignore orientation and velocities
    t_slide = time.monotonic()
    while time.monotonic() - t_slide < 3.5:
        s = min(time.monotonic() - t_slide, 3.0) / 3.0
        g.mav.manipulator_setpoint_send(0, SYS, COMP, 0, mask, p[0], p[1] + 0.03 * s, p[2],
                                        [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 10.0)
        g.wait_for(lambda m: False, 0.05)
    out["slide_from"] = p
    out["slide_to"] = g.tool()
    out["slide_state"] = g.status.state
    out["slide_estimate_n"] = -g.status.force[0]
    out["hold"] = g.command(d.MAV_CMD_WAYPOINT_USER_2, [], 5)
    out["retract"] = g.command(d.MAV_CMD_WAYPOINT_USER_1, [4.0] + q_start[:6], 30)
    g.wait_for(lambda m: m.get_type() == "MANIPULATOR_JOINT_STATE", 3)
    out["retract_error_rad"] = max(abs(a - b) for a, b in zip(g.joints.position, q_start))
    out["disable"] = g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [0], 5)
    st = g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 1, 5)
    out["standby_at_end"] = st is not None
    print(json.dumps(out))


if __name__ == "__main__":
    main()
