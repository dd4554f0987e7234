"""ics.protocol against every worked example of ics-protocol.md, byte for byte."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from shunjun_drake.errors import ServoEchoError, ServoProtocolError, ServoValueError
from shunjun_drake.ics import protocol as P

H = bytes.fromhex


# -- section 4: position / free ------------------------------------------------

def test_position_example_id2_8000():
    assert P.encode_position(2, 8000) == H("82 3E 40")
    assert P.decode_position_reply(2, H("02 3E 3E")) == 7998


@pytest.mark.parametrize("pos, wire", [(7500, "3A 4C"), (3500, "1B 2C"), (11500, "59 6C")])
def test_position_reference_encodings(pos, wire):
    assert P.encode_position(0, pos)[1:] == H(wire)


def test_free_example():
    assert P.encode_free(2) == H("82 00 00")
    assert P.decode_position_reply(2, H("02 3F 3B")) == 8123


def test_position_0x0d_passes_unchanged():
    # low 7 bits == 13: the value kondo-ics's ICRNL mistake corrupts
    assert P.encode_position(1, 62 * 128 + 13) == bytes((0x81, 62, 0x0D))


@pytest.mark.parametrize("bad", [3499, 11501, 0, -1, 7500.0, True])
def test_position_out_of_range_refused(bad):
    with pytest.raises(ServoValueError, match="servo 3"):
        P.encode_position(3, bad)


def test_bad_id_refused():
    with pytest.raises(ServoValueError, match="0..31"):
        P.encode_position(32, 7500)


def test_position_reply_validation():
    with pytest.raises(ServoProtocolError, match="servo 2"):
        P.decode_position_reply(2, H("03 3E 3E"))  # another ID
    with pytest.raises(ServoProtocolError):
        P.decode_position_reply(2, H("82 3E 3E"))  # bit 7 kept (only ID 0 @115200)
    with pytest.raises(ServoProtocolError):
        P.decode_position_reply(2, H("02 3E"))  # short
    with pytest.raises(ServoProtocolError):
        P.decode_position_reply(2, H("02 BE 3E"))  # data byte with bit 7


def test_id0_at_115200_quirk():
    assert P.decode_position_reply(0, H("80 3A 4C"), baudrate=115200) == 7500
    assert P.decode_position_reply(0, H("80 3A 4C")) == 7500
    with pytest.raises(ServoProtocolError):
        P.decode_position_reply(0, H("80 3A 4C"), baudrate=1250000)


def test_split_echo():
    assert P.split_echo(H("82 3E 40"), H("82 3E 40 02 3E 3E"), 3) == H("02 3E 3E")
    with pytest.raises(ServoEchoError, match="servo 2"):
        P.split_echo(H("82 3E 40"), H("82 3E 41 02 3E 3E"), 3, servo_id=2)  # last byte differs
    with pytest.raises(ServoEchoError):
        P.split_echo(H("82 0D 40"), H("82 0A 40 02 3E 3E"), 3)  # the ICRNL mangling
    with pytest.raises(ServoProtocolError, match="expected 3 echo"):
        P.split_echo(H("82 3E 40"), H("82 3E 40"), 3)  # echo only: no servo answered


@settings(max_examples=200, deadline=None)
@given(rx=st.binary(max_size=10))
def test_split_echo_raises_only_protocol_errors(rx):
    try:
        P.split_echo(H("82 3E 40"), rx, 3)
    except ServoProtocolError:
        pass


# -- section 5/6: parameters ---------------------------------------------------

@pytest.mark.parametrize("name, tx, reply, value", [
    ("stretch", "A4 01", "24 01 3C", 60),
    ("speed", "A4 02", "24 02 7F", 127),
    ("current", "A4 03", "24 03 45", 0x45),
    ("temperature", "A4 04", "24 04 57", 87),
])
def test_parameter_read_examples(name, tx, reply, value):
    assert P.encode_read(4, name) == H(tx)
    assert P.decode_read_reply(4, name, H(reply)) == value


def test_current_and_temperature_conversions():
    amps, reverse = P.current_a(0x45)
    assert reverse and amps == pytest.approx(0.5)
    assert P.temperature_c(87) == pytest.approx(60.0)
    assert P.temperature_c(30) == pytest.approx(100.0)
    assert P.temperature_c(60) == pytest.approx(80.0)


@pytest.mark.parametrize("name, value, tx", [
    ("stretch", 80, "C4 01 50"), ("speed", 100, "C4 02 64"),
    ("current", 30, "C4 03 1E"), ("temperature", 80, "C4 04 50"),
])
def test_parameter_write_examples(name, value, tx):
    assert P.encode_write(4, name, value) == H(tx)
    P.decode_write_reply(4, name, value, H("44" + tx[2:]))
    with pytest.raises(ServoProtocolError):
        P.decode_write_reply(4, name, value, H("44" + tx[2:8] + "01"))


@pytest.mark.parametrize("name, value", [("current", 64), ("current", 0), ("stretch", 128),
                                         ("speed", 0), ("temperature", 128)])
def test_parameter_write_ranges(name, value):
    with pytest.raises(ServoValueError, match=f"servo 4: {name}"):
        P.encode_write(4, name, value)


def test_read_reply_wrong_sc():
    with pytest.raises(ServoProtocolError):
        P.decode_read_reply(4, "speed", H("24 01 3C"))


# -- section 7: ID -------------------------------------------------------------

def test_id_examples():
    assert P.encode_id_read() == H("FF 00 00 00")
    assert P.decode_id_reply(H("E4")) == 4
    assert P.encode_id_write(7) == H("E7 01 01 01")
    assert P.decode_id_reply(H("E7"), 7) == 7
    with pytest.raises(ServoProtocolError):
        P.decode_id_reply(H("67"))  # the ID reply keeps bit 7
    with pytest.raises(ServoProtocolError):
        P.decode_id_reply(H("E6"), 7)


# -- section 10: ICS 3.6 position read -------------------------------------------

def test_tch_read_example():
    assert P.encode_read_position(4) == H("A4 05")
    assert P.decode_read_position_reply(4, H("24 05 3A 4C")) == 7500


# -- section 8: lengths ------------------------------------------------------------

@pytest.mark.parametrize("cmd, n", [("82 3E 40", 3), ("A4 01", 3), ("A4 05", 4), ("A4 00", 66),
                                    ("C4 01 50", 3), ("C4 00", 2), ("FF 00 00 00", 1)])
def test_reply_lengths(cmd, n):
    assert P.reply_length(H(cmd)) == n


def test_command_lengths():
    assert P.command_length(0x82) == 3
    assert P.command_length(0xA4) == 2
    assert P.command_length(0xC4) is None
    assert P.command_length(0xC4, 0) == 66
    assert P.command_length(0xC4, 1) == 3
    assert P.command_length(0xE7) == 4
    assert P.command_length(0x12) is None


# -- section 9: EEPROM -------------------------------------------------------------

def _image():
    nib = [0] * 64
    nib[0:2] = [5, 0xA]
    nib[2:4] = [7, 8]          # stretch 2 x 60 = 120 = 0x78
    nib[4:6] = [7, 0xF]        # speed 127
    nib[14:16] = [0, 9]        # flags: PWMINH | reverse
    nib[16:20] = [2, 0xC, 0xE, 0xC]  # upper 11500 = 0x2CEC
    nib[20:24] = [0, 0xD, 0xA, 0xC]  # lower 3500 = 0x0DAC
    nib[26:28] = [0, 0xA]      # 115200
    nib[33] = 7                # reserved, must survive
    nib[52:54] = [0xF, 0xE]    # user offset -2
    nib[56:58] = [0, 4]        # ID 4
    nib[58:64] = [7, 8, 7, 8, 7, 8]
    return nib


def test_eeprom_fields_decode():
    img = P.decode_eeprom_read_reply(4, bytes([0x24, 0x00] + _image()))
    assert img.header_ok
    assert (img.stretch, img.speed, img.flags, img.reverse) == (60, 127, 9, True)
    assert (img.upper_limit_ics, img.lower_limit_ics) == (11500, 3500)
    assert img.baudrate == 115200 and img.user_offset == -2 and img.id == 4
    assert (img.stretch1, img.stretch2, img.stretch3) == (60, 60, 60)
    assert img.to_nibbles() == _image()


def test_eeprom_edit_roundtrip_and_write_frame():
    img = P.EepromImage.from_nibbles(_image())
    img.stretch = 80
    img.lower_limit_ics = 4000
    tx = P.encode_eeprom_write(4, img)
    assert tx[:2] == H("C4 00") and len(tx) == 66
    assert list(tx[4:6]) == [0xA, 0x0]          # 160 = 2 x 80
    assert list(tx[22:26]) == [0x0, 0xF, 0xA, 0x0]  # 4000 = 0x0FA0
    assert tx[2 + 33] == 7                       # reserved kept
    back = P.EepromImage.from_nibbles(list(tx[2:]))
    assert back.stretch == 80 and back.lower_limit_ics == 4000
    P.decode_eeprom_write_reply(4, H("44 00"))
    d = back.as_dict()
    assert P.EepromImage.from_dict(d).nibbles == list(tx[2:])


def test_eeprom_header_checked():
    nib = _image()
    nib[1] = 0xB
    with pytest.raises(ServoProtocolError, match="header"):
        P.decode_eeprom_read_reply(4, bytes([0x24, 0] + nib))
    with pytest.raises(ServoValueError, match="0x5A"):
        P.encode_eeprom_write(4, P.EepromImage.from_nibbles(nib))


def test_eeprom_field_overflow_refused():
    img = P.EepromImage.from_nibbles(_image())
    img.stretch = 128  # stored x2 = 256 does not fit 8 bits
    with pytest.raises(ServoValueError, match="stretch"):
        img.to_nibbles()


# -- joint angle <-> counts --------------------------------------------------------

def test_joint_map_conversion():
    m = P.JointMap(neutral_ics=7500, sign=-1, neutral_angle_rad=0.1)
    assert m.to_ics(0.1) == 7500
    assert m.to_ics(0.1 + math.radians(135)) == 3500
    assert m.to_ics(0.1 - math.radians(135)) == 11500
    assert m.to_rad(7500 - 1697.65) == pytest.approx(1.1, abs=1e-4)
    assert P.COUNTS_PER_RAD == pytest.approx(1697.65, abs=0.01)


def test_joint_map_clamps_to_eeprom_limits():
    m = P.JointMap(lower_limit_ics=5000, upper_limit_ics=10000)
    assert m.to_ics(3.0) == 10000 and m.to_ics(-3.0) == 5000
    assert m.ics_range(-1.0, 1.0) == (5802, 9198)
    with pytest.raises(ServoValueError):
        m.to_ics(math.nan)


# -- robustness: arbitrary bytes only ever raise ServoProtocolError ------------------

_decoders = [
    lambda b: P.decode_position_reply(3, b),
    lambda b: P.decode_position_reply(0, b, 115200),
    lambda b: P.decode_read_reply(3, "stretch", b),
    lambda b: P.decode_write_reply(3, "speed", 10, b),
    lambda b: P.decode_read_position_reply(3, b),
    lambda b: P.decode_id_reply(b),
    lambda b: P.decode_id_reply(b, 5),
    lambda b: P.decode_eeprom_read_reply(3, b),
    lambda b: P.decode_eeprom_write_reply(3, b),
]


@settings(max_examples=300, deadline=None)
@given(data=st.one_of(st.binary(max_size=80),
                      st.binary(min_size=66, max_size=66),
                      st.binary(min_size=3, max_size=4)),
       which=st.integers(0, len(_decoders) - 1))
def test_decoders_raise_only_protocol_errors(data, which):
    try:
        _decoders[which](data)
    except ServoProtocolError:
        pass


@settings(max_examples=200, deadline=None)
@given(nib=st.lists(st.integers(0, 15), min_size=64, max_size=64))
def test_eeprom_image_roundtrips(nib):
    assert P.EepromImage.from_nibbles(nib).to_nibbles() == nib
