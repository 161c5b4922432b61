#!/usr/bin/env python3
"""An autopilot (pymavlink, system 1 component 1) streaming a known vehicle motion at the mavarm
component, as ArduSub does: HEARTBEAT at 1 Hz, ATTITUDE and HIGHRES_IMU at 50 Hz,
LOCAL_POSITION_NED at 10 Hz, and TIMESYNC answered on its own boot clock.

Usage: link_autopilot.py HOST:PORT SECONDS LATENCY_MS

Its boot clock reads 100 s more than the script's monotonic clock. Every message is stamped
with the time of its sample and sent LATENCY_MS later, as a router or a busy autopilot delays
them. Prints one JSON object with what it sent; the Rust test judges the component's snapshot.
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

BOOT_AHEAD_S = 100.0
ROLL, PITCH, YAW = 0.2, -0.1, 1.0
RATES = (0.05, -0.02, 0.01)
ACC = (0.5, -0.25, -9.81)
POS, VEL = (1.0, 2.0, 3.0), (0.1, 0.0, 0.0)


def main():
    addr, seconds, latency = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]) / 1e3
    m = mavutil.mavlink_connection("udpout:" + addr, source_system=1, source_component=1,
                                   dialect="common")
    mav = m.mav

    def boot_s():
        return time.monotonic() + BOOT_AHEAD_S

    timesyncs = 0
    stream_requests = 0
    t0 = time.monotonic()
    next_hb = t0
    next_att = t0
    next_pos = t0
    sent = {"ATTITUDE": 0, "HIGHRES_IMU": 0, "LOCAL_POSITION_NED": 0}
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if now >= next_hb:
            # MAV_TYPE_SUBMARINE, MAV_AUTOPILOT_ARDUPILOTMEGA
            mav.heartbeat_send(12, 3, 0, 19, 4)
            next_hb += 1.0
        if now >= next_att:
            sample = boot_s() - latency
            mav.attitude_send(int(sample * 1e3), ROLL, PITCH, YAW, *RATES)
            mav.highres_imu_send(int(sample * 1e6), *ACC, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 20.0,
                                 0x07)
            sent["ATTITUDE"] += 1
            sent["HIGHRES_IMU"] += 1
            next_att += 0.02
        if now >= next_pos:
            sample = boot_s() - latency
            mav.local_position_ned_send(int(sample * 1e3), *POS, *VEL)
            sent["LOCAL_POSITION_NED"] += 1
            next_pos += 0.1
        msg = m.recv_match(blocking=True, timeout=0.002)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "TIMESYNC" and msg.tc1 == 0:
            mav.timesync_send(int(boot_s() * 1e9), msg.ts1)  # stock pymavlink: no targets
            timesyncs += 1
        elif t == "COMMAND_LONG" and msg.command == 511:
            stream_requests += 1
            mav.command_ack_send(msg.command, 0)
    print(json.dumps({"sent": sent, "timesyncs_answered": timesyncs,
                      "stream_requests": stream_requests, "latency_s": latency,
                      "attitude": [ROLL, PITCH, YAW], "rates": RATES, "acc": ACC,
                      "position": POS, "velocity": VEL}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
