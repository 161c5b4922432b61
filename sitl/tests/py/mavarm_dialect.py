#!/usr/bin/env python3
"""Builds the mavarm dialect for Python with mavgen (scripts/pydialect.py) and reads our
messages from the vehicle's UDP server.

Usage: mavarm_dialect.py HOST:PORT DIALECT_XML OUT_DIR

Prints one JSON object: the decoded MANIPULATOR_STATUS and MANIPULATOR_JOINT_STATE seen (sent
by a Rust endpoint of the hub), and whether the CRCs matched (pymavlink drops bad-CRC frames).
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..",
                                "scripts"))
import pydialect  # noqa: E402


def main():
    if len(sys.argv) != 4:
        print("usage: mavarm_dialect.py HOST:PORT DIALECT_XML OUT_DIR", file=sys.stderr)
        return 2
    addr, xml, out_dir = sys.argv[1:]
    try:
        pydialect.build(out_dir, xml)
    except Exception as e:  # noqa: BLE001 (the test reads the reason)
        print(json.dumps({"error": "mavgen failed", "stderr": str(e)[-2000:]}))
        return 1
    mavarm = pydialect.load(out_dir)
    from pymavlink import mavutil  # noqa: E402

    m = mavutil.mavlink_connection("udpout:" + addr, source_system=255, source_component=190)
    # Use the generated dialect for parsing.
    m.mav = mavarm.MAVLink(m, srcSystem=255, srcComponent=190)
    m.mav.robust_parsing = True
    out = {"status": None, "joints": None}
    deadline = time.monotonic() + 10
    last_hb = 0
    while time.monotonic() < deadline and (out["status"] is None or out["joints"] is None):
        if time.monotonic() - last_hb > 0.3:
            m.mav.heartbeat_send(mavarm.MAV_TYPE_GCS, mavarm.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            last_hb = time.monotonic()
        msg = m.recv_match(blocking=True, timeout=0.1)
        if msg is None:
            continue
        ty = msg.get_type()
        if ty == "MANIPULATOR_STATUS":
            out["status"] = {"time_boot_ms": msg.time_boot_ms, "state": msg.state, "mode": msg.mode,
                             "fault_flags": msg.fault_flags, "x": msg.x, "y": msg.y, "z": msg.z,
                             "q": list(msg.q), "force": list(msg.force), "torque": list(msg.torque),
                             "force_setpoint": msg.force_setpoint, "cycle_rate": msg.cycle_rate,
                             "deadline_misses": msg.deadline_misses,
                             "sys": msg.get_srcSystem(), "comp": msg.get_srcComponent()}
        elif ty == "MANIPULATOR_JOINT_STATE":
            out["joints"] = {"time_usec": msg.time_usec, "count": msg.count, "position": list(msg.position),
                             "velocity": list(msg.velocity), "current": list(msg.current),
                             "torque": list(msg.torque), "limit_flags": list(msg.limit_flags)}
    out["enum"] = {"MANIPULATOR_STATE_ACTIVE": mavarm.MANIPULATOR_STATE_ACTIVE,
                   "MANIPULATOR_COMMAND_SET_MODE": mavarm.MANIPULATOR_COMMAND_SET_MODE,
                   "MAV_CMD_USER_1": mavarm.MAV_CMD_USER_1}
    # Ground station -> component: a MANIPULATOR_SETPOINT encoded by pymavlink.
    m.mav.manipulator_setpoint_send(77, 1, 25, mavarm.MANIPULATOR_FRAME_LOCAL_NED, 8,
                                    0.5, -0.25, 1.5, [1, 0, 0, 0], 0.1, 0.2, 0.3, 0, 0, 0, 12.5)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
