#!/usr/bin/env python3
"""The ground station of scripts/measure-run (pymavlink).

Usage: measure_gcs.py ADDR DIALECT_DIR PID SECONDS RATE_HZ

Talks to `mavarm run` directly on its UDP connection ADDR (udpin on mavarm's side): waits for
STANDBY, enables the arm, waits for HOLD, then streams MANIPULATOR_SETPOINT (base frame,
position only: a 1 cm circle about the tool's start, one turn every 4 s) at RATE_HZ on average
(random intervals, so that arrivals fall at every phase of the cycle) for SECONDS,
and disables the arm. Around the stream it reads the CPU time of process PID (utime + stime
from /proc/PID/stat) and afterwards its peak resident memory (VmHWM from /proc/PID/status).
Prints one JSON object.
"""
import json
import math
import os
import random
import sys
import time

import pydialect  # noqa: E402  (next to this script)
from mavarm_gcs import OneArm  # noqa: E402

SYS, COMP = 1, 25


def cpu_s(pid):
    """User + system CPU time of `pid`, s."""
    with open(f"/proc/{pid}/stat") as f:
        # the command name may hold spaces: the fields after its closing parenthesis
        fields = f.read().rsplit(")", 1)[1].split()
    # utime and stime are fields 14 and 15 of the whole line, 12 and 13 after the name
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def status_kb(pid, key):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return None


def main():
    addr, dialect_dir, pid = sys.argv[1], sys.argv[2], int(sys.argv[3])
    seconds, rate_hz = float(sys.argv[4]), float(sys.argv[5])
    d = pydialect.load(dialect_dir)
    g = OneArm(addr, d, poll_s=0.02)
    out = {"texts": g.texts}
    st = g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 1, 60)
    out["standby"] = st is not None
    if st is None:
        print(json.dumps(out))
        return
    out["enable"] = g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)
    out["hold"] = g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 2,
                             5) is not None
    g.wait_for(lambda m: m.get_type() == "MANIPULATOR_TOOL_STATE", 2)
    g.wait_for(lambda m: False, 1.0)  # settle
    s = g.tool_state
    p0 = [s.x, s.y, s.z]
    mask = 2 | 4 | 8 | 16  # position only: ignore orientation, velocities, force
    states = set()
    sent = 0
    c0, t0 = cpu_s(pid), time.monotonic()
    next_send = t0
    while True:
        now = time.monotonic()
        if now - t0 >= seconds:
            break
        if now >= next_send:
            a = 2 * math.pi * (now - t0) / 4.0
            g.mav.manipulator_setpoint_send(
                0, SYS, COMP, 0, mask, p0[0], p0[1] + 0.01 * math.sin(a),
                p0[2] + 0.01 * (math.cos(a) - 1.0), [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0)
            sent += 1
            # intervals drawn from 0.5..1.5 periods: a fixed 1/RATE_HZ would lock the sends to
            # one phase of the cycle and measure only the latency at that phase
            next_send += random.uniform(0.5, 1.5) / rate_hz
        for msg in g.messages(min(next_send, t0 + seconds)):
            if msg.get_type() == "MANIPULATOR_STATUS":
                states.add(msg.state)
    c1, t1 = cpu_s(pid), time.monotonic()
    out["window_s"] = t1 - t0
    out["cpu_s"] = c1 - c0
    out["cpu_percent"] = 100.0 * (c1 - c0) / (t1 - t0)
    out["setpoints_sent"] = sent
    out["states"] = sorted(states)
    out["vm_hwm_kb"] = status_kb(pid, "VmHWM")
    out["vm_rss_kb"] = status_kb(pid, "VmRSS")
    if g.status is not None:
        out["cycle_rate_hz"] = g.status.cycle_rate
        out["deadline_misses"] = g.status.deadline_misses
    out["disable"] = g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [0], 5)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
