import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.vehicle.errors import ParamError
from agent.vehicle.params import decode_value, encode_value

INT32, UINT8, INT16, REAL32 = 6, 1, 4, 9


def test_bytewise_int32_puts_the_bits_in_the_float():
    raw = encode_value(7, INT32, bytewise=True)
    assert struct.pack("<f", raw) == struct.pack("<i", 7)
    assert decode_value(raw, INT32, bytewise=True) == 7


def test_c_cast_keeps_the_number():
    assert encode_value(7, INT32, bytewise=False) == 7.0
    assert decode_value(7.0, INT32, bytewise=False) == 7


# Bytewise, -1 .. -2**23+1 and 0x7F800001 up are NaN floats. Quiet NaNs keep their bits
# through a C double (so -1, PX4's usual "disabled", works); signalling NaNs (-4194305 ..
# -8388607 and 0x7F800001 .. 0x7FBFFFFF) come back quieted, in pymavlink too. No PX4
# parameter takes such values.
@settings(derandomize=True)
@given(st.integers(min_value=-(2**22), max_value=0x7F7FFFFF), st.booleans())
def test_int32_round_trips_in_both_encodings(value, bytewise):
    raw = encode_value(value, INT32, bytewise)
    if not bytewise and abs(value) > 2**24:
        return  # a float cannot hold every int32; ArduPilot has no such parameters
    assert decode_value(struct.unpack("<f", struct.pack("<f", raw))[0], INT32, bytewise) == value


@settings(derandomize=True)
@given(st.integers(min_value=-(2**15), max_value=2**15 - 1))
def test_int16_round_trips_bytewise(value):
    raw = encode_value(value, INT16, True)
    assert decode_value(raw, INT16, True) == value


def test_floats_are_never_reinterpreted():
    assert decode_value(2.5, REAL32, bytewise=True) == 2.5
    assert encode_value(2.5, REAL32, bytewise=True) == 2.5


def test_integers_out_of_range_or_not_finite_are_refused():
    with pytest.raises(ParamError):
        encode_value(300, UINT8, bytewise=False)
    with pytest.raises(ParamError):
        encode_value(float("nan"), INT32, bytewise=True)
