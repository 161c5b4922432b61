"""A ground station in a few lines (pymavlink): enable the arm, push 10 N on the wall, let go.

    .venv/bin/python scripts/gcs_example.py [HOST:PORT]   (default 127.0.0.1:14550, the simulator)

Against `mavarm-sitl serve` and `mavarm run --config config/sitl-udp.toml` (README, "Running
it"); on a vehicle, give mavarm's address (a `udpin:` connection of its [mavlink] section, or
BlueOS's MAVLink endpoint). Prints every answer and every text of the arm.
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pydialect  # noqa: E402
from mavarm_gcs import OneArm  # noqa: E402

d = pydialect.load()  # the dialect's module, built into build/py on first use
g = OneArm(sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1:14550", d)  # component 25

status = g.wait_for(lambda m: m.get_type() == "MANIPULATOR_STATUS", 30)
if status is None:
    sys.exit("no MANIPULATOR_STATUS from component 25 in 30 s: is mavarm running?")
print("state", status.state, "(0 INIT, 1 STANDBY, 2 HOLD, 3 ACTIVE, 4 FAULT)")
print("enable:", g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [1], 5))  # STANDBY -> HOLD
# CONTACT: 10 N, approach at 0.03 m/s, at most 0.25 m of travel, along the base's +x
print("contact:", g.command(d.MAV_CMD_SPATIAL_USER_3, [10, 0.03, 0.25, 0, 1, 0, 0], 60)[-1])
g.wait_for(lambda m: False, 3)  # push for 3 s
print("hold:", g.command(d.MAV_CMD_WAYPOINT_USER_2, [], 5))  # HOLD where the arm is
print("disable:", g.command(d.MAV_CMD_COMPONENT_ARM_DISARM, [0], 5))  # outputs off: STANDBY
print("\n".join("text: " + t for t in g.texts))
