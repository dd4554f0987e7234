"""KONDO ICS 3.5/3.6 protocol: pure bytes, no I/O.

Everything here follows ``reference/ics-protocol.md`` byte for byte. A
command is encoded into the bytes the host writes; a reply is the bytes the
servo sends *after* the adapter's echo of the command (the bus strips and
checks the echo). Decoders validate the header (R_CMD), the ID, the SC byte,
the length and the 7-bit data bytes, and raise :class:`ServoProtocolError`
(and nothing else) on any deviation. Bad arguments to encoders raise
:class:`ServoValueError`.

Positions are counts (``position_ics``, 3500..11500, neutral 7500, 0 =
free); :class:`JointMap` converts between a joint's servo angle in rad and
counts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

from shunjun_drake.errors import ServoEchoError, ServoProtocolError, ServoValueError

#: Baud rates an ICS 3.5 servo can be set to.
BAUDRATES = (115200, 625000, 1250000)
#: Bits on the wire per byte (start + 8 data + parity + stop).
BITS_PER_BYTE = 11

POSITION_MIN_ICS = 3500
POSITION_MAX_ICS = 11500
POSITION_NEUTRAL_ICS = 7500
POSITION_FREE_ICS = 0
#: 8000 counts over 270 degrees.
COUNTS_PER_RAD = 8000.0 / math.radians(270.0)

CMD_POSITION = 0x80
CMD_READ = 0xA0
CMD_WRITE = 0xC0
CMD_ID = 0xE0

SC_EEPROM = 0x00
SC_STRETCH = 0x01
SC_SPEED = 0x02
SC_CURRENT = 0x03
SC_TEMPERATURE = 0x04
SC_TCH = 0x05  # ICS 3.6 only: read the position without moving

#: Parameter names accepted by :func:`encode_read` / :func:`encode_write`.
PARAMETERS = {"stretch": SC_STRETCH, "speed": SC_SPEED,
              "current": SC_CURRENT, "temperature": SC_TEMPERATURE}
#: Allowed write ranges per SC (reference section 6).
WRITE_RANGES = {SC_STRETCH: (1, 127), SC_SPEED: (1, 127),
                SC_CURRENT: (1, 63), SC_TEMPERATURE: (1, 127)}
#: What a write sets per SC: SC 3 and 4 read a measurement but write its limit.
WRITE_NAMES = {SC_STRETCH: "stretch", SC_SPEED: "speed", SC_CURRENT: "current limit",
               SC_TEMPERATURE: "temperature limit"}

EEPROM_NIBBLES = 64
EEPROM_HEADER = 0x5A
#: EEPROM baud codes (reference section 9).
EEPROM_BAUD_CODES = {1250000: 0x00, 625000: 0x01, 115200: 0x0A}

#: Reply bytes (after the echo) per command kind, reference section 8.
REPLY_LEN_POSITION = 3
REPLY_LEN_PARAM = 3
REPLY_LEN_TCH = 4
REPLY_LEN_EEPROM_READ = 2 + EEPROM_NIBBLES
REPLY_LEN_EEPROM_WRITE = 2
REPLY_LEN_ID = 1


def wire_time_s(n_bytes: int, baudrate: int) -> float:
    """Time n_bytes take on the wire at baudrate (11 bits each) [s]."""
    return n_bytes * BITS_PER_BYTE / float(baudrate)


# --------------------------------------------------------------------------
# argument checks

def check_id(servo_id: int) -> int:
    """servo_id if it is an ICS ID (an integer 0..31); else ServoValueError naming it.

    Every encoder calls it, so no frame for an ID outside the bus's 5 bits can
    be built (0x80 | 40 would be a read header for servo 8).
    """
    if isinstance(servo_id, bool) or not isinstance(servo_id, int) or not 0 <= servo_id <= 31:
        raise ServoValueError(f"servo ID {servo_id!r} is outside the ICS range 0..31")
    return servo_id


def check_position(position_ics: int, servo_id: int | None = None) -> int:
    if (isinstance(position_ics, bool) or not isinstance(position_ics, int)
            or not POSITION_MIN_ICS <= position_ics <= POSITION_MAX_ICS):
        who = f"servo {servo_id}: " if servo_id is not None else ""
        raise ServoValueError(
            f"{who}position {position_ics!r} is outside the ICS range "
            f"{POSITION_MIN_ICS}..{POSITION_MAX_ICS} counts (use free() for torque off)")
    return position_ics


def _sc_of(parameter) -> int:
    if isinstance(parameter, str):
        try:
            return PARAMETERS[parameter]
        except KeyError:
            raise ServoValueError(f"unknown parameter {parameter!r}; valid names are "
                                  f"{sorted(PARAMETERS)}") from None
    if parameter not in (SC_STRETCH, SC_SPEED, SC_CURRENT, SC_TEMPERATURE):
        raise ServoValueError(f"parameter SC {parameter!r} is not 1..4 "
                              f"(stretch, speed, current, temperature)")
    return parameter


def _fail(servo_id, what, reply) -> None:
    raise ServoProtocolError(f"servo {servo_id}: bad reply to {what}: {bytes(reply).hex(' ')!r}; "
                             f"check for stale bytes, another talker or the baud rate")


# --------------------------------------------------------------------------
# the adapter's echo

def split_echo(tx: bytes, rx: bytes, n_reply: int, servo_id=None) -> bytes:
    """Check that rx is the full echo of tx followed by n_reply bytes; return the reply.

    Raises ServoEchoError when any echo byte differs, ServoProtocolError when
    rx is too short or too long.
    """
    who = f"servo {servo_id}: " if servo_id is not None else ""
    n = len(tx)
    if rx[:n] != tx[:len(rx)] or (len(rx) >= n and rx[:n] != tx):
        raise ServoEchoError(f"{who}echo {bytes(rx[:n]).hex(' ')} differs from the command "
                             f"{bytes(tx).hex(' ')} (collision or line noise)")
    if len(rx) != n + n_reply:
        raise ServoProtocolError(f"{who}expected {n} echo + {n_reply} reply bytes, got "
                                 f"{len(rx)}: {bytes(rx).hex(' ')}")
    return bytes(rx[n:])


# --------------------------------------------------------------------------
# position / free

def encode_position(servo_id: int, position_ics: int) -> bytes:
    """Position command ``[0x80|ID] [POS_H] [POS_L]``; 3500..11500 counts."""
    check_id(servo_id)
    check_position(position_ics, servo_id)
    return bytes((CMD_POSITION | servo_id, (position_ics >> 7) & 0x7F, position_ics & 0x7F))


def encode_free(servo_id: int) -> bytes:
    """Free (torque off): position 0."""
    check_id(servo_id)
    return bytes((CMD_POSITION | servo_id, 0, 0))


def decode_position_reply(servo_id: int, reply: bytes, baudrate: int | None = None) -> int:
    """``[0x00|ID] [TCH_H] [TCH_L]`` -> the current position in counts.

    From ID 0 at 115200 the header may carry bit 7 (0x80, ICS 2.0 compat);
    it is accepted when ``baudrate`` is 115200 or not given.
    """
    if len(reply) != REPLY_LEN_POSITION:
        _fail(servo_id, "position", reply)
    h, hi, lo = reply[0], reply[1], reply[2]
    if h != servo_id and not (h == 0x80 and servo_id == 0 and baudrate in (None, 115200)):
        _fail(servo_id, "position", reply)
    if (hi | lo) & 0x80:
        _fail(servo_id, "position", reply)
    return (hi << 7) | lo


# --------------------------------------------------------------------------
# parameters

def encode_read(servo_id: int, parameter) -> bytes:
    """Parameter read ``[0xA0|ID] [SC]`` for stretch/speed/current/temperature."""
    check_id(servo_id)
    return bytes((CMD_READ | servo_id, _sc_of(parameter)))


def decode_read_reply(servo_id: int, parameter, reply: bytes) -> int:
    """``[0x20|ID] [SC] [DATA]`` -> DATA (0..127)."""
    sc = _sc_of(parameter)
    if (len(reply) != REPLY_LEN_PARAM or reply[0] != (0x20 | servo_id) or reply[1] != sc
            or reply[2] & 0x80):
        _fail(servo_id, f"read SC {sc}", reply)
    return reply[2]


def encode_write(servo_id: int, parameter, value: int) -> bytes:
    """Parameter write ``[0xC0|ID] [SC] [DATA]`` (RAM only)."""
    check_id(servo_id)
    sc = _sc_of(parameter)
    lo, hi = WRITE_RANGES[sc]
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ServoValueError(f"servo {servo_id}: {WRITE_NAMES[sc]} {value!r} is outside "
                              f"{lo}..{hi}")
    return bytes((CMD_WRITE | servo_id, sc, value))


def decode_write_reply(servo_id: int, parameter, value: int, reply: bytes) -> None:
    """``[0x40|ID] [SC] [DATA]`` with DATA equal to the value written."""
    sc = _sc_of(parameter)
    if (len(reply) != REPLY_LEN_PARAM or reply[0] != (0x40 | servo_id) or reply[1] != sc
            or reply[2] != value):
        _fail(servo_id, f"write SC {sc}", reply)


def current_a(raw: int) -> tuple[float, bool]:
    """Current read value -> (magnitude [A], reverse?). Bit 6 is the direction, 0.1 A/count."""
    return (raw & 0x3F) * 0.1, bool(raw & 0x40)


#: Temperature table (raw -> degC), reference section 5; smaller raw = hotter.
_TEMPERATURE_TABLE = ((13, 110.0), (30, 100.0), (47, 90.0), (60, 80.0), (75, 70.0),
                      (87, 60.0), (99, 50.0), (111, 40.0), (123, 30.0))


def temperature_c(raw: int) -> float:
    """Temperature read value -> degC by the table (piecewise linear, +-3 degC at best)."""
    t = _TEMPERATURE_TABLE
    if raw <= t[0][0]:
        (r0, c0), (r1, c1) = t[0], t[1]
    elif raw >= t[-1][0]:
        (r0, c0), (r1, c1) = t[-2], t[-1]
    else:
        i = next(i for i in range(len(t) - 1) if t[i][0] <= raw <= t[i + 1][0])
        (r0, c0), (r1, c1) = t[i], t[i + 1]
    return c0 + (raw - r0) * (c1 - c0) / (r1 - r0)


# --------------------------------------------------------------------------
# ICS 3.6 position read

def encode_read_position(servo_id: int) -> bytes:
    """ICS 3.6 TCH read ``[0xA0|ID] [0x05]`` (an ICS 3.5 servo stays silent)."""
    check_id(servo_id)
    return bytes((CMD_READ | servo_id, SC_TCH))


def decode_read_position_reply(servo_id: int, reply: bytes) -> int:
    """``[0x20|ID] [0x05] [TCH_H] [TCH_L]`` -> counts."""
    if (len(reply) != REPLY_LEN_TCH or reply[0] != (0x20 | servo_id) or reply[1] != SC_TCH
            or (reply[2] | reply[3]) & 0x80):
        _fail(servo_id, "read SC 5 (position)", reply)
    return (reply[2] << 7) | reply[3]


# --------------------------------------------------------------------------
# ID

def encode_id_read() -> bytes:
    """ID read ``FF 00 00 00`` (one servo on the bus only)."""
    return bytes((0xFF, 0x00, 0x00, 0x00))


def encode_id_write(new_id: int) -> bytes:
    """ID write ``[0xE0|new] 01 01 01`` (renumbers every servo on the bus)."""
    check_id(new_id)
    return bytes((CMD_ID | new_id, 0x01, 0x01, 0x01))


def decode_id_reply(reply: bytes, expected_id: int | None = None) -> int:
    """``[0xE0|ID]`` -> ID (the ID reply keeps bit 7)."""
    if len(reply) != REPLY_LEN_ID or (reply[0] & 0xE0) != 0xE0:
        _fail(expected_id if expected_id is not None else "?", "ID command", reply)
    got = reply[0] & 0x1F
    if expected_id is not None and got != expected_id:
        _fail(expected_id, "ID write", reply)
    return got


# --------------------------------------------------------------------------
# EEPROM

# (name, offset, nibbles, signed, stored_scale)
_EEPROM_LAYOUT = (
    ("stretch", 2, 2, False, 2),
    ("speed", 4, 2, False, 1),
    ("punch", 6, 2, False, 1),
    ("dead_band", 8, 2, False, 1),
    ("damping", 10, 2, False, 1),
    ("safe_timer", 12, 2, False, 1),
    ("flags", 14, 2, False, 1),
    ("upper_limit_ics", 16, 4, False, 1),
    ("lower_limit_ics", 20, 4, False, 1),
    ("baud_code", 26, 2, False, 1),
    ("temperature_limit", 28, 2, False, 1),
    ("current_limit", 30, 2, False, 1),
    ("response", 50, 2, False, 1),
    ("user_offset", 52, 2, True, 1),
    ("id", 56, 2, False, 1),
    ("stretch1", 58, 2, False, 2),
    ("stretch2", 60, 2, False, 2),
    ("stretch3", 62, 2, False, 2),
)

FLAG_REVERSE = 0x01
FLAG_FREE = 0x02
FLAG_PWMINH = 0x08
FLAG_ROTATION = 0x10
FLAG_SLAVE = 0x80


def _get(nib, off, n) -> int:
    v = 0
    for k in range(n):
        v = (v << 4) | nib[off + k]
    return v


def _put(nib, off, n, v) -> None:
    for k in range(n - 1, -1, -1):
        nib[off + k] = v & 0xF
        v >>= 4


@dataclass
class EepromImage:
    """The 64-nibble EEPROM image with its named fields (reference section 9).

    ``nibbles`` is the raw image and the truth: reserved areas are carried
    through unchanged. The named fields are views decoded from it; change
    them and call :meth:`to_nibbles` to get the image to write back.
    """
    nibbles: list[int] = field(default_factory=lambda: [0] * EEPROM_NIBBLES)
    stretch: int = 0
    speed: int = 0
    punch: int = 0
    dead_band: int = 0
    damping: int = 0
    safe_timer: int = 0
    flags: int = 0
    upper_limit_ics: int = 0
    lower_limit_ics: int = 0
    baud_code: int = 0
    temperature_limit: int = 0
    current_limit: int = 0
    response: int = 0
    user_offset: int = 0
    id: int = 0
    stretch1: int = 0
    stretch2: int = 0
    stretch3: int = 0

    FIELDS = tuple(f[0] for f in _EEPROM_LAYOUT)

    @classmethod
    def from_nibbles(cls, nibbles) -> "EepromImage":
        nib = list(nibbles)
        if len(nib) != EEPROM_NIBBLES or any((not isinstance(x, int)) or not 0 <= x <= 15
                                             for x in nib):
            raise ServoProtocolError(f"an EEPROM image is {EEPROM_NIBBLES} nibbles 0..15; got "
                                     f"{len(nib)} values {nib[:8]}...")
        img = cls(nibbles=nib)
        for name, off, n, signed, scale in _EEPROM_LAYOUT:
            v = _get(nib, off, n)
            if signed and v >= 1 << (4 * n - 1):
                v -= 1 << (4 * n)
            setattr(img, name, v // scale if scale != 1 else v)
        return img

    def _decoded(self, name: str) -> int:
        _, off, n, signed, scale = next(f for f in _EEPROM_LAYOUT if f[0] == name)
        v = _get(self.nibbles, off, n)
        if signed and v >= 1 << (4 * n - 1):
            v -= 1 << (4 * n)
        return v // scale

    @property
    def header(self) -> int:
        return (self.nibbles[0] << 4) | self.nibbles[1]

    @property
    def header_ok(self) -> bool:
        return self.header == EEPROM_HEADER

    @property
    def reverse(self) -> bool:
        return bool(self.flags & FLAG_REVERSE)

    @property
    def baudrate(self) -> int | None:
        """The baud rate the code selects (low nibble; the high one may be a type code)."""
        return {v: k for k, v in EEPROM_BAUD_CODES.items()}.get(self.baud_code & 0x0F)

    def to_nibbles(self) -> list[int]:
        """The image with the changed named fields written in (range-checked).

        Fields left as decoded keep their raw nibbles (an odd stored stretch
        stays odd).
        """
        nib = list(self.nibbles)
        for name, off, n, signed, scale in _EEPROM_LAYOUT:
            if getattr(self, name) == self._decoded(name):
                continue
            v = getattr(self, name) * scale
            lo, hi = (-(1 << (4 * n - 1)), (1 << (4 * n - 1)) - 1) if signed else (0, (1 << 4 * n) - 1)
            if not isinstance(v, int) or not lo <= v <= hi:
                raise ServoValueError(f"EEPROM field {name} = {getattr(self, name)!r} does not fit "
                                      f"{n} nibbles" + (" (stored x2)" if scale == 2 else ""))
            _put(nib, off, n, v & ((1 << 4 * n) - 1))
        return nib

    def as_dict(self) -> dict:
        d = {name: getattr(self, name) for name in self.FIELDS}
        d["header"] = self.header
        d["nibbles"] = list(self.nibbles)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EepromImage":
        """From :meth:`as_dict` output; the named fields override the raw nibbles."""
        img = cls.from_nibbles(d["nibbles"])
        known = {f.name for f in fields(cls)}
        for k, v in d.items():
            if k in ("nibbles", "header"):
                continue
            if k not in known:
                raise ServoValueError(f"unknown EEPROM field {k!r}; valid are {list(cls.FIELDS)}")
            setattr(img, k, v)
        img.nibbles = img.to_nibbles()
        return img


def encode_eeprom_read(servo_id: int) -> bytes:
    """EEPROM read ``[0xA0|ID] 00``."""
    check_id(servo_id)
    return bytes((CMD_READ | servo_id, SC_EEPROM))


def decode_eeprom_read_reply(servo_id: int, reply: bytes) -> EepromImage:
    """``[0x20|ID] 00 [64 nibbles]`` -> EepromImage (header checked)."""
    if (len(reply) != REPLY_LEN_EEPROM_READ or reply[0] != (0x20 | servo_id)
            or reply[1] != SC_EEPROM or any(b > 0x0F for b in reply[2:])):
        _fail(servo_id, "EEPROM read", reply)
    img = EepromImage.from_nibbles(list(reply[2:]))
    if not img.header_ok:
        raise ServoProtocolError(f"servo {servo_id}: EEPROM header is 0x{img.header:02X}, not "
                                 f"0x5A; the image is not trustworthy, do not write it back")
    return img


def encode_eeprom_write(servo_id: int, image: EepromImage) -> bytes:
    """EEPROM write ``[0xC0|ID] 00 [64 nibbles]``; refuses an image without the 0x5A header."""
    check_id(servo_id)
    nib = image.to_nibbles()
    if ((nib[0] << 4) | nib[1]) != EEPROM_HEADER:
        raise ServoValueError(f"servo {servo_id}: EEPROM image header is not 0x5A; read the "
                              f"EEPROM first and change only the fields you need")
    return bytes((CMD_WRITE | servo_id, SC_EEPROM, *nib))


def decode_eeprom_write_reply(servo_id: int, reply: bytes) -> None:
    """``[0x40|ID] 00``."""
    if len(reply) != REPLY_LEN_EEPROM_WRITE or reply[0] != (0x40 | servo_id) or reply[1] != 0:
        _fail(servo_id, "EEPROM write", reply)


# --------------------------------------------------------------------------
# framing (for the emulator, and for sizing reads)

def command_length(first: int, second: int | None = None) -> int | None:
    """Total length of the command starting with CMD byte ``first``.

    ``second`` (the SC byte) is needed for parameter writes. Returns None
    when it is not yet known.
    """
    kind = first & 0xE0
    if kind == CMD_POSITION:
        return 3
    if kind == CMD_READ:
        return 2
    if kind == CMD_ID:
        return 4
    if kind == CMD_WRITE:
        if second is None:
            return None
        return 2 + EEPROM_NIBBLES if second == SC_EEPROM else 3
    return None  # a data byte, not a command


def reply_length(cmd: bytes) -> int:
    """Reply bytes (after the echo) a servo sends to the command ``cmd``."""
    kind = cmd[0] & 0xE0
    if kind == CMD_POSITION:
        return REPLY_LEN_POSITION
    if kind == CMD_ID:
        return REPLY_LEN_ID
    if kind == CMD_READ:
        return {SC_EEPROM: REPLY_LEN_EEPROM_READ, SC_TCH: REPLY_LEN_TCH}.get(cmd[1], REPLY_LEN_PARAM)
    if kind == CMD_WRITE:
        return REPLY_LEN_EEPROM_WRITE if cmd[1] == SC_EEPROM else REPLY_LEN_PARAM
    raise ServoValueError(f"0x{cmd[0]:02X} is not an ICS command byte (bit 7 must be set)")


# --------------------------------------------------------------------------
# joint angle <-> counts

@dataclass
class JointMap:
    """Maps one joint's servo angle [rad] to position counts and back.

    ``position_ics = neutral_ics + sign * (angle - neutral_angle_rad) * COUNTS_PER_RAD``,
    clamped to the servo's EEPROM limits ``[lower_limit_ics, upper_limit_ics]``.
    """
    neutral_ics: int = POSITION_NEUTRAL_ICS
    # +1 or -1: which way counts grow as the joint angle grows.
    sign: int = 1
    # The joint's servo angle when the servo sits at neutral_ics [rad].
    neutral_angle_rad: float = 0.0
    lower_limit_ics: int = POSITION_MIN_ICS
    upper_limit_ics: int = POSITION_MAX_ICS

    def __post_init__(self):
        if self.sign not in (1, -1):
            raise ServoValueError(f"JointMap.sign must be +1 or -1, got {self.sign!r}")
        if not (POSITION_MIN_ICS <= self.lower_limit_ics < self.upper_limit_ics <= POSITION_MAX_ICS):
            raise ServoValueError(
                f"JointMap limits [{self.lower_limit_ics}, {self.upper_limit_ics}] must satisfy "
                f"{POSITION_MIN_ICS} <= lower < upper <= {POSITION_MAX_ICS}")
        self._k = self.sign * COUNTS_PER_RAD

    def to_ics_unclamped(self, angle_rad: float) -> int:
        return int(round(self.neutral_ics + self._k * (angle_rad - self.neutral_angle_rad)))

    def to_ics(self, angle_rad: float) -> int:
        """Angle [rad] -> counts, clamped to the EEPROM limits. NaN raises ServoValueError."""
        if not math.isfinite(angle_rad):
            raise ServoValueError(f"joint angle {angle_rad!r} is not finite")
        c = self.to_ics_unclamped(angle_rad)
        return min(max(c, self.lower_limit_ics), self.upper_limit_ics)

    def to_rad(self, position_ics: int) -> float:
        """Counts -> angle [rad] (not clamped: the measured TCH may lie outside the limits)."""
        return self.neutral_angle_rad + (position_ics - self.neutral_ics) / self._k

    def ics_range(self, lower_rad: float, upper_rad: float) -> tuple[int, int]:
        """The counts range of a joint-angle range, intersected with the EEPROM limits."""
        a, b = self.to_ics_unclamped(lower_rad), self.to_ics_unclamped(upper_rad)
        lo, hi = min(a, b), max(a, b)
        return max(lo, self.lower_limit_ics), min(hi, self.upper_limit_ics)
