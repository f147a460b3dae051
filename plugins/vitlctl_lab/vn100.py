"""VectorNav VN-100 binary output protocol: a pure codec (bytes in, frames out; no I/O, no clock).

Binary frame (VectorNav's binary output, as the VN-100 sends it)
----------------------------------------------------------------
::

    0xFA | groups (1 byte) | one field mask per set group bit (uint16 LE each) | payload | CRC-16 (2 bytes, MSB first)

* ``groups``: bit 0 Common (group 1), bit 1 Time, bit 2 IMU, bit 3 GNSS, bit 4 Attitude, bit 5 INS, bit 7
  extends the byte on newer firmware.  This codec decodes group 1 only (the one the driver configures); a
  frame with any other group bit, or field bit 15 (the extension bit), is not a layout it decodes.
* Payload: the selected fields of each group in bit order, little-endian, no padding.  Group 1 fields and their
  sizes (VectorNav's table; every bit 0-14 is known, so frames with fields we do not want are skipped right):

  ===  ============  =====  =============================================
  bit  field         bytes  content
  ===  ============  =====  =============================================
  0    TimeStartup   8      uint64, ns since the sensor powered up
  1    TimeGps       8      uint64, ns
  2    TimeSyncIn    8      uint64, ns since the last SyncIn edge
  3    YawPitchRoll  12     3 float32, deg
  4    Quaternion    16     4 float32, scalar last
  5    AngularRate   12     3 float32, rad/s, sensor frame (compensated)
  6    Position      24     3 float64 (LLA)
  7    Velocity      12     3 float32
  8    Accel         12     3 float32, m/s^2, sensor frame (compensated)
  9    Imu           24     6 float32 (uncompensated accel, gyro)
  10   MagPres       20     5 float32 (mag, temperature, pressure)
  11   DeltaTheta    28     7 float32 (dt, delta theta, delta velocity)
  12   InsStatus     2      uint16
  13   SyncInCnt     4      uint32
  14   TimeGpsPps    8      uint64, ns
  ===  ============  =====  =============================================

* CRC: CRC-16-CCITT as VectorNav computes it (init 0x0000, polynomial 0x1021, no reflection, no final xor;
  the catalogue's CRC-16/XMODEM, check value 0x31C3 for ``b"123456789"``) over every byte after the sync
  byte up to the CRC; appended most significant byte first, so the CRC over everything after the sync byte,
  CRC included, is 0 for an intact frame.

ASCII commands
--------------
``$<body>*<XX>\\r\\n`` where ``XX`` is the 8-bit XOR of the bytes of ``<body>`` (between ``$`` and ``*``), two
upper-case hex digits; the sensor answers a register write by echoing the register's new contents
(``$VNWRG,<reg>,<values>*XX``) or with ``$VNERR,<code>*XX``.  The driver sends two:

* ``$VNWRG,06,0*XX`` -- Async Data Output Type (register 6) off: a factory VN-100 streams ASCII ``$VNYMR``
  at 40 Hz, which would share the line with the binary frames.
* ``$VNWRG,75,<AsyncMode>,<RateDivisor>,<OutputGroup>,<GroupField>*XX`` -- Binary Output 1 (register 75):
  ``AsyncMode`` the sensor serial port(s) it goes to (1: port 1, 2: port 2, 3: both; 0 off), ``RateDivisor``
  the decimation of the 800 Hz IMU rate (200 Hz: 4), ``OutputGroup`` the groups byte and ``GroupField`` the
  group-1 mask, both in hex without padding, as VectorNav's own library writes them.  For 200 Hz of
  TimeStartup, AngularRate and Accel on serial port 1: ``$VNWRG,75,1,4,1,121*72`` (registers 76 and 77 are
  binary outputs 2 and 3).

ASCII messages are read with the 8-bit checksum (the sensor's default); a sensor set to answer with a 16-bit
CRC (``*XXXX``) is not understood.

The stream carries both kinds: :class:`Parser` splits it into binary frames and ASCII messages and resyncs
on anything else.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

SYNC = 0xFA
GROUP_COMMON = 0x01
IMU_RATE_HZ = 800.0
"""The VN-100's IMU rate; binary output runs at this divided by register 75's ``RateDivisor``."""

# group 1 (Common): (bit, name, size in bytes, struct format of the payload)
COMMON_FIELDS: tuple[tuple[int, str, int, str], ...] = (
    (0, "TimeStartup", 8, "<Q"),
    (1, "TimeGps", 8, "<Q"),
    (2, "TimeSyncIn", 8, "<Q"),
    (3, "YawPitchRoll", 12, "<3f"),
    (4, "Quaternion", 16, "<4f"),
    (5, "AngularRate", 12, "<3f"),
    (6, "Position", 24, "<3d"),
    (7, "Velocity", 12, "<3f"),
    (8, "Accel", 12, "<3f"),
    (9, "Imu", 24, "<6f"),
    (10, "MagPres", 20, "<5f"),
    (11, "DeltaTheta", 28, "<7f"),
    (12, "InsStatus", 2, "<H"),
    (13, "SyncInCnt", 4, "<I"),
    (14, "TimeGpsPps", 8, "<Q"),
)
TIME_STARTUP, YAW_PITCH_ROLL, QUATERNION, ANGULAR_RATE, ACCEL = 0, 3, 4, 5, 8
IMU_FIELDS = (1 << TIME_STARTUP) | (1 << ANGULAR_RATE) | (1 << ACCEL)
"""0x0121: the fields the driver needs (and configures)."""

_SIZE = {bit: size for bit, _, size, _ in COMMON_FIELDS}
_FORMAT = {bit: fmt for bit, _, _, fmt in COMMON_FIELDS}
_KNOWN_MASK = sum(1 << bit for bit in _SIZE)  # 0x7FFF
MAX_FRAME_BYTES = 1 + 1 + 2 + sum(_SIZE.values()) + 2
"""The longest group-1 frame (every field): the most the parser ever holds back waiting for a frame's end."""
MAX_ASCII_BYTES = 256


def crc16(data: bytes) -> int:
    """CRC-16 of ``data`` as VectorNav computes it (init 0, polynomial 0x1021; their byte-wise form)."""
    crc = 0
    for b in data:
        crc = ((crc >> 8) | (crc << 8)) & 0xFFFF
        crc ^= b
        crc ^= (crc & 0xFF) >> 4
        crc ^= (crc << 12) & 0xFFFF
        crc ^= ((crc & 0xFF) << 5) & 0xFFFF
    return crc


def checksum8(body: str) -> int:
    """The 8-bit XOR checksum of an ASCII message's body (the text between ``$`` and ``*``)."""
    x = 0
    for b in body.encode("ascii"):
        x ^= b
    return x


def payload_length(fields: int) -> int:
    """Bytes of the group-1 payload that the field mask ``fields`` selects."""
    if fields & ~_KNOWN_MASK:
        raise ValueError(f"group-1 field mask 0x{fields:04X} has bits this codec does not know (bit 15 or above)")
    return sum(size for bit, size in _SIZE.items() if fields >> bit & 1)


def frame_length(fields: int) -> int:
    """Bytes on the wire of a group-1-only frame with the field mask ``fields`` (sync to CRC)."""
    return 1 + 1 + 2 + payload_length(fields) + 2


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded binary frame: the group-1 fields the driver uses (None where the frame lacks them).

    Vectors are in the sensor's own frame, as the VN-100 reports them.
    """

    fields: int  # group-1 field mask
    time_startup_ns: int | None
    angular_rate: np.ndarray | None  # [rad/s]
    accel: np.ndarray | None  # [m/s^2] specific force (about (0, 0, -9.81) level and at rest: z down)
    length: int  # bytes on the wire


@dataclass(frozen=True, slots=True)
class AsciiMessage:
    """One checksummed ASCII message from the sensor, e.g. ``VNWRG,75,1,4,01,0121`` (no ``$``, no checksum)."""

    body: str

    @property
    def words(self) -> list[str]:
        return self.body.split(",")


def encode_frame(fields: int, values: dict[int, object]) -> bytes:
    """A group-1 binary frame with the field mask ``fields``: ``values[bit]`` is a number or a sequence packed in
    the field's format (or its raw bytes); a selected field without a value is sent as zeros."""
    body = bytearray([GROUP_COMMON]) + struct.pack("<H", fields)
    payload_length(fields)  # checks the mask
    for bit, _, size, fmt in COMMON_FIELDS:
        if not fields >> bit & 1:
            continue
        v = values.get(bit)
        if v is None:
            body += bytes(size)
        elif isinstance(v, (bytes, bytearray)):
            if len(v) != size:
                raise ValueError(f"field bit {bit}: {len(v)} bytes given, the field has {size}")
            body += v
        elif isinstance(v, (int, float, np.integer, np.floating)):
            body += struct.pack(fmt, v)
        else:
            body += struct.pack(fmt, *[float(x) if fmt[-1] in "fd" else int(x) for x in v])
    for bit in values:
        if not fields >> bit & 1:
            raise ValueError(f"a value for field bit {bit}, which the mask 0x{fields:04X} does not select")
    return bytes([SYNC]) + bytes(body) + struct.pack(">H", crc16(body))


def decode_frame(frame: bytes) -> Frame:
    """Decode one complete group-1 frame (sync byte to CRC); a bad one is a ``ValueError`` saying why."""
    if len(frame) < 6 or frame[0] != SYNC:
        raise ValueError("not a VN-100 binary frame (no 0xFA sync byte or shorter than 6 bytes)")
    if frame[1] != GROUP_COMMON:
        raise ValueError(f"groups byte 0x{frame[1]:02X}: this codec decodes group 1 (Common, 0x01) alone")
    fields = struct.unpack_from("<H", frame, 2)[0]
    n = frame_length(fields)
    if len(frame) != n:
        raise ValueError(f"frame of {len(frame)} bytes, its field mask 0x{fields:04X} makes it {n}")
    if crc16(frame[1:]) != 0:
        raise ValueError("CRC mismatch")
    return _decode(frame, fields, n)


def _decode(frame, fields: int, n: int) -> Frame:
    off = 4
    ts = rate = accel = None
    for bit, _, size, fmt in COMMON_FIELDS:
        if not fields >> bit & 1:
            continue
        if bit == TIME_STARTUP:
            ts = struct.unpack_from(fmt, frame, off)[0]
        elif bit == ANGULAR_RATE:
            rate = np.array(struct.unpack_from(fmt, frame, off), dtype=float)
        elif bit == ACCEL:
            accel = np.array(struct.unpack_from(fmt, frame, off), dtype=float)
        off += size
    return Frame(fields, ts, rate, accel, n)


def command(body: str) -> bytes:
    """``body`` framed as a sensor command: ``$<body>*<XX>\\r\\n`` with its XOR checksum."""
    return f"${body}*{checksum8(body):02X}\r\n".encode("ascii")


def rate_divisor(rate_hz: float) -> int:
    """Register 75's ``RateDivisor`` for ``rate_hz``; a rate that does not divide 800 Hz is a ``ValueError``."""
    div = round(IMU_RATE_HZ / rate_hz)
    if div < 1 or abs(IMU_RATE_HZ / div - rate_hz) > 1e-9 * rate_hz:
        raise ValueError(f"{rate_hz:g} Hz is not 800 Hz divided by a whole number (e.g. 800, 400, 200, 100, 50)")
    return div


def binary_output_body(rate_hz: float, fields: int = IMU_FIELDS, async_mode: int = 1, register: int = 75) -> str:
    """The body of the command that sets Binary Output ``register`` (75, 76 or 77): group 1 with ``fields`` at
    ``rate_hz`` on sensor serial port ``async_mode`` (see the module doc), e.g. ``VNWRG,75,1,4,1,121``."""
    if register not in (75, 76, 77):
        raise ValueError(f"binary output register {register}: the VN-100 has 75, 76 and 77")
    if async_mode not in (0, 1, 2, 3):
        raise ValueError(f"AsyncMode {async_mode}: 0 (off), 1 (port 1), 2 (port 2) or 3 (both)")
    payload_length(fields)
    return f"VNWRG,{register},{async_mode},{rate_divisor(rate_hz)},{GROUP_COMMON:X},{fields:X}"


ASYNC_OUTPUT_OFF_BODY = "VNWRG,06,0"
"""Async Data Output Type (register 6) off: no ASCII data messages beside the binary ones."""

ERROR_CODES = {
    1: "hard fault", 2: "serial buffer overflow", 3: "invalid checksum", 4: "invalid command",
    5: "not enough parameters", 6: "too many parameters", 7: "invalid parameter", 8: "invalid register",
    9: "unauthorized access", 10: "watchdog reset", 11: "output buffer overflow", 12: "insufficient baud rate",
    255: "error buffer overflow",
}
"""``$VNERR,<code>`` codes (hex) and what they mean."""


def parse_binary_output(words: list[str]) -> tuple[int, int, int, tuple[int, ...]]:
    """``(async_mode, rate_divisor, groups, group_fields)`` from the words of a register-75 message
    (``VNWRG,75,...`` or ``VNRRG,75,...``); numbers as the sensor writes them (groups and fields in hex)."""
    try:
        mode, div, groups = int(words[2]), int(words[3]), int(words[4], 16)
        return mode, div, groups, tuple(int(w, 16) for w in words[5:])
    except (IndexError, ValueError):
        raise ValueError(f"not a binary output register message: {','.join(words)!r}") from None


class Parser:
    """Streaming splitter of the sensor's byte stream into binary :class:`Frame` s and :class:`AsciiMessage` s.

    ``feed(data)`` returns what the bytes completed.  A frame starts at 0xFA, an ASCII message at ``$``;
    anything else where a message should start, a header this codec does not decode (or, with ``expect``, not
    the expected ``(groups, fields)``), a frame whose CRC fails or an ASCII line whose checksum fails is
    skipped one byte at a time until the next 0xFA or ``$`` (a resync).

    Counters: ``frames`` and ``ascii_messages`` accepted; ``crc_errors`` frames whose header was good and CRC
    was not; ``headers_rejected`` 0xFA bytes where a message was due (right after a good one) followed by a
    header it does not decode; ``syncs_rejected`` every 0xFA so rejected, in skipped bytes too (a payload holds
    0xFA bytes); ``ascii_errors`` lines with a bad checksum; ``resyncs`` the times the stream lost message
    alignment after having had it (the first lock at start is not one); ``bytes_skipped`` the bytes in no
    accepted message.
    """

    def __init__(self, expect: tuple[int, int] | None = None):
        self.expect = expect
        self._buf = bytearray()
        self._locked = False
        self.frames = self.ascii_messages = 0
        self.crc_errors = self.headers_rejected = self.syncs_rejected = self.ascii_errors = 0
        self.resyncs = self.bytes_skipped = 0

    @property
    def pending(self) -> bytes:
        """Bytes held back: the start of a message not yet complete."""
        return bytes(self._buf)

    def feed(self, data: bytes) -> list[Frame | AsciiMessage]:
        buf = self._buf
        buf += data
        out: list[Frame | AsciiMessage] = []
        i, n = 0, len(buf)
        while i < n:
            b = buf[i]
            if b == SYNC:
                got = self._binary(buf, i, n)
            elif b == 0x24:  # '$'
                got = self._ascii(buf, i, n)
            else:
                got = False
            if got is None:  # incomplete: wait for more bytes
                break
            if got is False:
                if self._locked:
                    self.resyncs += 1
                    self._locked = False
                self.bytes_skipped += 1
                i += 1
                continue
            out.append(got)
            i += got.length if isinstance(got, Frame) else len(got.body) + 6
            self._locked = True
        del buf[:i]
        return out

    def _binary(self, buf: bytearray, i: int, n: int):
        if n - i < 4:
            return None
        groups = buf[i + 1]
        fields = buf[i + 2] | buf[i + 3] << 8
        if groups != GROUP_COMMON or fields == 0 or fields & ~_KNOWN_MASK or (
                self.expect is not None and (groups, fields) != self.expect):
            self.syncs_rejected += 1
            if self._locked:
                self.headers_rejected += 1
            return False
        length = frame_length(fields)
        if n - i < length:
            return None
        if crc16(bytes(buf[i + 1:i + length])) != 0:
            self.crc_errors += 1
            return False
        self.frames += 1
        return _decode(bytes(buf[i:i + length]), fields, length)

    def _ascii(self, buf: bytearray, i: int, n: int):
        j = i + 1
        end = min(n, i + MAX_ASCII_BYTES)
        while j < end:
            c = buf[j]
            if c == 0x0A:  # '\n'
                break
            if not (0x20 <= c < 0x7F or c == 0x0D):
                return False  # binary where the line should go on: not a message
            j += 1
        else:
            return None if end == n and n - i < MAX_ASCII_BYTES else False
        line = bytes(buf[i + 1:j]).decode("ascii")
        if not line.endswith("\r") or len(line) < 4 or line[-4] != "*":
            return False
        body, given = line[:-4], line[-3:-1]
        if given != "XX" and given.upper() != f"{checksum8(body):02X}":
            self.ascii_errors += 1
            return False
        self.ascii_messages += 1
        return AsciiMessage(body)
