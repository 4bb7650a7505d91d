"""The 3-Space 2.x codec: byte-exact commands, framing, resynchronisation, ASCII."""

import struct

import numpy as np
import pytest

from gaitcast.errors import ProtocolError
from gaitcast.protocol import threespace as ts

# reference/threespace-protocol.md section 6, "Example frames (computed, 2.x wired)".
REFERENCE_FRAMES = [
    (("get_tared_orientation_quaternion",), False, "F7 00 00"),
    (("set_stream_slots", 0x00, 0x26, 0x27, 255, 255, 255, 255, 255), False, "F7 50 00 26 27 FF FF FF FF FF 98"),
    (("set_stream_timing", 10000, 0xFFFFFFFF, 0), False, "F7 52 00 00 27 10 FF FF FF FF 00 00 00 00 85"),
    (("set_response_header", 0x4F), False, "F7 DD 00 00 00 4F 2C"),
    (("start_streaming",), True, "F9 55 55"),
    (("stop_streaming",), False, "F7 56 56"),
    (("update_timestamp", 0), False, "F7 5F 00 00 00 00 5F"),
]


@pytest.mark.parametrize("args, header, expected", REFERENCE_FRAMES)
def test_reference_command_frames_byte_for_byte(args, header, expected):
    assert ts.build_command(*args, header=header) == bytes.fromhex(expected)


def test_identity_quaternion_result_is_xyzw():
    assert struct.unpack(">4f", bytes.fromhex("00000000 00000000 00000000 3F800000")) == (0.0, 0.0, 0.0, 1.0)


def test_manual_worked_example_header_0x42():
    # Manual 4.4.1: bitfield 0x42 (timestamp | length), reply to raw accelerometer.
    reply = bytes.fromhex("17391593 0C C4860000 C5540000 467CC000")
    layout = ts.HeaderLayout(0x42)
    assert layout.size == 5
    h = layout.unpack(reply)
    assert h == {"timestamp": 389617043, "length": 12}
    assert struct.unpack_from(">3f", reply, 5) == (-1072.0, -3392.0, 16176.0)


def test_driver_header_layout():
    layout = ts.HeaderLayout(ts.DRIVER_HEADER)
    assert [n for n, _ in layout.fields] == ["success", "timestamp", "echo", "checksum", "length"]
    assert layout.size == 8


def test_bad_parameters_and_unknown_commands():
    with pytest.raises(ProtocolError, match="set_stream_timing: bad parameters"):
        ts.build_command("set_stream_timing", 1, 2)
    with pytest.raises(ProtocolError, match="unknown 3-Space command"):
        ts.build_command("fly")
    with pytest.raises(ProtocolError, match="lacks echo"):
        ts.ResponseParser(0x43)


def packet(timestamp: int, values=None, echo=ts.STREAM_ECHO, success=0) -> bytes:
    values = values if values is not None else tuple(float(i + timestamp % 7) for i in range(10))
    data = struct.pack(">10f", *values)
    head = ts.HeaderLayout(ts.DRIVER_HEADER).pack(success=success, timestamp=timestamp, echo=echo, checksum=ts.checksum(data), length=len(data))
    return head + data


STREAM = b"".join(packet(5000 * i) for i in range(6))
SIZE = len(packet(0))


def stream_parser() -> ts.ResponseParser:
    return ts.ResponseParser(ts.DRIVER_HEADER, stream_size=40)


def test_split_reads_at_every_byte_boundary():
    for cut in range(1, len(STREAM)):
        p = stream_parser()
        got = p.feed(STREAM[:cut]) + p.feed(STREAM[cut:])
        assert [r.timestamp for r in got] == [5000 * i for i in range(6)], cut
        assert p.corrupt_bytes == 0
    p = stream_parser()
    got = [r for b in STREAM for r in p.feed(bytes([b]))]
    assert len(got) == 6 and p.pending() == 0


@pytest.mark.parametrize("offset", range(SIZE))
def test_one_corrupted_byte_loses_at_most_that_packet(offset):
    bad = bytearray(STREAM)
    position = 2 * SIZE + offset  # in the third packet
    bad[position] ^= 0x5A
    p = stream_parser()
    got = p.feed(bytes(bad))
    stamps = [r.timestamp for r in got]
    if 1 <= offset <= 4:
        # The header is not checksummed: a timestamp byte goes through (the driver's
        # timeline catches large jumps).
        assert len(got) == 6 and stamps[2] != 10000
    else:
        assert stamps == [0, 5000, 15000, 20000, 25000], offset
        assert p.resyncs == 1 and p.corrupt_bytes > 0


@pytest.mark.parametrize("offset", range(SIZE))
def test_a_dropped_byte_resynchronises_within_two_packets(offset):
    bad = bytearray(STREAM)
    del bad[2 * SIZE + offset]
    got = stream_parser().feed(bytes(bad))
    stamps = [r.timestamp for r in got]
    assert stamps[:2] == [0, 5000] and stamps[-2:] == [20000, 25000], offset
    assert len(got) >= 4


def test_garbage_before_and_between_packets():
    rng = np.random.default_rng(3)
    garbage = rng.integers(0, 256, 300, dtype=np.uint8).tobytes()
    p = stream_parser()
    got = p.feed(garbage + STREAM[: 3 * SIZE] + garbage[:50] + STREAM[3 * SIZE :])
    assert [r.timestamp for r in got] == [5000 * i for i in range(6)]
    assert p.corrupt_bytes == 350 and p.resyncs == 2


def test_replies_are_framed_only_when_expected():
    p = ts.ResponseParser(ts.DRIVER_HEADER)
    serial = struct.pack(">I", 0x1234ABCD)
    head = ts.HeaderLayout(ts.DRIVER_HEADER).pack(success=0, timestamp=1, echo=0xED, checksum=ts.checksum(serial), length=4)
    assert p.feed(head + serial) == []  # nobody asked: not believed
    p = ts.ResponseParser(ts.DRIVER_HEADER)
    p.expect(0xED)
    (r,) = p.feed(head + serial)
    assert r.echo == 0xED and r.success and r.data == serial
    failure = ts.HeaderLayout(ts.DRIVER_HEADER).pack(success=1, timestamp=1, echo=0x50, checksum=0, length=0)
    p.expect(0x50)
    (r,) = p.feed(failure)
    assert not r.success and r.data == b""


def test_stream_data_unpacks_in_slot_order():
    values = tuple(float(v) for v in range(10))
    assert ts.parse_stream_data(struct.pack(">10f", *values), ts.DRIVER_SLOTS) == values
    with pytest.raises(ProtocolError, match="cannot stream"):
        ts.slots_result_format((0x50,))


def test_ascii_commands():
    c = ts.parse_ascii_command(b":82,5000,4294967295,0\n")
    assert c.command.name == "set_stream_timing" and c.params == (5000, 4294967295, 0) and not c.header
    c = ts.parse_ascii_command(";39\r\n")
    assert c.command.id == 0x27 and c.header
    assert ts.parse_ascii_command(":3\b38\n").command.id == 38  # backspace edits the line
    assert ts.parse_ascii_command(":97,0,0,0,1\n").params == (0.0, 0.0, 0.0, 1.0)
    for bad, why in ((":97\n", "takes 4 parameters"), ("x38\n", "must start with"), (":abc\n", "not a number"), (":80,1,2\n", "takes 8")):
        with pytest.raises(ProtocolError, match=why):
            ts.parse_ascii_command(bad)


def test_ascii_values_round_trip():
    line = ts.format_ascii_values((-0.07354, 1.0, 0.5))
    assert line == b"-0.07354,1.00000,0.50000\r\n"
    assert ts.parse_ascii_values(line, "3f") == pytest.approx((-0.07354, 1.0, 0.5))
    assert ts.parse_ascii_values(b"0\r\n", "B") == (0,)
    with pytest.raises(ProtocolError, match="expected 3"):
        ts.parse_ascii_values(b"1,2\r\n", "3f")
