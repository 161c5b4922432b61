"""The arm's BPL devices over the plant: modes, set-points and what each device reports.

A device follows the protocol's rules (shared/reference/protocols.md): any control packet
(POSITION, VELOCITY, CURRENT) switches its mode, control packets are ignored in disable and
passive, REQUEST is answered one packet per id. Positions are reported as a real Bravo reports
them: a continuous joint in [0, 2 pi); the jaws in mm; current in mA.

The devices' own position and velocity servos are simple PI(D) loops on current (their gains
are ours: no source gives Reach's); a current set-point is applied as torque = I x Kt x gear
ratio, clamped to the device's current limit.
"""
import math
import struct

import bpl

TAU = 2.0 * math.pi
MODEL_NUMBER = 5005.0
SOFTWARE_VERSION = bytes([1, 12, 5])

# the devices' servo gains, per A of current
POSITION_KP_A_PER_RAD = 20.0
POSITION_KI_A_PER_RAD_S = 20.0
POSITION_KD_A_S_PER_RAD = 1.5
VELOCITY_KP_A_S_PER_RAD = 4.0
VELOCITY_KI_A_PER_RAD = 20.0


class Joint:
    """One rotary device on a joint of the plant."""

    def __init__(self, device_id, nm_per_a, current_max_a, continuous):
        self.id = device_id
        self.nm_per_a = nm_per_a
        self.current_max_a = current_max_a
        self.continuous = continuous
        self.mode = bpl.STANDBY
        self.setpoint = 0.0
        self.integral = 0.0
        self.current_a = 0.0

    def on_mode(self, mode, q):
        self.mode = mode
        self.integral = 0.0
        if mode == bpl.M_POSITION or mode == bpl.POSITION_HOLD:
            self.setpoint = q
        else:
            self.setpoint = 0.0

    def on_control(self, pid, value, q):
        """A POSITION, VELOCITY or CURRENT set-point (protocol units); False when ignored."""
        if self.mode in (bpl.DISABLE, bpl.PASSIVE):
            return False
        mode = {bpl.POSITION: bpl.M_POSITION, bpl.VELOCITY: bpl.M_VELOCITY,
                bpl.CURRENT: bpl.M_CURRENT}[pid]
        if mode != self.mode:
            self.integral = 0.0
        self.mode = mode
        if pid == bpl.POSITION and self.continuous:
            # a position within a turn: the nearest turn to where the joint is
            value = q + math.remainder(value - q, TAU)
        self.setpoint = value / 1000.0 if pid == bpl.CURRENT else value
        return True

    def current(self, q, qd, dt):
        """The current this device drives now, A (clamped to its limit)."""
        m = self.mode
        if m == bpl.M_CURRENT:
            i = self.setpoint
        elif m in (bpl.M_POSITION, bpl.POSITION_HOLD):
            e = self.setpoint - q
            self.integral = _clamp(self.integral + e * dt, 0.5 / POSITION_KI_A_PER_RAD_S)
            i = (POSITION_KP_A_PER_RAD * e + POSITION_KI_A_PER_RAD_S * self.integral
                 - POSITION_KD_A_S_PER_RAD * qd)
        elif m in (bpl.M_VELOCITY, bpl.ZERO_VELOCITY):
            v = self.setpoint if m == bpl.M_VELOCITY else 0.0
            e = v - qd
            self.integral = _clamp(self.integral + e * dt, 0.5 / VELOCITY_KI_A_PER_RAD)
            i = VELOCITY_KP_A_S_PER_RAD * e + VELOCITY_KI_A_PER_RAD * self.integral
        else:
            i = 0.0
        self.current_a = _clamp(i, self.current_max_a)
        return self.current_a

    def reported_position(self, q):
        return q % TAU if self.continuous else q


class Jaw:
    """The jaws: a linear device moved kinematically within its travel (mm on the wire)."""

    def __init__(self, device_id, travel_m, speed_m_s):
        self.id = device_id
        self.lo, self.hi = travel_m
        self.speed = speed_m_s
        self.mode = bpl.STANDBY
        self.setpoint = 0.0
        self.position = self.lo
        self.velocity = 0.0

    def on_mode(self, mode, _q=None):
        self.mode = mode
        self.setpoint = self.position if mode in (bpl.M_POSITION, bpl.POSITION_HOLD) else 0.0

    def on_control(self, pid, value, _q=None):
        if self.mode in (bpl.DISABLE, bpl.PASSIVE):
            return False
        self.mode = {bpl.POSITION: bpl.M_POSITION, bpl.VELOCITY: bpl.M_VELOCITY,
                     bpl.CURRENT: bpl.M_CURRENT}[pid]
        self.setpoint = value / 1000.0  # mm, mm/s, mA to m, m/s, A
        return True

    def step(self, dt):
        if self.mode in (bpl.M_POSITION, bpl.POSITION_HOLD):
            e = min(max(self.setpoint, self.lo), self.hi) - self.position
            v = max(-self.speed, min(self.speed, e / dt))
        elif self.mode == bpl.M_VELOCITY:
            v = max(-self.speed, min(self.speed, self.setpoint))
        elif self.mode == bpl.M_CURRENT:
            v = self.speed * max(-1.0, min(1.0, self.setpoint))
        else:
            v = 0.0
        self.position = min(max(self.position + v * dt, self.lo), self.hi)
        self.velocity = v


def _clamp(x, lim):
    return max(-lim, min(lim, x))


def payload(dev, pid, q, qd, jaw=False):
    """What device `dev` answers for packet id `pid` (bytes), or None."""
    if pid == bpl.POSITION:
        v = dev.position * 1000.0 if jaw else dev.reported_position(q)
    elif pid == bpl.VELOCITY:
        v = dev.velocity * 1000.0 if jaw else qd
    elif pid == bpl.CURRENT:
        v = 0.0 if jaw else dev.current_a * 1000.0
    elif pid == bpl.MODE:
        return bytes([dev.mode])
    elif pid == bpl.SERIAL_NUMBER:
        v = 50000.0 + dev.id
    elif pid == bpl.MODEL_NUMBER:
        v = MODEL_NUMBER
    elif pid == bpl.SOFTWARE_VERSION:
        return SOFTWARE_VERSION
    elif pid == bpl.DEVICE_ID:
        return bytes([dev.id])
    elif pid == bpl.TEMPERATURE:
        v = 25.0
    elif pid == bpl.VOLTAGE:
        v = 24.0
    elif pid == bpl.HARDWARE_STATUS_FLAGS:
        return bytes(4)
    else:
        return None
    return struct.pack("<f", v)
