#!/usr/bin/env python3
"""A second plant on MuJoCo: a Reach arm in still water speaking BPL over UDP, as a Bravo's
Ethernet port does, for `mavarm run` (config/sitl-mujoco.toml).

    plant.py --arm bravo7 --mavarm target/debug/mavarm [--port 6789] [--truth-hz 50]

The physics are MuJoCo's (the URDF of `mavarm model urdf`, joint friction and armature from the
arm file, see model.py), stepped at --rate-hz in real time. Buoyancy is applied at each link's
centre of buoyancy. The contact plate is a spring we apply (simpler than tuning MuJoCo's soft
contact to a stiffness in N/m): a plane through --plate-point with outward normal
--plate-normal (base frame), pushing on the tool point with k x depth + c x depth rate (never
pulling) and a regularised Coulomb friction along it.

stdout carries JSON lines: first {"ready": ..., "port": ...}, then (or into --truth) the truth
every 1/--truth-hz s (t, the wall clock, joint angles unwrapped, tool position and velocity,
contact force on the tool, base frame, SI), and a last {"summary": ...} at exit (SIGTERM,
SIGINT or --duration-s).
"""
import argparse
import json
import math
import os
import select
import signal
import socket
import sys
import time

import numpy as np
import mujoco

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bpl  # noqa: E402
import devices  # noqa: E402
import model  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--arm", default="bravo7", choices=["bravo7", "alpha5"])
    p.add_argument("--arm-file", help="default: config/arms/<arm>.toml")
    p.add_argument("--mavarm", default=os.path.join(ROOT, "target", "debug", "mavarm"))
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=6789, help="0: any free port (printed)")
    p.add_argument("--rate-hz", type=float, default=1000.0)
    p.add_argument("--truth-hz", type=float, default=50.0)
    p.add_argument("--truth", help="the truth's JSON lines to this file (default: stdout)")
    p.add_argument("--q0", type=str, help="initial joints, rad, comma separated, base to tip")
    p.add_argument("--density", type=float, default=1025.0, help="water, kg/m^3")
    p.add_argument("--plate-point", type=str, help="x,y,z m in the base frame; no plate if absent")
    p.add_argument("--plate-normal", type=str, default="-1,0,0",
                   help="outward normal, towards the arm")
    p.add_argument("--plate-stiffness", type=float, default=5000.0, help="N/m")
    p.add_argument("--plate-damping", type=float, default=50.0, help="N s/m")
    p.add_argument("--plate-friction", type=float, default=0.3)
    p.add_argument("--duration-s", type=float, default=0.0, help="0: until signalled")
    p.add_argument("--realtime-priority", type=int, default=30,
                   help="SCHED_FIFO priority where permitted; 0: the normal scheduler")
    return p.parse_args(argv)


def vec(s):
    return np.array([float(x) for x in s.split(",")])


class Plate:
    """A plane the tool point presses on: a spring-damper we apply, with regularised friction."""

    STICK_M_S = 0.005

    def __init__(self, point, normal, k, c, mu):
        self.p = point
        self.n = normal / np.linalg.norm(normal)
        self.k, self.c, self.mu = k, c, mu

    def depth(self, x):
        return -float((x - self.p) @ self.n)

    def force(self, x, v):
        depth = self.depth(x)
        if depth <= 0.0:
            return np.zeros(3)
        fn = max(0.0, self.k * depth - self.c * float(v @ self.n))
        vt = v - (v @ self.n) * self.n
        speed = float(np.linalg.norm(vt))
        ft = -self.mu * fn * vt / max(speed, self.STICK_M_S)
        return fn * self.n + ft


class Plant:
    def __init__(self, args):
        arm_file = args.arm_file or os.path.join(ROOT, "config", "arms", args.arm + ".toml")
        self.arm = model.Arm(arm_file, model.urdf_from_mavarm(args.mavarm, args.arm),
                             1.0 / args.rate_hz, args.density)
        a = self.arm
        self.dt = a.model.opt.timestep
        q0 = vec(args.q0) if args.q0 else np.zeros(len(a.names))
        a.set_q(q0)
        self.joints = [devices.Joint(j["device_id"], a.nm_per_a[k], a.current_max_a[k],
                                     a.continuous[k]) for k, j in enumerate(a.joints)]
        jaw = a.cfg.get("jaw")
        self.jaw = jaw and devices.Jaw(jaw["device_id"], (jaw["position_min_m"],
                                       jaw["position_max_m"]), jaw.get("velocity_max_m_s", 0.003))
        self.by_id = {d.id: (k, d) for k, d in enumerate(self.joints)}
        self.plate = args.plate_point and Plate(vec(args.plate_point), vec(args.plate_normal),
                                                args.plate_stiffness, args.plate_damping,
                                                args.plate_friction)
        self.contact = np.zeros(3)
        self.tau = np.zeros(len(self.joints))
        # the tool point's body carries no mass: the contact goes on the link it is fixed to
        self.contact_body = a.model.body_weldid[a.tool_body]
        self.t = 0.0
        self.stats = {"datagrams_in": 0, "packets_in": 0, "bad_packets": 0, "replies": 0,
                      "ignored": 0, "late_steps": 0, "steps": 0, "peak_force_n": 0.0}

    # --- physics --------------------------------------------------------------------------
    def step(self):
        a, m, d = self.arm, self.arm.model, self.arm.data
        mujoco.mj_step1(m, d)
        q, qd = a.q(), a.qd()
        for k, dev in enumerate(self.joints):
            self.tau[k] = dev.current(q[k], qd[k], self.dt) * dev.nm_per_a
        d.qfrc_applied[a.dof] = self.tau
        xfrc = d.xfrc_applied
        xfrc[:] = 0.0
        a.buoyancy_xfrc(xfrc)
        if self.plate:
            x = a.tool()
            if self.plate.depth(x) > 0.0:
                self.contact = self.plate.force(x, a.tool_velocity())
                b = self.contact_body
                xfrc[b, :3] += self.contact
                xfrc[b, 3:] += np.cross(x - d.xipos[b], self.contact)
                self.stats["peak_force_n"] = max(self.stats["peak_force_n"],
                                                 float(np.linalg.norm(self.contact)))
            else:
                self.contact = np.zeros(3)
        mujoco.mj_step2(m, d)
        if self.jaw:
            self.jaw.step(self.dt)
        self.t += self.dt
        self.stats["steps"] += 1

    def truth(self):
        a = self.arm
        mujoco.mj_kinematics(a.model, a.data)
        return {"t": round(self.t, 4), "wall": time.time(), "q": a.q().tolist(), "qd": a.qd().tolist(),
                "tool": a.tool().tolist(),
                "tool_v": a.tool_velocity().tolist(), "force": self.contact.tolist(),
                "force_n": float(np.linalg.norm(self.contact)),
                "current_a": [d.current_a for d in self.joints],
                "modes": [d.mode for d in self.joints]}

    # --- the BPL side ---------------------------------------------------------------------
    def device(self, dev_id):
        if dev_id in self.by_id:
            return self.by_id[dev_id]
        if self.jaw and dev_id == self.jaw.id:
            return None, self.jaw
        return None

    def on_datagram(self, data):
        """Act on one datagram's packets; the replies as a list of wire packets."""
        self.stats["datagrams_in"] += 1
        packets, bad = bpl.split(data)
        self.stats["bad_packets"] += bad
        self.stats["packets_in"] += len(packets)
        q, qd = self.arm.q().tolist(), self.arm.qd().tolist()
        out = []
        for dev_id, pid, body in packets:
            if dev_id == bpl.BROADCAST:
                targets = [(k, d) for k, d in enumerate(self.joints)] + (
                    [(None, self.jaw)] if self.jaw else [])
            else:
                t = self.device(dev_id)
                targets = [t] if t else []
            for k, dev in targets:
                qk = q[k] if k is not None else 0.0
                qdk = qd[k] if k is not None else 0.0
                out += self.on_packet(dev, k is None, pid, body, qk, qdk)
        return out

    def on_packet(self, dev, is_jaw, pid, body, q, qd):
        if pid == bpl.REQUEST:
            replies = []
            for rid in body[:10]:
                p = devices.payload(dev, rid, q, qd, is_jaw)
                if p is not None:
                    replies.append(bpl.encode(dev.id, rid, p))
            return replies
        if pid == bpl.MODE and body:
            if body[0] in bpl.KNOWN_MODES:
                dev.on_mode(body[0], q)
            else:
                self.stats["ignored"] += 1
        elif pid in (bpl.POSITION, bpl.VELOCITY, bpl.CURRENT):
            v = bpl.f32(body)
            if v is None or not math.isfinite(v) or not dev.on_control(pid, v, q):
                self.stats["ignored"] += 1
        elif pid == bpl.CURRENT_LIMITS and not is_jaw:
            lim = bpl.f32s(body)
            if len(lim) == 2 and lim[0] > 0:
                dev.current_max_a = lim[0] / 1000.0
        return []


def main(argv=None):
    args = parse_args(argv)
    plant = Plant(args)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((args.host, args.port))
    sock.setblocking(False)
    stop = {"now": False}
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.update(now=True))
    rt = realtime(args.realtime_priority)
    emit({"ready": True, "port": sock.getsockname()[1], "arm": args.arm, "realtime": rt,
          "rate_hz": args.rate_hz, "tool": plant.arm.tool().tolist(),
          "joints": plant.arm.names})
    truth_every = max(1, int(round(args.rate_hz / args.truth_hz)))
    # a file never blocks the loop as a pipe that its reader leaves full would
    truth = open(args.truth, "w", buffering=1) if args.truth else sys.stdout
    t0 = time.monotonic()
    while not stop["now"] and not (args.duration_s and plant.t >= args.duration_s):
        # the host's requests first: a real arm answers within a few ms whatever it computes
        answer(sock, plant)
        due = int((time.monotonic() - t0) / plant.dt)
        behind = due - plant.stats["steps"]
        if behind > 50:  # more than 50 ms behind the wall clock: drop the debt, count it
            plant.stats["late_steps"] += behind
            t0 += behind * plant.dt
            behind = 0
        for _ in range(max(0, behind)):
            plant.step()
            if plant.stats["steps"] % truth_every == 0:
                emit(plant.truth(), truth)
        wait = t0 + (plant.stats["steps"] + 1) * plant.dt - time.monotonic()
        select.select([sock], [], [], max(0.0, wait))
    emit({"summary": plant.stats, "t": plant.t})


def answer(sock, plant):
    """Every datagram waiting, acted on and answered (one reply packet per datagram)."""
    while True:
        try:
            data, peer = sock.recvfrom(4096)
        except BlockingIOError:
            return
        for r in plant.on_datagram(data):
            try:
                sock.sendto(r, peer)
                plant.stats["replies"] += 1
            except OSError:
                pass


def realtime(priority):
    """SCHED_FIFO at `priority` where the system permits it (mavarm's cycle runs at 40): a
    loaded machine otherwise leaves the plant's replies late. Says whether it took."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (AttributeError, PermissionError, OSError):
        return False


def emit(obj, out=None):
    out = out or sys.stdout
    out.write(json.dumps(obj) + "\n")
    out.flush()


if __name__ == "__main__":
    main()
