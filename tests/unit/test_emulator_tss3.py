"""The emulated firmware 3 sensor, byte by byte without any port: the settings
protocol (binary and ASCII), little-endian commands, the header, the probe."""

import struct

import numpy as np
import pytest

from gaitcast.daemon.emulator_tss3 import FIRMWARE_VERSION, EmulatedSensor3, axis_order_matrix
from gaitcast.errors import ProtocolError
from gaitcast.models.sensor.virtual_imu import GRAVITY
from gaitcast.protocol import tss3

NOW = 100.0


@pytest.fixture
def sensor(imu_source) -> EmulatedSensor3:
    return EmulatedSensor3(imu_source(), serial_number=0xCAFE0001, boot_time=NOW)


def read_request(keys: str) -> bytes:
    return bytes([tss3.READ_SETTINGS]) + keys.encode() + b"\0" + bytes([tss3.checksum(keys.encode())])


def write_request(**settings) -> bytes:
    body = b";".join(k.encode() + b"\0" + tss3.encode_value(EmulatedSensor3.KEYS[k], v) for k, v in settings.items()) + b"\0"
    return bytes([tss3.WRITE_SETTINGS]) + body + bytes([tss3.checksum(body)])


def parse_read_reply(sensor: EmulatedSensor3, reply: bytes) -> dict:
    """What the official API's parser does, written out (it must agree)."""
    assert struct.unpack_from("<I", reply)[0] == tss3.READ_ID
    pos, out, total = 4, {}, 0
    while True:
        end = reply.index(b"\0", pos)
        key = reply[pos:end].decode()
        total += sum(reply[pos:end])
        values, nxt = tss3.decode_value(sensor.KEYS[key], reply, end + 1)
        total += sum(reply[end + 1 : nxt])
        out[key] = values
        total += reply[nxt]
        if reply[nxt] == 0:
            assert reply[nxt + 1] == total % 256 and len(reply) == nxt + 2
            return out
        assert reply[nxt] == ord(";")
        pos = nxt + 1


def test_binary_settings_read_of_identity_and_lists(sensor):
    got = parse_read_reply(sensor, sensor.receive(read_request("version_firmware;serial_number;valid_accels;header"), NOW))
    assert got == {
        "version_firmware": (FIRMWARE_VERSION,),
        "serial_number": ((0x11 << 56) | 0xCAFE0001,),
        "valid_accels": ("0",),
        "header": (0,),
    }
    commands = parse_read_reply(sensor, sensor.receive(read_request("valid_commands"), NOW))["valid_commands"][0]
    assert {84, 85, 86, 6, 38, 39} <= {int(c) for c in commands.split(",")}


def test_unknown_keys_answer_key_error_and_bad_checksums_are_ignored(sensor):
    reply = sensor.receive(read_request("no_such_key"), NOW)
    assert reply[4:].startswith(tss3.KEY_ERROR.encode() + b"\0")
    bad = bytearray(read_request("header"))
    bad[-1] ^= 0xFF
    assert sensor.receive(bytes(bad), NOW) == b"" and sensor.ignored == 1
    assert parse_read_reply(sensor, sensor.receive(read_request("header"), NOW)) == {"header": (0,)}, "a good request after a bad one is served"


def test_binary_write_applies_in_order_and_reports_the_first_refusal(sensor):
    reply = sensor.receive(write_request(stream_slots="6,38,39", stream_hz=250.0, header_timestamp=1), NOW)
    assert reply == struct.pack("<I", tss3.WRITE_ID) + bytes([0, 3, 3])
    assert sensor.settings.slots[:4] == (6, 38, 39, 255) and sensor.settings.timing[0] == 4000
    assert sensor.settings.header_bits == 0x02
    reply = sensor.receive(write_request(header=0x2E, stream_slots="6,999", axis_order="-xyz"), NOW)
    assert reply[4:] == bytes([1, 1, 2]), "header taken, then the bad slot refused; the rest not applied"
    assert sensor.settings.header_bits == 0x2E and sensor.settings.axis_order == "xyz"
    # A request split across reads is answered once it is complete.
    request = write_request(axis_order="-xyz")
    assert sensor.receive(request[:5], NOW) == b""
    assert sensor.receive(request[5:], NOW)[4:] == bytes([0, 1, 1]) and sensor.settings.axis_order == "-xyz"


def test_ascii_settings_and_the_bootloader_probe(sensor):
    assert sensor.receive(b"!stream_hz=100;header=44\n", NOW) == b"0,2\r\n"
    assert sensor.receive(b"?stream_hz;header;bogus\n", NOW) == b"stream_hz=100.0;header=44;<KEY_ERROR>\r\n"
    assert sensor.receive(b"!header=44;bogus=1\n", NOW) == b"1,1\r\n"
    assert sensor.receive(tss3.PROBE, NOW) == b"<KEY_ERROR>\r\n", "firmware, not the bootloader"


def test_commands_are_little_endian_and_framed_by_the_header(sensor):
    assert sensor.receive(tss3.command_bytes(39, header=False), NOW) == struct.pack("<fff", *(np.diag([-1, 1, 1]) @ (sensor.source.accel[0] / GRAVITY)))
    sensor.receive(write_request(header=0x2E), NOW)
    reply = sensor.receive(tss3.command_bytes(94), NOW + 0.25)
    (stamp, echo, chk, length), data = struct.unpack_from("<IBBH", reply), reply[8:]
    assert (stamp, echo, length) == (250000, 94, 8) and struct.unpack("<Q", data)[0] == 250000 and chk == tss3.checksum(data)
    assert sensor.receive(bytes([tss3.START_HEADER, 0xDF, 0xDF]), NOW)[4:6] == bytes([0xDF, 0]), "unknown id: echoed, empty"
    assert sensor.receive(bytes([tss3.START_BARE, 0xDF, 0xDF]), NOW) == b"", "a 2.x probe gets no 2.x answer"


def test_stream_packets_echo_84_at_the_configured_rate(sensor):
    sensor.receive(write_request(header=0x2E, stream_slots="38,39", stream_hz=200.0), NOW)
    sensor.receive(tss3.command_bytes(85), NOW)
    out = sensor.stream(NOW + 0.0999)
    size = 8 + 24
    assert len(out) == 20 * size
    stamps = [struct.unpack_from("<IB", out, i * size) for i in range(20)]
    assert all(echo == tss3.STREAM_ECHO for _, echo in stamps)
    assert np.all(np.diff([s for s, _ in stamps]) == 5000)
    sensor.receive(tss3.command_bytes(86, header=False), NOW + 0.1)
    assert sensor.stream(NOW + 1.0) == b""


def test_axis_order_maps_the_left_handed_natural_frame():
    v = np.array([1.0, 2.0, 3.0])  # gaitcast frame: +X left
    assert np.allclose(axis_order_matrix("xyz") @ v, [-1, 2, 3])
    assert np.allclose(axis_order_matrix("-xyz") @ v, [1, 2, 3]), "gaitcast's setting gives back its own frame"
    assert np.allclose(axis_order_matrix("zx-y") @ v, [3, -1, -2])
    for bad in ("xy", "xxz", "--xyz", "xyz-", "abc"):
        with pytest.raises(ProtocolError):
            axis_order_matrix(bad)


def test_the_driver_asks_firmware_3_for_the_same_axes_as_2x():
    """tss3.axis_order turns a 2.x axis-directions byte into the axis_order string;
    the two emulators then map the source identically, for every valid byte."""
    from gaitcast.daemon.emulator import _axis_matrix

    assert tss3.axis_order(0x20) == "-xyz" and tss3.axis_order(0x00) == "xyz"
    for order in range(6):
        for signs in range(8):
            directions = order | (signs << 3)
            np.testing.assert_array_equal(axis_order_matrix(tss3.axis_order(directions)), _axis_matrix(directions))
    for bad in (0x06, 0x07, 0x40):
        with pytest.raises(ProtocolError):
            tss3.axis_order(bad)
