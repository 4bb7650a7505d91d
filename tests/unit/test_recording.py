"""The raw-sample recording format (daemon/recording.py): round trip, damage,
fsync pacing, write errors, and the daemon's side of it (no sensor, no sockets)."""

import errno
import os
import struct

import numpy as np
import pytest

from gaitcast.daemon import recording as rec_mod
from gaitcast.daemon.config import load_config
from gaitcast.daemon.recording import (
    MAGIC,
    RECORD_SIZE,
    Flush,
    ReAnchor,
    RecordingError,
    RecordingReader,
    RecordingWriter,
    encode_header,
    make_header,
)
from gaitcast.daemon.sensor import ImuSample, SensorInfo
from gaitcast.daemon.service import Daemon
from gaitcast.errors import DataError


def make_samples(n: int, seed: int = 0, t0_ns: int = 5_000_000_000) -> list[ImuSample]:
    """Samples with full float64 mantissas (no value survives a float32 round trip)."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        q = rng.normal(size=4)
        out.append(ImuSample(
            sensor_time=i / 200.0 + 1e-7 * rng.random(), host_time_ns=t0_ns + i * 5_000_000 + int(rng.integers(0, 1000)),
            receive_ns=t0_ns + i * 5_000_000 + 400_000 + int(rng.integers(0, 1000)),
            accel=rng.normal(size=3) * 9.80665, gyro=rng.normal(size=3), quat=q / np.linalg.norm(q),
        ))
    return out


def same(a: ImuSample, b: ImuSample) -> bool:
    """Bit-for-bit equal."""
    pack = lambda s: struct.pack("<dqq10d", s.sensor_time, s.host_time_ns, s.receive_ns, *s.accel, *s.gyro, *s.quat)  # noqa: E731
    return pack(a) == pack(b)


def header(**kw) -> dict:
    return make_header("ped01", "0123456789ab", sensor_url="/dev/ttyACM0", rate_hz=200.0, runtime={"variant": "online"}, model={"path": "default"}, **kw)


def write_file(path, samples, close: bool = True, **kw) -> RecordingWriter:
    w = RecordingWriter(str(path), header(), background_sync=False, **kw)
    w.write(samples)
    if close:
        w.close()
    return w


def test_the_sensor_of_the_header_is_not_recorded_again_and_keeps_its_generation(tmp_path):
    """A firmware 3 sensor known when the recording starts: no RI record for the
    same sensor, and both the header's and an RI record's identity keep generation 3."""
    info = SensorInfo("3.0.8", "TSS-3 USB v1.0", "110000001234ABCD", generation=3)
    path = tmp_path / "x.gcr"
    with RecordingWriter(str(path), header(sensor_info=info), background_sync=False) as w:
        assert w.write(make_samples(10), sensor_info=info)
    r = RecordingReader(str(path))
    assert r.sensor_info == info
    list(r)
    assert r.stats.infos == 0
    other = tmp_path / "y.gcr"
    with RecordingWriter(str(other), header(), background_sync=False) as w:
        assert w.write(make_samples(10), sensor_info=info)
    r = RecordingReader(str(other))
    list(r)
    assert r.stats.infos == 1 and r.sensor_info == info


def test_round_trip_keeps_every_value_bit_for_bit_and_the_event_order(tmp_path):
    path = tmp_path / "a" / "b" / "x.gcr"  # folders are created
    samples = make_samples(500)
    info = SensorInfo("25Apr2013A08", "TSS-USB-S 1.0 (emulated)", "1234ABCD")
    with RecordingWriter(str(path), header(), fsync_interval_s=0.5, background_sync=False) as w:
        assert w.write(samples[:300], sensor_info=info)
        assert w.write_flush(123_456_789)
        assert w.write_re_anchor(np.array([1.5, 0.9, -2.25]), 0.75)
        assert w.write(samples[300:], sensor_info=info)  # unchanged: no second RI record
    summary = w.summary()
    assert summary["samples"] == 500 and summary["complete"] and summary["error"] == ""
    assert summary["bytes"] == os.path.getsize(path)

    r = RecordingReader(str(path))
    assert r.header["subject"] == "ped01" and r.header["session"] == "0123456789ab"
    assert r.header["sensor"]["rate_hz"] == 200.0 and r.header["record_size"] == RECORD_SIZE == 112
    events = list(r)
    got = [e for e in events if isinstance(e, ImuSample)]
    assert len(got) == 500 and all(same(a, b) for a, b in zip(got, samples))
    assert events[300] == Flush(123_456_789)
    assert events[301] == ReAnchor((1.5, 0.9, -2.25), 0.75)
    assert r.sensor_info == info
    st = r.stats
    assert (st.samples, st.flushes, st.re_anchors, st.infos, st.corrupt_records, st.torn_bytes) == (500, 1, 1, 1, 0, 0)
    assert st.complete and st.end["samples"] == 500
    # Size: header, then whole records (500 samples + RF + RA + RI + RE).
    data_offset = len(encode_header(r.header))
    assert data_offset == r.data_offset and os.path.getsize(path) == data_offset + 504 * RECORD_SIZE
    assert open(path, "rb").read(8) == MAGIC


def test_an_existing_file_is_never_overwritten(tmp_path):
    path = tmp_path / "x.gcr"
    write_file(path, make_samples(3))
    with pytest.raises(RecordingError, match="cannot create"):
        RecordingWriter(str(path), header(), background_sync=False)
    assert RecordingReader(str(path)).stats is not None and len(list(RecordingReader(str(path)).samples())) == 3


@pytest.mark.parametrize("closed", [False, True], ids=["last-record-a-sample", "last-record-the-end"])
def test_a_torn_tail_at_every_byte_of_the_last_record_keeps_everything_before(tmp_path, closed):
    samples = make_samples(40)
    path = tmp_path / "full.gcr"
    w = write_file(path, samples, close=False)
    if closed:
        w.close()
    data = open(path, "rb").read()
    if not closed:
        w.close()  # (after the copy: the file on disk had no end record)
    whole_before = len(samples) - (0 if closed else 1)
    for cut in range(len(data) - RECORD_SIZE, len(data)):
        torn = tmp_path / "torn.gcr"
        torn.write_bytes(data[:cut])
        r = RecordingReader(str(torn))
        got = list(r.samples())
        assert len(got) == whole_before, cut
        assert all(same(a, b) for a, b in zip(got, samples))
        assert r.stats.torn_bytes == cut - (len(data) - RECORD_SIZE)
        assert r.stats.corrupt_records == 0 and not r.stats.complete


def test_a_damaged_record_mid_file_is_skipped_and_the_rest_kept(tmp_path):
    samples = make_samples(100)
    path = tmp_path / "x.gcr"
    write_file(path, samples)
    r = RecordingReader(str(path))
    data = bytearray(path.read_bytes())
    # One bit in sample 37's accel, the tag of sample 60, the CRC of sample 61.
    data[r.data_offset + 37 * RECORD_SIZE + 40] ^= 0x10
    data[r.data_offset + 60 * RECORD_SIZE] ^= 0xFF
    data[r.data_offset + 62 * RECORD_SIZE - 1] ^= 0x01
    path.write_bytes(bytes(data))
    r = RecordingReader(str(path))
    got = list(r.samples())
    kept = [s for i, s in enumerate(samples) if i not in (37, 60, 61)]
    assert len(got) == 97 and all(same(a, b) for a, b in zip(got, kept))
    assert r.stats.corrupt_records == 3 and r.stats.torn_bytes == 0 and r.stats.complete


def test_zeros_left_by_a_power_cut_are_damaged_records_not_samples(tmp_path):
    path = tmp_path / "x.gcr"
    w = write_file(path, make_samples(10), close=False)
    with open(path, "ab") as f:  # a file system that extended the file but never wrote the block
        f.write(b"\0" * (3 * RECORD_SIZE + 50))
    r = RecordingReader(str(path))
    assert len(list(r.samples())) == 10 and r.stats.corrupt_records == 3 and r.stats.torn_bytes == 50
    w.close()


def test_a_bad_header_is_a_clear_data_error(tmp_path):
    good = tmp_path / "good.gcr"
    write_file(good, make_samples(5))
    data = good.read_bytes()
    json_len = struct.unpack_from("<I", data, 12)[0]
    cases = {
        "empty": (b"", "not a gaitcast recording"),
        "text": (b"hello, this is not a recording at all\n", "not a gaitcast recording"),
        "magic": (b"\x89GCX" + data[4:], "not a gaitcast recording"),
        "version": (data[:8] + struct.pack("<H", 9) + data[10:], "format version 9"),
        "json byte": (data[:20] + bytes([data[20] ^ 0x01]) + data[21:], "CRC mismatch"),
        "header crc": (data[: 16 + json_len] + b"\0\0\0\0" + data[20 + json_len:], "CRC mismatch"),
        "truncated": (data[: 16 + json_len // 2], "truncated header"),
        "huge length": (data[:12] + struct.pack("<I", 1 << 30) + data[16:], "damaged header"),
    }
    for name, (content, message) in cases.items():
        p = tmp_path / f"{name.replace(' ', '_')}.gcr"
        p.write_bytes(content)
        with pytest.raises(DataError, match=message):
            RecordingReader(str(p))
    with pytest.raises(DataError, match="no such recording"):
        RecordingReader(str(tmp_path / "missing.gcr"))
    with pytest.raises(DataError, match="directory"):
        RecordingReader(str(tmp_path))


def test_replay_of_a_missing_or_damaged_file_is_a_data_error(tmp_path):
    from gaitcast.daemon.cmd_replay import main

    bad = tmp_path / "bad.gcr"
    bad.write_bytes(b"GCR?" * 10)
    with pytest.raises(DataError, match="not a gaitcast recording") as e:
        main([str(bad)])
    assert e.value.exit_code == 65
    with pytest.raises(DataError, match="no such recording"):
        main([str(tmp_path / "missing.gcr")])


class FakeClock:
    def __init__(self) -> None:
        self.t = 1000.0

    def __call__(self) -> float:
        return self.t


def test_fsync_at_most_every_interval_while_samples_arrive_and_at_close(tmp_path, monkeypatch):
    clock = FakeClock()
    calls = []
    real = os.fsync
    monkeypatch.setattr(rec_mod.os, "fsync", lambda fd: (calls.append(clock.t), real(fd))[1])
    w = RecordingWriter(str(tmp_path / "x.gcr"), header(), fsync_interval_s=1.0, background_sync=False, clock=clock)
    assert len(calls) == 2  # the header and its directory entry, at creation
    samples = make_samples(7)
    start = clock.t
    for tick in range(300):  # 10 s of 30 Hz batches
        clock.t = start + tick / 30.0
        w.write(samples)
    periodic = calls[2:]
    assert len(periodic) == 9, periodic  # at 1, 2, ... 9 s
    assert all(b - a >= 1.0 - 1e-9 for a, b in zip(periodic, periodic[1:]))
    assert w.synced_samples >= 7 * 30 * 9
    # Idle (nothing new written): no fsync however long.
    clock.t += 100.0
    w.write([])
    w.write([])
    assert len(calls) == 12  # the last batch's sync, once
    clock.t += 100.0
    w.write([])
    assert len(calls) == 12
    w.close()
    assert len(calls) == 13 and w.fsyncs == 12


def test_fsync_in_the_background_thread_too(tmp_path, monkeypatch):
    import threading
    import time

    names = []
    real = os.fsync
    monkeypatch.setattr(rec_mod.os, "fsync", lambda fd: (names.append(threading.current_thread().name), real(fd))[1])
    w = RecordingWriter(str(tmp_path / "x.gcr"), header(), fsync_interval_s=0.05)
    for _ in range(4):
        w.write(make_samples(5))
        time.sleep(0.07)
        w.write([])
    deadline = time.monotonic() + 2.0
    while "recording-fsync" not in names and time.monotonic() < deadline:
        time.sleep(0.01)
    summary = w.close()
    assert "recording-fsync" in names and summary["complete"]
    assert names[0] == names[-1] == threading.current_thread().name  # the header's and the close's


def test_a_full_disk_stops_recording_without_raising_and_keeps_what_was_written(tmp_path, monkeypatch, caplog):
    path = tmp_path / "x.gcr"
    w = RecordingWriter(str(path), header(), background_sync=False)
    samples = make_samples(60)
    assert w.write(samples[:20]) and w.write(samples[20:30])
    real_write = os.write
    calls = {"n": 0}

    def full(fd, data):
        calls["n"] += 1
        if calls["n"] == 1:  # half a batch fits, then the disk is full
            return real_write(fd, bytes(data[: 2 * RECORD_SIZE + 17]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(rec_mod.os, "write", full)
    assert w.write(samples[30:40]) is False
    assert not w.active and "No space left on device" in w.error and "after 30 samples" in w.error
    assert "No space left" in caplog.text
    assert w.write(samples[40:]) is False and w.write_flush(1) is False and w.write_re_anchor((0, 0, 0), 0.0) is False
    summary = w.close()  # never raises
    assert not summary["complete"] and summary["samples"] == 30 and "No space" in summary["error"]
    monkeypatch.setattr(rec_mod.os, "write", real_write)
    r = RecordingReader(str(path))
    got = list(r.samples())
    assert len(got) == 32 and all(same(a, b) for a, b in zip(got, samples))
    assert r.stats.torn_bytes == 17 and not r.stats.complete


def test_an_fsync_error_stops_recording_too(tmp_path, monkeypatch):
    w = RecordingWriter(str(tmp_path / "x.gcr"), header(), fsync_interval_s=0.0, background_sync=False)

    def eio(fd):
        raise OSError(errno.EIO, os.strerror(errno.EIO))

    monkeypatch.setattr(rec_mod.os, "fsync", eio)
    assert w.write(make_samples(3)) is False
    assert "syncing" in w.error and "Input/output error" in w.error
    assert w.close()["error"]


def test_a_folder_that_cannot_be_created_is_a_recording_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RecordingError, match="cannot create recording"):
        RecordingWriter(str(blocker / "sub" / "x.gcr"), header())


# --- the daemon's side (no sensor, no sockets) ---


def daemon_with(tmp_path, directory) -> Daemon:
    cfg = load_config(None, {"record.directory": str(directory), "record.fsync_interval_s": 0.2})
    return Daemon(cfg)


def test_daemon_start_and_stop_recording(tmp_path):
    d = daemon_with(tmp_path, tmp_path / "rec")
    assert d.recording is None and d._recording_status() == {"recording": False, "recording_path": "", "recorded_samples": 0, "recording_error": ""}
    path = d.start_recording()
    name = os.path.basename(path)
    assert os.path.dirname(path) == str(tmp_path / "rec") and name.startswith("ped01-") and name.endswith(f"-{d.session}.gcr")
    stamp = name.split("-")[1]
    assert len(stamp) == 16 and stamp[8] == "T" and stamp.endswith("Z")
    assert d.start_recording() == path  # already recording: the same file
    samples = make_samples(25)
    d._record(samples[:10])
    d._record_flush(42)
    d._record_re_anchor(np.zeros(3), 1.0)
    d._record(samples[10:])
    st = d._recording_status()
    assert st == {"recording": True, "recording_path": path, "recorded_samples": 25, "recording_error": ""}
    summary = d.stop_recording()
    assert summary["path"] == path and summary["samples"] == 25 and summary["bytes"] == os.path.getsize(path) and summary["complete"]
    assert d.recording is None and d.stop_recording()["path"] == ""
    r = RecordingReader(path)
    assert r.header["session"] == d.session and r.header["runtime"]["variant"] == "online"
    assert r.header["model"]["path"] == "default" and r.header["live_seq_at_start"] == 0
    assert [type(e).__name__ for e in r][9:12] == ["ImuSample", "Flush", "ReAnchor"] and r.stats.samples == 25


def test_daemon_survives_a_recording_that_cannot_start_or_fails(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    d = daemon_with(tmp_path, blocker / "rec")
    d._record_from_start()  # logged, not raised
    assert d.recording is None and "cannot create recording" in d._recording_status()["recording_error"]
    with pytest.raises(RecordingError):
        d.start_recording()

    d = daemon_with(tmp_path, tmp_path / "rec")
    d.start_recording()
    d._record(make_samples(5))
    monkeypatch.setattr(rec_mod.os, "write", lambda fd, data: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")))
    d._record(make_samples(5))  # never raises
    d._record_flush(1)
    st = d._recording_status()
    assert st["recording"] is False and "No space left" in st["recording_error"] and st["recorded_samples"] == 5
    assert d.errors == 0  # an I/O error is the recording's state, not a loop error
    monkeypatch.undo()
    summary = d.stop_recording()
    assert summary["samples"] == 5 and "No space" in summary["error"]
    assert len(list(RecordingReader(summary["path"]).samples())) == 5


def test_status_fields_are_in_the_wire_protocol():
    from gaitcast.protocol import wire

    for key, default in {"recording": False, "recording_path": "", "recorded_samples": 0, "recording_error": ""}.items():
        assert wire.FIELDS["status"][key] == default


def test_a_replay_runs_with_the_settings_the_recording_was_made_with(caplog):
    """A header from before a setting existed (or left null) means the behaviour
    of then, not today's default; today's header gives today's config back."""
    import dataclasses

    from gaitcast.daemon.cmd_replay import recorded_runtime
    from gaitcast.models.runtime.reconstructor import RuntimeConfig

    today = dataclasses.asdict(RuntimeConfig())
    assert recorded_runtime(today) == RuntimeConfig()
    older = {k: v for k, v in today.items() if k not in ("phase_widths", "regression_joints", "take_continuity", "interior_beam")}
    older.update(k=None, emission_factor=0.5, future_knob=3)
    got = recorded_runtime(older)
    assert (got.phase_widths, got.regression_joints, got.k, got.emission_factor, got.take_continuity, got.interior_beam) == (0.0, "all", 0, 0.5, 0.0, 0.0)
    assert "future_knob" in caplog.text
    with pytest.raises(DataError, match="rec.gcr: recorded runtime settings: .*regression_joints"):
        recorded_runtime({"regression_joints": "arms"}, "rec.gcr")
