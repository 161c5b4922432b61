"""The Reach "BPL" packet codec, written from the protocol facts (shared/reference/protocols.md).

A raw packet is DATA | PACKET_ID | DEVICE_ID | LENGTH | CRC8 with LENGTH = len(DATA) + 4; it is
COBS-encoded and followed by one 00 delimiter. The CRC8 covers every raw byte but itself:
poly 0x4D reflected in and out, init 0x00, xor-out 0xFF (check value of "123456789": 0x7B).
Floats are little-endian IEEE-754 binary32.
"""
import struct

MODE, VELOCITY, POSITION, CURRENT = 0x01, 0x02, 0x03, 0x05
POSITION_LIMITS, VELOCITY_LIMITS, CURRENT_LIMITS = 0x10, 0x11, 0x12
REQUEST, SERIAL_NUMBER, MODEL_NUMBER, DEVICE_ID = 0x60, 0x61, 0x62, 0x64
TEMPERATURE, HARDWARE_STATUS_FLAGS, SOFTWARE_VERSION = 0x66, 0x68, 0x6C
VOLTAGE, HEARTBEAT_SET, HEARTBEAT_FREQUENCY = 0x90, 0x91, 0x92
BROADCAST = 0xFF
MAX_PACKET = 64

# MODE values
STANDBY, DISABLE, M_POSITION, M_VELOCITY, M_CURRENT = 0x00, 0x01, 0x02, 0x03, 0x04
ZERO_VELOCITY, POSITION_HOLD, PASSIVE = 0x15, 0x1D, 0x26
KNOWN_MODES = {STANDBY, DISABLE, M_POSITION, M_VELOCITY, M_CURRENT, ZERO_VELOCITY, POSITION_HOLD,
               PASSIVE}

_REFLECTED_POLY = 0xB2  # 0x4D with its bits reversed


def _crc_table():
    t = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = (c >> 1) ^ _REFLECTED_POLY if c & 1 else c >> 1
        t.append(c)
    return t


_CRC_TABLE = _crc_table()


def crc8(data: bytes) -> int:
    crc = 0x00
    for b in data:
        crc = _CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def cobs_encode(raw: bytes) -> bytes:
    out = bytearray()
    for chunk in bytes(raw).split(b"\x00"):
        while len(chunk) >= 0xFE:  # a full block of 254 bytes takes code 0xFF, no zero after it
            out.append(0xFF)
            out += chunk[:0xFE]
            chunk = chunk[0xFE:]
        out.append(len(chunk) + 1)
        out += chunk
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes:
    """Raises ValueError on a malformed frame (a zero inside, a code past the end)."""
    out = bytearray()
    i = 0
    while i < len(enc):
        code = enc[i]
        end = i + code
        if code == 0 or end > len(enc):
            raise ValueError("bad COBS code")
        block = enc[i + 1:end]
        if 0 in block:
            raise ValueError("zero inside a COBS frame")
        out += block
        i = end
        if code != 0xFF and i < len(enc):
            out.append(0)
    return bytes(out)


def encode(device_id: int, packet_id: int, data: bytes = b"") -> bytes:
    """One packet on the wire: COBS frame and its 00 delimiter."""
    raw = bytes(data) + bytes([packet_id, device_id, len(data) + 4])
    if len(raw) + 1 > MAX_PACKET:
        raise ValueError(f"packet of {len(raw) + 1} bytes is over {MAX_PACKET}")
    return cobs_encode(raw + bytes([crc8(raw)])) + b"\x00"


def encode_f32s(device_id: int, packet_id: int, values) -> bytes:
    return encode(device_id, packet_id, struct.pack("<%df" % len(values), *values))


def decode_frame(frame: bytes):
    """One COBS frame (no delimiter) to (device_id, packet_id, data); ValueError if bad."""
    raw = cobs_decode(frame)
    if len(raw) < 4:
        raise ValueError("packet shorter than its trailer")
    if crc8(raw[:-1]) != raw[-1]:
        raise ValueError("CRC mismatch")
    length, device_id, packet_id = raw[-2], raw[-3], raw[-4]
    if length != len(raw):
        raise ValueError(f"LENGTH {length} but {len(raw)} bytes")
    return device_id, packet_id, raw[:-4]


def split(datagram: bytes):
    """Every packet of one datagram, split on its delimiters: ([(dev, pid, data)], bad count).
    Bytes after the last delimiter (a partial packet) are dropped and counted."""
    good, bad = [], 0
    frames = datagram.split(b"\x00")
    tail = frames.pop()
    if tail:
        bad += 1
    for f in frames:
        if not f:
            continue
        try:
            good.append(decode_frame(f))
        except ValueError:
            bad += 1
    return good, bad


def f32(data: bytes):
    return struct.unpack("<f", data[:4])[0] if len(data) >= 4 else None


def f32s(data: bytes):
    n = len(data) // 4
    return list(struct.unpack("<%df" % n, data[:4 * n]))


if __name__ == "__main__":
    # the protocol's vectors, and a hex dump of what is given on the command line
    assert crc8(b"123456789") == 0x7B
    assert encode_f32s(0x01, POSITION, [4.123]).hex() == "099eef8340030108b800"
    assert encode(0x01, REQUEST, bytes([POSITION])).hex() == "06036001055200"
    assert cobs_encode(bytes.fromhex("2300d48100fa")).hex() == "022303d48102fa"
    assert encode(0xFF, REQUEST, bytes([POSITION])).hex() == "060360ff051b00"
    assert decode_frame(bytes.fromhex("099eef83400301" "08b8"))[:2] == (0x01, POSITION)
    for n in range(0, 60):
        raw = bytes((k * 37) % 3 for k in range(n))
        assert cobs_decode(cobs_encode(raw)) == raw
    print("ok")
