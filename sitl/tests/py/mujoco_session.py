#!/usr/bin/env python3
"""`mavarm run` on the MuJoCo plant (sitl/mujoco/plant.py), driven by a pymavlink ground station.

Usage: mujoco_session.py MAVARM DIALECT_DIR WORK_DIR [--hold-s 4] [--law 0]

Starts the plant (a Bravo 7 with the continuous joints D and B at -0.05 rad, reported as
6.233 as a real Bravo reports them) with a 5 kN/m plate 3 cm ahead of the tool's pose after the
move, then `mavarm run` on config/sitl-mujoco.toml pointed at it, and as the ground station:
enable, STOW (D and B to 0: the short way, issue 30), a 3 s MOVE_JOINTS out of the stow, a 10 N
CONTACT along base +x, the push held
--hold-s, HOLD, a joint move back away from the plate, disable. Prints one JSON object: every
acknowledgement, mavarm's texts and faults, and the figures judged on the plant's truth (the
move's error, the continuous joints' excursions, the force through the push: mean, RMS error,
peak, drift), for sitl/tests/all/mujoco_plant.rs and scripts/compare-plants.
"""
import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "scripts"))
sys.path.insert(0, os.path.join(ROOT, "sitl", "mujoco"))
import pydialect  # noqa: E402
from mavarm_gcs import OneArm  # noqa: E402
import model  # noqa: E402

NAN = float("nan")
ACCEPTED = 0
Q0 = [3.1416, 2.4, 1.0, -0.05, 2.6, -0.05]      # G F E D C B; D and B just below zero
MOVE = [3.1416, 2.3, 1.1, 0.0, 2.6, 0.0]
AWAY = [3.1416, 2.4, 1.0, 0.0, 2.6, 0.0]
STOW = [3.1416, 2.9, 0.2, 0.0, 2.9, 0.0]        # config/sitl-mujoco.toml's stow_rad
MOUNT_X_M = 0.25   # the arm base ahead of the vehicle's origin (config/arms/bravo7.toml [mount])
FORCE_N = 10.0
PLATE_AHEAD_M = 0.03
TOOL_STEP_M = 0.04    # the free tool move, along base +y (parallel to the plate)


def free_udp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Plant:
    """The MuJoCo plant as a child process; its truth, stamped with the wall clock, in a file."""

    def __init__(self, mavarm, plate_point, work):
        args = [sys.executable, os.path.join(ROOT, "sitl", "mujoco", "plant.py"), "--arm", "bravo7",
                "--mavarm", mavarm, "--port", "0", "--truth-hz", "100",
                "--truth", os.path.join(work, "truth.jsonl"),
                "--q0=" + ",".join(map(str, Q0)),
                "--plate-point=" + ",".join(map(str, plate_point)), "--plate-normal=-1,0,0"]
        self.err = open(os.path.join(work, "plant.err"), "w")
        self.p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=self.err, text=True)
        first = json.loads(self.p.stdout.readline() or "{}")
        if not first.get("ready"):
            raise RuntimeError("the plant did not start: see plant.err")
        self.port = first["port"]
        self.truth_path = os.path.join(work, "truth.jsonl")
        self.truth = []
        self.summary = None

    def stop(self):
        self.p.terminate()
        rest, _ = self.p.communicate(timeout=10)
        for line in rest.splitlines():
            j = json.loads(line)
            if "summary" in j:
                self.summary = j["summary"]
        with open(self.truth_path) as f:
            self.truth = [(j["wall"], j) for j in map(json.loads, f)]


class SitlPlant:
    """`mavarm-sitl serve` on the contact scenario made still (no waves, drift or current), the
    same start pose and a wall where the MuJoCo plate is; its truth in the MuJoCo plant's terms.
    Its truth goes to a file (a pipe left full would stall it), each line stamped with the wall
    clock as a thread sees it come (within a few ms: the simulated time is no wall clock, it
    falls behind on a loaded machine)."""

    def __init__(self, sitl, plate_point, work):
        with open(os.path.join(ROOT, "sitl", "scenarios", "contact.toml")) as f:
            text = f.read()
        wall_x = MOUNT_X_M + float(plate_point[0])
        for old, new in (
                ("joint_positions_rad = [3.1416, 2.4, 1.0, 0.0, 2.6, 0.0]",
                 "joint_positions_rad = %s" % json.dumps(Q0)),
                ("position_m = [0.70, 0.0, 0.3]", "position_m = [%r, 0.0, 0.3]" % wall_x),
                ("significant_height_m = 0.2", "significant_height_m = 0.0"),
                ("drift_amplitude_m = 0.02", "drift_amplitude_m = 0.0"),
                ("current_ned_m_s = [0.1, 0.05, 0.0]", "current_ned_m_s = [0.0, 0.0, 0.0]")):
            if old not in text:
                raise RuntimeError("sitl/scenarios/contact.toml changed: %r not found" % old)
            text = text.replace(old, new, 1)
        scenario = os.path.join(work, "scenario.toml")
        with open(scenario, "w") as f:
            f.write(text)
        self.port, self.tcp, self.udp = free_udp_port(), free_tcp_port(), free_udp_port()
        self.truth_path = os.path.join(work, "truth.txt")
        self.out = open(self.truth_path, "w")
        self.p = subprocess.Popen(
            [sitl, "serve", "--scenario", scenario, "--link", os.path.join(work, "arm"),
             "--tcp", "127.0.0.1:%d" % self.tcp, "--udp", "127.0.0.1:%d" % self.udp,
             "--bpl-udp", "127.0.0.1:%d" % self.port, "--truth-every-s", "0.01"],
            stdout=self.out, stderr=subprocess.DEVNULL, cwd=ROOT)
        self.seen = []
        self.running = True
        self.tail = threading.Thread(target=self.follow, daemon=True)
        self.tail.start()
        self.truth, self.summary = [], None

    def follow(self):
        part = ""
        with open(self.truth_path) as f:
            while self.running:
                part += f.readline()
                if not part.endswith("\n"):  # nothing new, or a line still being written
                    time.sleep(0.005)
                    continue
                line, part = part, ""
                if line.startswith("truth "):
                    j = json.loads(line[6:])
                    self.seen.append((time.time(), j))

    def stop(self):
        self.p.terminate()
        self.p.wait(10)
        self.running = False
        self.tail.join(5)
        self.truth = [(w, {"t": j["t_s"], "q": j["q_rad"], "tool": j["tool_base_m"],
                           "force_n": j["force_true_n"]}) for w, j in self.seen]


def free_tcp_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def mavarm_config(work, bpl_port, mav_port, sitl_tcp=None):
    """config/sitl-mujoco.toml on the plant's port, a ground station on `mav_port`; with
    `sitl_tcp`, config/sitl-udp.toml on `mavarm-sitl serve` (its hub's TCP port), sensorless."""
    name = "sitl-udp.toml" if sitl_tcp else "sitl-mujoco.toml"
    with open(os.path.join(ROOT, "config", name)) as f:
        text = f.read()
    text = (text.replace('"127.0.0.1:6789"', '"127.0.0.1:%d"' % bpl_port)
            .replace('"arms/bravo7.toml"', json.dumps(os.path.join(ROOT, "config", "arms",
                                                                   "bravo7.toml")))
            .replace('"udpin:127.0.0.1:14551"', '"udpin:127.0.0.1:%d"' % mav_port)
            .replace('log_dir = "logs"', "log_dir = %s" % json.dumps(os.path.join(work, "logs"))))
    if sitl_tcp:
        text = text.replace("force_torque = true ", "force_torque = false ")
        text += ('\n[mavlink]\nconnections = ["tcpout:127.0.0.1:%d"]\nsystem_id = 1\n'
                 'component_id = 25\n' % sitl_tcp)
    # a loaded test machine stalls processes at times: the grace the other end-to-end tests use
    text += "\n[supervisor]\nstale_grace_s = 1.0\noverrun_hold_fraction = 0.8\n"
    path = os.path.join(work, "mavarm.toml")
    with open(path, "w") as f:
        f.write(text)
    return path


def session(g, d, hold_s, law):
    """The ground station's part: a dict of acknowledgements and wall-clock marks."""
    out = {}
    st = g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 1, 40)
    out["standby"] = st is not None
    if st is None:
        return out
    out["enable"] = g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)
    g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 2, 5)
    if law is not None:
        out["select"] = g.command(d.MAV_CMD_USER_5, [law], 5)
    g.wait_for(lambda m: False, 1.0)
    out["stow_sent"] = time.time()
    out["stow"] = g.command(d.MAV_CMD_WAYPOINT_USER_3, [0.0], 30)
    out["stow_done"] = time.time()
    out["move_sent"] = time.time()
    out["move"] = g.command(d.MAV_CMD_WAYPOINT_USER_1, [3.0] + MOVE, 20)
    out["move_done"] = time.time()
    g.wait_for(lambda m: False, 1.0)
    x0 = g.tool()
    out["tool_from"] = x0
    out["tool_goal"] = [x0[0], x0[1] + TOOL_STEP_M, x0[2]]
    out["tool_sent"] = time.time()
    out["tool_move"] = g.command(d.MAV_CMD_SPATIAL_USER_1, [3.0, NAN, NAN, NAN] + out["tool_goal"],
                                 20)
    out["tool_done"] = time.time()
    g.wait_for(lambda m: False, 0.5)
    out["contact_sent"] = time.time()
    out["contact"] = g.command(d.MAV_CMD_SPATIAL_USER_3, [FORCE_N, 0.03, 0.15, 0, 1.0, 0.0, 0.0],
                               30)
    out["touched"] = time.time()
    g.wait_for(lambda m: False, hold_s)
    out["push_end"] = time.time()
    out["push_estimate_n"] = [-s.force[0] for (t, s) in g.statuses if t >= out["touched"]]
    out["hold"] = g.command(d.MAV_CMD_WAYPOINT_USER_2, [], 5)
    out["away"] = g.command(d.MAV_CMD_WAYPOINT_USER_1, [3.0] + AWAY, 20)
    out["disable"] = g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [0], 5)
    out["faults"] = sorted({s.fault_flags for (_, s) in g.statuses})
    out["texts"] = g.texts
    return out


def window(truth, t0, t1):
    return [j for (t, j) in truth if t0 <= t <= t1]


def dist(p, q):
    return sum((x - y) ** 2 for x, y in zip(p, q)) ** 0.5


def off_segment(p, a, b):
    """Distance from `p` to the segment from `a` to `b`."""
    ab = [y - x for x, y in zip(a, b)]
    den = sum(x * x for x in ab) or 1.0
    t = max(0.0, min(1.0, sum((pi - ai) * d for pi, ai, d in zip(p, a, ab)) / den))
    return dist(p, [ai + t * d for ai, d in zip(a, ab)])


def figures(truth, s):
    """What the plant's truth says of the session."""
    f = {}
    if "move_done" not in s:
        return f
    at_end = window(truth, s["move_done"] + 0.5, s.get("tool_sent", s["contact_sent"]))
    if at_end:
        q = at_end[-1]["q"]
        f["move_error_rad"] = max(abs(a - b) for a, b in zip(q, MOVE))
    if "stow_done" in s:
        f["stow_s"] = s["stow_done"] - s["stow_sent"]
        stowed = window(truth, s["stow_done"] - 0.1, s["move_sent"])
        if stowed:
            f["stow_error_rad"] = max(abs(a - b) for a, b in zip(stowed[-1]["q"], STOW))
    moves = window(truth, s.get("stow_sent", s["move_sent"]), s["contact_sent"])
    if moves:
        # D and B start at -0.05 rad and go to 0: more than that is the long way round
        f["d_excursion_rad"] = max(abs(j["q"][3] - Q0[3]) for j in moves)
        f["b_excursion_rad"] = max(abs(j["q"][5] - Q0[5]) for j in moves)
    if "tool_done" in s:
        a, b = s["tool_from"], s["tool_goal"]
        path = window(truth, s["tool_sent"], s["tool_done"])
        if path:
            f["tool_path_rms_mm"] = 1000.0 * (sum(off_segment(j["tool"], a, b) ** 2 for j in path)
                                              / len(path)) ** 0.5
        end = window(truth, s["tool_done"], s["contact_sent"])
        if end:
            f["tool_final_error_mm"] = 1000.0 * dist(end[-1]["tool"], b)
    if "push_end" in s:
        push = window(truth, s["touched"] + 1.0, s["push_end"])
        if push:
            fx = [j["force_n"] for j in push]
            n = len(fx)
            f["push_samples"] = n
            f["force_mean_n"] = sum(fx) / n
            f["force_rms_error_n"] = (sum((x - FORCE_N) ** 2 for x in fx) / n) ** 0.5
            ts = [j["t"] for j in push]
            tm, fm = sum(ts) / n, f["force_mean_n"]
            den = sum((t - tm) ** 2 for t in ts)
            f["force_drift_n_s"] = (sum((t - tm) * (x - fm) for t, x in zip(ts, fx)) / den
                                    if den > 0 else 0.0)
        whole = window(truth, s["contact_sent"], s["push_end"])
        f["force_peak_n"] = max((j["force_n"] for j in whole), default=0.0)
    f["force_peak_free_n"] = max((j["force_n"] for j in window(truth, 0, s["contact_sent"])),
                                 default=0.0)
    return f


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mavarm")
    ap.add_argument("dialect")
    ap.add_argument("work")
    ap.add_argument("--hold-s", type=float, default=4.0)
    ap.add_argument("--law", type=int, default=None)
    ap.add_argument("--plant", choices=["mujoco", "sitl"], default="mujoco",
                    help="sitl: `mavarm-sitl serve` (beside MAVARM) on the same task")
    a = ap.parse_args()
    os.makedirs(a.work, exist_ok=True)
    arm = model.Arm(os.path.join(ROOT, "config", "arms", "bravo7.toml"),
                    model.urdf_from_mavarm(a.mavarm, "bravo7"))
    arm.set_q(MOVE)
    plate = arm.tool().copy()
    plate[0] += PLATE_AHEAD_M
    mav_port = free_udp_port()
    if a.plant == "sitl":
        sitl = os.path.join(os.path.dirname(os.path.abspath(a.mavarm)), "mavarm-sitl")
        plant = SitlPlant(sitl, plate, a.work)
        cfg = mavarm_config(a.work, plant.port, mav_port, plant.tcp)
        gcs_addr = "127.0.0.1:%d" % plant.udp
        time.sleep(1.0)  # the hub and the BPL port up
    else:
        plant = Plant(a.mavarm, plate, a.work)
        cfg = mavarm_config(a.work, plant.port, mav_port)
        gcs_addr = "127.0.0.1:%d" % mav_port
    log = open(os.path.join(a.work, "mavarm.log"), "w")
    run = subprocess.Popen([a.mavarm, "run", "--config", cfg], stdout=subprocess.DEVNULL,
                           stderr=log, env=dict(os.environ, RUST_LOG="info"))
    result = {"plant_kind": a.plant, "plate_m": plate.tolist()}
    try:
        d = pydialect.load(a.dialect)
        g = OneArm(gcs_addr, d)
        result["session"] = session(g, d, a.hold_s, a.law)
    finally:
        run.terminate()
        try:
            result["mavarm_exit"] = run.wait(15)
        except subprocess.TimeoutExpired:
            run.kill()
            result["mavarm_exit"] = None
        plant.stop()
    result["figures"] = figures(plant.truth, result.get("session", {}))
    result["truth_lines"] = len(plant.truth)
    result["plant"] = plant.summary
    print(json.dumps(result))


if __name__ == "__main__":
    main()
