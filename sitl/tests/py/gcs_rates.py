#!/usr/bin/env python3
"""A ground station (pymavlink) against the simulated vehicle's UDP server.

Usage: gcs_rates.py HOST:PORT

Sends its HEARTBEAT (the UDP server answers only clients that have sent to it), then:
1. measures HEARTBEAT and ATTITUDE rates at the defaults and records the ATTITUDE samples;
2. checks HIGHRES_IMU is not streamed, raises it to 50 Hz with MAV_CMD_SET_MESSAGE_INTERVAL,
   records the COMMAND_ACK and measures the new rate;
3. checks a SET_MESSAGE_INTERVAL for a message the vehicle does not stream is refused.
Prints one JSON object on stdout; the Rust test judges it.
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402


def rate(times):
    if len(times) < 2:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


def main():
    if len(sys.argv) != 2:
        print("usage: gcs_rates.py HOST:PORT", file=sys.stderr)
        return 2
    m = mavutil.mavlink_connection("udpout:" + sys.argv[1], source_system=255, source_component=190,
                                   dialect="common")
    mav = m.mav
    out = {}

    def gcs_heartbeat():
        mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    gcs_heartbeat()
    last_hb_sent = time.monotonic()

    def pump(until, on_msg):
        nonlocal last_hb_sent
        while True:
            now = time.monotonic()
            if now >= until:
                return
            if now - last_hb_sent > 0.5:
                gcs_heartbeat()
                last_hb_sent = now
            msg = m.recv_match(blocking=True, timeout=min(0.1, until - now))
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            if msg.get_srcSystem() != 1 or msg.get_srcComponent() != 1:
                continue
            on_msg(msg, time.monotonic())

    # Wait for the first heartbeat of the autopilot (bounded).
    first = m.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
    if first is None:
        print(json.dumps({"error": "no HEARTBEAT within 5 s"}))
        return 1
    out["heartbeat"] = {"type": first.type, "autopilot": first.autopilot, "sys": first.get_srcSystem(),
                        "comp": first.get_srcComponent()}

    # 1. default rates over a window.
    hb_t, att_t, att, lpos_t, highres_seen = [], [], [], [], [0]

    def phase1(msg, t):
        ty = msg.get_type()
        if ty == "HEARTBEAT":
            hb_t.append(t)
        elif ty == "ATTITUDE":
            att_t.append(t)
            att.append([msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed,
                        msg.yawspeed])
        elif ty == "LOCAL_POSITION_NED":
            lpos_t.append(t)
        elif ty == "HIGHRES_IMU":
            highres_seen[0] += 1

    pump(time.monotonic() + 5.5, phase1)
    out["heartbeat_hz"] = rate(hb_t)
    out["heartbeat_count"] = len(hb_t)
    out["attitude_hz"] = rate(att_t)
    out["local_position_ned_hz"] = rate(lpos_t)
    out["attitude_samples"] = att
    out["highres_before"] = highres_seen[0]

    # 2. HIGHRES_IMU at 50 Hz.
    mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                          mavutil.mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, 20000, 0, 0, 0, 0, 0)
    acks = []
    hi_t = []
    hi = []

    def phase2(msg, t):
        ty = msg.get_type()
        if ty == "COMMAND_ACK":
            acks.append([msg.command, msg.result])
        elif ty == "HIGHRES_IMU":
            hi_t.append(t)
            hi.append([msg.time_usec, msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro])

    pump(time.monotonic() + 0.5, phase2)  # let the new rate settle
    hi_t.clear()
    pump(time.monotonic() + 3.0, phase2)
    out["set_interval_acks"] = list(acks)
    out["highres_hz"] = rate(hi_t)
    out["highres_samples"] = hi[-20:]

    # 3. a message the vehicle does not produce (GPS_RAW_INT, 24), and a command to another
    # component (must be ignored: no ACK from 1/1).
    acks.clear()
    mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 24, 100000, 0, 0, 0, 0, 0)
    mav.command_long_send(1, 99, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 31, 100000, 0, 0, 0, 0, 0)
    pump(time.monotonic() + 1.0, phase2)
    out["other_acks"] = acks
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
