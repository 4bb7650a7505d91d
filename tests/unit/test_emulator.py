"""The emulated 3-Space, driven byte by byte without any port."""

import struct

import numpy as np
import pytest

from gaitcast.daemon.emulator import FIRMWARE_VERSION, HARDWARE_VERSION, EmulatedSensor, Settings
from gaitcast.models.sensor.virtual_imu import GRAVITY
from gaitcast.protocol import threespace as ts


@pytest.fixture
def sensor(imu_source) -> EmulatedSensor:
    return EmulatedSensor(imu_source(), serial_number=0xCAFE0001, boot_time=100.0)


def bare(sensor, name, *params, now=100.0):
    return sensor.receive(ts.build_command(name, *params, header=False), now)


def test_identity_strings_and_serial(sensor):
    assert bare(sensor, "get_firmware_version") == FIRMWARE_VERSION
    hw = bare(sensor, "get_hardware_version")
    assert len(hw) == 32 and hw == HARDWARE_VERSION and hw[4:-8].strip() == hw[4:-10].strip() == b"USB"
    assert bare(sensor, "get_serial_number") == struct.pack(">I", 0xCAFE0001)


def test_setters_reply_nothing_bare_and_a_header_framed(sensor):
    assert bare(sensor, "set_response_header", 0x4F) == b""
    assert bare(sensor, "get_response_header") == struct.pack(">I", 0x4F)
    reply = sensor.receive(ts.build_command("set_stream_slots", *ts.slots_bytes(ts.DRIVER_SLOTS)), 100.5)
    h = ts.HeaderLayout(0x4F).unpack(reply)
    assert h == {"success": 0, "timestamp": 500000, "echo": 0x50, "checksum": 0, "length": 0} and len(reply) == 8
    p = ts.ResponseParser(0x4F)
    p.expect(0x51)
    (r,) = p.feed(sensor.receive(ts.build_command("get_stream_slots"), 100.5))
    assert r.data == bytes(ts.slots_bytes(ts.DRIVER_SLOTS))


def test_bad_checksum_and_incomplete_requests_are_ignored(sensor):
    good = ts.build_command("get_serial_number", header=False)
    assert sensor.receive(good[:-1] + bytes([good[-1] ^ 1]), 100.0) == b""
    assert sensor.receive(b"\x00\x13garbage", 100.0) == b""
    cmd = ts.build_command("set_stream_timing", 5000, 0xFFFFFFFF, 0, header=False)
    assert sensor.receive(cmd[:5], 100.0) == b""
    assert sensor.receive(cmd[5:], 100.0) == b""
    assert sensor.settings.timing == (5000, 0xFFFFFFFF, 0)
    assert sensor.ignored > 0


def test_unknown_command_with_header_fails_with_no_data(sensor):
    bare(sensor, "set_response_header", 0x4F)
    reply = sensor.receive(bytes([0xF9, 0x03, 0x03]), 100.0)
    assert ts.HeaderLayout(0x4F).unpack(reply)["success"] == 1 and len(reply) == 8


def start(sensor, interval=5000, header=True, now=100.0):
    bare(sensor, "set_response_header", ts.DRIVER_HEADER)
    bare(sensor, "set_stream_slots", *ts.slots_bytes(ts.DRIVER_SLOTS))
    bare(sensor, "set_stream_timing", interval, 0xFFFFFFFF, 0)
    bare(sensor, "set_axis_directions", 0x20)
    return sensor.receive(ts.build_command("start_streaming", header=header), now)


def test_streams_at_the_interval_with_stream_echo_and_sample_timestamps(sensor):
    ack = start(sensor)
    p = ts.ResponseParser(ts.DRIVER_HEADER, stream_size=40)
    p.expect(0x55)
    got = p.feed(ack + sensor.stream(101.0))
    assert got[0].echo == 0x55
    packets = got[1:]
    assert len(packets) == 201 and all(r.is_stream for r in packets)  # 0, 5 ms, ..., 1000 ms
    assert [r.timestamp for r in packets[:3]] == [0, 5000, 10000]
    assert sensor.stream(101.0) == b""  # nothing more is due yet
    bare(sensor, "stop_streaming", now=101.0)
    assert sensor.stream(102.0) == b"" and not sensor.streaming


def test_stream_values_are_gaitcasts_frame_in_g_with_axis_0x20(sensor):
    start(sensor)
    p = ts.ResponseParser(ts.DRIVER_HEADER, stream_size=40)
    packets = [r for r in p.feed(sensor.stream(100.5)) if r.is_stream]
    i = 50  # 0.25 s
    x, y, z, w, gx, gy, gz, ax, ay, az = ts.parse_stream_data(packets[i].data, ts.DRIVER_SLOTS)
    s = sensor.source
    np.testing.assert_allclose((ax, ay, az), s.accel[i] / GRAVITY, rtol=1e-6)
    np.testing.assert_allclose((gx, gy, gz), s.gyro[i], rtol=1e-6)
    np.testing.assert_allclose((w, x, y, z), s.quat[i], atol=1e-6)


def test_a_settings_change_mid_stream_changes_the_data_of_a_sample_played_again(sensor):
    """The packed data of a looped source sample are reused only under the same
    settings: the loop's second pass equals the first, and after the axes change
    the same sample streams in the new axes."""
    start(sensor)
    p = ts.ResponseParser(ts.DRIVER_HEADER, stream_size=40)
    loop = len(sensor.source) / sensor.source.rate  # seconds
    first = [r.data for r in p.feed(sensor.stream(100.5)) if r.is_stream]
    sensor.stream(100.0 + loop - 0.01)
    again = [r.data for r in p.feed(sensor.stream(100.5 + loop)) if r.is_stream]
    assert again[-50:] == first[-50:]
    bare(sensor, "set_axis_directions", 0x00, now=100.5 + loop)
    turned = [r for r in p.feed(sensor.stream(101.0 + loop)) if r.is_stream]
    i = int(round((turned[0].timestamp / 1e6) * sensor.source.rate)) % len(sensor.source)
    gyro = ts.parse_stream_data(turned[0].data, ts.DRIVER_SLOTS)[4:7]
    np.testing.assert_allclose(gyro, sensor.source.gyro[i] * [-1, 1, 1], rtol=1e-6)


def test_prepare_packs_the_next_packet_before_it_is_due(sensor, monkeypatch):
    """After ``prepare`` the next packet streams without packing: the time from its
    stamp to its write does not depend on whether its sample was packed before
    (on the source's first loop it was not: a step of 60-100 us in the delay
    9 s in, which the clock map read as 6 ppm of drift 25 s in, idle)."""
    start(sensor)
    sensor.stream(100.0)
    sensor.prepare()
    packed = []
    real = sensor._pack_slots
    monkeypatch.setattr(sensor, "_pack_slots", lambda now: packed.append(now) or real(now))
    assert sensor.stream(100.005) and packed == []
    sensor.prepare()
    assert packed == [pytest.approx(100.010)]  # the one after it, composed ahead


def test_natural_axes_are_left_handed_x_right(sensor):
    bare(sensor, "set_axis_directions", 0x00)
    gx, gy, gz = struct.unpack(">3f", bare(sensor, "get_corrected_gyro"))
    np.testing.assert_allclose((gx, gy, gz), sensor.source.gyro[0] * [-1, 1, 1], rtol=1e-6)


def test_header_only_when_started_with_f9(sensor):
    start(sensor, header=False)
    data = sensor.stream(100.02)
    assert len(data) == 5 * 40  # 0, 5, 10, 15, 20 ms: bare slot data


def test_committed_settings_survive_a_reset_volatile_ones_do_not(sensor):
    bare(sensor, "set_stream_timing", 2500, 0xFFFFFFFF, 0)
    bare(sensor, "commit_settings")
    bare(sensor, "set_stream_timing", 9999, 0xFFFFFFFF, 0)
    bare(sensor, "software_reset")
    assert sensor.resets == 1
    sensor.power_cycle(200.0)  # what the shell does after the port has vanished
    assert sensor.settings.timing == (2500, 0xFFFFFFFF, 0)
    assert sensor.timestamp(200.5) == 500000 and not sensor.streaming


def test_clock_drift_filter_quantisation_and_range_clipping(imu_source):
    s = EmulatedSensor(imu_source(), boot_time=0.0, filter_rate=250.0, drift_ppm=100.0)
    assert s.timestamp(100.0) == 100_008_000  # 100 ppm fast: 100.010 s, on its 4 ms tick
    assert s.timestamp(0.0051) == 4000
    loud = imu_source()
    loud.accel[:] = 5 * GRAVITY
    s = EmulatedSensor(loud, boot_time=0.0)
    bare(s, "set_axis_directions", 0x20, now=0.0)
    ax, ay, az = struct.unpack(">3f", bare(s, "get_corrected_accelerometer", now=0.0))
    assert max(ax, ay, az) == pytest.approx(2.0)  # the factory range is 2 g
    bare(s, "set_accelerometer_range", 2, now=0.0)
    ax, ay, az = struct.unpack(">3f", bare(s, "get_corrected_accelerometer", now=0.0))
    assert max(ax, ay, az) == pytest.approx(5.0, rel=1e-6)
    assert bare(s, "set_accelerometer_range", 3, now=0.0) == b"" and s.settings.accel_range == 2


def test_timestamp_set_and_wrap(sensor):
    bare(sensor, "update_timestamp", (1 << 32) - 1000, now=100.0)
    assert sensor.timestamp(100.0) == (1 << 32) - 1000
    assert sensor.timestamp(100.002) == 1000


def test_already_streaming_at_power_up(imu_source):
    committed = Settings(slots=ts.slots_bytes(ts.DRIVER_SLOTS), timing=(5000, 0xFFFFFFFF, 0), stream_at_boot=True)
    s = EmulatedSensor(imu_source(), boot_time=0.0, committed=committed)
    assert s.streaming and len(s.stream(0.1)) == 21 * 40


def test_ascii_commands_reply_in_text(sensor):
    line = sensor.receive(b":39\n", 100.0)
    values = ts.parse_ascii_values(line, "3f")
    np.testing.assert_allclose(values, sensor.source.accel[0] * [-1, 1, 1] / GRAVITY, atol=1e-5)
    sensor.receive(b":221,71\n", 100.0)  # header: success, timestamp, echo, length (0x47)
    line = sensor.receive(b";237\n", 100.5)
    assert line == b"0,500000,237,12," + str(0xCAFE0001).encode() + b"\r\n"  # length counts CR LF
    assert sensor.receive(b":97\n", 100.0) == b""  # wrong parameter count: ignored
    assert sensor.receive(b":116,300\n", 100.0) == b""  # out of a byte's range: ignored
    sensor.receive(b":82,5000.0,4294967295,0\n", 100.0)  # integral float text converts
    assert sensor.settings.timing == (5000, 4294967295, 0)


def test_tare_and_streaming_batch(sensor):
    bare(sensor, "set_axis_directions", 0x20)
    bare(sensor, "tare_current_orientation", now=100.5)
    x, y, z, w = struct.unpack(">4f", bare(sensor, "get_tared_orientation_quaternion", now=100.5))
    np.testing.assert_allclose((w, x, y, z), [1, 0, 0, 0], atol=1e-6)
    bare(sensor, "set_stream_slots", *ts.slots_bytes((0x27, 0x2B)))
    assert len(bare(sensor, "get_streaming_batch")) == 16
