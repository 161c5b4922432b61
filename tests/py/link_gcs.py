#!/usr/bin/env python3
"""A ground station (pymavlink) against the mavarm component.

Usage:
  link_gcs.py main HOST:PORT DIALECT_DIR   # stock common.xml for everything but phase "ours"
  link_gcs.py readback HOST:PORT           # after a restart: read FORCE_MAX_N back
  link_gcs.py signing HOST:PORT KEYHEX     # a link that signs and refuses unsigned frames

DIALECT_DIR holds mavarm.py built by scripts/pymavlink-dialect. Prints one JSON object; the Rust
test (tests/link_component.rs) judges it.
"""
import json
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

# the dialect's loader (scripts/pydialect.py)
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
import pydialect  # noqa: E402

SYS, COMP = 1, 25
IN_PROGRESS = 5


class Gcs:
    def __init__(self, addr, mav_module=None, comp=190, sys_id=255, key=None):
        self.m = mavutil.mavlink_connection("udpout:" + addr, source_system=sys_id,
                                            source_component=comp, dialect="common")
        if mav_module is not None:
            self.m.mav = mav_module.MAVLink(self.m, srcSystem=sys_id, srcComponent=comp)
            self.m.mav.robust_parsing = True
        if key is not None:
            # sign what we send; take in only frames whose signature verifies
            self.m.setup_signing(key, sign_outgoing=True,
                                 allow_unsigned_callback=lambda mav, msg_id: False)
        self.mav = self.m.mav
        self.last_hb = 0.0
        self.texts = []
        self.bad_data = 0
        self.signed = 0
        self.unsigned = 0
        self.beat()

    def beat(self):
        self.mav.heartbeat_send(6, 8, 0, 0, 0)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        self.last_hb = time.monotonic()

    def recv(self, until):
        """Next message from the component before `until` (monotonic), or None."""
        while True:
            now = time.monotonic()
            if now >= until:
                return None
            if now - self.last_hb > 0.5:
                self.beat()
            msg = self.m.recv_match(blocking=True, timeout=min(0.05, until - now))
            if msg is None:
                continue
            if msg.get_type() == "BAD_DATA":
                self.bad_data += 1
                continue
            if msg.get_srcSystem() != SYS or msg.get_srcComponent() != COMP:
                continue
            if getattr(msg, "_signed", False):
                self.signed += 1
            else:
                self.unsigned += 1
            if msg.get_type() == "STATUSTEXT":
                self.texts.append(msg.text)
            return msg

    def command(self, command, params, timeout=3.0):
        """Send a COMMAND_LONG; the ACKs for it up to the final one: [[result, progress], ...]."""
        p = list(params) + [0.0] * (7 - len(params))
        n_texts = len(self.texts)
        self.mav.command_long_send(SYS, COMP, command, 0, *p)
        acks = []
        until = time.monotonic() + timeout
        while True:
            msg = self.recv(until)
            if msg is None:
                break
            if msg.get_type() == "COMMAND_ACK" and msg.command == command:
                acks.append([msg.result, msg.progress])
                if msg.result != IN_PROGRESS:
                    break
        # a STATUSTEXT may follow its ACK
        until = time.monotonic() + 0.15
        while self.recv(until) is not None:
            pass
        return {"acks": acks, "texts": self.texts[n_texts:]}

    def params(self, timeout=5.0):
        self.mav.param_request_list_send(SYS, COMP)
        got, count = {}, None
        until = time.monotonic() + timeout
        while count is None or len(got) < count:
            msg = self.recv(until)
            if msg is None:
                break
            if msg.get_type() == "PARAM_VALUE":
                count = msg.param_count
                got[msg.param_index] = [msg.param_id, msg.param_value, msg.param_type]
        return count, got

    def param_set(self, pid, value, timeout=2.0):
        n_texts = len(self.texts)
        self.mav.param_set_send(SYS, COMP, pid.encode(), value, 9)  # MAV_PARAM_TYPE_REAL32
        until = time.monotonic() + timeout
        echoed = None
        while True:
            msg = self.recv(until)
            if msg is None:
                break
            if msg.get_type() == "PARAM_VALUE" and msg.param_id == pid:
                echoed = msg.param_value
                break
        until = time.monotonic() + 0.3
        while self.recv(until) is not None:
            pass
        return {"value": echoed, "texts": self.texts[n_texts:]}

    def param_read(self, pid, timeout=2.0):
        self.mav.param_request_read_send(SYS, COMP, pid.encode(), -1)
        until = time.monotonic() + timeout
        while True:
            msg = self.recv(until)
            if msg is None:
                return None
            if msg.get_type() == "PARAM_VALUE" and msg.param_id == pid:
                return [msg.param_value, msg.param_index, msg.param_count]

    def rate(self, type_, seconds):
        times = []
        until = time.monotonic() + seconds
        while True:
            msg = self.recv(until)
            if msg is None:
                break
            if msg.get_type() == type_:
                times.append(time.monotonic())
        hz = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
        return len(times), hz


def main_phase(addr, dialect_dir):
    g = Gcs(addr)
    out = {}
    # Heartbeat identity and rate.
    first = None
    until = time.monotonic() + 5
    while first is None:
        msg = g.recv(until)
        if msg is None:
            break
        if msg.get_type() == "HEARTBEAT":
            first = msg
    if first is None:
        return {"error": "no HEARTBEAT from 1/25"}
    out["heartbeat"] = {"type": first.type, "autopilot": first.autopilot,
                        "system_status": first.system_status, "mavlink_version": first.mavlink_version}
    out["heartbeat_count"], out["heartbeat_hz"] = g.rate("HEARTBEAT", 3.2)

    # Parameters.
    count, got = g.params()
    out["param_count"] = count
    out["param_indices"] = sorted(got.keys())
    out["param_ids"] = [got[i][0] for i in sorted(got.keys())]
    out["set_ok"] = g.param_set("FORCE_MAX_N", 80.0)
    out["set_out_of_range"] = g.param_set("FORCE_MAX_N", 1.0e6)
    out["set_unknown"] = g.param_set("NO_SUCH_PARAM", 1.0)
    out["read_back"] = g.param_read("FORCE_MAX_N")

    # Commands, each in the state the fake runtime is in (it starts in STANDBY).
    nan = float("nan")
    c = {}
    c["move_tool_standby"] = g.command(31005, [0, nan, nan, nan, 0.3, 0.0, 0.1])
    c["arm"] = g.command(400, [1])
    time.sleep(0.2)
    c["move_tool"] = g.command(31005, [0, nan, nan, nan, 0.3, 0.0, 0.1])
    c["move_tool_nan_position"] = g.command(31005, [0, nan, nan, nan, nan, 0.0, 0.1])
    c["move_joints"] = g.command(31000, [1.0, 0.1, nan, nan, nan, nan, nan])
    c["contact"] = g.command(31007, [10.0, 0.02, 0.1, 0, 1.0, 0.0, 0.0])
    c["contact_fails"] = g.command(31007, [45.0, 0.02, 0.1, 0, 1.0, 0.0, 0.0])
    c["contact_too_strong"] = g.command(31007, [1000.0, 0.02, 0.1, 0, 1.0, 0.0, 0.0])
    c["gripper"] = g.command(211, [1, 1])
    c["hold"] = g.command(31001, [])
    c["stow"] = g.command(31002, [0])
    c["tare"] = g.command(31013, [])
    c["select_impedance"] = g.command(31014, [1])
    c["select_bad"] = g.command(31014, [9])
    c["teleop_on"] = g.command(31004, [1])
    c["teleop_off"] = g.command(31004, [0])
    c["unknown_4242"] = g.command(4242, [])
    c["takeoff"] = g.command(22, [])
    c["storage_write"] = g.command(245, [1])
    c["interval_unknown"] = g.command(511, [61999, 100000])
    c["request_status"] = g.command(512, [61000])
    c["request_unknown"] = g.command(512, [61999])
    c["disarm"] = g.command(400, [0])
    time.sleep(0.2)
    c["gripper_disarmed"] = g.command(211, [1, 1])
    c["arm_again"] = g.command(400, [1])
    time.sleep(0.2)
    c["stop"] = g.command(31003, [])
    time.sleep(0.2)
    c["arm_in_fault"] = g.command(400, [1])
    c["clear_faults"] = g.command(31012, [])
    out["commands"] = c

    # TIMESYNC.
    g.mav.timesync_send(0, 123456789)  # stock pymavlink: no target fields
    until = time.monotonic() + 2
    ts = None
    while ts is None:
        msg = g.recv(until)
        if msg is None:
            break
        if msg.get_type() == "TIMESYNC" and msg.ts1 == 123456789:
            ts = {"tc1": msg.tc1, "ts1": msg.ts1}
    out["timesync"] = ts

    # Our messages, decoded with the dialect built by scripts/pymavlink-dialect; a rate changed
    # with SET_MESSAGE_INTERVAL.
    mavarm = pydialect.load(dialect_dir)
    o = Gcs(addr, mavarm, comp=191)
    seen = {}
    until = time.monotonic() + 3
    while len(seen) < 5:
        msg = o.recv(until)
        if msg is None:
            break
        t = msg.get_type()
        if t.startswith("MANIPULATOR_") and t not in seen:
            seen[t] = msg.to_dict()
    out["ours"] = {k: {kk: vv for kk, vv in v.items() if kk != "mavpackettype"} for k, v in seen.items()}
    out["joint_hz_default"] = o.rate("MANIPULATOR_JOINT_STATE", 1.5)[1]
    out["interval_ack"] = o.command(511, [61001, 100000])
    out["joint_hz_after"] = o.rate("MANIPULATOR_JOINT_STATE", 2.0)[1]
    out["interval_off"] = o.command(511, [61001, -1])
    out["joint_count_off"] = o.rate("MANIPULATOR_JOINT_STATE", 0.6)[0]
    return out


def collect_acks(g, command, seconds):
    acks = []
    until = time.monotonic() + seconds
    while True:
        msg = g.recv(until)
        if msg is None:
            return acks
        if msg.get_type() == "COMMAND_ACK" and msg.command == command:
            acks.append([msg.result, msg.progress])


def signing_phase(addr, key_hex):
    key = bytes.fromhex(key_hex)
    out = {}
    g = Gcs(addr, key=key)
    hb = None
    until = time.monotonic() + 5
    while hb is None:
        msg = g.recv(until)
        if msg is None:
            break
        if msg.get_type() == "HEARTBEAT":
            hb = msg
    if hb is None:
        return {"error": "no verified HEARTBEAT from 1/25"}
    out["heartbeat"] = {"signed": bool(getattr(hb, "_signed", False)),
                        "link_id": getattr(hb, "_link_id", None)}
    out["signed_cmd"] = g.command(512, [0])  # REQUEST_MESSAGE HEARTBEAT

    # the same signed bytes twice: answered once
    msg = g.mav.command_long_encode(SYS, COMP, 512, 0, 61000, 0, 0, 0, 0, 0, 0)
    frame = msg.pack(g.mav)
    g.mav.seq = (g.mav.seq + 1) % 256
    g.m.write(frame)
    first = collect_acks(g, 512, 0.8)
    g.m.write(frame)
    second = collect_acks(g, 512, 0.8)
    out["replay"] = {"first": first, "second": second, "signed": (frame[2] & 1) == 1}

    # unsigned: refused on this link, so no answer
    u = Gcs(addr, comp=191)
    out["unsigned_cmd"] = u.command(512, [0], timeout=1.0)
    # signed with another key: refused
    w = Gcs(addr, comp=192, key=bytes([0x11] * 32))
    out["wrong_key_cmd"] = w.command(512, [0], timeout=1.0)
    # a good signature from a system id not allowed: DENIED with a reason
    s = Gcs(addr, sys_id=77, key=key)
    out["stranger_cmd"] = s.command(31001, [])  # MAV_CMD_WAYPOINT_USER_2: HOLD
    out["stranger_param_set"] = s.param_set("FORCE_MAX_N", 33.0)

    # everything the signed ground station took in verified
    out["signed_rx"] = {"bad_data": g.bad_data, "signed": g.signed, "unsigned": g.unsigned}
    return out


def readback_phase(addr):
    g = Gcs(addr)
    return {"read_back": g.param_read("FORCE_MAX_N", timeout=5.0)}


def clean(v):
    """JSON has no NaN: None instead."""
    if isinstance(v, float) and v != v:
        return None
    if isinstance(v, dict):
        return {k: clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [clean(x) for x in v]
    return v


def main():
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    if sys.argv[1] == "main":
        out = main_phase(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "signing":
        out = signing_phase(sys.argv[2], sys.argv[3])
    else:
        out = readback_phase(sys.argv[2])
    print(json.dumps(clean(out), default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
