"""The pure codec: known bytes, round trips, and property tests on arbitrary and garbled streams."""

import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from robotd.drivers.mcu import protocol
from robotd.drivers.mcu.protocol import (
    MAX_ENCODED_BYTES,
    Decoder,
    EmergencyStop,
    EncoderReport,
    Heartbeat,
    HostHello,
    McuHello,
    Status,
    VelocityCommand,
    cobs_decode,
    cobs_encode,
    crc16,
    encode,
    encode_payload,
)
from robotd.tools.bench.codec import fuzz_decoder

# Every property test runs with deadline=None: the machine is shared and speed is not what they test.
U8, U16, U32 = (st.integers(0, 2**b - 1) for b in (8, 16, 32))
F32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
MESSAGES = st.one_of(
    st.builds(HostHello, U8, U8, U16),
    st.builds(McuHello, U8, U8, U8, U8, U8, U16, U32, boot_id=st.none(), reset_cause=st.none()),   # 1.0
    st.builds(McuHello, U8, U8, U8, U8, U8, U16, U32, U32, U16),                                   # 1.1
    st.builds(EncoderReport, U16, U32, U32, U32),
    st.builds(VelocityCommand, U16, F32, F32),
    st.builds(Heartbeat, U16),
    st.builds(EmergencyStop, st.integers(0, 1)),
    st.builds(Status, U32, U16, U16, U16),
)


def _crc16_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE straight from its definition, one bit at a time."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021 if crc & 0x8000 else crc << 1) & 0xFFFF
    return crc


def test_crc_is_ccitt_false_with_its_check_value():
    assert crc16(b"123456789") == _crc16_bitwise(b"123456789") == 0x29B1


@settings(deadline=None)
@given(st.binary(max_size=100))
def test_crc_matches_the_bitwise_definition(data):
    assert crc16(data) == _crc16_bitwise(data)


# The worked examples of docs/mcu-protocol.md, byte for byte.
WORKED_EXAMPLES = [
    (HostHello(1, 1, 250), "00 05 01 01 01 fa 03 06 d3 00"),
    (McuHello(1, 1, 1, 0, 0, 250, 5000, 0x12345678, protocol.FLAG_RESET_POWER_ON),
     "00 05 02 01 01 01 01 02 fa 03 88 13 01 06 78 56 34 12 04 03 d7 f2 00"),
    (McuHello(1, 1, 1, 0, 0, 250, 5000), "00 05 02 01 01 01 01 02 fa 03 88 13 01 03 8b 4a 00"),
    (HostHello(1, 0, 250), "00 03 01 01 02 fa 03 31 e3 00"),
    (McuHello(1, 0, 1, 0, 0, 250, 5000), "00 03 02 01 02 01 01 02 fa 03 88 13 01 03 e4 0f 00"),
    (EncoderReport(1, 1_000_000, 4096, 0xFFFFFFFE), "00 03 10 01 04 40 42 0f 01 02 10 01 07 fe ff ff ff cc bf 00"),
    (VelocityCommand(7, 0.25, -0.5), "00 03 20 07 01 01 03 80 3e 01 01 04 bf 23 dd 00"),
    (Heartbeat(3), "00 03 21 03 03 28 39 00"),
    (EmergencyStop(1), "00 05 22 01 6d aa 00"),
    (Status(1_000_000, protocol.FLAG_MOTOR_TIMEOUT | protocol.FLAG_RESET_POWER_ON, 7, 3),
     "00 05 30 40 42 0f 02 05 02 07 02 03 03 5e 51 00"),
]


@pytest.mark.parametrize("message, frame_hex", WORKED_EXAMPLES)
def test_worked_examples_of_the_protocol_doc(message, frame_hex):
    frame = bytes.fromhex(frame_hex)
    assert encode(message) == frame
    assert Decoder().feed(frame) == [message]
    payload = cobs_decode(frame[1:-1])
    assert payload[-2:] == _crc16_bitwise(payload[:-2]).to_bytes(2, "big")


@pytest.mark.parametrize("data", [b"", b"\x00", b"\x00\x00", b"a\x00b", bytes(range(1, 255)),
                                  bytes(range(1, 256)), b"\x01" * 254 + b"\x00", bytes(300)])
def test_cobs_round_trip_on_edge_cases(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize("encoded", [b"\x00", b"\x03\x01", b"\xff\x01", b"\x02\x01\x05\x01"])
def test_cobs_rejects_zeros_and_codes_past_the_end(encoded):
    assert cobs_decode(encoded) is None


@settings(deadline=None)
@given(st.binary(max_size=600))
def test_cobs_round_trip(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded and len(encoded) <= len(data) + 1 + len(data) // 254
    assert cobs_decode(encoded) == data


@settings(deadline=None)
@given(MESSAGES)
def test_every_message_round_trips(message):
    decoder = Decoder()
    assert decoder.feed(encode(message)) == [message]
    assert decoder.frames == 1 and not any(decoder.errors.values())


def test_encode_names_the_message_when_a_field_is_out_of_range():
    with pytest.raises(ValueError, match="EncoderReport"):
        encode(EncoderReport(70000, 0, 0, 0))
    with pytest.raises(ValueError, match="not a protocol message"):
        encode((1, 2))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2000), st.lists(st.integers(1, 97), max_size=30))
def test_any_byte_stream_never_crashes_and_the_buffer_stays_bounded(data, chunk_sizes):
    decoder = Decoder()
    position = 0
    for size in chunk_sizes + [len(data)]:
        decoder.feed(data[position:position + size])
        position += size
        assert len(decoder._pending) <= MAX_ENCODED_BYTES


@settings(max_examples=50, deadline=None)
@given(st.lists(MESSAGES, min_size=1, max_size=8))
def test_a_valid_stream_split_at_every_offset_decodes_identically(messages):
    stream = b"".join(encode(m) for m in messages)
    for offset in range(len(stream) + 1):
        decoder = Decoder()
        assert decoder.feed(stream[:offset]) + decoder.feed(stream[offset:]) == messages
        assert not any(decoder.errors.values())


@settings(deadline=None)
@given(st.lists(st.tuples(st.binary(max_size=80), MESSAGES), min_size=1, max_size=6), st.binary(max_size=80))
def test_valid_frames_surrounded_by_garbage_all_come_out(pieces, tail):
    stream = b"".join(garbage + encode(message) for garbage, message in pieces) + tail
    decoded = Decoder().feed(stream)
    # Garbage may by chance hold a valid frame; the real messages must all come out, in order.
    remaining = iter(decoded)
    assert all(any(got == message for got in remaining) for _, message in pieces)


def _payload(frame: bytes) -> bytes:
    return cobs_decode(frame.strip(b"\x00"))


def test_bad_crc_is_counted_and_the_next_frame_survives():
    good = EncoderReport(1, 2, 3, 4)
    payload = bytearray(_payload(encode(good)))
    payload[3] ^= 0x01
    decoder = Decoder()
    assert decoder.feed(protocol.frame(bytes(payload)) + encode(good)) == [good]
    assert decoder.errors["crc"] == 1


def test_truncated_frame_is_a_crc_error_and_does_not_eat_the_next():
    good = Heartbeat(7)
    torn = encode(EncoderReport(1, 2, 3, 4))[:9]
    decoder = Decoder()
    assert decoder.feed(torn + encode(good)) == [good]
    assert decoder.errors["crc"] + decoder.errors["framing"] == 1


def test_oversize_frame_is_discarded_up_to_the_next_delimiter_across_feeds():
    good = Heartbeat(9)
    decoder = Decoder()
    assert decoder.feed(b"\x00" + b"\x01" * 100) == []
    assert decoder.errors["oversize"] == 1
    assert decoder.feed(b"\x07" * 500) == []          # still inside the same oversize frame
    assert decoder.feed(b"\x07\x00" + encode(good)) == [good]
    assert decoder.errors["oversize"] == 1 and len(decoder._pending) == 0


def test_unknown_type_and_wrong_length_are_counted_by_kind():
    decoder = Decoder()
    out = decoder.feed(encode_payload(0x7E, b"\x01\x02") + encode_payload(0x10, b"\x01\x02\x03")
                       + encode(Heartbeat(1)))
    assert out == [Heartbeat(1)]
    assert decoder.errors["unknown_type"] == 1 and decoder.errors["length"] == 1
    assert "0x7e" in decoder.last_errors["unknown_type"]
    assert "EncoderReport" in decoder.last_errors["length"]


def test_framing_error_for_bad_cobs_code():
    decoder = Decoder()
    assert decoder.feed(b"\x00\x09\x01\x02\x00") == []          # code points past the frame end
    assert decoder.feed(b"\x00\x02\x01\x00") == []               # valid COBS but too short for type+CRC
    assert decoder.errors["framing"] == 2


def test_velocity_command_carries_float32_metres_per_second():
    frame = encode(VelocityCommand(5, 0.25, -0.5))
    payload = _payload(frame)
    assert payload[0] == 0x20
    assert struct.unpack("<Hff", payload[1:11]) == (5, 0.25, -0.5)


def test_mcu_hello_layouts_of_both_minors_decode_and_others_are_length_errors():
    decoder = Decoder()
    old = McuHello(1, 0, 2, 3, 4, 250, 5000)
    new = McuHello(1, 1, 2, 3, 4, 250, 5000, 0xDEADBEEF, protocol.FLAG_RESET_WATCHDOG)
    assert decoder.feed(encode(old) + encode(new)) == [old, new]
    assert decoder.feed(encode_payload(0x02, bytes(13))) == []
    assert decoder.errors["length"] == 1 and "expected 17" in decoder.last_errors["length"]
    with pytest.raises(ValueError, match="McuHello"):
        encode(McuHello(1, 1, 2, 3, 4, 250, 5000, boot_id=7))      # a boot id needs its reset cause


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fuzzed_streams_never_raise_stay_bounded_and_give_every_intact_frame(seed):
    # The benchmark runs the same generator over a million inputs (python -m robotd.tools.bench.codec --fuzz).
    result = fuzz_decoder(1500, seed, batch=500)
    assert result["inputs"] == 1500 and result["intact_frames"] > 400
    assert result["decoded"] >= result["intact_frames"]
    assert result["max_pending_bytes"] <= MAX_ENCODED_BYTES
    assert all(result[f"error_{kind}"] > 0 for kind in ("crc", "framing", "oversize", "unknown_type"))
