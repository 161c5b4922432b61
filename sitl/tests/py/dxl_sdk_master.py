"""The official ROBOTIS dynamixel-sdk as the bus master against mavarm-sitl's emulator.

Usage: dxl_sdk_master.py PORT BAUD ID [ID ...]
Prints one JSON object with what the servos answered; exits non-zero on a failed exchange.
"""
import json
import sys

try:
    import dynamixel_sdk as sdk
except ImportError as e:  # fail loudly: the test must not pass without the real peer
    sys.exit(f"dynamixel_sdk is not importable ({e}); run scripts/setup-python")

port_name, baud, ids = sys.argv[1], int(sys.argv[2]), [int(x) for x in sys.argv[3:]]
port = sdk.PortHandler(port_name)
ph = sdk.PacketHandler(2.0)
if not port.openPort():
    sys.exit(f"cannot open {port_name}")
if not port.setBaudRate(baud):
    sys.exit(f"cannot set baud {baud}")

out = {"ping": {}, "mode": {}, "present_position": {}, "present_current": {}}


def check(what, comm, err):
    if comm != sdk.COMM_SUCCESS:
        sys.exit(f"{what}: {ph.getTxRxResult(comm)}")
    if err != 0:
        sys.exit(f"{what}: {ph.getRxPacketError(err)}")


for i in ids:
    model, comm, err = ph.ping(port, i)
    check(f"ping {i}", comm, err)
    out["ping"][i] = model
    mode, comm, err = ph.read1ByteTxRx(port, i, 11)
    check(f"read mode {i}", comm, err)
    out["mode"][i] = mode
    # Current control, torque on.
    check(f"write mode {i}", *ph.write1ByteTxRx(port, i, 11, 0))
    check(f"torque on {i}", *ph.write1ByteTxRx(port, i, 64, 1))

# EEPROM with the torque on: the servo must refuse (access error).
comm, err = ph.write1ByteTxRx(port, ids[0], 11, 1)
out["eeprom_with_torque_on"] = {"comm": comm, "error": err}

# GroupSyncWrite of Goal Current.
sw = sdk.GroupSyncWrite(port, ph, 102, 2)
goals = {i: (100 * (k + 1)) * (-1 if k % 2 else 1) for k, i in enumerate(ids)}
for i, g in goals.items():
    v = g & 0xFFFF
    if not sw.addParam(i, [v & 0xFF, v >> 8]):
        sys.exit(f"sync write addParam {i}")
comm = sw.txPacket()
if comm != sdk.COMM_SUCCESS:
    sys.exit(f"sync write: {ph.getTxRxResult(comm)}")
out["goal_current"] = goals

# GroupSyncRead of Present Current .. Present Position.
sr = sdk.GroupSyncRead(port, ph, 126, 10)
for i in ids:
    if not sr.addParam(i):
        sys.exit(f"sync read addParam {i}")
comm = sr.txRxPacket()
if comm != sdk.COMM_SUCCESS:
    sys.exit(f"sync read: {ph.getTxRxResult(comm)}")
for i in ids:
    if not sr.isAvailable(i, 126, 10):
        sys.exit(f"sync read: no data from {i}")
    pos = sr.getData(i, 132, 4)
    cur = sr.getData(i, 126, 2)
    out["present_position"][i] = pos - (1 << 32) if pos >= 1 << 31 else pos
    out["present_current"][i] = cur - (1 << 16) if cur >= 1 << 15 else cur

# A payload that holds FF FF FD, which this SDK sends without stuffing; the reply is stuffed.
check("torque off", *ph.write1ByteTxRx(port, ids[0], 64, 0))
check("write 116", *ph.write4ByteTxRx(port, ids[0], 116, 0x00FDFFFF))
v, comm, err = ph.read4ByteTxRx(port, ids[0], 116)
check("read 116", comm, err)
out["goal_position_roundtrip"] = v

port.closePort()
print(json.dumps(out))
