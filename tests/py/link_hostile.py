#!/usr/bin/env python3
"""Hostile input at the mavarm component, built with pymavlink.

Usage: link_hostile.py HOST:PORT DIALECT_DIR N [SEED]

Phase 1 ("chaos", N/10 datagrams): random bytes with frame starts in them, several frames per
datagram, frames cut anywhere. Nothing is predicted; the component must simply keep going.

Phase 2 (N datagrams), each one frame whose fate the parser's rules decide alone:
  valid      pymavlink frames of any message of the dialect with random field contents
             (every bit pattern: NaN, huge values, unknown enum values), half of those that
             have a target addressed to the component         -> frames_ok
  crc        a valid frame with one bit flipped after the header    -> crc (+ junk)
  truncated  a valid frame cut short                                 -> truncated
  unknown    a valid frame with a message id outside the dialect     -> unknown_id
  flags      a valid frame with incompatibility flags we do not know -> bad_flags (+ junk)
  junk       random bytes without a frame start                      -> junk_bytes
Every 100 datagrams a PARAM_REQUEST_READ must be answered (flow control, and no stall). The
component's MANIPULATOR_LINK_STATS before and after the phase are compared with the tally.

Throughout, every HEARTBEAT of the component is timed. Prints one JSON object; the Rust test
(tests/all/link_component.rs) judges it.
"""
import json
import os
import random
import socket
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"

# the dialect's loader (scripts/pydialect.py)
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
import pydialect  # noqa: E402

SYS, COMP = 1, 25
STX = (0xFD, 0xFE)
# Commands a hostile frame addressed to us may carry, besides random values: the ones we
# implement (PREFLIGHT_STORAGE left out: it writes the parameter file each time).
COMMANDS = [400, 211, 187, 511, 512, 31000, 31001, 31002, 31003, 31004, 31010, 31011, 31012,
            31013, 31014, 31020, 31021]
# The messages the component acts on, drawn for a third of the valid frames (PARAM_REQUEST_LIST
# left out: each one is answered with the whole list).
ACTED_ON = ["COMMAND_LONG", "COMMAND_INT", "PARAM_REQUEST_READ", "PARAM_SET", "MANUAL_CONTROL",
            "HEARTBEAT", "TIMESYNC", "MANIPULATOR_SETPOINT", "MANIPULATOR_FORCE_SETPOINT",
            "SERVO_OUTPUT_RAW", "ATTITUDE", "HIGHRES_IMU", "SETUP_SIGNING"]


class Sink:
    """pymavlink packs into a 'file'; we take the bytes from pack() instead."""

    def write(self, b):
        pass


def layout(cls):
    """(struct format item count per wire-order field, the items of target_system/component)."""
    items = []
    for name, ty, n in zip(cls.ordered_fieldnames,
                           [cls.fieldtypes[cls.fieldnames.index(f)] for f in cls.ordered_fieldnames],
                           cls.array_lengths):
        k = 1 if (ty == "char" or n == 0) else n
        items.append((name, k))
    where = {}
    pos = 0
    for name, k in items:
        where[name] = pos
        pos += k
    return where


def parse_format(fmt):
    """'<fffH16sB' -> [(1,'f'), (1,'f'), (1,'f'), (1,'H'), (16,'s'), (1,'B')]."""
    out = []
    num = ""
    for ch in fmt.lstrip("<>=!@"):
        if ch.isdigit():
            num += ch
            continue
        n = int(num) if num else 1
        num = ""
        if ch == "s":
            out.append((n, "s"))
        else:
            out.extend([(1, ch)] * n)
    return out


class Forge:
    def __init__(self, mavarm, seed):
        self.m = mavarm
        self.rng = random.Random(seed)
        self.mav = mavarm.MAVLink(Sink(), srcSystem=255, srcComponent=190)
        self.classes = sorted(mavarm.mavlink_map.values(), key=lambda c: c.id)
        self.known = set(mavarm.mavlink_map.keys())
        self.where = {c.id: layout(c) for c in self.classes}
        by_name = {c.msgname: c for c in self.classes}
        self.acted_on = [by_name[n] for n in ACTED_ON]

    def valid(self):
        """A pymavlink frame of a random message with random field contents."""
        rng = self.rng
        cls = rng.choice(self.acted_on if rng.random() < 1 / 3 else self.classes)
        vals = []
        for count, code in parse_format(cls.unpacker.format):
            if code == "s":
                vals.append(bytes(rng.getrandbits(8) for _ in range(count)))
            elif code in "fd":
                w = 4 if code == "f" else 8
                raw = rng.getrandbits(8 * w).to_bytes(w, "little")
                vals.append(struct.unpack("<" + code, raw)[0])
            else:
                w = struct.calcsize("<" + code)
                v = rng.getrandbits(8 * w)
                if code.islower() and v >= 1 << (8 * w - 1):
                    v -= 1 << (8 * w)
                vals.append(v)
        where = self.where[cls.id]
        if "target_system" in where and rng.random() < 0.5:
            vals[where["target_system"]] = SYS
            if "target_component" in where:
                vals[where["target_component"]] = COMP
            if "command" in where and rng.random() < 0.7:
                vals[where["command"]] = rng.choice(COMMANDS)
        payload = cls.unpacker.pack(*vals)
        msg = cls.__new__(cls)
        self.m.MAVLink_message.__init__(msg, cls.id, cls.msgname)
        return bytearray(msg._pack(self.mav, cls.crc_extra, payload))

    def clean_tail(self, frame):
        return not any(b in STX for b in frame[1:])

    def crc(self):
        while True:
            f = self.valid()
            k = self.rng.randrange(10, len(f))
            f[k] ^= 1 << self.rng.randrange(8)
            if self.clean_tail(f):
                return f

    def truncated(self):
        f = self.valid()
        return f[: self.rng.randrange(1, len(f))]

    def unknown(self):
        f = self.valid()
        while True:
            mid = self.rng.randrange(1 << 24)
            if mid not in self.known:
                break
        f[7:10] = mid.to_bytes(3, "little")
        return f

    def flags(self):
        while True:
            f = self.valid()
            f[2] = self.rng.randrange(1, 128) << 1  # never the signed bit alone
            if self.clean_tail(f):
                return f

    def junk(self):
        n = self.rng.randrange(1, 64)
        return bytearray(self.rng.choice([b for b in range(256) if b not in STX]) for _ in range(n))

    def chaos(self):
        rng = self.rng
        parts = []
        for _ in range(rng.randrange(1, 4)):
            r = rng.random()
            if r < 0.4:
                parts.append(bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 300))))
            elif r < 0.7:
                f = self.valid()
                parts.append(f[: rng.randrange(0, len(f) + 1)])
            else:
                f = self.valid()
                for _ in range(rng.randrange(1, 4)):
                    f[rng.randrange(len(f))] = rng.getrandbits(8)
                parts.append(f)
        return b"".join(bytes(p) for p in parts)[:1400]


class Peer:
    def __init__(self, addr, mavarm):
        host, port = addr.rsplit(":", 1)
        self.s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.s.connect((host, int(port)))
        self.s.setblocking(False)
        self.rx = mavarm.MAVLink(Sink(), srcSystem=255, srcComponent=191)
        self.rx.robust_parsing = True
        self.tx = mavarm.MAVLink(Sink(), srcSystem=255, srcComponent=191)
        self.beats = []
        self.stats = []  # (local time, MANIPULATOR_LINK_STATS as a dict)
        self.values = set()
        self.control_frames = 0

    def send(self, b):
        self.s.send(bytes(b))

    def control(self, msg):
        self.control_frames += 1
        self.send(msg.pack(self.tx))

    def drain(self, until):
        """Read what the component sent until `until` (monotonic); True if anything came."""
        got = False
        while True:
            now = time.monotonic()
            try:
                data = self.s.recv(4096)
            except BlockingIOError:
                if now >= until:
                    return got
                time.sleep(0.0005)
                continue
            except ConnectionRefusedError:
                raise SystemExit(json.dumps({"error": "the component's port went away"}))
            got = True
            for msg in self.rx.parse_buffer(data) or []:
                if msg.get_srcSystem() != SYS or msg.get_srcComponent() != COMP:
                    continue
                t = msg.get_type()
                if t == "HEARTBEAT":
                    self.beats.append(time.monotonic())
                elif t == "MANIPULATOR_LINK_STATS":
                    self.stats.append((time.monotonic(), msg.to_dict()))
                elif t == "PARAM_VALUE":
                    self.values.add(msg.param_index)

    def ping(self, index, timeout=3.0):
        """A PARAM_REQUEST_READ answered within `timeout` s; its round trip (None: not)."""
        self.values.discard(index)
        t0 = time.monotonic()
        self.control(self.tx.param_request_read_encode(SYS, COMP, b"", index))
        until = t0 + timeout
        while index not in self.values:
            if time.monotonic() >= until:
                return None
            self.drain(min(until, time.monotonic() + 0.005))
        return time.monotonic() - t0

    def settled_stats(self, quiet_from, timeout=4.0):
        """The first MANIPULATOR_LINK_STATS made 0.1 s or more after `quiet_from` (nothing sent
        since)."""
        until = time.monotonic() + timeout
        while time.monotonic() < until:
            self.drain(time.monotonic() + 0.05)
            for t, s in self.stats:
                if t >= quiet_from + 0.1:
                    return s
        return None


COUNTED = ["frames_ok", "junk_bytes", "crc", "unknown_id", "bad_flags", "truncated",
           "bad_payload", "bad_signature", "replay", "unsigned"]


def main():
    addr, dialect_dir, n = sys.argv[1], sys.argv[2], int(sys.argv[3])
    seed = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    mavarm = pydialect.load(dialect_dir)
    forge = Forge(mavarm, seed)
    peer = Peer(addr, mavarm)
    out = {"n": n}
    t_start = time.monotonic()
    pings = []

    # Phase 1: chaos.
    for i in range(n // 10):
        peer.send(forge.chaos())
        if i % 100 == 99:
            pings.append(peer.ping(i // 100 % 20))
    out["chaos_datagrams"] = n // 10
    quiet = time.monotonic()
    before = peer.settled_stats(quiet)

    # Phase 2: every datagram accounted for.
    kinds = [("valid", 45), ("crc", 15), ("truncated", 15), ("unknown", 10), ("flags", 5),
             ("junk", 10)]
    table = [k for k, w in kinds for _ in range(w)]
    tally = {k: 0 for k, _ in kinds}
    junk_expected = 0
    control0 = peer.control_frames
    t2 = time.monotonic()
    for i in range(n):
        kind = forge.rng.choice(table)
        f = getattr(forge, kind)()
        tally[kind] += 1
        if kind == "junk":
            junk_expected += len(f)
        elif kind in ("crc", "flags"):
            junk_expected += len(f) - 1
        peer.send(f)
        if i % 100 == 99:
            pings.append(peer.ping(i // 100 % 20))
    out["phase2_s"] = time.monotonic() - t2
    quiet = time.monotonic()
    after = peer.settled_stats(quiet)
    pings.append(peer.ping(3))
    out["tally"] = tally
    out["control_frames"] = peer.control_frames - control0 - 1  # the last ping came after
    expected = {
        "frames_ok": tally["valid"] + out["control_frames"],
        "junk_bytes": junk_expected,
        "crc": tally["crc"],
        "unknown_id": tally["unknown"],
        "bad_flags": tally["flags"],
        "truncated": tally["truncated"],
        "bad_payload": 0, "bad_signature": 0, "replay": 0, "unsigned": 0,
    }
    out["expected"] = expected
    if before is not None and after is not None:
        out["delta"] = {k: after[k] - before[k] for k in COUNTED}
        out["after"] = {k: v for k, v in after.items() if k != "mavpackettype"}
    out["pings_unanswered"] = sum(1 for p in pings if p is None)
    answered = sorted(p for p in pings if p is not None)
    out["ping_p99_ms"] = 1e3 * answered[int(0.99 * (len(answered) - 1))] if answered else None
    out["ping_max_ms"] = 1e3 * answered[-1] if answered else None
    beats = peer.beats
    out["heartbeats"] = len(beats)
    out["heartbeat_max_gap_s"] = max((b - a for a, b in zip(beats, beats[1:])), default=None)
    out["first_heartbeat_after_s"] = beats[0] - t_start if beats else None
    out["spent_s"] = time.monotonic() - t_start
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
