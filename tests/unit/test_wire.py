"""Wire protocol v1: the fixture files every decoder must keep reading, encode and
decode round trips, and bad input skipped by the subscriber, never raised."""

import math

import msgpack
import pytest

from gaitcast.clients.subscriber import PoseFrame, Skeleton, Subscriber
from gaitcast.errors import ConfigError, ProtocolError
from gaitcast.protocol import wire


@pytest.fixture(scope="module")
def v1(fixtures):
    folder = fixtures / "wire_v1"
    return {p.stem: msgpack.unpackb(p.read_bytes()) for p in folder.glob("*.msgpack")}


def test_v1_fixtures_decode_with_their_content(v1):
    meta = wire.decode(v1["meta"])
    assert (meta.subject, meta.kind) == ("ped01", "meta")
    skeleton = Skeleton.from_meta(meta)
    assert len(skeleton.joints) == 22 and skeleton.joints[skeleton.root] == "Hips"
    assert len(skeleton.phases) == 34 and "walk/MST-TST" in skeleton.phases
    pose = wire.decode(v1["pose"])
    wire.pose_struct_check(pose, len(skeleton.joints))
    rot = wire.floats(pose["rot"])
    for j in range(22):
        assert math.isclose(sum(v * v for v in rot[4 * j : 4 * j + 4]), 1.0, abs_tol=1e-5)
    assert math.isclose(sum(wire.floats(pose["posterior"])), 1.0, abs_tol=1e-4)
    assert 0.0 <= pose["confidence"] <= 1.0 and 0 <= pose["phase"] < 34
    assert pose["t_publish_ns"] >= pose["t_capture_ns"] > 0
    imu = wire.decode(v1["imu"])
    assert imu["samples"] > 0 and len(wire.floats(imu["features"])) == len(meta["imu_features"]) == 9
    status = wire.decode(v1["status"])
    assert status["state"] == "streaming" and status["output_rate_hz"] > 0


def test_a_canonical_meta_names_its_humanoid_bones_and_an_older_one_none(v1):
    from gaitcast.models.motion import canonical
    skeleton = Skeleton.from_meta(wire.decode(v1["meta_canonical"]))
    assert skeleton.joints == list(canonical.JOINTS) == skeleton.humanoid and skeleton.joints[skeleton.root] == "hips"
    assert abs(skeleton.offsets[0][0]) < 1e-9 and 0.7 < skeleton.offsets[0][1] < 1.1  # the root's rest: over the origin
    assert Skeleton.from_meta(wire.decode(v1["meta"])).humanoid == []  # a daemon from before the canonical body
    bad = wire.decode(v1["meta_canonical"])
    bad.fields["humanoid"] = ["hips"]
    with pytest.raises(ProtocolError, match="humanoid names"):
        Skeleton.from_meta(bad)


def test_minimal_and_future_messages(v1):
    minimal = wire.decode(v1["pose_minimal"])
    assert minimal["seq"] == wire.decode(v1["pose"])["seq"]
    assert minimal["phase"] == -1 and minimal["root_position"] == [0.0, 0.0, 0.0] and minimal["flags"] == 0
    future = wire.decode(v1["pose_future"])
    assert future["confidence"] == wire.decode(v1["pose"])["confidence"]
    assert future.fields["gait_speed_mps"] == 1.31  # kept, not an error


@pytest.mark.parametrize("name, problem", [("bad_pose_v2", "version 2"), ("bad_pose_garbled", "not msgpack")])
def test_bad_fixtures_are_protocol_errors(v1, name, problem):
    with pytest.raises(ProtocolError, match=problem):
        wire.decode(v1[name])


def test_short_rotations_are_caught_against_the_skeleton(v1):
    with pytest.raises(ProtocolError, match="rot of 349 bytes, 352 expected"):
        wire.pose_struct_check(wire.decode(v1["bad_pose_short_rot"]), 22)


def test_encode_decode_round_trip_and_required_fields():
    frames = wire.encode("ped07", "pose", {"seq": 5, "rot": wire.pack_floats([1.0, 0.0, 0.0, 0.0])})
    assert frames[0] == b"gaitcast/ped07/pose"
    msg = wire.decode(frames)
    assert msg["seq"] == 5 and list(wire.floats(msg["rot"])) == [1.0, 0.0, 0.0, 0.0] and msg["v"] == 1
    with pytest.raises(ProtocolError, match="without rot"):
        wire.encode("ped07", "pose", {"seq": 5})
    with pytest.raises(ProtocolError, match="subject id"):
        wire.topic("ped/07", "pose")


@pytest.mark.parametrize(
    "frames, problem",
    [
        ([b"gaitcast/ped07/pose"], "1 frames"),
        ([b"other/ped07/pose", b"\x80"], "not under gaitcast/"),
        ([b"gaitcast/ped07/video", b"\x80"], "unknown message kind"),
        ([b"gaitcast/ped07/pose", msgpack.packb([1, 2])], "not a map"),
        ([b"gaitcast/ped07/pose", msgpack.packb({"seq": 1, "rot": b""})], "version None"),
        ([b"gaitcast/ped07/pose", msgpack.packb({"v": 1, "seq": 1})], "without rot"),
        ([b"gaitcast/ped07/pose", msgpack.packb({"v": 1, "seq": "1", "rot": b""})], r"wrong type of seq \(str\)"),
        ([b"gaitcast/ped07/pose", msgpack.packb({"v": 1, "seq": 1, "rot": b"", "root_position": [1.0, 2.0]})], "wrong type of root_position"),
        ([b"gaitcast/ped07/pose", msgpack.packb({"v": 1, "seq": 1, "rot": b"", "confidence": "high", "flags": 1.5})], "confidence .*flags"),
        ([b"gaitcast/ped07/meta", msgpack.packb({"v": 1, "subject": "ped07", "session": "s", "rate_hz": 30.0, "joints": 5,
                                                  "parents": [-1], "offsets": [[0, 0, 0]], "phases": []})], "wrong type of joints"),
        ([b"gaitcast/ped07/meta", msgpack.packb({"v": 1, "subject": "ped07", "session": "s", "rate_hz": 30.0, "joints": ["a"],
                                                  "parents": [-1], "offsets": [[0, 0, "a"]], "phases": []})], "wrong type of offsets"),
    ],
)
def test_malformed_messages(frames, problem):
    with pytest.raises(ProtocolError, match=problem):
        wire.decode(frames)


def test_subscriber_counts_and_skips_bad_messages_without_raising(v1):
    """The subscriber's decoding path over every fixture, good and bad, in order."""
    sub = Subscriber("tcp://127.0.0.1:1")  # never connects; messages are handed in
    try:
        assert sub._handle(v1["pose"]) is None and sub.counters.before_meta == 1
        sub._handle(v1["meta"])
        for name in ("bad_pose_v2", "bad_pose_garbled", "bad_pose_short_rot"):
            assert sub._handle(v1[name]) is None
        assert sub.counters.bad == 3
        frame = sub._handle(v1["pose"])
        assert isinstance(frame, PoseFrame) and frame.skeleton.joints[1] == "Hips" and frame.missed == 0
        assert sub._handle(v1["pose"]) is None and sub.counters.duplicates == 1
        later = msgpack.unpackb(v1["pose"][1])
        later["seq"] += 3
        frame = sub._handle([v1["pose"][0], msgpack.packb(later)])
        assert frame.missed == 2 and sub.counters.missed == 2
        restarted = dict(later, session="another", seq=0)
        assert sub._handle([v1["pose"][0], msgpack.packb(restarted)]) is None  # the old run's skeleton is not used
        assert sub.counters.before_meta == 2
        meta = msgpack.unpackb(v1["meta"][1])
        sub._handle([v1["meta"][0], msgpack.packb(dict(meta, session="another"))])
        frame = sub._handle([v1["pose"][0], msgpack.packb(restarted)])
        assert frame.missed == 0 and sub.counters.restarts == 1
    finally:
        sub.close()


def test_decoded_defaults_are_copies(v1):
    first = wire.decode(v1["pose_minimal"])
    first["root_position"][0] = 99.0
    assert wire.decode(v1["pose_minimal"])["root_position"] == [0.0, 0.0, 0.0]


def test_a_bad_endpoint_is_a_config_error():
    with pytest.raises(ConfigError, match="cannot connect to 'localhost:5555'"):
        Subscriber("localhost:5555")
