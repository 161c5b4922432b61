#!/usr/bin/env python3
"""A ground station (pymavlink) that provokes and watches `mavarm run`'s failsafes through the
simulator's hub.

Usage: failsafe_gcs.py HUB_HOST:PORT DIALECT_DIR SCENARIO

SCENARIO is one of
  bus      the arm enabled at start (--hold-on-start); watch it while the simulator unplugs the
           arm's serial line: HOLD, FAULT (BUS_TIMEOUT), HOLD again once the bus is back
  teleop   enable, TELEOP_TIMEOUT_S = 2, teleoperation on, MANUAL_CONTROL at 20 Hz for 3 s,
           then silence (no input, no heartbeat) until the arm holds
  force    enable, the smc law, tare, FORCE_MAX_N = 120, a 10 N contact task along base +x
           into the wall (within the task's 35 cm travel); once the push begins,
           FORCE_MAX_N = 2 by PARAM_SET: the force limit trips and the arm backs off
  two      two arms (components 25 and 26): both heartbeats, IMP_K set on 26 only, ARM to 26
Prints one JSON object with what it saw (wall-clock times from time.time(), every
MANIPULATOR_STATUS as [t, state, fault_flags, x, y, z], every STATUSTEXT as [t, text]) that the
Rust test (sitl/tests/all/run_e2e.rs) judges.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..",
                                "scripts"))
import pydialect  # noqa: E402
from mavarm_gcs import IN_PROGRESS, Station  # noqa: E402

SYS = 1
NAN = float("nan")
STANDBY, HOLD, ACTIVE, FAULT = 1, 2, 3, 4
# the contact task's law: smc (0); the impedance law's force estimate jumps past 50 N at times
# as a task starts on this plant, which trips the limit before the wall
LAW = 0


class Gcs(Station):
    """Several arms: per component, every text and status with its wall-clock time, the
    heartbeats counted and the latest tool point."""

    def __init__(self, addr, dialect, comps):
        super().__init__(addr, dialect, comps)
        self.texts = {c: [] for c in comps}
        self.statuses = {c: [] for c in comps}
        self.heartbeats = {c: 0 for c in comps}
        self.tool = {c: None for c in comps}

    def on_text(self, comp, text):
        self.texts[comp].append([time.time(), text])

    def on_message(self, c, msg):
        t = msg.get_type()
        if t == "MANIPULATOR_STATUS":
            self.statuses[c].append([time.time(), msg.state, msg.fault_flags,
                                     msg.x, msg.y, msg.z])
        elif t == "MANIPULATOR_TOOL_STATE":
            self.tool[c] = [msg.x, msg.y, msg.z]
        elif t == "HEARTBEAT":
            self.heartbeats[c] += 1

    def wait_state(self, comp, state, seconds):
        return self.wait_for(lambda c, m: c == comp and m.get_type() == "MANIPULATOR_STATUS"
                             and m.state == state, seconds) is not None

    def tool_now(self, comp):
        self.wait_for(lambda c, m: c == comp and m.get_type() == "MANIPULATOR_TOOL_STATE", 1.0)
        return self.tool[comp]


def bus(g, d, out):
    """The simulator unplugs the line on its own clock: watch HOLD -> FAULT -> HOLD."""
    out["hold"] = g.wait_state(25, HOLD, 60)
    out["fault"] = out["back"] = False
    end = time.monotonic() + 90
    # the first fault episode of at least 2 s (the unplug lasts 4 s; a loaded machine may
    # also make the joint states stale for a few cycles)
    while out["hold"] and time.monotonic() < end:
        out["fault"] = g.wait_state(25, FAULT, end - time.monotonic())
        t_fault = time.time()
        out["back"] = out["fault"] and g.wait_state(25, HOLD, 40)
        if not out["back"] or time.time() - t_fault >= 2.0:
            break
    g.wait_for(lambda c, m: False, 1.0)  # the texts that follow the return


def teleop(g, d, out):
    out["standby"] = g.wait_state(25, STANDBY, 60)
    out["status_hz"] = g.param(25, "TLM_STATUS_HZ", 10)
    out["timeout_s"] = g.param(25, "TELEOP_TIMEOUT_S", 2.0)
    out["enable"] = g.command(25, d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)
    out["hold"] = g.wait_state(25, HOLD, 5)
    out["tool_before"] = g.tool_now(25)
    out["teleop"] = g.command(25, d.MAV_CMD_WAYPOINT_USER_5, [1], 5)
    # 3 s of pilot input: sideways at 15 % of full deflection, throttle neutral
    t_in = time.time()
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        g.mav.manual_control_send(SYS, 0, 150, 500, 0, 0)
        g.wait_for(lambda c, m: False, 0.05)
    out["input"] = [t_in, time.time()]
    out["tool_after"] = g.tool_now(25)
    # silence: no input and no heartbeat from now on (the last heartbeat now: both the pilot's
    # input and the ground station are lost TELEOP_TIMEOUT_S from here)
    g.mav.heartbeat_send(6, 8, 0, 0, 0)
    g.beating = False
    out["silence"] = time.time()
    out["held"] = g.wait_state(25, HOLD, 15)
    out["held_at"] = time.time()
    g.wait_for(lambda c, m: False, 1.0)


def force(g, d, out):
    out["standby"] = g.wait_state(25, STANDBY, 60)
    out["status_hz"] = g.param(25, "TLM_STATUS_HZ", 20)
    out["enable"] = g.command(25, d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)
    out["hold"] = g.wait_state(25, HOLD, 5)
    out["select"] = g.command(25, d.MAV_CMD_USER_5, [LAW], 5)
    g.wait_for(lambda c, m: False, 2.0)
    # the estimate's bias at rest out of contact taken as zero, or it may read as a contact
    # before the wall
    out["tare"] = g.command(25, d.MAV_CMD_USER_4, [], 5)
    # the limit above the sensorless estimate's transients in the approach: at 25 Hz a joint
    # that breaks away at the wall can lurch the tool back, and the observer then reads 68-76 N
    # for 0.15 s (seen in 1 run of about 18), which the default 50 N limit would take for a
    # contact before the push this test is about
    out["limit_raised"] = g.param(25, "FORCE_MAX_N", 120.0)
    g.wait_for(lambda c, m: False, 0.5)
    out["limit_set"] = None

    def on_ack(msg):
        # the push has begun (progress 50-100 %): lower the limit under what it pushes
        if msg.result == IN_PROGRESS and msg.progress >= 50 and out["limit_set"] is None:
            out["limit_set"] = time.time()
            g.mav.param_set_send(SYS, 25, b"FORCE_MAX_N", 2.0, 9)

    out["contact_sent"] = time.time()
    out["contact"] = g.command(25, d.MAV_CMD_SPATIAL_USER_3,
                               [10.0, 0.03, 0.35, 0, 1.0, 0.0, 0.0], 40, on_ack)
    out["contact_done"] = time.time()
    out["force_max_n"] = g.param(25, "FORCE_MAX_N")
    out["held"] = g.wait_state(25, HOLD, 15)
    out["held_at"] = time.time()
    g.wait_for(lambda c, m: False, 1.0)
    out["tool_end"] = g.tool_now(25)


def two(g, d, out):
    out["both"] = g.wait_for(lambda c, m: all(g.heartbeats[k] > 0 for k in (25, 26)), 60) \
        is not None
    out["standby"] = [g.wait_state(k, STANDBY, 30) for k in (25, 26)]
    out["imp_k_before"] = [g.param(k, "IMP_K") for k in (25, 26)]
    out["imp_k_set"] = g.param(26, "IMP_K", 555.0)
    out["imp_k_after"] = [g.param(k, "IMP_K") for k in (25, 26)]
    out["arm26"] = g.command(26, d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)
    out["hold26"] = g.wait_state(26, HOLD, 5)
    t = time.time()
    g.wait_for(lambda c, m: False, 2.0)
    out["after_arm"] = t


def main():
    addr, dialect_dir, what = sys.argv[1], sys.argv[2], sys.argv[3]
    dialect = pydialect.load(dialect_dir)
    comps = [25, 26] if what == "two" else [25]
    g = Gcs(addr, dialect, comps)
    out = {}
    {"bus": bus, "teleop": teleop, "force": force, "two": two}[what](g, dialect, out)
    out["texts"] = {str(c): g.texts[c] for c in comps}
    out["statuses"] = {str(c): g.statuses[c] for c in comps}
    out["heartbeats"] = {str(c): g.heartbeats[c] for c in comps}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
