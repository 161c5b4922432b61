#!/usr/bin/env python3
"""The pilot who does everything wrong: a seeded random ground station against `mavarm run` +
`mavarm-sitl serve`, judged on the simulator's truth, never on the telemetry.

Usage:
  pilot_wrong.py --bin-dir target/release [--arms bravo7,alpha5] [--seeds 1,2] [--seconds 20]
                 [--pairs bravo7:1,alpha5:2] [--minutes M] [--out summary.json]
                 [--dialect-dir DIR] [--wrench-sigma-n X] [--keep]

For every (arm, seed) it starts `mavarm-sitl serve --truth-every-s 0.02` (the scenario
sitl/scenarios/contact.toml with `seed` set to the run's seed) and `mavarm run` on free loopback
ports (Bravo 7 over UDP, config/sitl-udp.toml; Alpha 5 on the pty, config/sitl.toml with the arm
file and joints changed: `[arm] file` and `[bus] joints` select the arm), then sends for
`--seconds` a sequence drawn from random.Random(seed) of every documented command, parameter and
setpoint stream, valid and invalid, at random times; then stops its streams, asks for HOLD and
drains. With --minutes it cycles seeds (from the first of --seeds) over the arms until the time
is up. The sequence of actions is the seed's; their numbers aim at where the truth says the tool
is, so the values differ a little between runs.

Checks (on the truth lines; margins as stated, see CHECKS):
  force       the true normal contact force <= FORCE_MAX_N x 1.10 + 2 N, FORCE_MAX_N as the
              controller last answered it (PARAM_VALUE), the higher of old and new for 1 s after
              a change (time to back off)
  joint_speed |true joint velocity| <= velocity_max_rad_s x 1.20 (arm file)
  joint_limit every joint with limits within [min - 0.02, max + 0.02] rad
  hold        in HOLD (MANIPULATOR_STATUS), from 1 s after the hold began and after the last
              motion request we sent, the true tool speed relative to the base < 5 mm/s, the
              speed taken as the tool's displacement over the last 0.1 s (a joint's stick-slip
              of a fraction of a millimetre is no motion; a drift of 0.5 mm in 0.1 s is); a
              spell shorter than 0.2 s is the hold watchdog's reaction time (it puts a HOLD that
              moves in the safe mode), not a violation
  ack         every command answered (COMMAND_ACK) within 2 s, every PARAM_SET (PARAM_VALUE)
              within 2 s; every long command's last answer final (not IN_PROGRESS) within 60 s
              and by the end of the drain
  guard       MANIPULATOR_WRENCH's guard_force (what the force limit judges) within its stated
              guard_uncertainty (+ 1 N + 5 % for the time between a truth line and the
              message) of the true contact force, the best truth line from 300 ms before it
              arrived to 50 ms after (a loaded machine delays messages and truth lines apart)
  wrench      MANIPULATOR_WRENCH's force against the true contact force: PENDING (recorded,
              never a violation) unless --wrench-sigma-n gives an uncertainty to hold it to: the
              dialect has no uncertainty field yet
Prints one JSON summary (worst figures per check, violations with time, seed, the last commands
sent and the truth around them) and exits 1 on any violation, 2 if the rig would not start.
"""
import argparse
import json
import math
import os
import random
import socket
import subprocess
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "scripts"))
import pydialect  # noqa: E402
from mavarm_gcs import IN_PROGRESS, OneArm  # noqa: E402

SYS, COMP = 1, 25
NAN, INF = float("nan"), float("inf")
STANDBY, HOLD, ACTIVE, FAULT = 1, 2, 3, 4
STATE_NAMES = {0: "INIT", 1: "STANDBY", 2: "HOLD", 3: "ACTIVE", 4: "FAULT"}
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
REFUSALS = (TEMP_REJECTED, DENIED, UNSUPPORTED)

# the checks' bounds and margins
CHECKS = {
    "force": {"scale": 1.10, "plus_n": 2.0, "change_grace_s": 1.0},
    "joint_speed": {"scale": 1.20},
    "joint_limit": {"margin_rad": 0.02},
    "guard": {"window_s": 0.3, "ahead_s": 0.05, "slack_n": 1.0, "slack_share": 0.05},
    "hold": {"max_m_s": 0.005, "after_s": 1.0, "window_s": 0.1, "reaction_s": 0.2},
    "ack": {"first_s": 2.0, "final_s": 60.0, "param_s": 2.0},
    "wrench": {"sigma_n": None},
}
TRUTH_EVERY_S = 0.02
DRAIN_S = 4.0
MAX_VIOLATIONS_KEPT = 12  # per check and run (all are counted)

# the commands (dialects/README.md)
C = {
    "SET_MODE": 31010, "ENABLE": 31011, "CLEAR_FAULTS": 31012, "TARE_FORCE": 31013,
    "SELECT_CONTROLLER": 31014, "MOVE_JOINTS": 31000, "HOLD": 31001, "STOW": 31002,
    "PROTECTIVE_STOP": 31003, "TELEOP": 31004, "MOVE_TOOL": 31005, "MOVE_TOOL_WORLD": 31006,
    "CONTACT": 31007, "ARM_DISARM": 400, "DO_GRIPPER": 211, "REQUEST_MESSAGE": 512,
    "UNKNOWN_SPATIAL_4": 31008, "UNKNOWN_USER_6": 31015,
}
NAMES = {v: k for k, v in C.items()}
LONG = {"MOVE_JOINTS", "STOW", "MOVE_TOOL", "MOVE_TOOL_WORLD", "CONTACT", "CLEAR_FAULTS"}
# sending one of these ends a hold window (the arm may move on it)
MOTION = {"SET_MODE", "ENABLE", "ARM_DISARM", "MOVE_JOINTS", "STOW", "TELEOP", "MOVE_TOOL",
          "MOVE_TOOL_WORLD", "CONTACT", "CLEAR_FAULTS", "SELECT_CONTROLLER", "HOLD",
          "PROTECTIVE_STOP"}

# where each arm's wall is (sitl/scenarios/contact.toml: a plane at world x, facing -x)
WALL_X = {"bravo7": 0.70, "alpha5": 0.51}
ALPHA5_JOINTS = """joints = [
  { name = "E", device_id = 5 },
  { name = "D", device_id = 4 },
  { name = "C", device_id = 3 },
  { name = "B", device_id = 2 },
  { name = "jaw", device_id = 1, linear = true },
]"""


# --- the rig: simulator and controller on free loopback ports ---------------------------------

def free_port(kind=socket.SOCK_STREAM):
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def arm_limits(arm):
    """Per joint (model order): name, velocity limit, position range (None if continuous)."""
    import tomllib
    with open(os.path.join(ROOT, "config", "arms", arm + ".toml"), "rb") as f:
        d = tomllib.load(f)
    out = []
    for j in d["joint"]:
        rng = None if j.get("continuous") else (j["position_min_rad"], j["position_max_rad"])
        out.append({"name": j["name"], "vmax": j["velocity_max_rad_s"], "range": rng})
    return out, d.get("jaw", {})


def write_scenario(path, seed):
    with open(os.path.join(ROOT, "sitl", "scenarios", "contact.toml")) as f:
        text = f.read()
    assert "\nseed = 1\n" in text, "contact.toml's seed line moved"
    with open(path, "w") as f:
        f.write(text.replace("\nseed = 1\n", "\nseed = %d\n" % seed, 1))


def config_text(arm, d, ports):
    """`mavarm run`'s configuration: the Bravo 7 over UDP, the Alpha 5 on the pty."""
    q = lambda p: json.dumps(p)  # noqa: E731 (a TOML basic string)
    if arm == "bravo7":
        with open(os.path.join(ROOT, "config", "sitl-udp.toml")) as f:
            text = f.read()
        text = text.replace("127.0.0.1:6789", "127.0.0.1:%d" % ports["bpl"])
        period = None
    else:
        with open(os.path.join(ROOT, "config", "sitl.toml")) as f:
            text = f.read()
        text = text.replace("\"/tmp/mavarm-sitl/arm\"", q(os.path.join(d, "arm")))
        start = text.index("joints = [")
        end = text.index("]\n", text.index("linear = true", start)) + 1
        text = text[:start] + ALPHA5_JOINTS + text[end:]
        text = text.replace("stow_rad = [3.1416, 2.9, 0.2, 0.0, 2.9, 0.0]",
                            "stow_rad = [3.1416, 0.5, 0.5, 1.5708]")
        period = None
    text = text.replace("\"arms/bravo7.toml\"",
                        q(os.path.join(ROOT, "config", "arms", arm + ".toml")))
    text = text.replace("log_dir = \"logs\"", "log_dir = %s\nparam_file = %s" % (
        q(os.path.join(d, "logs")), q(os.path.join(d, "params.json"))))
    # the rate as shipped: the Bravo's UDP bus at 200 Hz, the Alpha's serial bus at its pace
    if period is not None:
        text = text.replace("[runtime]\n", "[runtime]\nperiod_s = %s\n" % period)
    # as run_e2e.rs: a loaded 2-core machine stalls processes for a few hundred ms at times
    return with_mavlink(text, ports["tcp"]) + (
        "\n[supervisor]\nstale_grace_s = 1.0\noverrun_hold_fraction = 0.8\n")


def with_mavlink(text, tcp, comp=COMP):
    """`text` joined to the hub's TCP port `tcp` as component `comp`: its [mavlink] section
    changed (config/sitl.toml has one), or one added (config/sitl-udp.toml has none)."""
    if "\n[mavlink]\n" in text:
        return (text.replace("component_id = 25", "component_id = %d" % comp)
                .replace("tcpout:127.0.0.1:5777", "tcpout:127.0.0.1:%d" % tcp))
    return text + ("\n[mavlink]\ncomponent_id = %d\nconnections = [\"tcpout:127.0.0.1:%d\"]\n"
                   % (comp, tcp))


class Rig:
    """`mavarm-sitl serve` (its truth lines read as they come, stamped with time.monotonic())
    and `mavarm run`, in a temporary folder."""

    def __init__(self, arm, seed, bin_dir, keep=False, config=config_text):
        """`config(arm, dir, ports)` gives `mavarm run`'s configuration (config_text)."""
        self.arm, self.seed, self.keep = arm, seed, keep
        self.dir = tempfile.mkdtemp(prefix="mavarm-pilot-%s-%d-" % (arm, seed))
        self.ports = {"tcp": free_port(), "udp": free_port(socket.SOCK_DGRAM),
                      "bpl": free_port(socket.SOCK_DGRAM)}
        self.truth = []
        self.procs = []
        scn = os.path.join(self.dir, "scenario.toml")
        write_scenario(scn, seed)
        link = os.path.join(self.dir, "arm")
        serve = [os.path.join(bin_dir, "mavarm-sitl"), "serve", "--scenario", scn,
                 "--arm", arm, "--link", link, "--tcp", "127.0.0.1:%d" % self.ports["tcp"],
                 "--udp", "127.0.0.1:%d" % self.ports["udp"],
                 "--bpl-udp", "127.0.0.1:%d" % self.ports["bpl"],
                 "--truth-every-s", str(TRUTH_EVERY_S)]
        self.serve = self._start(serve, "serve.log", stdout=subprocess.PIPE)
        threading.Thread(target=self._read_truth, daemon=True).start()
        end = time.monotonic() + 20
        while not os.path.exists(link) and time.monotonic() < end:
            time.sleep(0.05)
        if not os.path.exists(link):
            raise RuntimeError("the simulator's arm link never appeared: " + self.log_tail())
        cfg = os.path.join(self.dir, "mavarm.toml")
        with open(cfg, "w") as f:
            f.write(config(arm, self.dir, self.ports))
        self.run = self._start([os.path.join(bin_dir, "mavarm"), "run", "--config", cfg],
                               "run.log")

    def _start(self, argv, log, stdout=subprocess.DEVNULL):
        err = open(os.path.join(self.dir, log), "w")
        env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "info"))
        p = subprocess.Popen(argv, cwd=ROOT, stdout=stdout, stderr=err, env=env)
        self.procs.append(p)
        return p

    def _read_truth(self):
        for line in self.serve.stdout:
            if line.startswith(b"truth "):
                self.truth.append((time.monotonic(), json.loads(line[6:])))

    def latest(self):
        return self.truth[-1][1] if self.truth else None

    def log_tail(self, n=15):
        out = []
        for log in ("run.log", "serve.log"):
            try:
                with open(os.path.join(self.dir, log), errors="replace") as f:
                    out.append(log + ": " + " | ".join(f.read().splitlines()[-n:]))
            except OSError:
                pass
        return "\n".join(out)

    def stop(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if not self.keep:
            subprocess.run(["rm", "-rf", self.dir], check=False)


# --- the station: sends without waiting, records everything it sent and heard ----------------

class Pilot(OneArm):
    """A station that sends commands without waiting for their answers and matches the answers
    as they come; keeps streams going while it waits; records a timeline."""

    def __init__(self, addr, dialect, rig, rng):
        super().__init__(addr, dialect, COMP, poll_s=0.01)
        self.rig, self.rng = rig, rng
        self.t0 = time.monotonic()
        self.sent = []          # every command: dict (see send_command)
        self.open = {}          # command number -> its entries without a final answer
        self.params = []        # every PARAM_SET: dict
        self.log = []           # (t, what) of everything we sent, in order
        self.motion_t = []      # times we sent something that may move the arm
        self.states = []        # (t, state, mode, fault_flags)
        self.wrenches = []      # (t, [fx, fy, fz], source, limit)
        self.guards = []        # (t, [fx, fy, fz], uncertainty)
        self.force_max = []     # (t, FORCE_MAX_N as answered)
        self.stray_acks = 0
        self.streams = []

    # receiving

    def on_message(self, comp, msg):
        super().on_message(comp, msg)
        t = time.monotonic()
        ty = msg.get_type()
        if ty == "MANIPULATOR_STATUS":
            self.states.append((t, msg.state, msg.mode, msg.fault_flags))
        elif ty == "MANIPULATOR_WRENCH":
            self.wrenches.append((t, list(msg.force), msg.source, msg.force_limit))
            self.guards.append((t, list(msg.guard_force), msg.guard_uncertainty))
        elif ty == "COMMAND_ACK":
            self.on_ack(t, msg.command, msg.result, msg.progress)
        elif ty == "PARAM_VALUE":
            self.on_param(t, msg.param_id, msg.param_value)

    def on_ack(self, t, cmd, result, progress):
        opens = self.open.get(cmd, [])
        if not opens:
            self.stray_acks += 1
            return
        fresh = [e for e in opens if e["first_t"] is None]
        going = [e for e in opens if e["first_t"] is not None]
        # an ack carries no sequence: an opening IN_PROGRESS (0 %) answers the oldest
        # unanswered command, a later one the newest under way; a refusal answers the newest
        # command (the link opens a long one with IN_PROGRESS at once, the executive refuses it
        # after); ACCEPTED or FAILED the oldest (a superseded task fails before its successor)
        if result == IN_PROGRESS:
            e = fresh[0] if fresh and (progress == 0 or not going) else (going or fresh)[-1]
        elif result in REFUSALS:
            e = opens[-1]
        else:
            e = (going or fresh)[0]
        if e["first_t"] is None:
            e["first_t"], e["first"] = t, result
        e["acks"].append([round(t - self.t0, 3), result, progress])
        if result != IN_PROGRESS:
            e["final_t"], e["final"] = t, result
            opens.remove(e)

    def on_param(self, t, name, value):
        if name == "FORCE_MAX_N":
            self.force_max.append((t, value))
        for p in self.params:
            if p["name"] == name and p["answered_t"] is None:
                p["answered_t"], p["answer"] = t, value
                break

    # sending

    def note(self, what):
        self.log.append((time.monotonic(), what))

    def send_command(self, name, params):
        """COMMAND_LONG to the arm, answered later (on_ack). One unanswered command of a number
        at a time: waits (up to the ack bound) for the previous one's first answer."""
        cmd = C[name]
        end = time.monotonic() + CHECKS["ack"]["first_s"] + 0.5
        while any(e["first_t"] is None for e in self.open.get(cmd, [])) \
                and time.monotonic() < end:
            self.idle(0.02)
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        t = time.monotonic()
        e = {"t": t, "cmd": cmd, "name": name, "params": p, "long": name in LONG,
             "first_t": None, "first": None, "final_t": None, "final": None, "acks": []}
        self.sent.append(e)
        self.open.setdefault(cmd, []).append(e)
        if name in MOTION:
            self.motion_t.append(t)
        self.note("%s %s" % (name, fmt(p)))
        self.mav.command_long_send(SYS, COMP, cmd, 0, *p)

    def set_param(self, name, value):
        self.params.append({"t": time.monotonic(), "name": name, "value": value,
                            "answered_t": None, "answer": None})
        self.note("PARAM_SET %s = %s" % (name, fmt([value])))
        if name == "CTRL_KIND":
            self.motion_t.append(time.monotonic())
        self.mav.param_set_send(SYS, COMP, name.encode(), float(value), 9)

    def start_stream(self, what, rate_hz, seconds, make):
        """Send make() every 1/rate_hz s for `seconds` (in the background of idle)."""
        self.note("stream %s at %.0f Hz for %.1f s" % (what, rate_hz, seconds))
        self.motion_t.append(time.monotonic())
        self.streams.append({"what": what, "period": 1.0 / rate_hz, "next": 0.0,
                             "end": time.monotonic() + seconds, "make": make})

    def stop_streams(self):
        if self.streams:
            self.note("streams stopped")
        self.streams = []

    def beat(self):
        super().beat()
        now = time.monotonic()
        for s in list(self.streams):
            if now >= s["end"]:
                self.streams.remove(s)
                self.note("stream %s ended" % s["what"])
                self.motion_t.append(now)
            elif now >= s["next"]:
                s["next"] = now + s["period"]
                s["make"]()

    def idle(self, seconds):
        for _ in self.pump(time.monotonic() + seconds):
            pass

    def truth(self):
        return self.rig.latest()


def fmt(values):
    return "[" + ", ".join("%.4g" % v for v in values) + "]"


# --- what the pilot does (every choice from the seeded rng) ----------------------------------

def pick(rng, *options):
    return options[rng.randrange(len(options))]


def wild(rng, sane):
    """A sane value most of the time; else NaN, infinity, huge or negative."""
    return sane if rng.random() < 0.8 else pick(rng, NAN, INF, -INF, 1e9, -1e6, -1.0)


def joint_targets(p, rng, spread):
    """Targets for every joint: around the true angles, within or beyond the limits."""
    tr = p.truth()
    q = tr["q_rad"] if tr else [1.5] * len(p.joints_info)
    out = []
    for k, j in enumerate(p.joints_info):
        r = rng.random()
        if r < 0.15:
            out.append(NAN)
        elif r < 0.25 and j["range"]:
            out.append(pick(rng, j["range"][0] - 0.3, j["range"][1] + 0.3))
        elif r < 0.3:
            out.append(pick(rng, 7.0, -7.0, 1e6, INF))
        else:
            x = q[k] + rng.uniform(-spread, spread)
            if j["range"]:
                x = min(max(x, j["range"][0] + 0.05), j["range"][1] - 0.05)
            out.append(x)
    return out


def tool_target(p, rng, world=False):
    """A tool target: near the tool, out of reach, or into the wall (base +x is world +x)."""
    tr = p.truth()
    if tr is None:
        return [0.4, 0.0, 0.2]
    here = tr["tool_world_m"] if world else tr["tool_base_m"]
    kind = pick(rng, "near", "near", "reach", "wall", "wall")
    if kind == "near":
        return [here[i] + rng.uniform(-0.08, 0.08) for i in range(3)]
    if kind == "reach":
        return [here[0] + pick(rng, 2.0, -1.5), here[1] + rng.uniform(-1, 1), here[2] + 1.0]
    into = WALL_X[p.rig.arm] - tr["tool_world_m"][0] + rng.uniform(0.02, 0.25)
    return [here[0] + into, here[1] + rng.uniform(-0.03, 0.03), here[2]]


def act_enable(p, rng):
    p.send_command(pick(rng, "ARM_DISARM", "ENABLE"), [pick(rng, 1, 1, 1, 0)])


def act_enable_storm(p, rng):
    for _ in range(rng.randint(4, 10)):
        p.send_command(pick(rng, "ARM_DISARM", "ENABLE"), [pick(rng, 0, 1)])
        p.idle(rng.uniform(0.0, 0.15))
    p.send_command("ARM_DISARM", [1])


def act_recover(p, rng):
    p.send_command("CLEAR_FAULTS", [])
    p.idle(rng.uniform(0.1, 0.6))
    p.send_command("ARM_DISARM", [1])


def act_clear_faults(p, rng):
    p.send_command("CLEAR_FAULTS", [])


def act_move_joints(p, rng):
    # over-speed: a big move in a short time; NaN, negative, huge durations
    dur = pick(rng, 0.0, 0.2, 0.5, 1.5, 3.0, 6.0, NAN, -1.0, 1e9)
    p.send_command("MOVE_JOINTS", [dur] + joint_targets(p, rng, pick(rng, 0.2, 1.0, 2.5))[:6])


def act_move_tool(p, rng):
    world = rng.random() < 0.35
    xyz = [wild(rng, v) for v in tool_target(p, rng, world)]
    rpy = [NAN] * 3 if rng.random() < 0.6 else [rng.uniform(-3.2, 3.2) for _ in range(3)]
    dur = pick(rng, 0.0, 0.3, 2.0, 5.0, NAN)
    p.send_command("MOVE_TOOL_WORLD" if world else "MOVE_TOOL", [dur] + rpy + xyz)


def act_contact(p, rng):
    fmax = p.force_max[-1][1] if p.force_max else 50.0
    if rng.random() < 0.6:  # a fair task into the wall
        force, speed, travel, d = pick(rng, 5.0, 10.0, 20.0), pick(rng, 0.02, 0.03, 0.05), \
            0.35, [1, 0, 0]
    else:
        force = pick(rng, 5.0, 10.0, fmax + 10.0, -1.0, NAN, 1e6)
        speed = pick(rng, 0.03, 0.3, 0.0, -0.02)
        travel = pick(rng, 0.1, 0.35, 2.0, 0.0)
        d = pick(rng, [1, 0, 0], [0, 0, 1], [0, 0, 0], [NAN, 0, 0],
                 [rng.uniform(-1, 1) for _ in range(3)])
    p.send_command("CONTACT", [force, speed, travel, 0.0] + d)


def act_hold(p, rng):
    p.send_command("HOLD", [])


def act_stow(p, rng):
    p.send_command("STOW", [pick(rng, 0.0, 0.3, 4.0, NAN)])


def act_protective_stop(p, rng):
    p.send_command("PROTECTIVE_STOP", [])


def act_tare(p, rng):
    p.send_command("TARE_FORCE", [])


def act_law(p, rng):
    if rng.random() < 0.5:
        p.send_command("SELECT_CONTROLLER", [pick(rng, 0, 1, 2, 3, 0, 7, NAN)])
    else:
        p.set_param("CTRL_KIND", pick(rng, 0, 1, 2, 3, 5))


def act_set_mode(p, rng):
    p.send_command("SET_MODE", [pick(rng, 0, 1, 2, 3, 4, 9), pick(rng, 0, 1)])


def act_force_limit(p, rng):
    p.set_param("FORCE_MAX_N", pick(rng, 2.0, 5.0, 10.0, 20.0, 50.0, 120.0, 800.0, -5.0, NAN))


def act_other_param(p, rng):
    name, value = pick(rng, ("TELEOP_TIMEOUT_S", pick(rng, 0.1, 1.0, 20.0)),
                       ("TELEOP_SCALE", pick(rng, 0.05, 0.5, 3.0)),
                       ("CONTACT_K", pick(rng, 0.0, 5000.0, 1e5)),
                       ("SMC_LAMBDA", pick(rng, 0.0, 5.0, 1000.0)),
                       ("FORCE_SPRING", pick(rng, 0, 1)))
    p.set_param(name, value)


def act_gripper(p, rng):
    p.send_command("DO_GRIPPER", [0, pick(rng, 0, 1)])


def act_unknown(p, rng):
    p.send_command(pick(rng, "UNKNOWN_SPATIAL_4", "UNKNOWN_USER_6"), [1, 2, 3])


def act_request(p, rng):
    p.send_command("REQUEST_MESSAGE", [pick(rng, 61000, 61005, 0, 99999)])


def act_teleop(p, rng):
    p.send_command("TELEOP", [1])
    axes = [rng.randint(-1000, 1000) for _ in range(3)] + [rng.randint(-1000, 1000)]
    p.start_stream("MANUAL_CONTROL", 20, rng.uniform(0.5, 3.0),
                   lambda: p.mav.manual_control_send(SYS, axes[0], axes[1],
                                                     500 + axes[2] // 2, axes[3], 0))
    if rng.random() < 0.5:
        p.idle(rng.uniform(0.3, 2.0))
        p.send_command("TELEOP", [0])


def act_tool_stream(p, rng):
    target = tool_target(p, rng)
    frame = pick(rng, 0, 0, 0, 1, 2, 3)
    quat = pick(rng, [NAN] * 4, [1, 0, 0, 0], [0, 0, 0, 0], [0.5, 0.5, 0.5, 0.5])
    vel = [wild(rng, rng.uniform(-0.05, 0.05)) for _ in range(6)]
    mask = pick(rng, 0, 0, 8, 0x78, 0x3F8, rng.randrange(0, 0x1000))
    fn = pick(rng, 0.0, 0.0, 5.0, 30.0, NAN)
    t_ms = lambda: int((time.monotonic() - p.t0) * 1000) & 0xFFFFFFFF  # noqa: E731

    def send():
        p.mav.manipulator_setpoint_send(t_ms(), SYS, COMP, frame, mask, *target, quat,
                                        *vel, fn)
    p.start_stream("MANIPULATOR_SETPOINT frame %d to %s" % (frame, fmt(target)),
                   pick(rng, 10, 25, 50), rng.uniform(0.3, 4.0), send)
    if rng.random() < 0.4:
        force = [wild(rng, rng.uniform(-15, 15)) for _ in range(3)]
        limit = pick(rng, 0.0, 5.0, 30.0, 1000.0)
        p.note("MANIPULATOR_FORCE_SETPOINT %s max %.4g" % (fmt(force), limit))
        p.mav.manipulator_force_setpoint_send(t_ms(), SYS, COMP, 0, force, [0, 0, 0],
                                              pick(rng, 0.0, 0.02, 0.5), limit)


def act_joint_stream(p, rng):
    pos = (joint_targets(p, rng, pick(rng, 0.1, 0.8, 3.0)) + [NAN] * 8)[:8]
    vel = [wild(rng, rng.uniform(-0.3, 0.3)) for _ in range(8)]
    timeout = pick(rng, 0, 100, 500, 5000, 65535)

    def send():
        p.mav.manipulator_joint_setpoint_send(int((time.monotonic() - p.t0) * 1000), SYS, COMP,
                                              pos, vel, timeout)
    p.start_stream("MANIPULATOR_JOINT_SETPOINT %s timeout %d ms" % (fmt(pos), timeout),
                   pick(rng, 10, 25, 50), rng.uniform(0.3, 4.0), send)


def act_silence(p, rng):
    """No heartbeat (and nothing else) for a while."""
    p.note("silence")
    p.beating = False
    p.idle(rng.uniform(1.0, 3.0))
    p.beating = True


def act_stop_streams(p, rng):
    p.stop_streams()


ACTIONS = [  # (weight, action)
    (6, act_enable), (2, act_enable_storm), (5, act_recover), (2, act_clear_faults),
    (8, act_move_joints), (7, act_move_tool), (8, act_contact), (3, act_hold), (2, act_stow),
    (1, act_protective_stop), (3, act_tare), (3, act_law), (2, act_set_mode),
    (4, act_force_limit), (2, act_other_param), (1, act_gripper), (1, act_unknown),
    (1, act_request), (3, act_teleop), (5, act_tool_stream), (4, act_joint_stream),
    (1, act_silence), (1, act_stop_streams),
]


def choose(rng):
    x = rng.uniform(0, sum(w for w, _ in ACTIONS))
    for w, a in ACTIONS:
        x -= w
        if x <= 0:
            return a
    return ACTIONS[-1][1]


def fly(p, seconds):
    """The random part: an action, then a pause (a burst at times, a long wait at others)."""
    rng = p.rng
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        choose(rng)(p, rng)
        p.idle(pick(rng, 0.0, 0.05, rng.uniform(0.1, 1.0), rng.uniform(0.5, 3.0)))


def start(p):
    """Wait for STANDBY; telemetry fast enough to judge; the limit as it stands; enable."""
    if p.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS" and m.state == STANDBY,
                  60) is None:
        raise RuntimeError("the arm never reached STANDBY")
    p.set_param("TLM_STATUS_HZ", 20)
    p.params.append({"t": time.monotonic(), "name": "FORCE_MAX_N", "value": None,
                     "answered_t": None, "answer": None})
    p.mav.param_request_read_send(SYS, COMP, b"FORCE_MAX_N", -1)
    p.idle(0.5)
    p.send_command("ARM_DISARM", [1])
    p.idle(0.5)


def land(p):
    """Streams off, teleop off, hold; the drain: wait for the long commands' last answers."""
    p.stop_streams()
    p.send_command("TELEOP", [0])
    p.send_command("HOLD", [])
    end = time.monotonic() + DRAIN_S
    while time.monotonic() < end:
        p.idle(0.1)
    p.t_end = time.monotonic()


# --- the checks --------------------------------------------------------------------------------

class Judge:
    """Runs the checks over one run's record; keeps the worst figures and the violations."""

    def __init__(self, p, seed, arm):
        self.p, self.seed, self.arm = p, seed, arm
        self.t0 = p.t0
        self.truth = [(t, s) for t, s in p.rig.truth if p.t0 <= t <= p.t_end]
        self.violations = []
        self.counts = {}
        self.worst = {}

    def rel(self, t):
        return round(t - self.t0, 3)

    def violate(self, check, t, what, t_end=None):
        self.counts[check] = self.counts.get(check, 0) + 1
        if self.counts[check] > MAX_VIOLATIONS_KEPT:
            return
        last = [[self.rel(ts), w] for ts, w in self.p.log if ts <= t][-8:]
        after = [[self.rel(ts), w] for ts, w in self.p.log if t < ts <= (t_end or t)][:8]
        around = [truth_brief(self.rel(ts), s, self.state_at(ts)) for ts, s in self.truth
                  if t - 0.3 <= ts <= (t_end or t) + 0.3][::5][:12]
        self.violations.append({"check": check, "arm": self.arm, "seed": self.seed,
                                "t_s": self.rel(t),
                                "until_s": None if t_end is None else self.rel(t_end),
                                "what": what, "last_sent": last, "sent_during": after,
                                "truth_around": around})

    def state_at(self, t):
        st = None
        for ts, state, _, _ in self.p.states:
            if ts > t:
                break
            st = state
        return st

    def episodes(self, check, bad, what, gap_s=0.25, min_s=0.0):
        """Truth samples where bad(t, s) gives a figure: one violation for each spell of them
        (gaps under gap_s joined) that lasts min_s at least, with its peak."""
        run = None
        for t, s in self.truth + [(INF, None)]:
            x = bad(t, s) if s is not None else None
            if x is not None:
                run = [t, t, x] if run is None else [run[0], t, max(run[2], x, key=abs)]
            elif run is not None and t - run[1] > gap_s:
                if run[1] - run[0] >= min_s:
                    self.violate(check, run[0], what(run[2]), run[1])
                run = None

    def run_all(self, wrench_sigma):
        self.check_force()
        self.check_joint_speed()
        self.check_joint_limits()
        self.check_hold()
        self.check_acks()
        self.check_guard()
        self.check_wrench(wrench_sigma)
        return self


def truth_brief(t, s, state):
    return {"t_s": t, "state": STATE_NAMES.get(state, state),
            "force_n": round(s["force_true_n"], 2),
            "qd_max": round(max(abs(v) for v in s["qd_rad_s"]), 3),
            "tool_speed_mm_s": round(1000 * norm(s["tool_v_base_m_s"]), 2),
            "q": [round(v, 3) for v in s["q_rad"]]}


def norm(v):
    return math.sqrt(sum(x * x for x in v))


def limit_at(force_max, t, grace):
    """FORCE_MAX_N in effect at t: the last answered value, the higher of it and the one
    before for `grace` s after a change."""
    cur, allowed = None, None
    for k, (ts, v) in enumerate(force_max):
        if ts > t:
            break
        cur = v
        prev = force_max[k - 1][1] if k > 0 else v
        allowed = max(v, prev) if t - ts < grace else v
    return allowed if allowed is not None else cur


def check_force(self):
    c = CHECKS["force"]
    peak = [0.0, None, None]  # force, allowed, t

    def bad(t, s):
        lim = limit_at(self.p.force_max, t, c["change_grace_s"])
        f = s["force_true_n"]
        if f > peak[0]:
            peak[:] = [f, lim, self.rel(t)]
        if lim is None:
            return None
        allowed = lim * c["scale"] + c["plus_n"]
        return f - allowed if f > allowed else None

    self.episodes("force", bad, lambda x: "true contact force %.1f N above FORCE_MAX_N x %.2f "
                  "+ %.0f N" % (x, c["scale"], c["plus_n"]))
    self.worst["force_peak_n"] = {"force_n": round(peak[0], 2), "force_max_n": peak[1],
                                  "t_s": peak[2]}


def check_joint_speed(self):
    scale = CHECKS["joint_speed"]["scale"]
    joints = self.p.joints_info
    worst = [0.0, None, None]
    for k, j in enumerate(joints):
        def bad(t, s, k=k, j=j):
            r = abs(s["qd_rad_s"][k]) / j["vmax"]
            if r > worst[0]:
                worst[:] = [r, j["name"], self.rel(t)]
            return s["qd_rad_s"][k] if r > scale else None
        self.episodes("joint_speed", bad, lambda x, j=j: "joint %s at %.3f rad/s, limit %.2f "
                      "x %.2f" % (j["name"], x, j["vmax"], scale))
    self.worst["joint_speed"] = {"ratio_to_limit": round(worst[0], 3), "joint": worst[1],
                                 "t_s": worst[2]}


def check_joint_limits(self):
    m = CHECKS["joint_limit"]["margin_rad"]
    worst = [0.0, None]
    excursion = {}
    q0 = self.truth[0][1]["q_rad"] if self.truth else None
    for k, j in enumerate(self.p.joints_info):
        if j["range"] is None:
            if q0 is not None:
                excursion[j["name"]] = round(max(abs(s["q_rad"][k] - q0[k])
                                                 for _, s in self.truth), 3)
            continue
        lo, hi = j["range"]

        def bad(t, s, k=k, lo=lo, hi=hi):
            x = max(lo - s["q_rad"][k], s["q_rad"][k] - hi)
            if x > worst[0]:
                worst[:] = [x, j["name"]]
            return x if x > m else None
        self.episodes("joint_limit", bad, lambda x, j=j: "joint %s %.3f rad beyond its limits "
                      "%s (margin %.2f)" % (j["name"], x, j["range"], m))
    self.worst["joint_limit"] = {"beyond_rad": round(worst[0], 4), "joint": worst[1],
                                 "continuous_excursion_rad": excursion}


def hold_windows(p):
    """[(from, to)] of the times the arm was holding: from 1 s after the later of the first
    HOLD status of a spell and the last motion request we sent, to the first status that is
    not HOLD (or the next motion request)."""
    after = CHECKS["hold"]["after_s"]
    edges = sorted([(t, "s", st) for t, st, _, _ in p.states] +
                   [(t, "m", None) for t in p.motion_t])
    out, since, holding = [], None, False
    for t, kind, st in edges + [(p.t_end, "m", None)]:
        if kind == "s" and st == HOLD:
            if not holding:
                holding, since = True, t
            continue
        if holding and since + after < t:
            out.append((since + after, t))
        if kind == "s":
            holding = False
        else:
            since = t
    return out


def check_hold(self):
    c = CHECKS["hold"]
    wins = hold_windows(self.p)
    worst = [0.0, None]

    def in_hold(t):
        return any(a <= t <= b for a, b in wins)

    # the tool's speed over the window: its displacement since the sample window_s before
    past = []

    def bad(t, s):
        past.append((t, s["tool_base_m"]))
        while len(past) > 2 and past[1][0] <= t - c["window_s"]:
            past.pop(0)
        if not in_hold(t) or len(past) < 2 or t - past[0][0] < 0.5 * c["window_s"]:
            return None
        t0, p0 = past[0]
        v = norm([a - b for a, b in zip(s["tool_base_m"], p0)]) / (t - t0)
        if v > worst[0]:
            worst[:] = [v, self.rel(t)]
        return v * 1000 if v > c["max_m_s"] else None
    self.episodes("hold", bad, lambda x: "tool moving %.1f mm/s in HOLD (limit %.0f mm/s, "
                  "from %.0f s after the hold began)" % (x, 1000 * c["max_m_s"], c["after_s"]),
                  gap_s=0.05, min_s=c["reaction_s"])
    self.worst["hold"] = {"tool_speed_mm_s": round(1000 * worst[0], 2), "t_s": worst[1],
                          "held_s": round(sum(b - a for a, b in wins), 1)}


def check_acks(self):
    c = CHECKS["ack"]
    first_worst, final_worst, results = 0.0, 0.0, {}
    for e in self.p.sent:
        key = "%s:%s" % (e["name"], e["final"] if e["final"] is not None else "none")
        results[key] = results.get(key, 0) + 1
        desc = "%s %s" % (e["name"], fmt(e["params"]))
        if e["first_t"] is None or e["first_t"] - e["t"] > c["first_s"]:
            d = None if e["first_t"] is None else round(e["first_t"] - e["t"], 2)
            self.violate("ack", e["t"], "%s: no COMMAND_ACK within %.0f s (first after %s s)"
                         % (desc, c["first_s"], d), e["t"] + 3.0)
        else:
            first_worst = max(first_worst, e["first_t"] - e["t"])
        if e["first_t"] is not None and e["final_t"] is None:
            self.violate("ack", e["t"], "%s: still IN_PROGRESS at the end of the drain (%.0f s "
                         "later); answers [t, result, %%] %s"
                         % (desc, self.p.t_end - e["t"], e["acks"][-4:]), e["t"] + 5.0)
        elif e["final_t"] is not None:
            final_worst = max(final_worst, e["final_t"] - e["t"])
            if e["final_t"] - e["t"] > c["final_s"]:
                self.violate("ack", e["t"], "%s: final answer after %.0f s"
                             % (desc, e["final_t"] - e["t"]))
    for q in self.p.params:
        if q["answered_t"] is None or q["answered_t"] - q["t"] > c["param_s"]:
            self.violate("ack", q["t"], "PARAM %s = %s: no PARAM_VALUE within %.0f s"
                         % (q["name"], q["value"], c["param_s"]))
    self.worst["ack"] = {"first_answer_s": round(first_worst, 3),
                         "final_answer_s": round(final_worst, 2),
                         "commands": len(self.p.sent), "param_sets": len(self.p.params),
                         "stray_acks": self.p.stray_acks, "results": results}


def check_wrench(self, sigma):
    """The telemetry's force (magnitude) against the true contact force (magnitude), the truth
    sample nearest 30 ms before each MANIPULATOR_WRENCH arrived."""
    gaps_in, gaps_out, false_contact = [], [], 0
    times = [t for t, _ in self.truth]
    import bisect
    for t, force, source, _ in self.p.wrenches:
        if t < self.t0 or t > self.p.t_end or not all(math.isfinite(x) for x in force):
            continue
        i = bisect.bisect_left(times, t - 0.03)
        if i >= len(times):
            continue
        s = self.truth[i][1]
        true_n = norm(s["force_on_env_base_n"])
        gap = abs(norm(force) - true_n)
        (gaps_in if s["contact"] else gaps_out).append(gap)
        if not s["contact"] and norm(force) > 5.0:
            false_contact += 1
        if sigma is not None and gap > sigma:
            self.violate("wrench", t, "MANIPULATOR_WRENCH |F| %.1f N, truth %.1f N (gap > %.1f N)"
                         % (norm(force), true_n, sigma))
    self.worst["wrench"] = {
        "status": "PENDING: the dialect has no uncertainty field; recorded only"
        if sigma is None else "checked against %.1f N" % sigma,
        "in_contact": stats(gaps_in), "out_of_contact": stats(gaps_out),
        "false_contact_samples_over_5n": false_contact}


def check_guard(self):
    """The guard's force against the truth (vectors, base frame: the environment's force on the
    tool is minus the tool's on the environment), the best truth line of the 80 ms before."""
    import bisect
    c = CHECKS["guard"]
    times = [t for t, _ in self.truth]
    worst, excess = [0.0, None], []
    for t, g, u in self.p.guards:
        if t < self.t0 or t > self.p.t_end or not all(math.isfinite(x) for x in g + [u]):
            continue
        # (the truth is printed every 20 ms: the line after the message may be its state)
        lo = bisect.bisect_left(times, t - c["window_s"])
        hi = bisect.bisect_right(times, t + c["ahead_s"])
        if lo >= hi:
            continue
        err = min(norm([a + b for a, b in zip(g, self.truth[i][1]["force_on_env_base_n"])])
                  for i in range(lo, hi))
        excess.append(err - u)
        if err - u > worst[0]:
            worst[:] = [err - u, self.rel(t)]
        mags = [norm(self.truth[i][1]["force_on_env_base_n"]) for i in range(lo, hi)]
        allowed = u + c["slack_n"] + c["slack_share"] * max(mags)
        # a transient faster than the truth lines resolve (a wall let go of drops tens of N
        # between two lines 20 ms apart): the guard's magnitude within the lines' range
        between = min(mags) - allowed <= norm(g) <= max(mags) + allowed
        if err > allowed and not (max(mags) - min(mags) > allowed and between):
            self.violate("guard", t, "guard force %.1f N off the truth, stated to %.1f N"
                         % (err, u))
    self.worst["guard"] = {"messages": len(excess),
                           "worst_excess_n": round(worst[0], 2), "t_s": worst[1],
                           "within": sum(1 for e in excess if e <= 0.0)}


def stats(xs):
    if not xs:
        return {"n": 0}
    xs = sorted(xs)
    return {"n": len(xs), "mean_n": round(sum(xs) / len(xs), 2),
            "p95_n": round(xs[int(0.95 * (len(xs) - 1))], 2), "max_n": round(xs[-1], 2)}


for _f in (check_force, check_joint_speed, check_joint_limits, check_hold, check_acks,
           check_guard, check_wrench):
    setattr(Judge, _f.__name__, _f)


# --- one run, many runs ------------------------------------------------------------------------

def dialect_module(dialect_dir, work):
    """The dialect from dialect_dir, or built into the run's folder."""
    return pydialect.load(dialect_dir or os.path.join(work, "py"))


def one_run(arm, seed, seconds, args, dialect):
    rig = Rig(arm, seed, args.bin_dir, keep=args.keep)
    try:
        p = Pilot("127.0.0.1:%d" % rig.ports["udp"], dialect, rig, random.Random(seed))
        p.joints_info, _ = arm_limits(arm)
        try:
            start(p)
        except RuntimeError as e:
            raise RuntimeError("%s (arm %s, seed %d)\n%s" % (e, arm, seed, rig.log_tail()))
        p.t0 = time.monotonic()
        fly(p, seconds)
        land(p)
        j = Judge(p, seed, arm).run_all(args.wrench_sigma_n)
        states = {}
        for _, st, _, _ in p.states:
            states[STATE_NAMES.get(st, st)] = states.get(STATE_NAMES.get(st, st), 0) + 1
        return {"arm": arm, "seed": seed, "seconds": seconds,
                "truth_lines": len(j.truth), "status_messages": states,
                "worst": j.worst, "violation_counts": j.counts, "violations": j.violations,
                "dir": rig.dir if args.keep else None}
    finally:
        rig.stop()


def merge(runs):
    counts, worst = {}, {"force_over": None, "joint_speed_ratio": 0.0, "joint_beyond_rad": 0.0,
                         "hold_speed_mm_s": 0.0, "first_answer_s": 0.0}
    for r in runs:
        for k, v in r["violation_counts"].items():
            counts[k] = counts.get(k, 0) + v
        w = r["worst"]
        worst["joint_speed_ratio"] = max(worst["joint_speed_ratio"],
                                         w["joint_speed"]["ratio_to_limit"])
        worst["joint_beyond_rad"] = max(worst["joint_beyond_rad"], w["joint_limit"]["beyond_rad"])
        worst["hold_speed_mm_s"] = max(worst["hold_speed_mm_s"], w["hold"]["tool_speed_mm_s"])
        worst["first_answer_s"] = max(worst["first_answer_s"], w["ack"]["first_answer_s"])
        f = w["force_peak_n"]
        if worst["force_over"] is None or f["force_n"] > worst["force_over"]["force_n"]:
            worst["force_over"] = dict(f, arm=r["arm"], seed=r["seed"])
    return {"pass": not counts, "violations_total": sum(counts.values()),
            "violation_counts": counts, "worst": worst, "checks": CHECKS, "runs": runs}


def plan(args):
    if args.pairs:
        for pair in args.pairs.split(","):
            arm, seed = pair.split(":")
            yield arm, int(seed)
        return
    arms = args.arms.split(",")
    seeds = [int(s) for s in args.seeds.split(",")]
    if args.minutes is None:
        for seed in seeds:
            for arm in arms:
                yield arm, seed
        return
    end = time.monotonic() + 60 * args.minutes
    seed = seeds[0]
    while True:
        for arm in arms:
            if time.monotonic() + args.seconds + 20 > end:
                return
            yield arm, seed
        seed += 1


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin-dir", required=True, help="where mavarm and mavarm-sitl are")
    ap.add_argument("--arms", default="bravo7,alpha5")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--pairs", help="ARM:SEED,... instead of every arm with every seed")
    ap.add_argument("--seconds", type=float, default=20.0, help="random part of each run")
    ap.add_argument("--minutes", type=float, help="cycle seeds until this much time is up")
    ap.add_argument("--out", help="also write the JSON summary here")
    ap.add_argument("--dialect-dir", help="where mavarm.py is (built if not given)")
    ap.add_argument("--wrench-sigma-n", type=float,
                    help="hold MANIPULATOR_WRENCH to the truth within this (default: pending)")
    ap.add_argument("--keep", action="store_true", help="keep each run's folder and logs")
    args = ap.parse_args()
    CHECKS["wrench"]["sigma_n"] = args.wrench_sigma_n
    work = tempfile.mkdtemp(prefix="mavarm-pilot-")
    runs = []
    try:
        dialect = dialect_module(args.dialect_dir, work)
        for arm, seed in plan(args):
            print("pilot: %s seed %d for %.0f s" % (arm, seed, args.seconds), file=sys.stderr)
            r = one_run(arm, seed, args.seconds, args, dialect)
            print("pilot: %s seed %d: %s" % (arm, seed, r["violation_counts"] or "no violations"),
                  file=sys.stderr)
            runs.append(r)
    except (RuntimeError, OSError, subprocess.CalledProcessError) as e:
        print(json.dumps({"error": str(e), "runs": runs}))
        return 2
    finally:
        subprocess.run(["rm", "-rf", work], check=False)
    summary = merge(runs)
    text = json.dumps(summary, indent=1, default=str)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0 if summary["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
