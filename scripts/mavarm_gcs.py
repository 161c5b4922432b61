"""A pymavlink ground station for mavarm: the link, the heartbeat, commands and parameters.

Import it from a script that talks to one or more mavarm components (the tests' ground
stations in sitl/tests/py and scripts/measure_gcs.py do):

    import pydialect                     # scripts/ on sys.path
    dialect = pydialect.load(DIALECT_DIR)   # mavarm.py, built there by mavgen if missing
    from mavarm_gcs import Station
    g = Station("127.0.0.1:14550", dialect, comps=[25])
    g.wait_for(lambda c, m: m.get_type() == "MANIPULATOR_STATUS" and m.state == 1, 30)
    acks = g.command(25, dialect.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5)

The station sends to ADDR (mavarm's `udpin:` connection, or the simulator's hub) as system
255, component 190, with a GCS heartbeat every 0.5 s while it waits. Every message from the
components of system `sys_id` listed in `comps` passes through `pump`; STATUSTEXT chunks (a
text past 50 characters comes in pieces that share a non-zero id) are joined back into one text.
"""
import os
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

IN_PROGRESS = 5
GCS_SYSTEM, GCS_COMPONENT = 255, 190
MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID = 6, 8
PARAM_TYPE_REAL32 = 9


class Station:
    def __init__(self, addr, dialect, comps=(25,), sys_id=1, poll_s=0.05):
        self.m = mavutil.mavlink_connection("udpout:" + addr, source_system=GCS_SYSTEM,
                                            source_component=GCS_COMPONENT, dialect="common")
        self.m.mav = dialect.MAVLink(self.m, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self.m.mav.robust_parsing = True
        self.mav = self.m.mav
        self.d = dialect
        self.sys_id = sys_id
        self.comps = list(comps)
        self.poll_s = poll_s
        # False: stop the heartbeat (a ground station that has gone silent)
        self.beating = True
        self.last_hb = 0.0
        self.chunks = {}

    def beat(self):
        now = time.monotonic()
        if self.beating and now - self.last_hb > 0.5:
            self.mav.heartbeat_send(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self.last_hb = now

    def on_text(self, comp, text):
        """A whole STATUSTEXT from `comp` (chunks joined). For subclasses."""

    def on_message(self, comp, msg):
        """Every message from the components, before `pump` yields it. For subclasses."""

    def pump(self, until):
        """Messages from the components until `until` (time.monotonic()): yields (comp, msg)."""
        while True:
            now = time.monotonic()
            if now >= until:
                return
            self.beat()
            msg = self.m.recv_match(blocking=True, timeout=min(self.poll_s, until - now))
            if msg is None or msg.get_type() == "BAD_DATA":
                continue
            c = msg.get_srcComponent()
            if msg.get_srcSystem() != self.sys_id or c not in self.comps:
                continue
            if msg.get_type() == "STATUSTEXT":
                if msg.id == 0:
                    self.on_text(c, msg.text)
                else:
                    key = (c, msg.id)
                    self.chunks[key] = self.chunks.get(key, "") + msg.text
                    if len(msg.text) < 50:
                        self.on_text(c, self.chunks.pop(key))
            self.on_message(c, msg)
            yield c, msg

    def wait_for(self, pred, seconds):
        """The first message for which pred(comp, msg) holds within `seconds`, or None."""
        for c, msg in self.pump(time.monotonic() + seconds):
            if pred(c, msg):
                return msg
        return None

    def command(self, comp, command, params, timeout, on_ack=None):
        """COMMAND_LONG to `comp`; every ACK for it up to the final one: [[result, progress],
        ...]. `on_ack(msg)` sees each ACK as it comes."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.sys_id, comp, command, 0, *p)
        acks = []
        for c, msg in self.pump(time.monotonic() + timeout):
            if c == comp and msg.get_type() == "COMMAND_ACK" and msg.command == command:
                acks.append([msg.result, msg.progress])
                if on_ack is not None:
                    on_ack(msg)
                if msg.result != IN_PROGRESS:
                    break
        return acks

    def param(self, comp, name, value=None, timeout=5.0):
        """PARAM_SET (with a value) or PARAM_REQUEST_READ; the PARAM_VALUE answered, or None."""
        if value is None:
            self.mav.param_request_read_send(self.sys_id, comp, name.encode(), -1)
        else:
            self.mav.param_set_send(self.sys_id, comp, name.encode(), float(value),
                                    PARAM_TYPE_REAL32)
        msg = Station.wait_for(self, lambda c, m: c == comp and m.get_type() == "PARAM_VALUE"
                               and m.param_id == name, timeout)
        return None if msg is None else msg.param_value


class OneArm(Station):
    """A station for one component, with the latest MANIPULATOR_STATUS, tool and joint states
    and the texts it sent; `wait_for` and `command` without the component."""

    def __init__(self, addr, dialect, comp=25, poll_s=0.05):
        super().__init__(addr, dialect, [comp], poll_s=poll_s)
        self.comp = comp
        self.texts = []
        self.status = None
        self.statuses = []
        self.joints = None
        self.tool_state = None

    def on_text(self, comp, text):
        self.texts.append(text)

    def on_message(self, comp, msg):
        t = msg.get_type()
        if t == "MANIPULATOR_STATUS":
            self.status = msg
            self.statuses.append((time.time(), msg))
        elif t == "MANIPULATOR_JOINT_STATE":
            self.joints = msg
        elif t == "MANIPULATOR_TOOL_STATE":
            self.tool_state = msg

    def messages(self, until):
        """Messages until `until` (time.monotonic())."""
        for _, msg in self.pump(until):
            yield msg

    def wait_for(self, pred, seconds):
        """The first message for which pred(msg) holds within `seconds`, or None."""
        return super().wait_for(lambda c, m: pred(m), seconds)

    def command(self, command, params, timeout, on_ack=None):
        return super().command(self.comp, command, params, timeout, on_ack)

    def tool(self):
        """The tool point, base frame, from the latest MANIPULATOR_TOOL_STATE (20 Hz)."""
        self.wait_for(lambda m: m.get_type() == "MANIPULATOR_TOOL_STATE", 1.0)
        s = self.tool_state or self.status
        return [s.x, s.y, s.z]
