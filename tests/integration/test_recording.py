"""Recording raw samples in a live daemon and replaying them, all real processes:
emulator on a pty -> ``gaitcast run`` with ``[record] enabled`` -> a ``.gcr`` file
-> ``gaitcast replay --output`` (twice) -> byte-for-byte comparison, and against
what a live subscriber received."""

import json
import os
import subprocess
import sys
import time

import msgpack
import pytest

from gaitcast.clients.subscriber import PoseFrame, Subscriber
from gaitcast.daemon.recording import RECORD_SIZE, RecordingReader
from gaitcast.protocol import wire
from gaitcast.protocol.wire import Message

LONG = os.environ.get("GAITCAST_LONG") == "1"


def config(tmp_path, fsync_interval_s: float = 0.5) -> str:
    path = tmp_path / "gaitcast.toml"
    path.write_text(f'[record]\nenabled = true\ndirectory = "{tmp_path / "rec"}"\nfsync_interval_s = {fsync_interval_s}\n')
    return str(path)


def listen(sub: Subscriber, seconds: float, poses: dict, statuses: list) -> None:
    """Collect poses (seq -> (rot bytes, t_capture_ns, t_sample_ns)) and status messages for ``seconds``."""
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        out = sub.receive(timeout=left)
        if isinstance(out, PoseFrame):
            poses[out.seq] = (bytes(out.fields["rot"]), out.fields["t_capture_ns"], out.fields["t_sample_ns"])
        elif isinstance(out, Message) and out.kind == "status":
            statuses.append(out.fields)


def replay(path: str, out: str, *args: str) -> dict:
    """``gaitcast replay PATH --output OUT --json`` in a subprocess; its summary."""
    done = subprocess.run(
        [sys.executable, "-P", "-m", "gaitcast", "replay", path, "--output", out, "--json", *args],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def messages(path: str) -> list[tuple[bytes, bytes]]:
    with open(path, "rb") as f:
        return [(bytes(t), bytes(p)) for t, p in msgpack.Unpacker(f, raw=True)]


def poses_of(msgs: list[tuple[bytes, bytes]]) -> dict[int, dict]:
    out = {}
    for topic, payload in msgs:
        if topic.endswith(b"/pose"):
            m = wire.decode([topic, payload])
            out[m["seq"]] = m.fields
    return out


def record_and_replay_twice(stack, tmp_path, seconds: float) -> None:
    s = stack(emulator_args=("--overflow-after", str(min(6.0, seconds / 2))), daemon_args=("--config", config(tmp_path)))
    live, statuses = {}, []
    sub = Subscriber(s.endpoint)
    control = getattr(s, "control", "")
    try:
        listen(sub, seconds * 0.6, live, statuses)
        if control:  # a heading reset is an input of the pipeline too: recorded, replayed
            from gaitcast.clients.cmd_control import request

            assert request(control, {"command": "reset-heading", "heading": 1.0, "position": [1.0, 0.0, 2.0]})["ok"]
        listen(sub, seconds * 0.4, live, statuses)
        code = s.daemon.stop()
        listen(sub, 1.0, live, statuses)  # what was on its way, and the last status
    finally:
        sub.close()
    assert code == 0
    frames_published = int(s.daemon.stderr.rsplit("stopped after ", 1)[1].split()[0])
    (name,) = os.listdir(tmp_path / "rec")
    path = str(tmp_path / "rec" / name)
    assert name.startswith("ped01-") and name.endswith(".gcr")
    last = statuses[-1]
    assert last["state"] == "stopped" and last["recording"] and last["recording_path"] == path
    assert last["recording_error"] == ""

    t0 = time.monotonic()
    a = replay(path, str(tmp_path / "a.msgpack"))
    b = replay(path, str(tmp_path / "b.msgpack"))
    took = time.monotonic() - t0
    assert a["complete"] and a["torn_bytes"] == 0 and a["corrupt_records"] == 0
    assert a["samples"] == last["recorded_samples"] >= (seconds - 5) * 200
    assert a["flushes"] >= 1, "the emulator's overflow silence is in the recording"
    assert a["re_anchors"] == (1 if control else 0)
    msgs_a, msgs_b = messages(str(tmp_path / "a.msgpack")), messages(str(tmp_path / "b.msgpack"))
    pose_a = [p for t, p in msgs_a if t.endswith(b"/pose")]
    pose_b = [p for t, p in msgs_b if t.endswith(b"/pose")]
    assert pose_a == pose_b, "two replays: identical pose payload bytes"
    assert msgs_a == msgs_b, "and every other message too"
    # The live daemon's frames, all of them, and the same rotations.
    assert a["frames"] == len(pose_a) == frames_published
    replayed = poses_of(msgs_a)
    assert sorted(replayed) == list(range(frames_published))
    seen = sorted(live)
    assert len(seen) > (seconds - 4) * 30, len(seen)
    differ = [q for q in seen if live[q][0] != bytes(replayed[q]["rot"])]
    assert not differ, f"{len(differ)} of {len(seen)} live frames differ from the replay (first: seq {differ[0]})"
    # Timestamps: the recording's session; t_capture_ns and t_sample_ns the live
    # ones to within the wall clock's slew since the start; t_publish_ns = t_capture_ns.
    assert {f["session"] for f in replayed.values()} == {last["session"]}
    assert max(abs(live[q][1] - replayed[q]["t_capture_ns"]) for q in seen) < 20_000_000
    assert max(abs(live[q][2] - replayed[q]["t_sample_ns"]) for q in seen) < 20_000_000
    assert all(0 < live[q][2] <= live[q][1] for q in seen)  # a frame's instant comes before its completing sample arrives
    assert all(f["t_publish_ns"] == f["t_capture_ns"] for f in replayed.values())
    assert msgs_a[0][0] == b"gaitcast/ped01/meta"
    print(f"\nrecorded {seconds:.0f} s: {a['samples']} samples, {a['frames']} frames, {a['flushes']} flushes; "
          f"two replays {took:.1f} s (replay proper {a['replay_s']:.2f} s + {b['replay_s']:.2f} s)")


def test_record_15s_then_two_replays_are_identical_and_match_the_live_frames(stack, tmp_path):
    record_and_replay_twice(stack, tmp_path, 15.0)


@pytest.mark.skipif(not LONG, reason="the 60 s acceptance run: set GAITCAST_LONG=1 (CI runs the 15 s one)")
def test_record_60s_then_two_replays_are_identical(stack, tmp_path):
    record_and_replay_twice(stack, tmp_path, 60.0)


def test_sigkill_mid_recording_keeps_every_sample_up_to_the_kill(stack, tmp_path):
    fsync_s = 0.5
    s = stack(daemon_args=("--config", config(tmp_path, fsync_s)))
    live, statuses = {}, []
    sub = Subscriber(s.endpoint)
    try:
        first = None
        deadline = time.monotonic() + 30
        while first is None and time.monotonic() < deadline:
            if isinstance(sub.receive(timeout=1.0), PoseFrame):
                first = time.monotonic()
        assert first is not None, "no pose from the daemon"
        listen(sub, 8.0, live, statuses)
        s.daemon.process.kill()
        killed = time.monotonic()
        s.daemon.process.wait(10)
    finally:
        sub.close()
    (name,) = os.listdir(tmp_path / "rec")
    path = str(tmp_path / "rec" / name)
    r = RecordingReader(path)
    samples = sum(1 for _ in r.samples())
    st = r.stats
    assert not st.complete, "no end record: the daemon never closed it"
    assert st.corrupt_records == 0 and 0 <= st.torn_bytes < RECORD_SIZE
    assert samples >= (killed - first - fsync_s - 0.5) * 200, (samples, killed - first)
    assert statuses and samples >= statuses[-1]["recorded_samples"]
    # Every frame a subscriber saw is in the recording: the replay has them, equal.
    summary = replay(path, str(tmp_path / "killed.msgpack"))
    assert summary["samples"] == samples and not summary["complete"] and summary["torn_bytes"] == st.torn_bytes
    replayed = poses_of(messages(str(tmp_path / "killed.msgpack")))
    assert max(live) in replayed
    assert all(live[q][0] == bytes(replayed[q]["rot"]) for q in live)
    # A torn tail (a power cut mid-write) is counted and skipped; the rest replays.
    size = os.path.getsize(path)
    torn = tmp_path / "torn.gcr"
    torn.write_bytes(open(path, "rb").read()[: size - st.torn_bytes - 41])
    summary = replay(str(torn), str(tmp_path / "torn.msgpack"))
    assert summary["torn_bytes"] == RECORD_SIZE - 41 and summary["samples"] >= samples - 2


def test_replay_of_a_file_that_is_not_a_recording_exits_65(tmp_path):
    bad = tmp_path / "bad.gcr"
    bad.write_bytes(b"not a recording")
    done = subprocess.run([sys.executable, "-P", "-m", "gaitcast", "replay", str(bad)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 65 and "not a gaitcast recording" in done.stderr and "Traceback" not in done.stderr


def synthetic_recording(path: str, seconds: float = 3.0) -> int:
    """A recording of ``seconds`` of a sensor swinging on a shin (200 Hz), with a
    0.8 s silence and its flush in the middle; returns the samples written."""
    import dataclasses

    import numpy as np

    from gaitcast.daemon.recording import RecordingWriter, make_header
    from gaitcast.daemon.sensor import ImuSample
    from gaitcast.models.runtime.reconstructor import RuntimeConfig

    header = make_header("ped01", "feedc0ffee00", rate_hz=200.0, runtime=dataclasses.asdict(RuntimeConfig()), model={"path": "default"})
    n = int(seconds * 200)
    t0 = header["started_mono_ns"]
    with RecordingWriter(path, header, background_sync=False) as w:
        for i in range(n):
            t = i / 200 + (0.8 if i >= n // 2 else 0.0)
            a = 0.6 * np.sin(2 * np.pi * 0.9 * t)
            ns = t0 + int(t * 1e9)
            w.write([ImuSample(t, ns, ns + 300_000, np.array([0.3 * np.cos(7 * t), 9.80665 * np.cos(a), 9.80665 * np.sin(a)]),
                               np.array([2 * np.pi * 0.9 * 0.6 * np.cos(2 * np.pi * 0.9 * t), 0.1, 0.0]),
                               np.array([np.cos(a / 2), np.sin(a / 2), 0.0, 0.0]))])
            if i == n // 2 - 1:
                w.write_flush(ns + 300_000 + 510_000_000)
    return n


def test_realtime_replay_is_paced_and_gives_the_same_bytes(tmp_path):
    path = str(tmp_path / "synthetic.gcr")
    synthetic_recording(path, 3.0)
    fast = replay(path, str(tmp_path / "fast.msgpack"))
    slow = replay(path, str(tmp_path / "slow.msgpack"), "--realtime")
    assert fast["flushes"] == 1 and fast["frames"] >= 89
    assert slow["replay_s"] >= slow["recorded_s"] - 0.05 and slow["recorded_s"] > 3.5
    assert fast["replay_s"] < slow["replay_s"]
    assert messages(str(tmp_path / "fast.msgpack")) == messages(str(tmp_path / "slow.msgpack"))


def test_replay_publishes_every_frame_to_a_subscriber(tmp_path):
    from gaitcast.children import Child

    path = str(tmp_path / "synthetic.gcr")
    synthetic_recording(path, 3.0)
    child = Child("replay", [path, "--bind", "tcp://127.0.0.1:*", "--wait-subscriber", "30", "--json"], timeout=60)
    try:
        endpoint = child.address
        got = []
        with Subscriber(endpoint) as sub:
            for frame in sub.frames(timeout=5.0):
                got.append(frame.seq)
                assert frame.session == "feedc0ffee00"
        summary = json.loads(child.process.stdout.read().strip().splitlines()[-1])
    finally:
        code = child.stop()
    assert code == 0
    assert got == list(range(summary["frames"])) and summary["dropped"] == 0
